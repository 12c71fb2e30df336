"""Does PB code the condition or the episode? The trainer's remedies, measured on the synthetic robot.

For several datasets of the synthetic point mass (four masses, random inputs; one dataset per seed), train with the
default settings and with each remedy, and report the PB class consistency (leave-one-episode-out nearest-centroid
accuracy, silhouette), the validation loss and the PB of an unseen intermediate mass (its position between its
neighbours' centroids, 0..1 is between). Prints a table and one JSON line per run.

    python benchmarks/pb_selforg.py --seeds 0 1 2 --epochs 60
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from dpmpb import pbspace, synthetic
from dpmpb.data import load_dataset
from dpmpb.online import fit_pb
from dpmpb.trainer import train

REMEDIES = {
    "default": {},  # pb_lr = 10 x lr
    "lr 0.001": {"lr": 0.001},
    "pb_lr = lr": {"pb_lr": "x1"},  # the paper's single learning rate
    "pb_lr x30": {"pb_lr": "x30"},
    "pb_l2 0.01": {"pb_l2": 0.01},
    "weight_decay 1e-3": {"weight_decay": 1e-3},
    "dropout 0.1": {"dropout": 0.1},
    "n_step 5": {"n_step": 5},
}


def run(seed: int, name: str, epochs: int, base: dict, root: Path, unseen: Path) -> dict:
    overrides = {k: v for k, v in REMEDIES[name].items()}
    if isinstance(overrides.get("pb_lr"), str):  # relative to the weights' rate
        overrides["pb_lr"] = float(overrides["pb_lr"][1:]) * base.get("lr", synthetic.config().train.lr)
    cfg = synthetic.config(train={**base, "epochs": epochs, "structure": "STM", **overrides})
    start = time.perf_counter()
    model = train(load_dataset(root, cfg), cfg)
    seconds = time.perf_counter() - start
    cons = model.report["pb_consistency"]
    p, _ = fit_pb(model, load_dataset(unseen, cfg))
    t = pbspace.between(p, model.class_pb("m1"), model.class_pb("m2"))
    return {
        "seed": seed,
        "remedy": name,
        "loo_accuracy": cons["loo_accuracy"],
        "silhouette": round(cons["silhouette"], 3),
        "val_loss": round(model.report["val_loss"], 4),
        "no_change_loss": round(model.report["no_change_loss"], 4),
        "unseen_between": round(t, 3),
        "seconds": round(seconds, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--epochs", type=int, default=60)
    ap.add_argument("--episodes", type=int, default=4, help="episodes per mass")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--lr", type=float, default=None, help="base learning rate (default: the synthetic config's)")
    ap.add_argument("--remedies", nargs="+", default=list(REMEDIES), choices=list(REMEDIES))
    args = ap.parse_args()
    base = {} if args.lr is None else {"lr": args.lr}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            root = synthetic.make_dataset(Path(tmp) / f"d{seed}", episodes=args.episodes, steps=args.steps, seed=seed)
            unseen = synthetic.make_dataset(Path(tmp) / f"u{seed}", synthetic.UNSEEN, episodes=2, seed=100 + seed)
            for name in args.remedies:
                row = run(seed, name, args.epochs, base, root, unseen)
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\n{'remedy':<20}{'LOO acc':>9}{'silhouette':>12}{'val loss':>10}{'unseen t':>10}   (mean over seeds)")
    for name in args.remedies:
        sel = [r for r in rows if r["remedy"] == name]
        mean = {k: np.mean([r[k] for r in sel]) for k in ("loo_accuracy", "silhouette", "val_loss", "unseen_between")}
        print(
            f"{name:<20}{mean['loo_accuracy']:>9.3f}{mean['silhouette']:>12.3f}{mean['val_loss']:>10.4f}"
            f"{mean['unseen_between']:>10.2f}"
        )


if __name__ == "__main__":
    main()
