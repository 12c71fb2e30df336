"""The wheeled base: the env contract, and the caster physics the stable-backing experiment relies on."""

import re
from functools import cache

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.errors import ConfigError
from dpmpb.experiments.wheeled import random_moves
from dpmpb.tasks import wheeled

ALL = wheeled.CONDITIONS + wheeled.UNSEEN
BACK = (-0.2, 0.0)
TRIALS = 32
STEPS = 15  # 3 s of commands after the rotation


def random_walk(n, seed=0):
    """Bounded random walk inside the command ranges (steps of 10% of each range)."""
    rng = np.random.default_rng(seed)
    lo, hi = wheeled.W_REF_LOW, wheeled.W_REF_HIGH
    out, x = np.zeros((n, 2)), np.zeros(2)
    for t in range(n):
        x = np.clip(x + rng.uniform(-0.1, 0.1, 2) * (hi - lo), lo, hi)
        out[t] = x
    return out


def backward_displacement(condition, policy, seed):
    """Metres travelled forward (negative: backward) in STEPS steps of `policy(t)` after a full rotation."""
    env = wheeled.make(condition)
    env.reset(seed=seed, options={"scenario": "after_rotation"})
    return sum(env.step(policy(t))[0][0] for t in range(STEPS)) * wheeled.CONTROL_PERIOD


@cache
def after_rotation_trials(condition, policy_name):
    policies = {
        "back": lambda t: BACK,
        "forward_first": lambda t: (0.15, 0.0) if t < 2 else BACK,
        "forward": lambda t: (0.2, 0.0),
        # The scenario turned counter-clockwise: a negative rotation turns against it.
        "turn_against_then_back": lambda t: (0.0, -0.5) if t < 3 else BACK,
        "back_turning_against": lambda t: (-0.2, -0.25),
        "back_turning_same": lambda t: (-0.2, 0.25),
    }
    return np.array([backward_displacement(condition, policies[policy_name], s) for s in range(TRIALS)])


@cache
def walk_rollout(condition, n=300, seed=0):
    """Observations (n, 2), commands (n, 2), infos, the lowest cos(tilt) and the MuJoCo warning count of one
    random-walk episode."""
    env = wheeled.make(condition)
    env.reset(seed=seed)
    commands = random_walk(n, seed)
    obs, infos, upright = [], [], 1.0
    for a in commands:
        o, _, _, _, info = env.step(a)
        obs.append(o)
        infos.append(info)
        upright = min(upright, env.data.xmat[env.model.body("base").id][8])
    warnings = sum(w.number for w in env.data.warning)
    return np.array(obs), commands, infos, upright, warnings


def test_module_contract():
    assert wheeled.DEFAULT_CONDITION in wheeled.CONDITIONS
    assert set(wheeled.CONDITIONS) == {"room", "corridor"}
    assert not set(wheeled.CONDITIONS) & set(wheeled.UNSEEN)
    for name in ALL:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
    with pytest.raises(ConfigError, match="corridor"):
        wheeled.make("ice")
    env = tasks.make("wheeled", "corridor")
    assert env.condition == "corridor" and env.dt == pytest.approx(0.2)
    assert wheeled.FLOORS["room"] > wheeled.FLOORS["hall"] > wheeled.FLOORS["corridor"]


def test_passes_gymnasium_checker_and_matches_config():
    env = wheeled.make("room")
    check_env(env.unwrapped, skip_render_check=True)
    config = tasks.task_config("wheeled")
    assert env.observation_space.shape == (config.s_dim,) == (2,)
    assert env.action_space.shape == (config.u_dim,) == (2,)
    lo, hi = config.signal("w_ref").bounds()
    np.testing.assert_allclose(env.action_space.low, lo)
    np.testing.assert_allclose(env.action_space.high, hi)
    assert config.env.entry == "dpmpb.tasks.wheeled:make"
    assert config.env.observation == {"w": [0, 1]} and config.env.action == {"w_ref": [0, 1]}
    assert config.env.period == pytest.approx(env.dt)
    assert config.model.mean_variance and config.model.pb_dim == 2
    terms = {t.term: t for t in config.control.objective}
    assert terms["target"].signal == "w" and terms["target"].ref is None
    assert terms["variance"].signal == "w" and terms["variance"].weight == pytest.approx(0.3)


def test_reset_is_deterministic_and_validates_options():
    env = wheeled.make("room")
    a = env.reset(seed=3, options={"scenario": "after_rotation"})
    trajectory_a = [env.step((0.1, 0.3))[0] for _ in range(5)]
    b = env.reset(seed=3, options={"scenario": "after_rotation"})
    trajectory_b = [env.step((0.1, 0.3))[0] for _ in range(5)]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1]["caster_angles"], b[1]["caster_angles"])
    np.testing.assert_array_equal(a[1]["prelude_w"], b[1]["prelude_w"])
    np.testing.assert_array_equal(trajectory_a, trajectory_b)
    c = env.reset(seed=4, options={"scenario": "after_rotation"})
    assert c[1]["friction"] != a[1]["friction"]
    assert a[1]["time"] == 0.0 and a[1]["condition"] == "room" and a[1]["scenario"] == "after_rotation"
    # The prelude is the rotation: about one turn of yaw rate, then the stop.
    turned = a[1]["prelude_w"][:, 1].sum() * wheeled.CONTROL_PERIOD
    assert turned == pytest.approx(2 * np.pi, abs=0.4)
    assert a[1]["prelude_w"].shape == a[1]["prelude_w_ref"].shape
    with pytest.raises(ValueError, match="scenario"):
        env.reset(seed=0, options={"scenario": "spin"})
    with pytest.raises(ValueError, match="options"):
        env.reset(seed=0, options={"speed": 1.0})
    with pytest.raises(ValueError, match="finite"):
        env.step((np.nan, 0.0))


def test_tracks_commands_and_clips_them():
    env = wheeled.make("room", obs_noise=(0.0, 0.0))
    env.reset(seed=0)
    forward = [env.step((0.2, 0.0))[0] for _ in range(4)]
    assert forward[-1][0] == pytest.approx(0.2, abs=0.01) and abs(forward[-1][1]) < 0.05
    spins = [env.step((0.0, 0.8))[0] for _ in range(6)]
    assert spins[-1][1] == pytest.approx(0.8, abs=0.06)
    env.reset(seed=0)
    fast = [env.step((5.0, 0.0))[0] for _ in range(4)]
    assert fast[-1][0] == pytest.approx(wheeled.W_REF_HIGH[0], abs=0.01)


def test_backing_after_a_rotation_gets_stuck_in_some_trials_in_the_room():
    back = after_rotation_trials("room", "back")
    stuck = back > -0.05
    # Measured: 10 of these 32 seeds stuck (displacement about -0.01 m), 25 of seeds 0-63; the others back 0.4 to
    # 0.54 m: the outcome is all or nothing (one trial in 64 breaks free late and lands in between). The bounds allow
    # for 32 draws (P(outside) < 1% at p = 0.45) and fail if backing always or never works.
    assert 0.2 <= stuck.mean() <= 0.8
    assert np.mean(stuck | (back < -0.15)) >= 0.9
    # Driving forward from the same sideways casters is reliable (about 0.56 m in 3 s).
    assert np.all(after_rotation_trials("room", "forward") > 0.45)


def test_a_short_drive_forward_frees_the_casters_and_turning_does_not():
    stuck = after_rotation_trials("room", "back") > -0.05
    # 0.4 s forward at 0.15 m/s (about 4 cm, a caster trail or so) swings the casters behind their axes: every
    # trial then backs, about 0.4 m in the remaining 2.6 s.
    assert np.all(after_rotation_trials("room", "forward_first") < -0.3)
    # Turning in place does not: the casters roll round their circles as the base turns, leading or trailing, and
    # stay sideways to the body, so the trials that straight back leaves stuck stay stuck (measured: all of them
    # after turning against the rotation first, all but one backing while turning against or the same way).
    for turning in ("turn_against_then_back", "back_turning_against", "back_turning_same"):
        still_stuck = after_rotation_trials("room", turning)[stuck] > -0.05
        assert still_stuck.mean() >= 0.7, turning


def test_stuck_base_pushes_at_its_limit_without_moving():
    env = wheeled.make("room")
    seed = int(np.flatnonzero(after_rotation_trials("room", "back") > -0.05)[0])
    env.reset(seed=seed, options={"scenario": "after_rotation"})
    for _ in range(10):
        obs, _, _, _, info = env.step(BACK)
    assert abs(obs[0]) < 0.03 and abs(obs[1]) < 0.05
    assert info["drive_force"] == pytest.approx(-100.0, rel=0.02)
    assert np.all(np.abs(info["wheel_speed"]) < 0.02)  # stalled, not spinning: the casters hold the base


def test_corridor_floor_changes_the_response():
    # On the slippery floor the casters skid instead of turning: backing after a rotation always works.
    assert np.all(after_rotation_trials("corridor", "back") < -0.4)
    # The drive wheels slip there: a step command accelerates the base more slowly.
    first = {}
    for floor in ("room", "corridor"):
        env = wheeled.make(floor, obs_noise=(0.0, 0.0))
        env.reset(seed=0)
        first[floor] = env.step((0.3, 0.0))[0][0]
    assert first["corridor"] < 0.8 * first["room"]
    # Under the same random walk: more wheel slip and a worse rotation tracking on the corridor floor.
    stats = {}
    for floor in ("room", "corridor"):
        obs, commands, infos, _, _ = walk_rollout(floor)
        slip = np.mean([abs(i["wheel_speed"].mean() - o[0]) for i, o in zip(infos, obs, strict=True)])
        stats[floor] = slip, np.mean(np.abs(obs[:, 1] - commands[:, 1]))
    assert stats["corridor"][0] > 1.5 * stats["room"][0]
    assert stats["corridor"][1] > 1.2 * stats["room"][1]


@pytest.mark.parametrize("condition", ALL)
def test_random_motion_is_safe(condition):
    obs, _, _, upright, warnings = walk_rollout(condition)
    assert np.all(np.isfinite(obs)) and warnings == 0
    assert upright > 0.99  # never tips
    assert np.all(np.abs(obs[:, 0]) < 0.4) and np.all(np.abs(obs[:, 1]) < 1.5)
    rng = np.random.default_rng(1)
    env = wheeled.make(condition)
    env.reset(seed=1)
    for a in rng.uniform(wheeled.W_REF_LOW, wheeled.W_REF_HIGH, size=(100, 2)):
        o = env.step(a)[0]
        assert np.all(np.isfinite(o)) and np.all(np.abs(o) < wheeled.OBS_LIMIT)


def test_random_motion_records_stuck_and_free_backing_in_the_room():
    # The experiment's recorded motion (turns, stops and drives): backward commands after a turn sometimes move the
    # base and sometimes leave it stuck, so the data hold the stochastic transition that a mean-variance model has to
    # learn. Not so on the corridor floor. Measured over four 300-step episodes: 16 stuck and 121 free steps of
    # straight backing in the room, 0 and 148 in the corridor.
    counts = {}
    for floor in ("room", "corridor"):
        stuck = free = 0
        for seed in range(4):
            policy = random_moves(seed)
            env = wheeled.make(floor)
            obs, _ = env.reset(seed=seed)
            for k in range(300):
                u = policy(obs, k)
                obs = env.step(u)[0]
                straight_back = u[0] < -0.1 and u[1] == 0.0
                stuck += straight_back and abs(obs[0]) < 0.02
                free += straight_back and obs[0] < -0.08
        counts[floor] = stuck, free
    assert counts["room"][0] >= 8 and counts["room"][1] >= 60
    assert counts["corridor"][0] < counts["room"][0] / 4 and counts["corridor"][1] >= 80


def test_push_moves_the_base():
    env = wheeled.make("room", obs_noise=(0.0, 0.0))
    env.reset(seed=0)
    env.push((250.0, 0.0, 0.0), 0.3)
    obs, _, _, _, info = env.step((0.0, 0.0))
    assert obs[0] > 0.05 and info["pushing"]
    assert not env.step((0.0, 0.0))[4]["pushing"]  # 0.3 s: over within the second period
    settled = [env.step((0.0, 0.0))[0] for _ in range(3)]
    assert abs(settled[-1][0]) < 0.02
