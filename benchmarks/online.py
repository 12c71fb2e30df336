"""Time of one Online PB update and of one anomaly score, on the SPEC's `light` network.

One update: `epochs` (3) MomentumSGD steps on p over `batch` (32) windows of a full buffer of `n_max` (200) steps
(windows of n_burn 5 + n_step 10 + 1 rows). One anomaly score: the network's one-step prediction from the kept LSTM
state, the error and its Mahalanobis distance (all signals and per signal). Medians over many calls after
compilation; prints one JSON line.

    python benchmarks/online.py --steps 200
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(__file__))

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb import network
from dpmpb.anomaly import AnomalyDetector
from dpmpb.data import Episode
from dpmpb.online import OnlinePBUpdater
from presets import preset_model


def median_ms(fn, steps: int) -> float:
    times = []
    for _ in range(steps):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200, help="timed calls of each")
    args = ap.parse_args()
    model = preset_model(online={"n_max": 200, "batch": 32, "epochs": 3, "n_thre": 20})
    rng = np.random.default_rng(0)
    stream = rng.normal(0, 1, (args.steps + 400, model.layout.x_dim)).astype(np.float32)
    updater = OnlinePBUpdater(model)
    rows = iter(stream)
    for _ in range(250):  # fill the buffer and compile
        updater.push(next(rows))
    update_ms = median_ms(lambda: jax.block_until_ready(updater.push(next(rows)).p), args.steps)

    normal = [Episode(f"n/{i}", "n", rng.normal(0, 1, (200, model.layout.x_dim))) for i in range(3)]
    detector = AnomalyDetector.calibrate(model, normal, [model.p] * 3)
    layout, params, p = model.layout, model.params, jnp.asarray(model.p)
    one_step = jax.jit(lambda x, st: network.step(params, layout, x, p, st))
    state = network.zero_state(layout)
    x, s_next = stream[0], stream[1, : layout.s_dim]
    jax.block_until_ready(one_step(jnp.asarray(x), state))

    def score():
        (pred, _), _ = one_step(jnp.asarray(x), state)
        e = (np.asarray(pred) - s_next)[None]
        return detector.score(e)

    score_ms = median_ms(score, args.steps)
    print(
        json.dumps(
            {
                "preset": "light",
                "online_update_ms": round(update_ms, 3),
                "anomaly_score_ms": round(score_ms, 3),
                "n_max": 200,
                "batch": 32,
                "epochs": 3,
                "device": jax.devices()[0].platform,
            }
        )
    )


if __name__ == "__main__":
    main()
