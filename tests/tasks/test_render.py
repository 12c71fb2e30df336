"""Every simulated robot renders its scene offscreen (headless: MUJOCO_GL=egl, set in conftest)."""

import os

import numpy as np
import pytest

from dpmpb.tasks import balance, hand, wheeled


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") != "egl", reason="no EGL: scripts/test.sh installs libegl1")
@pytest.mark.parametrize(
    ("module", "condition", "shape", "push"),
    [
        (hand, "hammer", (480, 640, 3), None),
        (wheeled, "room", (480, 640, 3), None),
        (balance, "sp0_ao0", (480, 480, 3), (60.0, 0.0, 0.0)),  # standing still otherwise: push it to sway
    ],
)
def test_rgb_array_shows_the_robot_and_follows_the_motion(module, condition, shape, push):
    env = module.make(condition, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.shape == shape and first.dtype == np.uint8
    assert first.std() > 5  # a scene, not a blank frame
    if push is not None:
        env.push(push, 0.2)
    for _ in range(3):
        env.step(env.action_space.high)
    moved = env.render()
    assert np.abs(moved.astype(int) - first.astype(int)).mean() > 0.05
    env.close()
    env.close()  # twice is harmless
    assert module.make(condition).render() is None  # no render_mode: nothing rendered


def _without_display(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    return env | extra


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") != "egl", reason="no EGL: scripts/test.sh installs libegl1")
def test_a_machine_without_a_display_renders_without_being_told_to_use_egl(tmp_path):
    """`dpmpb collect` of the camera arm, no MUJOCO_GL and no display: dpmpb.tasks chose EGL, the frames are real."""
    import subprocess
    import sys

    out = tmp_path / "data"
    args = [sys.executable, "-m", "dpmpb.cli", "collect", "--env", "arm", "--steps", "3", "-o", str(out)]
    run = subprocess.run(args, env=_without_display(), capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    frames = np.load(next(out.rglob("*.npz")))["z"]
    assert frames.shape[0] == 3 and frames.std() > 5
    # A backend the user chose is theirs: osmesa is not installed here, so the command fails saying so.
    chosen = subprocess.run(
        [sys.executable, "-c", "import os, dpmpb.tasks; print(os.environ['MUJOCO_GL'])"],
        env=_without_display(MUJOCO_GL="osmesa"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert chosen.stdout.strip() == "osmesa", chosen.stderr[-2000:]
