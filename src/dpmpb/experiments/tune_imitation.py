"""Re-run the imitation experiment's training choices: `python -m dpmpb.experiments.tune_imitation [--seed 100]`.

The training settings (`imitation.TRAIN`) and the number of demonstrations were chosen at the tuning experiment
seeds 100 and 101 (never at the seeds the results are reported for) by what the trained CTM does when it imitates:
from every style's PB centroid, at two test boxes, does the lid close, and after how many steps. This script records
the demonstrations at `--seed`, trains each candidate on them (one autoencoder for all, trained by the first) and
prints per candidate: the validation loss against predicting no change, R^2 of a linear map from p_k to the style's
speed and elbow (labels), and the steps until the lid closed from each style's PB (None: not closed). What was seen
when the choice was made (prototype runs of the same steps, not this script as a whole): at seed 101 with 12
demonstrations per style, the shipped settings closed 8 of 8; without `burn_loss` 7 of 8; `n_burn: 0` 8 of 8 but
after 8-29 steps, faster than any demonstration; `pb_lr: 0.05` 3 of 8; at seed 100 with 8 per style, lr 0.003 and
300 epochs without `burn_loss` 0 of 8. PB was organised by speed in one of them only (the last: R^2 0.47 against 0.30
for shuffled labels; the others 0.01-0.19 against about 0.2), and by the box's pose in all (R^2 of its x 0.77-0.89).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dpmpb.experiments import imitation
from dpmpb.experiments.common import Experiment, train_and_map
from dpmpb.progress import Reporter
from dpmpb.tasks import musclearm

CANDIDATES = {
    "shipped (lr 0.002, burn_loss)": {},
    "no burn_loss": {"burn_loss": False},
    "n_burn 0": {"burn_loss": False, "n_burn": 0},
    "pb_lr 0.05": {"pb_lr": 0.05},
}
BOXES = [(0.38, -0.05, 0.0), (0.42, 0.0, 0.3)]
"""The two test boxes (x, y, yaw)."""


def main() -> None:
    """Train every candidate on the same demonstrations; print what each one's imitation does."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path("runs/tune_imitation"))
    parser.add_argument("--quick", action="store_true", help="the quick size (a smoke run)")
    args = parser.parse_args()
    if args.seed < 100:
        parser.error("tune at experiment seeds >= 100: seeds 0-9 are the reported ones")
    size = imitation.QUICK if args.quick else imitation.FULL
    reuse = None
    data = None
    for i, (name, change) in enumerate(CANDIDATES.items()):
        exp = Experiment("imitation", args.out / f"{i}", quick=args.quick, seed=args.seed, reporter=Reporter.terminal())
        exp.config_task = imitation.CONFIG_TASK
        train = {"epochs": size.epochs, "structure": "CTM", **imitation.TRAIN, **change}
        config = exp.config(train=train, autoencoder={"epochs": size.ae_epochs, "reuse": reuse})
        if data is None:
            data, _ = imitation.demonstrate(exp, config, size)
        model = train_and_map(exp, data, config)
        reuse = str(exp.out / "model.safetensors")
        labels = np.array(model.episode_classes)
        speed = np.array([musclearm.SPEEDS[c.split("_")[0]] for c in labels])
        elbow = np.array([musclearm.ELBOWS[c.split("_")[1]] for c in labels])
        closed = {
            c: [imitation.trial(model, config, model.class_pb(c), 123, box, size.steps)["closed_step"] for box in BOXES]
            for c in model.classes
        }
        r = model.report
        print(
            f"{name}: validation loss {r.get('val_loss'):.3f} (no change {r.get('no_change_loss'):.3f}); R^2 speed "
            f"{imitation.r_squared(model.pb, speed):.3f}, elbow {imitation.r_squared(model.pb, elbow):.3f}; "
            f"lid closed after {closed}"
        )


if __name__ == "__main__":
    main()
