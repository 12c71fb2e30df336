"""Choose the wheeled experiment's controller settings on tuning trials: `python -m dpmpb.experiments.tune_wheeled`.

For every development experiment seed (default 100, 101, 102: never reported, and disjoint from the evaluation
seeds 0-9 of `docs/results.md`), this trains the experiment's model exactly as `dpmpb experiment wheeled` does
(same data design, sizes and config), then runs backing trials at that seed's *tuning* seeds
(`Experiment.seeds.tuning`, a range no evaluation trial can use) for both controller arms over the same grid:

- the w1 = 0.3 arm (the config's objective, the paper's variance term) and
- the w1 = 0 arm (the same objective without the variance term), the ablation, which gets the same care.

Every grid point is the config's `control` section with `horizon`, `gamma_max` and `n_epoch` replaced. Each arm's
setting is the one with the most successes over all tuning trials of all seeds (ties: the shorter horizon, then
fewer epochs, then the smaller `gamma_max`: the cheaper controller). The Wrong arm is the w1 = 0.3 controller with
the corridor's PB and is not tuned apart; the plain command and straight back while turning against are fixed
commands without parameters.

It prints a table of successes per setting and arm, the choice, and writes `DIR/tuning.json` (and each seed's model
under `DIR/seed-S/`, reused by a second run with the same sizes). Put the chosen settings into
`configs/wheeled.yaml` (`control`, the w1 = 0.3 arm) and `experiments/wheeled.py` (`NO_VARIANCE_CONTROL`).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb.experiments import wheeled as W
from dpmpb.experiments.common import Experiment, learn
from dpmpb.fileio import atomic_write_text
from dpmpb.modelfile import load_model
from dpmpb.tasks import wheeled

GRID = {"horizon": (8, 16), "gamma_max": (1.0, 2.0), "n_epoch": (3, 10)}
"""The settings tried for both arms (the shipped config's horizon 8, gamma_max 1.0 and 3 epochs among them)."""


def trained(out: Path, seed: int, quick: bool) -> tuple[Any, dict[str, np.ndarray], Experiment]:
    """The model and online PBs of the experiment at `seed` (trained as `run` trains them, or reused from `out`)."""
    size = W.QUICK if quick else W.FULL
    exp = Experiment("wheeled", out, quick=quick, seed=seed)
    config = exp.config(train={"epochs": size.epochs, "select_epochs": size.select_epochs})
    cache = out / "tuning_model.json"
    if cache.exists() and (out / "model.safetensors").exists():
        saved = json.loads(cache.read_text())
        if saved["sizes"] == list(size.__dict__.values()):
            return load_model(out / "model.safetensors"), {k: np.asarray(v) for k, v in saved["p"].items()}, exp
    learned = learn(
        exp,
        W.ENTRY,
        config,
        wheeled.CONDITIONS,
        wheeled.UNSEEN,
        size.episodes,
        size.steps,
        size.unseen_episodes,
        size.online_steps,
        policy=W.random_moves,
        what="floor",
    )
    p = {k: np.asarray(v).tolist() for k, v in learned.online_p.items()}
    atomic_write_text(cache, json.dumps({"sizes": list(size.__dict__.values()), "p": p}) + "\n")
    return learned.model, learned.online_p, exp


def tune(out: Path, seeds: list[int], trials: int, quick: bool = False) -> dict[str, Any]:
    """Run the grid for both arms at every seed; returns (and writes) the table and the choice."""
    points = [dict(zip(GRID, v, strict=True)) for v in itertools.product(*GRID.values())]
    table: dict[str, dict[str, list[int]]] = {"w1_0.3": {}, "w1_0": {}}
    probes = {}
    for seed in seeds:
        model, p, exp = trained(out / f"seed-{seed}", seed, quick)
        tuning = exp.seeds.tuning(trials)
        base = model.config.control
        probes[seed] = W.variance_probe(model, W.Warmup(model), p["room"], tuning)
        print(
            f"seed {seed}: tuning trials {tuning[0]}..{tuning[-1]}; predicted sd of w_trans after the rotation "
            f"(room's PB): straight back {probes[seed]['back_sd']:.3f}, forward first "
            f"{probes[seed]['forward_first_sd']:.3f} m/s",
            flush=True,
        )
        plain = W.run_trials(model, tuning, {"plain": (None, W.W_REF_ORIG)})["plain"]
        print(f"  plain command: {sum(r['success'] for r in plain)}/{trials}", flush=True)
        for point in points:
            for arm, control in (
                ("w1_0.3", base.model_copy(update=point)),
                ("w1_0", W.without_variance(base, point)),
            ):
                runs = W.run_trials(model, tuning, {arm: (control, p["room"])})[arm]
                ok = sum(r["success"] for r in runs)
                table[arm].setdefault(json.dumps(point), []).append(ok)
                ff = sum(r["forward_first"] for r in runs)
                print(f"  {arm:6s} {json.dumps(point)}: {ok}/{trials} (forward first {ff})", flush=True)
    choice = {}
    for arm, rows in table.items():

        def rank(k: str, rows: dict = rows) -> tuple:
            v = json.loads(k)
            return (sum(rows[k]), -v["horizon"], -v["n_epoch"], -v["gamma_max"])

        best = max(rows, key=rank)
        choice[arm] = {"settings": json.loads(best), "successes": sum(rows[best]), "of": trials * len(seeds)}
    result = {
        "seeds": seeds,
        "trials_per_seed": trials,
        "quick": quick,
        "grid": GRID,
        "successes": table,
        "choice": choice,
        "probe": probes,
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "tuning.json", json.dumps(result, indent=2) + "\n")
    print("successes over all tuning trials (setting: per seed -> total):")
    for arm, rows in table.items():
        for k, v in rows.items():
            print(f"  {arm:6s} {k}: {v} -> {sum(v)}/{trials * len(seeds)}")
    for arm, c in choice.items():
        print(f"chosen for {arm}: {c['settings']} ({c['successes']}/{c['of']})")
    return result


def main(argv: list[str] | None = None) -> None:
    """Command line: `python -m dpmpb.experiments.tune_wheeled -o DIR [--seeds 100 101 102] [--trials 24]`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, required=True, help="output folder (models are reused from it)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102], help="development experiment seeds")
    ap.add_argument("--trials", type=int, default=24, help="tuning trials per seed and setting")
    ap.add_argument("--quick", action="store_true", help="the quick run's sizes (a smoke test of this script)")
    ap.add_argument("--train-only", action="store_true", help="train and keep the seeds' models, run no trials")
    a = ap.parse_args(argv)
    reserved = sorted(set(a.seeds) & set(range(10)))
    if reserved:
        ap.error(f"--seeds {reserved}: experiment seeds 0-9 are kept for evaluation (docs/results.md)")
    if a.train_only:
        for seed in a.seeds:
            trained(a.out / f"seed-{seed}", seed, a.quick)
        return
    tune(a.out, a.seeds, a.trials, a.quick)


if __name__ == "__main__":
    main()
