"""Time of the low-rigidity arm's step (1 s of physics and one camera frame), its frame and its reset.

A step is `ArmEnv.step` of a data-collection trial's command: 250 physics steps and a 64x64 render (the observation);
the frame is one more render of the same scene (`render()`); a reset is the placement scenario's (settle, take the
object, put it down: 11.5 s of physics, one frame). Medians over `--episodes` trials of 17 steps; prints one JSON
line. Wall-clock and process-CPU figures both: Mesa's software renderer (EGL on a machine without a GPU) runs
threads of its own, so on a busy machine the wall-clock time of a frame grows more than its CPU time.

    MUJOCO_GL=egl python benchmarks/arm_env.py --episodes 6
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from dpmpb.tasks import arm


def timed(fn, *args):
    """(wall ms, cpu ms, result) of one call `fn(*args)`."""
    wall, cpu = time.perf_counter(), time.process_time()
    result = fn(*args)
    return 1e3 * (time.perf_counter() - wall), 1e3 * (time.process_time() - cpu), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--condition", default=arm.DEFAULT_CONDITION)
    parser.add_argument("--size", type=int, default=64, help="Frame height and width (pixels).")
    args = parser.parse_args()
    env = arm.make(args.condition, render_mode="rgb_array", size=(args.size, args.size))
    env.reset(seed=0)  # the renderer's context is made on the first frame
    steps, frames, resets = [], [], []
    for seed in range(args.episodes):
        resets.append(timed(lambda s: env.reset(seed=s), seed))
        for u in resets[-1][2][1]["plan"]:
            steps.append(timed(env.step, u))
            frames.append(timed(env.render))
    env.close()

    def med(rows, i):
        return round(statistics.median(r[i] for r in rows), 2)

    print(
        json.dumps(
            {
                "condition": args.condition,
                "size": args.size,
                "steps": len(steps),
                "step_ms": med(steps, 0),
                "step_cpu_ms": med(steps, 1),
                "frame_ms": med(frames, 0),
                "frame_cpu_ms": med(frames, 1),
                "reset_ms": med(resets, 0),
                "reset_cpu_ms": med(resets, 1),
                "load_avg_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
