"""Re-run the arm experiment's training choices: `python -m dpmpb.experiments.tune_arm [--seeds 100] [--quick]`.

The train settings `arm.TRAIN` were chosen by comparing candidates at a tuning experiment seed (100) on *tuning*
grasps (`Seeds.tuning`), never on the evaluation grasps that the experiment reports. This script runs the whole
experiment for each candidate at the given experiment seeds, its grasping trials on tuning seeds, and prints per
candidate and seed: the structure, the PB's R^2 along the camera and the joint axes, the silhouette, and the grasps
(succeeded + rotated) with the Correct and the Wrong PB. The candidate to ship: PB organised along both axes and the
Correct PB grasping more than the Wrong one.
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
