"""The musculoskeletal arm that closes a box: contract, muscles that only pull, and the scripted teacher's styles."""

import itertools
import os
import re
from importlib import resources

import numpy as np
import pytest
import yaml
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.collect import load_policy
from dpmpb.config import config_from_dict
from dpmpb.data import load_episode
from dpmpb.errors import ConfigError
from dpmpb.runtime import EpisodeLog, GymRobot, Runner
from dpmpb.tasks import musclearm

needs_egl = pytest.mark.skipif(os.environ.get("MUJOCO_GL") != "egl", reason="no EGL: scripts/test.sh installs libegl1")
STYLES = ("slow_low", "slow_high", "fast_low", "fast_high")
# The seeded set: five drawn boxes and two corners of BOX_RANGE (near-left turned, far-right turned the other way).
BOXES = [dict(seed=s) for s in range(5)] + [
    dict(options={"box": (0.34, 0.04, -0.4)}),
    dict(options={"box": (0.44, -0.14, 0.4)}),
]


def blind(condition=musclearm.DEFAULT_CONDITION):
    return musclearm.make(condition, observe_camera=False)


def push_phase(plan):
    """Steps of the push, from the end of the reach to the lid shut under the hand."""
    start = plan.onset + 0.45 * plan.duration
    return slice(
        round(start / musclearm.CONTROL_PERIOD), round((plan.onset + plan.duration) / musclearm.CONTROL_PERIOD)
    )


@pytest.fixture(scope="module")
def demos():
    """{style: [(rollout, plan) for each box of BOXES]}, one teacher per style (seeded)."""
    out = {}
    for style in STYLES:
        env, teacher = blind(style), musclearm.Teacher(seed=7)
        out[style] = [(musclearm.rollout(env, teacher, 100, **box), teacher.plan) for box in BOXES]
    return out


# -- contract ----------------------------------------------------------------------------------------------------
def test_conditions_follow_the_contract():
    assert set(musclearm.CONDITIONS) == set(STYLES) and musclearm.DEFAULT_CONDITION in musclearm.CONDITIONS
    assert musclearm.UNSEEN == ("mid_mid",) and not set(musclearm.UNSEEN) & set(musclearm.CONDITIONS)
    for name in musclearm.CONDITIONS + musclearm.UNSEEN:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
        assert blind(name).condition == name
    assert tasks.conditions("musclearm") == musclearm.CONDITIONS
    assert tasks.make("musclearm", "fast_high", observe_camera=False).style == musclearm.Style("fast", "high")


@pytest.mark.parametrize("name", ["fast", "quick_high", "fast_high_", "Fast_high", None])
def test_unknown_condition_names_the_known_ones(name):
    with pytest.raises(ConfigError, match="conditions are slow_low, slow_high, fast_low, fast_high, mid_mid"):
        musclearm.make(name)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"lid_open": 1.0}, r"unknown reset options \['lid_open'\]; known: box, lid"),
        ({"box": (0.38, 0.0)}, "box must be"),
        ({"box": (0.50, 0.0, 0.0)}, r"box x = 0.500 is outside \[0.34, 0.44\]"),
        ({"box": (0.38, 0.0, 1.0)}, "box yaw = 1.000 is outside"),
        ({"lid": 2.5}, "lid = 2.5 must be in"),
    ],
)
def test_bad_reset_options_name_the_known_ones(options, match):
    with pytest.raises(ValueError, match=match):
        blind().reset(options=options)


def test_bad_arguments_are_refused_clearly():
    env = blind()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="l_ref must be finite"):
        env.step(np.full(10, np.nan))
    with pytest.raises(ConfigError, match="camera_size"):
        musclearm.make(camera_size=(4, 64))
    with pytest.raises(ConfigError, match="render_mode"):
        musclearm.make(render_mode="human")


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # l_ref is in metres, by design
def test_env_passes_the_gymnasium_checker():
    env = blind()
    check_env(env, skip_render_check=True)
    assert env.dt == pytest.approx(0.2) and env.n_substeps == 100
    assert env.observation_space.shape == (10,) and env.action_space.shape == (10,)
    assert env.action_space.dtype == env.observation_space.dtype == np.float32
    np.testing.assert_allclose(env.action_space.low, musclearm.L_MIN, atol=1e-7)


@needs_egl
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")
def test_camera_observation_passes_the_checker_and_render_returns_the_same_frame():
    env = musclearm.make(render_mode="rgb_array")
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert set(obs) == {"state", "camera"} and obs["camera"].shape == (64, 64, 3) and obs["camera"].dtype == np.uint8
    np.testing.assert_array_equal(env.render(), obs["camera"])
    obs, *_ = env.step(env.action_space.sample())
    np.testing.assert_array_equal(env.render(), obs["camera"])
    big = musclearm.make(camera_size=(48, 80))
    assert big.reset(seed=0)[0]["camera"].shape == (48, 80, 3)
    assert musclearm.make().render() is None  # no render_mode: nothing for render(), the frame is in obs


def test_no_opengl_is_a_clear_error():
    """Without a working OpenGL backend (GLFW chosen, no display) the camera says what to set, not mujoco's
    FatalError. (With MUJOCO_GL unset and no display, dpmpb.tasks would have chosen EGL: tests/tasks/test_render.py.)"""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    code = "from dpmpb.tasks import musclearm; musclearm.make().reset(seed=0)"
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "RobotError: musclearm: cannot render the camera" in proc.stderr
    assert "MUJOCO_GL=egl" in proc.stderr and "observe_camera=False" in proc.stderr


def test_config_matches_the_env():
    # Read as YAML, not validated: the image signal's form validates once the image pipeline is in.
    text = resources.files("dpmpb.tasks").joinpath("configs", "musclearm.yaml").read_text()
    raw = yaml.safe_load(text)
    signals = {s["name"]: s for s in raw["signals"]}
    assert raw["signals"][0] == {"name": "z", "kind": "image", "size": [64, 64], "latent": 8, "camera": "camera"}
    assert signals["f"]["dim"] == len(musclearm.MUSCLES) == signals["l_ref"]["dim"]
    np.testing.assert_allclose(signals["l_ref"]["min"], musclearm.L_MIN)
    np.testing.assert_allclose(signals["l_ref"]["max"], musclearm.L_MAX)
    assert raw["env"]["observation"] == {"f": list(range(10))} and raw["env"]["action"] == {"l_ref": list(range(10))}
    assert raw["env"]["entry"] == "dpmpb.tasks.musclearm:make" and raw["env"]["period"] == musclearm.CONTROL_PERIOD
    assert raw["model"]["pb_dim"] == 3  # the paper's
    (style_term,) = raw["online"]["objective"]
    assert style_term["term"] == "smooth" and style_term["signal"] == "l_ref" and style_term["weight"] < 0
    assert "dpmpb/MuscleArm-v0" in tasks.GYM_IDS and "musclearm" in tasks.TASKS


def state_config():
    """The shipped config without its image signal (valid today): what the run time needs for f and l_ref."""
    raw = yaml.safe_load(resources.files("dpmpb.tasks").joinpath("configs", "musclearm.yaml").read_text())
    raw["signals"] = [s for s in raw["signals"] if s["kind"] != "image"]
    return config_from_dict(raw, "musclearm.yaml without z")


# -- the robot ---------------------------------------------------------------------------------------------------
def test_reset_is_seeded_and_starts_at_rest_in_the_home_posture():
    env = blind()
    obs, info = env.reset(seed=3)
    obs2, info2 = env.reset(seed=3)
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_array_equal(info["box_pose"], info2["box_pose"])
    poses = np.array([env.reset(seed=s)[1]["box_pose"] for s in range(40)])
    for i, key in enumerate(("x", "y", "yaw")):
        lo, hi = musclearm.BOX_RANGE[key]
        assert lo <= poses[:, i].min() and poses[:, i].max() <= hi and np.ptp(poses[:, i]) > 0.7 * (hi - lo)
    _, info = env.reset(seed=0)
    assert info["lid_angle"] == pytest.approx(musclearm.LID_OPEN) and not info["closed"] and info["closed_step"] is None
    assert info["time"] == 0.0 and info["step"] == 0 and info["condition"] == musclearm.DEFAULT_CONDITION
    assert np.linalg.norm(info["hand_quat"]) == pytest.approx(1.0)
    hand, elbow = musclearm.ArmModel().points(info["joint_angle"])
    np.testing.assert_allclose(info["hand_pos"], hand, atol=1e-9)
    np.testing.assert_allclose(info["elbow_pos"], elbow, atol=1e-9)
    np.testing.assert_allclose(info["muscle_length"], musclearm.ArmModel.lengths(info["joint_angle"]))
    np.testing.assert_allclose(info["joint_angle"], musclearm.HOME, atol=env.start_jitter + 2e-3)
    np.testing.assert_allclose(info["l_ref"], musclearm.ArmModel().targets(info["joint_angle"]), atol=2e-4)
    for _ in range(5):
        _, _, _, _, after = env.step(info["l_ref"])
    assert np.abs(after["joint_angle"] - info["joint_angle"]).max() < 2e-3  # it stays: settled
    assert after["lid_angle"] == pytest.approx(musclearm.LID_OPEN, abs=1e-3)  # the open lid rests on its stop
    _, shut = env.reset(seed=0, options={"lid": 0.0})
    assert shut["closed"] and shut["closed_step"] == 0


def test_trials_from_the_same_box_start_a_little_apart():
    """A real robot never starts twice in the same posture: seeds move the start by up to START_JITTER per joint,
    which spreads a teacher's trials a little, as the paper's three trials; without the jitter they coincide."""
    box = {"box": (0.40, -0.05, 0.2)}
    env, teacher = blind("fast_low"), musclearm.Teacher(style="fast_low", jitter=0)
    runs = [musclearm.rollout(env, teacher, 60, seed=s, options=box) for s in range(3)]
    starts = np.array([r["joint_angle"][0] for r in runs])
    assert np.ptp(starts, axis=0).max() > 0.01  # rad
    steps = [r["closed_step"] for r in runs]
    assert all(steps) and max(steps) - min(steps) <= 2  # reproducible: the same motion, a step apart at most
    assert np.abs(runs[0]["hand"] - runs[1]["hand"]).max() > 1e-3
    still = musclearm.make(observe_camera=False, start_jitter=0.0, tension_noise=0.0)
    a, b = (musclearm.rollout(still, teacher, 30, seed=s, options=box) for s in (0, 1))
    np.testing.assert_array_equal(a["f"], b["f"])


def test_the_style_changes_nothing_in_the_physics():
    """The condition is the demonstrator's style: the same commands move the arm the same way in every one."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(musclearm.L_MIN, musclearm.L_MAX, (20, 10)) * 0.3 + 0.7 * musclearm.ArmModel().targets(
        musclearm.HOME
    )
    runs = []
    for name in ("slow_low", "fast_high"):
        env = blind(name)
        env.reset(seed=1)
        runs.append(np.array([env.step(a)[0] for a in actions]))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_muscles_only_pull_and_go_slack_when_their_targets_are_long():
    env = blind()
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    f = np.array([env.step(rng.uniform(musclearm.L_MIN, musclearm.L_MAX))[0] for _ in range(60)])
    assert f.min() >= 0.0 and f.max() <= musclearm.MAX_TENSION
    assert (f == 0).mean() > 0.05 and (f > 50).mean() > 0.3  # slack muscles read 0, taut ones pull
    exact = musclearm.make(observe_camera=False, tension_noise=0.0)
    exact.reset(seed=0)
    for _ in range(5):
        obs, *_ = exact.step(musclearm.L_MAX)
    np.testing.assert_array_equal(obs, np.zeros(10))  # every target longer than its path: all slack, none pushes
    env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(musclearm.L_MAX)
    assert obs.min() >= 0.0 and obs.max() < 4 * env.tension_noise  # the sensor's noise, never below 0


@pytest.mark.parametrize("muscle", range(len(musclearm.MUSCLES)))
def test_tension_follows_the_target_length(muscle):
    """Shortening one muscle's target by 3 mm at the start posture raises its tension; lengthening it lowers it."""
    env = blind()
    tension = {}
    for dl in (-0.003, 0.0, 0.003):
        _, info = env.reset(seed=0)
        u = info["l_ref"].copy()
        u[muscle] += dl
        for _ in range(5):
            obs, *_ = env.step(u)
        tension[dl] = obs[muscle]
    assert tension[-0.003] > tension[0.0] + 15.0  # measured 19-29 N
    assert tension[0.003] < tension[0.0] - 15.0


def test_statics_hold_the_posture_and_without_gravity_the_arm_sags():
    """The teacher's inverse statics put the hand where the kinematics says; targets that ignore gravity leave it
    about 2 cm low: a compliant arm."""
    env, arm = blind(), musclearm.ArmModel()
    no_gravity = musclearm.ArmModel()
    no_gravity.gravity = lambda q: np.zeros(len(musclearm.JOINTS))
    hand = arm.points(musclearm.HOME)[0]
    for targets, low in ((arm.targets(musclearm.HOME), 0.0), (no_gravity.targets(musclearm.HOME), 0.015)):
        env.reset(seed=0)
        for _ in range(10):
            _, _, _, _, info = env.step(targets)
        drop = hand[2] - info["hand_pos"][2]
        assert (drop < 0.002) if low == 0.0 else (drop > low)
    f = arm.tensions(musclearm.HOME)
    np.testing.assert_allclose(musclearm.MOMENT_ARMS.T @ f, arm.gravity(musclearm.HOME), atol=1e-9)
    assert f.min() >= musclearm.MIN_TENSION


# -- the scripted teacher ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("style", STYLES)
def test_the_teacher_closes_the_lid_in_every_style_and_box_pose(demos, style):
    for run, _ in demos[style]:
        assert run["closed_step"] is not None and run["closed"], f"{style} at {run['box_pose']}"
        assert run["lid_angle"][-1] < musclearm.CLOSED_ANGLE  # and it stays shut under the hand
        assert run["f"].min() >= 0.0


def test_fast_closes_clearly_sooner_than_slow(demos):
    steps = {style: np.array([run["closed_step"] for run, _ in demos[style]]) for style in STYLES}
    for elbow in ("low", "high"):
        fast, slow = steps[f"fast_{elbow}"], steps[f"slow_{elbow}"]
        assert fast.max() < slow.min()  # measured 23-29 and 54-64 steps
        assert np.median(slow) - np.median(fast) >= 20  # 4 s; measured about 32 steps (6.4 s)
        assert np.all(slow - fast >= 20)  # box by box


def test_elbow_high_and_low_differ_in_the_elbows_height(demos):
    for speed in ("slow", "fast"):
        for (low, plan_low), (high, plan_high) in zip(demos[f"{speed}_low"], demos[f"{speed}_high"], strict=True):
            z_low = low["elbow"][push_phase(plan_low), 2].mean()
            z_high = high["elbow"][push_phase(plan_high), 2].mean()
            assert z_high - z_low > 0.05, (speed, low["box_pose"])  # measured about 9 cm
    # The speed leaves the elbow's height alone: fast and slow with the same elbow within 2 cm.
    for elbow in ("low", "high"):
        heights = [
            np.mean([run["elbow"][push_phase(plan), 2].mean() for run, plan in demos[f"{speed}_{elbow}"]])
            for speed in ("slow", "fast")
        ]
        assert abs(heights[0] - heights[1]) < 0.02


def test_the_teachers_commands_are_smooth(demos):
    """A person's commands: small changes from step to step (at most 16 mm measured), smooth, inside the range."""
    for style in STYLES:
        for run, plan in demos[style]:
            du = np.abs(np.diff(run["l_ref"], axis=0))
            assert du.max() < (0.02 if style.startswith("fast") else 0.008), style
            assert np.all(plan.l_ref >= musclearm.L_MIN) and np.all(plan.l_ref <= musclearm.L_MAX)
            # Smooth, not merely small: extrapolating the last change predicts the next command to within a fraction
            # of one step's change (measured 0.14-0.63 of it, the most for fast reaches to a near box on the left;
            # a random walk 1.3, uniform draws 1.75).
            assert np.abs(np.diff(run["l_ref"], 2, axis=0)).mean() < 0.75 * du.mean()


def test_the_teacher_varies_like_a_person_and_is_reproducible():
    box = np.array([0.39, -0.05, 0.1])
    style = musclearm.Style.parse("fast_low")
    first = [musclearm.Teacher(seed=3).demonstrate(box, style) for _ in range(2)]
    np.testing.assert_array_equal(first[0].l_ref, first[1].l_ref)  # the same seed: the same demonstration
    teacher = musclearm.Teacher(seed=3)
    a, b = teacher.demonstrate(box, style), teacher.demonstrate(box, style)
    assert a.duration != b.duration and np.abs(a.l_ref - b.l_ref).max() > 1e-3  # the next one differs a little
    exact = musclearm.Teacher(jitter=0).demonstrate(box, style)
    assert exact.duration == musclearm.SPEEDS["fast"] and exact.swivel == musclearm.ELBOWS["low"]


def test_the_teacher_records_through_the_run_time(tmp_path):
    """The path a person's teaching takes: `--teach dpmpb.tasks.musclearm:teacher` loads it, the run time hands it
    the env's info (the box's pose, the style) and records every step."""
    config = state_config()
    policy = load_policy("dpmpb.tasks.musclearm:teacher", config)
    assert isinstance(policy, musclearm.Teacher)
    env = blind("fast_high")
    robot = GymRobot(env, config)
    robot.reset(seed=4)
    path = tmp_path / "fast_high" / "ep000.parquet"
    report = Runner(robot, config, policy=policy, log=EpisodeLog(path, config)).run(60)
    assert report.steps == 60 and not report.errors
    assert robot.last_info["closed_step"] is not None and robot.last_info["closed"]
    episode = load_episode(path, config)
    assert episode.cls == "fast_high" and episode.x.shape == (60, 20)
    np.testing.assert_allclose(episode.x[:, 10:], policy.plan.l_ref[:60])  # u = l_ref, as the teacher sent it


def test_the_teacher_needs_the_box_and_says_so():
    teacher = musclearm.Teacher()
    with pytest.raises(ConfigError, match=r"info\['box_pose'\]"):
        teacher(np.zeros(10), 0, {})
    with pytest.raises(ConfigError, match="needs a style"):
        teacher(np.zeros(10), 0, {"box_pose": (0.38, 0.0, 0.0)})
    u = musclearm.Teacher(style="mid_mid")(np.zeros(10), 0, {"box_pose": (0.38, 0.0, 0.0)})
    assert u.shape == (10,)


def test_the_unseen_style_lies_between_the_trained_ones():
    env, teacher = blind("mid_mid"), musclearm.Teacher(seed=7)
    steps = [musclearm.rollout(env, teacher, 100, **box)["closed_step"] for box in BOXES[:3]]
    assert all(30 <= s <= 50 for s in steps)  # measured 36-43, between fast (23-29) and slow (54-64)


def test_every_corner_of_the_box_range_is_reachable():
    teacher = musclearm.Teacher(seed=0)
    for style in ("slow_high", "fast_low"):
        env = blind(style)
        for box in itertools.product(*musclearm.BOX_RANGE.values()):
            run = musclearm.rollout(env, teacher, 80, options={"box": box})
            assert run["closed"], (style, box)


# -- a person teaching ---------------------------------------------------------------------------------------------
def test_gamepad_teleop_moves_the_hand_and_the_elbow(virtual_gamepad):
    from dpmpb.collect import Gamepad

    teleop = load_policy("dpmpb.tasks.musclearm:gamepad", state_config())
    assert isinstance(teleop, musclearm.GamepadTeleop) and isinstance(teleop.gamepad, Gamepad)
    env = blind()
    obs, info = env.reset(seed=0, options={"box": (0.44, -0.14, 0.0)})
    start = info["hand_pos"]
    assert np.linalg.norm(start - musclearm.ArmModel().points(musclearm.HOME)[0]) > 1e-3  # a jittered start posture
    virtual_gamepad.set_axis(1, -1.0)  # left stick up: the hand forward, 0.15 m/s for 1 s
    for k in range(5):
        obs, _, _, _, info = env.step(teleop(obs, k, info))
    np.testing.assert_allclose(teleop.hand - start, [0.15, 0.0, 0.0], atol=2e-3)
    virtual_gamepad.set_axis(1, 0.0)
    for k in range(5, 11):  # the compliant arm catches up with the target
        obs, _, _, _, info = env.step(teleop(obs, k, info))
    assert np.linalg.norm(info["hand_pos"] - teleop.hand) < 0.01
    hand, elbow = teleop.hand.copy(), info["elbow_pos"][2]
    virtual_gamepad.set_axis(3, 1.0)  # right stick right: the elbow up, the hand where it is
    for k in range(11, 17):
        obs, _, _, _, info = env.step(teleop(obs, k, info))
    assert info["elbow_pos"][2] - elbow > 0.03
    np.testing.assert_array_equal(teleop.hand, hand)
    assert np.linalg.norm(info["hand_pos"] - hand) < 0.02
    virtual_gamepad.set_axis(3, 0.0)
    virtual_gamepad.set_button(0, True)  # back to the start posture
    for k in range(17, 27):
        obs, _, _, _, info = env.step(teleop(obs, k, info))
    assert np.linalg.norm(info["hand_pos"] - musclearm.ArmModel().points(musclearm.HOME)[0]) < 0.005


# -- the camera ---------------------------------------------------------------------------------------------------
@needs_egl
def test_the_frame_shows_the_lid_close():
    """At 64x64 the lid (yellow) is large in the frame, and its image changes as it shuts."""
    env, teacher = musclearm.make("fast_low"), musclearm.Teacher(seed=0)
    obs, info = env.reset(seed=2)
    frames = [obs["camera"]]
    for k in range(40):
        obs, _, _, _, info = env.step(teacher(obs["state"], k, info))
        frames.append(obs["camera"])
    assert info["closed"]

    def yellow(frame):
        r, g, b = (frame[..., i].astype(int) for i in range(3))
        return (r > 150) & (g > 110) & (b < 90)

    opened, shut = yellow(frames[0]), yellow(frames[-1])
    assert opened.sum() > 60 and shut.sum() > 60  # the lid covers over 1.5 % of the frame either way
    assert (opened ^ shut).sum() > 40  # and moves across it
    assert np.abs(np.diff(np.array(frames, dtype=int), axis=0)).mean(axis=(1, 2, 3)).max() > 1.0  # the arm moves
