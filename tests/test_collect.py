"""Data collection: random motion inside the ranges, teaching, and the recorded dataset layout."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.collect import KeyboardTeacher, collect, load_policy, random_motion
from dpmpb.data import load_dataset
from dpmpb.errors import ConfigError

CFG = synthetic.config()


def test_uniform_motion_covers_the_range():
    policy = random_motion(CFG, "uniform", seed=0)
    u = np.stack([policy(None, k) for k in range(2000)])
    assert u.min() >= -1 and u.max() <= 1
    assert u.min() < -0.95 and u.max() > 0.95
    assert abs(np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1]) < 0.1  # a new draw every step


def test_random_walk_steps_are_bounded_and_it_explores():
    policy = random_motion(CFG, "walk", step=0.05, seed=1)
    u = np.stack([policy(None, k) for k in range(3000)])
    assert np.all(np.abs(np.diff(u, axis=0)) <= 0.05 * 2 + 1e-12)
    assert u.min() >= -1 and u.max() <= 1 and u.min() < -0.8 and u.max() > 0.8
    assert np.corrcoef(u[:-1, 0], u[1:, 0])[0, 1] > 0.9


def test_held_draws_change_at_the_given_rate_and_stay_unpredictable():
    policy = random_motion(CFG, "hold", step=0.3, seed=2)
    u = np.stack([policy(None, k) for k in range(5000)])
    assert u.min() >= -1 and u.max() <= 1 and u.min() < -0.95 and u.max() > 0.95
    changed = np.any(np.diff(u, axis=0) != 0, axis=1)
    assert abs(changed.mean() - 0.3) < 0.03
    # The best one-step prediction (a mix of the last command and the mean) errs by step * (2 - step) of the
    # variance: the command stays unpredictable enough for structure selection to leave it out of the outputs.
    x = u[:, 0]
    err = x[1:] - (0.7 * x[:-1] + 0.3 * x.mean())
    assert abs(err.var() / x.var() - 0.3 * 1.7) < 0.05


@pytest.mark.parametrize(
    "kind, step, match",
    [("brownian", 0.1, "'uniform', 'hold', 'walk' or 'return'"), ("walk", 2.0, "--step"), ("hold", 0, "--step")],
)
def test_bad_motion_options(kind, step, match):
    with pytest.raises(ConfigError, match=match):
        random_motion(CFG, kind, step)


def test_keyboard_teacher_reads_keys_without_waiting():
    read, write = os.pipe()
    teacher = KeyboardTeacher(CFG, fd=read, step=0.25)
    np.testing.assert_array_equal(teacher(None, 0), [0, 0])  # nothing pressed: hold the middle
    os.write(write, b"qqs")
    np.testing.assert_allclose(teacher(None, 1), [1.0, -0.5])
    np.testing.assert_allclose(teacher(None, 2), [1.0, -0.5])  # held
    os.write(write, b"qq ")
    np.testing.assert_allclose(teacher(None, 3), [0, 0])
    os.close(write)
    os.close(read)


def test_teaching_policy_from_an_entry_point():
    policy = load_policy("dpmpb.synthetic:feedback_policy", CFG)
    assert policy is synthetic.feedback_policy
    with pytest.raises(ConfigError, match="cannot import"):
        load_policy("dpmpb.synthetic:nope", CFG)


def test_collect_writes_the_dataset_layout_and_appends(tmp_path):
    def factory(i):
        return random_motion(CFG, "walk", 0.1, seed=i)

    collect("dpmpb.synthetic:make", CFG, "m4", 2, 30, tmp_path, factory)
    collect("dpmpb.synthetic:make", CFG, "m4", 1, 30, tmp_path, factory, seed=5)
    ds = load_dataset(tmp_path, CFG)
    assert [e.name for e in ds.episodes] == ["m4/ep000", "m4/ep001", "m4/ep002"]
    assert all(e.x.shape == (30, 6) for e in ds.episodes)
    assert not np.allclose(ds.episodes[0].x, ds.episodes[1].x)


def test_cli_collect_on_a_builtin_robot(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dpmpb",
            "collect",
            "--env",
            "wheeled",
            "--condition",
            "corridor",
            "--episodes",
            "2",
            "--steps",
            "25",
            "--motion",
            "walk",
            "-o",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    from dpmpb.tasks import task_config

    ds = load_dataset(tmp_path, task_config("wheeled"))
    assert ds.classes == ["corridor"] and len(ds.episodes) == 2 and len(ds.episodes[0]) == 25


def test_cli_collect_passes_reset_options_and_records_the_pushes(tmp_path):
    args = ["--env", "balance", "--condition", "sp0_ao0", "--steps", "30", "--reset", "push_every=10", "-o", tmp_path]
    proc = subprocess.run([sys.executable, "-m", "dpmpb", "collect", *map(str, args)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    from dpmpb.tasks import task_config

    (ep,) = load_dataset(tmp_path, task_config("balance")).episodes
    assert ep.disturbed.sum() == 3


def test_gamepad_teacher_moves_the_commands_by_the_sticks(virtual_gamepad):
    """A real pygame joystick (SDL's virtual one, headless): the left stick's x drives u[0], its y (up) u[1]."""
    from dpmpb.collect import Gamepad, GamepadTeacher

    pad = Gamepad(deadzone=0.1)
    assert pad.sticks == (0, 1, 3, 4)
    teacher = GamepadTeacher(CFG, pad, step=0.25)
    np.testing.assert_allclose(teacher(None, 0), [0, 0])  # sticks at rest: hold the middle
    virtual_gamepad.set_axis(0, 1.0)  # right, full
    virtual_gamepad.set_axis(1, -0.55)  # up, half of the travel past the dead zone
    np.testing.assert_allclose(teacher(None, 1), [0.5, 0.25], atol=1e-3)  # step * range = 0.5 per full step
    virtual_gamepad.set_axis(0, 0.05)  # inside the dead zone
    virtual_gamepad.set_axis(1, 0.0)
    np.testing.assert_allclose(teacher(None, 2), [0.5, 0.25], atol=1e-3)  # held
    for k in range(3, 8):
        virtual_gamepad.set_axis(0, 1.0)
        u = teacher(None, k)
    np.testing.assert_allclose(u, [1.0, 0.25], atol=1e-3)  # clipped to the range
    virtual_gamepad.set_axis(0, 0.0)
    virtual_gamepad.set_button(0, True)
    np.testing.assert_allclose(teacher(None, 8), [0, 0])  # button 0 centres
    assert "button 0: centre" in teacher.help() and "bank" not in teacher.help()  # two dimensions: no banks
    pad.close()


def test_gamepad_banks_reach_every_dimension(virtual_gamepad):
    from dpmpb.collect import Gamepad, GamepadTeacher

    config = synthetic.config()
    config = config.model_copy(update={"signals": [*config.states, config.controls[0].model_copy(update={"dim": 6})]})
    teacher = GamepadTeacher(config, Gamepad(), step=0.5)
    assert teacher.dims == [0, 1, 2, 3]
    virtual_gamepad.set_button(5, True)  # next bank: held over two steps, it counts once
    teacher(None, 0)
    teacher(None, 1)
    assert teacher.dims == [4, 5]
    virtual_gamepad.set_button(5, False)
    virtual_gamepad.set_axis(0, 1.0)
    u = teacher(None, 2)
    np.testing.assert_allclose(u, [0, 0, 0, 0, 1, 0], atol=1e-3)


def test_no_gamepad_is_a_clear_error(virtual_gamepad):
    from dpmpb.collect import Gamepad
    from dpmpb.errors import RobotError

    with pytest.raises(RobotError, match="no gamepad 1: 1 found"):
        Gamepad(index=1)
