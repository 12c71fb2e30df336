"""When is a control signal inferable? L_n against persistence on the synthetic robot, for the default ratio.

For each policy of `dpmpb.synthetic` (i.i.d. random forces, a bounded random walk of forces, a smooth and a saturated
state feedback) and several seeds (one dataset each, four masses), run structure selection and report the control
signal's L_n, its persistence loss (`u[t+1] = u[t]`, same windows and steps) and their ratio. Policies the data should
call an STM (random, walk) must end above `train.persistence_ratio`, feedback policies (a CTM) below it; the default
0.5 sits between the largest feedback ratio and the smallest walk ratio measured here (benchmarks/README.md).

    python benchmarks/inferable.py --seeds 0 1 2 --epochs 25
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from dpmpb import synthetic
from dpmpb.data import load_dataset
from dpmpb.trainer import structure_selection


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--epochs", type=int, default=25)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--episodes", type=int, default=3, help="episodes per mass")
    parser.add_argument("--steps", type=int, default=150, help="steps per episode")
    parser.add_argument("--policies", nargs="+", default=list(synthetic.POLICIES))
    parser.add_argument("--masses", nargs="+", default=list(synthetic.MASSES), help="classes of synthetic.MASSES")
    args = parser.parse_args()
    cfg = synthetic.config(train={"epochs": args.epochs, "batch": args.batch, "inferable": "threshold"})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for policy in args.policies:
            for seed in args.seeds:
                root = synthetic.make_dataset(
                    Path(tmp) / f"{policy}{seed}",
                    masses={m: synthetic.MASSES[m] for m in args.masses},
                    episodes=args.episodes,
                    steps=args.steps,
                    policy=policy,
                    seed=seed,
                )
                cfg.train.seed = seed
                sel = structure_selection(load_dataset(root, cfg), cfg)
                loss, base = sel.losses["tau"], sel.persistence["tau"]
                row = {"policy": policy, "seed": seed, "L_n": round(loss, 4), "persistence": round(base, 4)}
                row["ratio"] = round(loss / base, 3)
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"{'policy':10} {'L_n':>14} {'persistence':>14} {'ratio':>14}")
    for policy in args.policies:
        mine = [r for r in rows if r["policy"] == policy]
        keys = ("L_n", "persistence", "ratio")
        span = {k: f"{min(r[k] for r in mine):.3f}-{max(r[k] for r in mine):.3f}" for k in keys}
        print(f"{policy:10} {span['L_n']:>14} {span['persistence']:>14} {span['ratio']:>14}")


if __name__ == "__main__":
    main()
