"""The low-rigidity arm: contract, the phenomena the visual-feedback experiment rests on, and its scripted trials.

Not through the config: its image signal validates only once the `imaging` branch is in (the env is tested alone).
"""

import math
import os
import re
from collections import Counter

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.errors import ConfigError
from dpmpb.tasks import arm

pytestmark = pytest.mark.skipif(
    os.environ.get("MUJOCO_GL") != "egl", reason="the arm's observation is a camera frame: needs EGL (scripts/test.sh)"
)


def trial(env, commands):
    """Run `commands` `(T, 7)` and return the last info."""
    for u in commands:
        _, _, _, _, info = env.step(u)
    return info


def beyond(xy, point):
    """How far (m) `xy` lies beyond `point` in the direction away from the base (negative: short of it)."""
    out = np.asarray(point)[:2] / np.linalg.norm(np.asarray(point)[:2])
    return float((np.asarray(xy)[:2] - np.asarray(point)[:2]) @ out)


# -- contract ----------------------------------------------------------------------------------------------------
def test_conditions_follow_the_contract():
    assert arm.CONDITIONS == ("c1-j0", "c1-j1", "c2-j0", "c2-j1", "c3-j0", "c3-j1")
    assert arm.DEFAULT_CONDITION == arm.NOMINAL_CONDITION == "c2-j0"
    assert not set(arm.UNSEEN) & set(arm.CONDITIONS)
    for name in arm.CONDITIONS + arm.UNSEEN:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
        assert arm.make(name).condition == name
    assert tasks.conditions("arm") == arm.CONDITIONS
    assert tasks.conditions("arm", unseen=True) == arm.UNSEEN
    assert arm.CONTROL_PERIOD == 1.0 and arm.EPISODE_STEPS == 17
    env = gym.make("dpmpb/Arm-v0", condition="c3-j1")
    assert env.unwrapped.condition == "c3-j1"
    np.testing.assert_allclose(env.unwrapped.offset, np.radians(3.0) * arm.OFFSET_SIGNS)
    assert env.unwrapped.model.cam_pos[env.unwrapped._camera_id, 0] == pytest.approx(
        arm.make("c2-j0").model.cam_pos[0, 0] + 0.025
    )


@pytest.mark.parametrize("name", ["c2", "c5-j0", "c2-j3", "j0-c2", "", 7])
def test_unknown_condition_names_the_known_ones(name):
    with pytest.raises(ConfigError, match=r"unknown arm condition .*c1-j0, c1-j1"):
        arm.make(name)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"objct": "L-25"}, "unknown option.*objct.*options are object, scenario"),
        ({"object": "M-20"}, "unknown object 'M-20'; objects are L-25, L-15, S-25, S-15"),
        ({"scenario": "drop"}, "unknown scenario 'drop'; scenarios are place, given, hold"),
        ({"scenario": "given"}, "needs the option object_pose"),
        ({"scenario": "given", "object_pose": (0.2, 0.0)}, "object_pose must be three finite numbers"),
        ({"scenario": "given", "object_pose": (0.9, 0.0, 0.0)}, "off the table"),
        ({"target": (0.6, 0.0, 0.0)}, "out of the arm's reach"),
        ({"target": (0.25, float("nan"), 0.0)}, "target must be three finite numbers"),
        ({"target": "near"}, "target must be three finite numbers"),
        ({"scenario": "hold", "target": (0.25, 0.0, 0.0)}, "target belongs to scenario 'place', not 'hold'"),
        ({"object_pose": (0.2, 0.0, 0.0)}, "object_pose belongs to scenario 'given', not 'place'"),
    ],
)
def test_bad_reset_options_are_refused_by_name(options, message):
    with pytest.raises(ValueError, match=message):
        arm.make().reset(seed=0, options=options)


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # theta_ref is in radians, by design
def test_env_passes_the_gymnasium_checker():
    env = arm.make()
    check_env(env, skip_render_check=True)
    assert env.dt == 1.0
    assert env.action_space.shape == (7,) and env.action_space.dtype == np.float32
    assert env.observation_space["camera"].shape == (64, 64, 3)
    assert env.observation_space["state"].shape == (0,)
    np.testing.assert_allclose(env.action_space.low, arm.THETA_LOW, atol=1e-7)
    np.testing.assert_allclose(env.action_space.high, arm.THETA_HIGH, atol=1e-7)


def test_the_observation_is_the_camera_frame():
    env = arm.make("c2-j0", render_mode="rgb_array")
    obs, info = env.reset(seed=3)
    frame = obs["camera"]
    assert frame.shape == (64, 64, 3) and frame.dtype == np.uint8 and frame.std() > 10  # a scene, not a blank
    assert obs["state"].shape == (0,) and obs["state"].dtype == np.float32
    np.testing.assert_array_equal(env.render(), frame)
    assert arm.object_mask(frame).sum() >= 15  # the object is plainly in view
    obs, *_ = env.step(info["plan"][0])
    np.testing.assert_array_equal(env.render(), obs["camera"])
    assert np.abs(obs["camera"].astype(int) - frame.astype(int)).mean() > 1.0  # the arm moved in the picture
    assert arm.make().render() is None  # no render_mode: render() returns nothing, the observation still has it
    wide = arm.make(size=(96, 128))
    assert wide.reset(seed=3)[0]["camera"].shape == (96, 128, 3)
    assert wide.observation_space["camera"].shape == (96, 128, 3)
    env.close()
    env.close()


def test_reset_is_deterministic_and_episode_target_knows_the_spot():
    env = arm.make("c1-j1")
    obs, info = env.reset(seed=11)
    again, info2 = env.reset(seed=11)
    np.testing.assert_array_equal(obs["camera"], again["camera"])
    np.testing.assert_allclose(info["object_start"], info2["object_start"])
    np.testing.assert_allclose(info["target"], arm.episode_target(11))
    assert info["plan"].shape == (arm.EPISODE_STEPS, 7)
    np.testing.assert_allclose(info["plan"], arm.trial_commands(arm.episode_target(11)))
    policy = arm.collection_policy(11)
    for k in range(arm.EPISODE_STEPS):
        np.testing.assert_allclose(policy(np.zeros(0), k), info["plan"][k])
    np.testing.assert_allclose(policy(np.zeros(0), 40), info["plan"][-1])  # holds the last command after the end
    # The object option does not change the draws: the same spot, another object.
    _, info3 = env.reset(seed=11, options={"object": "S-15"})
    assert info3["object"] == "S-15"
    np.testing.assert_allclose(info3["target"], info["target"])
    assert info["time"] == 0.0 and not info["touched"] and info["outcome"] == "failed"


def test_collection_policy_drives_a_recorder_that_seeds_episode_i_with_seed_plus_i():
    """As `dpmpb.collect.collect` does: reset(seed=seed + i), then policy_factory(i) is asked for u at k = 0, 1, ..."""
    env, seed = arm.make("c3-j1"), 40
    for i in range(3):
        obs, info = env.reset(seed=seed + i)
        policy = arm.collection_policy(seed + i)
        for k in range(arm.EPISODE_STEPS):
            obs, _, _, _, info = env.step(policy(obs["state"], k))
        assert info["outcome"] == "succeeded", (i, info["object"])


def test_scenarios_given_and_hold():
    env = arm.make()
    _, info = env.reset(seed=0, options={"scenario": "given", "object": "L-15", "object_pose": (0.22, -0.05, 0.4)})
    np.testing.assert_allclose(info["object_start"], (0.22, -0.05, 0.4), atol=1e-3)
    assert info["object_pos"][2] == pytest.approx(arm.OBJECTS["L-15"].height / 2, abs=1e-3)
    assert info["target"] is None and info["plan"] is None
    _, info = env.reset(seed=0, options={"scenario": "hold", "object": "S-25"})
    assert info["held"] and info["gripper_closed"] and info["outcome"] == "succeeded"
    assert np.linalg.norm(info["object_pos"] - info["grasp_pos"]) < 5e-3  # held between the fingers


def test_step_clips_the_command_and_refuses_non_finite_ones():
    env = arm.make()
    _, info = env.reset(seed=0, options={"scenario": "given", "object_pose": (0.2, 0.25, 0.0)})
    wild = np.array([5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 7.0])
    _, _, terminated, truncated, info = env.step(wild)
    assert not terminated and not truncated and info["gripper_closed"]
    # The servos went to the clipped targets (within the sag), not to 5 rad.
    assert np.all(info["theta"][[0, 4, 5]] < arm.THETA_HIGH[[0, 4, 5]] + 0.05)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(7, np.nan))


def test_the_rigid_inverse_kinematics_is_the_models_own():
    """The nominal model is the MJCF's geometry: without gravity (a rigid arm) the grasp point lands on target."""
    env = arm.make()
    m, d = env.model, env.data
    for x, y, z, psi in ((0.2, 0.0, 0.05, 0.0), (0.25, 0.12, 0.03, 0.3), (0.31, -0.1, 0.12, -0.3)):
        d.qpos[env._qpos] = arm.inverse_kinematics(x, y, z, psi)
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(d.site_xpos[env._site], (x, y, z), atol=1e-9)
        closing = d.site_xmat[env._site].reshape(3, 3)[:, 0]  # the fingers' axis
        assert closing[2] == pytest.approx(0.0, abs=1e-9)
        assert abs(math.sin(math.atan2(closing[1], closing[0]) - math.atan2(y, x) - psi)) < 1e-9
    with pytest.raises(ValueError, match="out of reach"):
        arm.inverse_kinematics(0.6, 0.0, 0.02)


# -- the phenomena -----------------------------------------------------------------------------------------------
def test_the_arm_sags_so_the_rigid_inverse_kinematics_misses():
    env = arm.make()
    short, drop = {}, {}
    for load in ("empty", "L-25"):
        for x, y in ((0.19, 0.0), (0.25, 0.1), (0.31, -0.08)):
            point = (x, y, 0.10)
            q = arm.inverse_kinematics(*point)
            if load == "empty":
                env.reset(seed=0, options={"scenario": "given", "object_pose": (0.0, -0.28, 0.0)})
            else:
                env.reset(seed=0, options={"scenario": "hold", "object": load})
            info = trial(env, [np.r_[q, float(load != "empty")]] * 2)
            assert info["held"] == (load != "empty")
            short[load, x] = beyond(info["grasp_pos"], point)
            drop[load, x] = info["grasp_pos"][2] - point[2]
    # Measured: 63-73 mm short of the point, towards the base, empty; holding the 54 g block 2.0-2.5 mm more.
    assert max(short.values()) < -0.05
    for x in (0.19, 0.25, 0.31):
        assert short["L-25", x] < short["empty", x] - 0.001
        assert drop["L-25", x] < drop["empty", x]
    # The script knows the sag's vertical part only: the empty arm's grasp point rests at GRASP_REST.
    env.reset(seed=0, options={"scenario": "given", "object_pose": (0.0, -0.28, 0.0)})
    info = trial(env, arm.trial_commands(arm.Grasp(0.28, 0.05, 0.0))[:7])
    assert info["grasp_pos"][2] == pytest.approx(arm.GRASP_REST, abs=1.5e-3)
    assert beyond(info["grasp_pos"], (0.28, 0.05)) < -0.05


def test_the_joint_offset_moves_the_grasp_enough_to_fail():
    j0, j1 = arm.make("c2-j0"), arm.make("c2-j1")
    moved, outcomes = [], Counter()
    for seed in range(12):
        _, info = j1.reset(seed=seed)  # the j1 robot puts the object down and would grasp it again with this plan
        plan, pose = info["plan"], tuple(info["object_start"])
        j0.reset(seed=seed, options={"scenario": "given", "object": info["object"], "object_pose": pose})
        outcomes[trial(j0, plan)["outcome"]] += 1
        # Where each robot's gripper comes to rest at the grasp with the same commands (nothing in the way).
        at = []
        for env in (j0, j1):
            env.reset(seed=seed, options={"scenario": "given", "object_pose": (0.0, -0.28, 0.0)})
            at.append(trial(env, plan[:7])["grasp_pos"])
        moved.append(at[1] - at[0])
    moved = np.array(moved)
    horizontal = np.linalg.norm(moved[:, :2], axis=1)
    assert horizontal.min() > 0.017  # measured 20.5-23.6 mm over the table (and 8-9 mm up)
    # The j1 robot's trials miss the object in j0 (measured 10 of 12 failed).
    assert outcomes["failed"] >= 9, outcomes


def test_the_camera_shift_moves_the_object_in_the_picture():
    rows, seen = {}, {}
    for camera in ("c1", "c2", "c3"):
        env = arm.make(f"{camera}-j0")
        for i, pose in enumerate([(0.2, 0.0, 0.3), (0.18, 0.1, -0.4), (0.24, -0.08, 0.2)]):
            obs, _ = env.reset(seed=0, options={"scenario": "given", "object": "L-25", "object_pose": pose})
            r, c = np.nonzero(arm.object_mask(obs["camera"]))
            rows[camera, i] = np.array([r.mean(), c.mean()])
            seen[camera, i] = np.array(arm.locate_object(obs["camera"])[:2]) - pose[:2]
    for i in range(3):
        for a, b in (("c1", "c2"), ("c2", "c3")):
            shift = rows[b, i] - rows[a, i]
            # Measured 2.5-3.8 px per 25 mm, along the image's rows (the camera moves along x, away from the base).
            assert np.linalg.norm(shift) > 2.3 and shift[0] < -2.3
        # The nominal camera model sees the object where it is in c2 (within 6 mm; measured 0.6-1.5 mm), 24-26 mm
        # off along x in c1 and c3.
        assert np.linalg.norm(seen["c2", i]) < 0.006
        assert seen["c3", i][0] == pytest.approx(seen["c2", i][0] - 0.025, abs=0.004)
        assert seen["c1", i][0] == pytest.approx(seen["c2", i][0] + 0.025, abs=0.004)


@pytest.mark.parametrize("condition", arm.CONDITIONS)
def test_data_collection_trials_grasp_what_the_robot_put_down(condition):
    """The paper's data collection: 5 episodes per object here, 120 over the six conditions (the experiment's)."""
    env = arm.make(condition)
    outcomes, rotations = Counter(), []
    for name in arm.OBJECTS:
        for seed in range(5):
            _, info = env.reset(seed=seed, options={"object": name})
            assert info["object_pos"][2] == pytest.approx(env.block.height / 2, abs=1e-3)  # put down flat
            end = trial(env, info["plan"])
            outcomes[name, end["outcome"]] += 1
            rotations.append(end["rotation"])
            if end["outcome"] == "succeeded":
                assert end["object_pos"][2] > 0.1  # brought home, high over the table
    for name in arm.OBJECTS:
        assert outcomes[name, "succeeded"] / 5 >= 0.9, (condition, outcomes)
    assert max(rotations) < 8.0  # measured at most 2.8 degrees


def test_the_rigid_baseline_rarely_grasps():
    results = {}
    for condition, seeds in (("c2-j0", range(16)), ("c2-j1", range(6)), ("c3-j0", range(6))):
        env = arm.make(condition)
        outcomes, errors = Counter(), []
        for seed in seeds:
            obs, info = env.reset(seed=seed)
            target = arm.rigid_target(obs["camera"])
            errors.append(np.hypot(target.x - info["object_start"][0], target.y - info["object_start"][1]))
            end = trial(env, arm.trial_commands(target))
            outcomes[end["outcome"]] += 1
            outcomes["touched"] += end["touched"]
        results[condition] = outcomes, np.median(errors)
    outcomes, error = results["c2-j0"]
    assert error < 0.006  # the nominal camera sees the object where it is (measured 1 mm) ...
    assert outcomes["succeeded"] + outcomes["rotated"] <= 2, outcomes  # ... but the sag: measured none of 16
    assert outcomes["touched"] <= 12  # and in about half of the trials the fingers never touch it (touched: 9 of 16)
    for condition in ("c2-j1", "c3-j0"):  # offsets or a camera moved on top of the sag: measured none touched
        assert results[condition][0]["succeeded"] == 0 and results[condition][0]["touched"] <= 1


def test_outcomes_are_classified():
    env = arm.make()
    for seed in range(3):
        _, info = env.reset(seed=seed, options={"object": "S-15"})
        x, y, psi = info["target"]
        good = trial(env, info["plan"])
        assert good["outcome"] == "succeeded" and good["held"] and good["rotation"] < 8.0
        # The closing axis 17 degrees off the object's width: the fingers catch its edges and turn it as they close.
        env.reset(seed=seed, options={"object": "S-15"})
        turned = trial(env, arm.trial_commands(arm.Grasp(x, y, psi + 0.3)))
        assert turned["outcome"] == "rotated" and turned["held"]
        assert 12.0 < turned["rotation"] < 25.0  # measured 17-18: the object turned to lie flat on the pads
        # 9 cm beside it: nothing touched, nothing held.
        env.reset(seed=seed, options={"object": "S-15"})
        phi = math.atan2(y, x)
        missed = trial(env, arm.trial_commands(arm.Grasp(x - 0.09 * math.sin(phi), y + 0.09 * math.cos(phi), psi)))
        assert missed["outcome"] == "failed" and not missed["touched"] and not missed["held"]
    # Closed on the object but not lifted is not held.
    _, info = env.reset(seed=0, options={"object": "L-25"})
    closed = trial(env, info["plan"][:9])
    assert closed["gripper_closed"] and closed["touched"] and not closed["held"] and closed["outcome"] == "failed"


def test_a_perfect_model_grasps_in_its_condition_and_misses_in_the_wrong_one():
    """What the visual-feedback experiment can show at best: a Correct PB grasps, the paper's Wrong PB misses."""
    env = arm.make("c2-j0")
    rng = np.random.default_rng(5)
    r, angle, psi = rng.uniform(0.17, 0.25, 8), rng.uniform(-0.45, 0.45, 8), rng.uniform(-0.35, 0.35, 8)
    poses = list(zip(r * np.cos(angle), r * np.sin(angle), angle + math.pi + psi, strict=True))
    grasped = {}
    for belief in ("c2-j0", "c3-j1", "c1-j0"):
        outcomes = Counter()
        for i, pose in enumerate(poses):
            name = tuple(arm.OBJECTS)[i % 4]
            target = arm.oracle_target(pose, belief, truth="c2-j0", object=name)
            assert abs(target.psi) <= math.pi / 2
            if belief == "c2-j0":  # its contract: the robot puts the object down where it lies
                _, placed = env.reset(seed=0, options={"object": name, "target": target})
                assert np.hypot(*(placed["object_start"][:2] - pose[:2])) < 0.002
            env.reset(seed=0, options={"scenario": "given", "object": name, "object_pose": pose})
            outcomes[trial(env, arm.trial_commands(target))["outcome"]] += 1
        grasped[belief] = outcomes["succeeded"] + outcomes["rotated"]
    assert grasped["c2-j0"] >= 7  # measured 8 of 8
    assert grasped["c3-j1"] <= 2  # measured 0: it sees the object 25 mm too far out and reaches 20 mm further still
    # A belief that makes the arm fall short is forgiven: a finger lands on the object, the arm rests on it and
    # springs out over it (measured 7 of 8). A Wrong PB to test against must err the other way, as c3-j1 does.
    assert grasped["c1-j0"] >= 5
