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
