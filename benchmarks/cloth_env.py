"""Speed of the cloth environment: milliseconds per env step (physics + the 64 x 64 camera frame), per material.

A step is one `ClothEnv.step` as the run time calls it: 40 physics steps of 5 ms (the 0.2 s control period) and one
offscreen render of the fixed camera. The commands are the training data's (`cloth.data_policy`: random commands
and the operator's swings), so the cloth moves as it will in an experiment. Also timed: the frame alone (rendered
again after each step) and so the step without it (physics, observation and info), and a reset. Medians over
`--steps` steps after one warm-up step; wall time, and CPU time (the process's own, which a loaded machine inflates
less). Prints one JSON line per material and a
summary line with the steps per second of the median step.

    MUJOCO_GL=egl python benchmarks/cloth_env.py --steps 400
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from dpmpb.tasks import cloth


def timed(fn) -> tuple[float, float]:
    """(wall ms, CPU ms) of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return 1e3 * (time.perf_counter() - wall), 1e3 * (time.process_time() - cpu)


def median(rows: list[tuple[float, float]], i: int) -> float:
    return round(statistics.median(r[i] for r in rows), 3)


def bench(condition: str, steps: int, seed: int) -> dict:
    env = cloth.make(condition)
    reset = timed(lambda: env.reset(seed=seed))
    policy = cloth.data_policy(seed)
    env.step(policy(None, 0))
    step, render = [], []
    for k in range(1, steps + 1):
        u = policy(None, k)
        step.append(timed(lambda u=u: env.step(u)))
        # The same frame again, alone: what the camera costs at this moment of the episode.
        render.append(timed(env.frame))
    env.close()
    return {
        "condition": condition,
        "step_ms": median(step, 0),
        "step_cpu_ms": median(step, 1),
        "render_ms": median(render, 0),
        "without_frame_ms": round(statistics.median(s[0] - r[0] for s, r in zip(step, render, strict=True)), 3),
        "reset_ms": round(reset[0], 1),
        "steps": steps,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="timed steps per material")
    ap.add_argument("--conditions", default=",".join(cloth.MATERIALS), help="comma-separated materials")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = [bench(c, args.steps, args.seed) for c in args.conditions.split(",")]
    for row in rows:
        print(json.dumps(row))
    step = statistics.median(r["step_ms"] for r in rows)
    print(
        json.dumps(
            {
                "median_step_ms": round(step, 3),
                "steps_per_s": round(1e3 / step, 1),
                "median_step_cpu_ms": round(statistics.median(r["step_cpu_ms"] for r in rows), 3),
                "load_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
