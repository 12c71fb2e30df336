"""Milliseconds per step of the musculoskeletal arm (dpmpb.tasks.musclearm): physics, the camera's frame, the teacher.

    MUJOCO_GL=egl python benchmarks/musclearm.py --steps 300

Prints one JSON object: medians over `--steps` steps of a teacher's demonstration (after a warm-up): `step_ms`
(physics and the 64x64 frame, what an experiment pays per step), `physics_ms` (the same step without the camera),
`render_ms` (one frame alone), `plan_ms` (the teacher planning one 150-step demonstration) and `policy_ms` (the
teacher's per-step call once planned).
"""

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from dpmpb.tasks import musclearm


def timed_episode(env, teacher, steps: int) -> tuple[list[float], list[float]]:
    """(ms per env.step, ms per teacher call) over `steps` steps, restarting the episode every 100."""
    step_ms, policy_ms = [], []
    obs, info = env.reset(seed=0)
    for k in range(steps):
        if k % 100 == 0 and k:
            obs, info = env.reset(seed=k)
        s = obs["state"] if isinstance(obs, dict) else obs
        t0 = time.perf_counter()
        u = teacher(s, k % 100, info)
        t1 = time.perf_counter()
        obs, _, _, _, info = env.step(u)
        t2 = time.perf_counter()
        if k % 100:
            policy_ms.append(1e3 * (t1 - t0))
        step_ms.append(1e3 * (t2 - t1))
    return step_ms, policy_ms


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    teacher = musclearm.Teacher(seed=0)
    camera = musclearm.make("fast_high")
    blind = musclearm.make("fast_high", observe_camera=False)
    timed_episode(camera, teacher, 20)  # warm-up: renderer, caches
    step_ms, policy_ms = timed_episode(camera, teacher, args.steps)
    physics_ms, _ = timed_episode(blind, teacher, args.steps)
    render_ms = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        camera._draw()
        render_ms.append(1e3 * (time.perf_counter() - t0))
    plan_ms = []
    box = np.array([0.38, -0.05, 0.0])
    for _ in range(10):
        t0 = time.perf_counter()
        teacher.demonstrate(box, musclearm.Style.parse("fast_high"))
        plan_ms.append(1e3 * (time.perf_counter() - t0))
    result = {
        "steps": args.steps,
        "step_ms": float(np.median(step_ms)),
        "physics_ms": float(np.median(physics_ms)),
        "render_ms": float(np.median(render_ms)),
        "plan_ms": float(np.median(plan_ms)),
        "policy_ms": float(np.median(policy_ms)),
        "camera": list(camera.RENDER_SIZE),
    }
    print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in result.items()}))


if __name__ == "__main__":
    main()
