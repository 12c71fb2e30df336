"""Re-run the arm experiment's training choices: `python -m dpmpb.experiments.tune_arm [--seeds 100] [--quick]`.

The train settings `arm.TRAIN` were chosen by comparing candidates at a tuning experiment seed (100) on *tuning*
grasps (`Seeds.tuning`), never on the evaluation grasps that the experiment reports. This script runs the whole
experiment for each candidate at the given experiment seeds, its grasping trials on tuning seeds, and prints per
candidate and seed: the structure, the PB's R^2 along the camera and the joint axes, the silhouette, and the grasps
(succeeded + rotated) with the Correct and the Wrong PB. The candidate to ship: PB organised along both axes and the
Correct PB grasping more than the Wrong one.

What chose `arm.TRAIN` (experiment seed 100, its recorded data: 20 trials per condition; 300 epochs; grasps with
the CTM in c2-j0 on tuning seeds outside every run's block, "s/r/f" succeeded / rotated / failed; run from a scratch
script with this module's functions, before this script existed):

| candidate | structure (auto) | silhouette | R^2 camera / joints | Correct | Wrong (c3-j1) | command error (deg) |
|---|---|---|---|---|---|---|
| the config as shipped (n_burn 3) | STM (L_n 0.070, persistence 0.124) | -0.12 | | | | |
| n_burn 3, burn-in scored | STM (0.068, 0.123) | -0.13 | 0.02 / 0.01 | | | |
| n_burn 3, burn-in scored, pb_lr 0.05 | STM (0.076, 0.123) | -0.13 | 0.05 / 0.01 | | | |
| n_burn 3, burn-in scored, pb_lr = lr, CTM | | -0.11 | 0.03 / 0.04 | 2/2/4 | 2/2/4 | 3.4 / 3.1 |
| n_burn 3, burn-in scored, pb_lr 0.1, CTM | | -0.11 | 0.04 / 0.02 | 0/0/8 | 0/0/8 | 6.9 / 6.8 |
| **n_burn 0, CTM** | | -0.09 | **0.15 / 0.35** | 1/4/3 | 1/2/5 | **4.7 / 7.0** |
| n_burn 0, pb_lr = lr, CTM | | -0.11 | 0.11 / 0.40 | 1/3/8 | 1/4/7 | 4.7 / 4.3 |
| n_burn 0, n_step 17 (one window a trial), 800 epochs, CTM | | -0.13 | 0.06 / 0.11 | 1/7/4 | 4/3/5 | 4.4 / 4.8 |
| the same, pb_lr = lr | | -0.12 | 0.01 / 0.23 | 2/4/6 | 3/1/8 | 4.3 / 5.1 |

(8 tuning spots for the first CTM rows, 12 for the last three.) No candidate made the p_k group by condition
(silhouette below 0 throughout); n_burn 0 gave PB the most to do (R^2 along the joint axis 0.35) and the Correct PB
the clearest edge in command error. The persistence rule made every auto run an STM (L_n of theta_ref 0.55-0.62 of
its persistence loss, the rule asks below 0.5); the paper's rule (L_n < L_thre) makes it a CTM as the paper's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dpmpb.experiments import arm
from dpmpb.experiments.common import Experiment
from dpmpb.progress import Reporter

CANDIDATES = {
    "shipped: n_burn 0, the paper's threshold rule": {},
    "n_burn 3 (the config's)": {"n_burn": 3},
    "n_burn 3, burn-in scored": {"n_burn": 3, "burn_loss": True},
    "n_burn 0, pb_lr = lr (the paper's single rate)": {"pb_lr": 0.001},
    "n_burn 0, the library's persistence rule": {"inferable": "persistence"},
}


def scores(results: dict) -> str:
    """One line of a run's figures: structure, R^2 (camera, joints), silhouette, held grasps Correct / Wrong."""
    axes, g = results["pb_axes"]["in_sample"], results["grasping"]["counts"]

    def held(m: str) -> int:
        return g[m]["succeeded"] + g[m]["rotated"]

    return (
        f"{results['structure']}, R^2 {axes['camera']:.2f} / {axes['joints']:.2f}, silhouette "
        f"{results['pb_consistency']['silhouette']:.2f}, succeeded {g['correct']['succeeded']} / "
        f"{g['wrong']['succeeded']}, held {held('correct')} / {held('wrong')} of {g['correct']['n']}"
    )


def main() -> None:
    """Run every candidate at every seed; print the figures per candidate."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[100])
    parser.add_argument("--out", type=Path, default=Path("runs/tune_arm"))
    parser.add_argument("--quick", action="store_true", help="candidates at the quick size")
    args = parser.parse_args()
    rows: dict[str, list[str]] = {}
    for i, (name, change) in enumerate(CANDIDATES.items()):
        for seed in args.seeds:
            exp = Experiment(
                "arm", args.out / f"{i}-seed-{seed}", quick=args.quick, seed=seed, reporter=Reporter.terminal()
            )
            arm.run(exp, train=change, role="tuning")
            rows.setdefault(name, []).append(f"seed {seed}: {scores(exp.results)}")
    for name, lines in rows.items():
        print(f"{name}:\n  " + "\n  ".join(lines))


if __name__ == "__main__":
    main()
