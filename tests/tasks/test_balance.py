import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.collect import collect
from dpmpb.data import load_dataset
from dpmpb.errors import ConfigError
from dpmpb.tasks import balance

FRONT = [i for i, name in enumerate(balance.MUSCLES) if "_front_" in name]
BACK = [i for i, name in enumerate(balance.MUSCLES) if "_back_" in name]


def standing(condition):
    env = balance.make(condition)
    obs, info = env.reset(seed=0)
    return env, obs, info


def mean_e_z(env, policy=None, seeds=range(3)):
    trials = [balance.push_trial(env, policy, seed=s) for s in seeds]
    assert not any(t["fallen"] for t in trials)
    return float(np.mean([t["e_z"] for t in trials]))


# -- contract ----------------------------------------------------------------------------------------------------
def test_conditions_follow_the_contract():
    assert len(balance.CONDITIONS) == 9
    assert balance.DEFAULT_CONDITION == "sp0_ao0" in balance.CONDITIONS
    assert {"sp-5_ao-5", "sp+5_ao+5", "sp0_ao+5"} <= set(balance.CONDITIONS)
    assert not set(balance.UNSEEN) & set(balance.CONDITIONS)
    for name in balance.CONDITIONS + balance.UNSEEN:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
        assert balance.make(name).unwrapped.condition.name == name
    assert tasks.conditions("balance") == balance.CONDITIONS
    assert tasks.conditions("balance", unseen=True) == balance.UNSEEN


@pytest.mark.parametrize("name", ["hammer", "sp+5_ao+5_wet", "sp+7.5_ao0", "sp+5.0_ao0", "sp5_ao0"])
def test_unknown_condition_names_the_known_ones(name):
    with pytest.raises(ConfigError) as err:
        balance.make(name)
    assert "sp0_ao0" in str(err.value) or "[-5, 5]" in str(err.value) or "write it as" in str(err.value)


@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # l_ref is in metres, by design
def test_env_passes_the_gymnasium_checker():
    env = balance.make()
    check_env(env.unwrapped, skip_render_check=True)
    assert env.dt == pytest.approx(0.2)
    assert env.observation_space.shape == (18,) and env.action_space.shape == (8,)
    assert env.action_space.dtype == env.observation_space.dtype == np.float32


def test_config_matches_the_env():
    config = tasks.task_config("balance")
    env = tasks.make("balance")
    obs, info = env.reset(seed=0)
    assert {"condition", "time", "fallen", "z_stand"} <= set(info)
    layout = config.env.observation
    assert sorted(i for idx in layout.values() for i in idx) == list(range(obs.shape[0]))
    assert config.env.action["l_ref"] == list(range(8))
    lo, hi = config.signal("l_ref").bounds()
    np.testing.assert_allclose(lo, env.action_space.low, atol=1e-7)
    np.testing.assert_allclose(hi, env.action_space.high, atol=1e-7)
    assert config.env.period == env.dt
    assert config.env.entry == "dpmpb.tasks.balance:make"
    z_terms = [t for t in config.control.objective if t.signal == "z"]
    assert z_terms and z_terms[0].term == "target" and z_terms[0].ref is None  # z_ref comes from the caller


def test_reset_is_deterministic_and_settled():
    env, obs, info = standing("sp+5_ao+5")
    obs2, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, obs2)
    np.testing.assert_allclose(info["z_stand"], obs[:2], atol=1e-6)
    hold = np.full(8, balance.L_STAND)
    for _ in range(10):
        later, reward, terminated, truncated, info = env.step(hold)
    assert not terminated and not truncated and not info["fallen"]
    assert np.abs(later[:2] - obs[:2]).max() < 5e-4  # at rest: the ZMP drifts by less than 0.5 mm in 2 s
    assert info["time"] == pytest.approx(2.0)
    assert reward > -5e-4


def test_reset_options_start_at_other_targets():
    env = balance.make()
    leaning, _ = env.reset(seed=0, options={"l_ref": balance.ankle_targets(0.02, 0.0)})
    upright, _ = env.reset(seed=0)
    assert leaning[0] - upright[0] > 0.01  # the commanded forward lean moves the standing ZMP forward


# -- the conditions change the body ------------------------------------------------------------------------------
def test_spine_pitch_moves_the_zmp_and_loads_the_back_muscles():
    _, fwd, _ = standing("sp+5_ao0")
    _, back, _ = standing("sp-5_ao0")
    f_fwd, f_back = fwd[2:10], back[2:10]
    assert fwd[0] - back[0] > 0.015  # torso leaning forward: ZMP 2.0 cm further forward
    assert f_fwd[BACK].mean() - f_back[BACK].mean() > 10.0  # the calf muscles hold it: 13 N more tension
    assert f_back[FRONT].mean() - f_fwd[FRONT].mean() > 10.0


def test_ankle_offset_shifts_the_length_to_angle_relation():
    shifts = {}
    for offset in (-5, 0, 5):
        _, obs, info = standing(f"sp0_ao{offset:+d}" if offset else "sp0_ao0")
        l_front = obs[10:][FRONT].mean() - balance.REST_LENGTH
        ankle_pitch = info["ankle_angle"][[0, 2]].mean()  # the true angle from the flat foot
        # The muscles read the angle with the offset added: l = L0 + r (theta + offset) for the front muscles.
        shifts[offset] = l_front / balance.MOMENT_ARM - ankle_pitch
        assert shifts[offset] == pytest.approx(np.radians(offset), abs=2e-3)
    _, plus, _ = standing("sp0_ao+5")
    _, minus, _ = standing("sp0_ao-5")
    assert plus[0] - minus[0] > 0.07  # same targets, the shank leans further: ZMP 9.5 cm further forward
    # The ankles' passive stiffness, at rest in the true flat pose, carries that lean: the muscles keep their lengths
    # and tensions (measured 0.12 mm, 4 N apart), where a spine pitch that moves the ZMP 5 times less changes the
    # tensions by 13 N (above). So the two postures leave different signatures, as PB needs to tell them apart.
    assert abs(plus[10:][FRONT].mean() - minus[10:][FRONT].mean()) < 3e-4
    assert abs(plus[2:10][FRONT].mean() - minus[2:10][FRONT].mean()) < 8.0


def test_soft_soles_make_the_zmp_swing_slower_and_longer():
    hard, soft = balance.make("sp0_ao0"), balance.make("sp0_ao0_soft")
    e_hard, e_soft = mean_e_z(hard), mean_e_z(soft)
    assert e_soft > 1.25 * e_hard  # measured 0.33 against 0.24

    def swing(env):
        dev = balance.push_trial(env, seed=0)["z_x"] - env.reset(seed=0)[1]["z_stand"][0]
        return np.count_nonzero(np.diff(np.sign(dev)) != 0), np.abs(dev[-10:]).sum()

    (crossings_hard, tail_hard), (crossings_soft, tail_soft) = swing(hard), swing(soft)
    assert crossings_soft < crossings_hard  # a slower sway: 8 against 10 zero crossings in 6 s
    assert tail_soft > 2 * tail_hard  # that is still ringing in the last 2 s


# -- the push experiment -----------------------------------------------------------------------------------------
def test_a_push_makes_the_zmp_ring_and_return():
    env = balance.make()
    trial = balance.push_trial(env, seed=0)
    dev = trial["z_x"] - env.reset(seed=0)[1]["z_stand"][0]
    assert len(dev) == 30 and not trial["fallen"]
    assert dev.max() > 0.03 and dev.min() < -0.015  # forward 4 cm, then back: a real disturbance
    assert np.count_nonzero(np.diff(np.sign(dev)) != 0) >= 6  # it rings for the whole 6 s
    assert np.abs(dev[-5:]).max() < 0.005  # and returns
    assert trial["e_z"] == pytest.approx(np.abs(dev).sum())
    assert 0.15 < trial["e_z"] < 0.35  # measured 0.24 (the paper's 0.816 was on a larger robot)


def test_the_zmp_is_controllable_through_l_ref_but_the_paper_pd_helps_little():
    env = balance.make()
    none = mean_e_z(env)
    # The paper's PD gains change E_z far less than tuned ones (paper: 0.816 -> 0.791; here 0.75 of no control):
    # the lag turns their D action into stiffness.
    assert 0.6 < mean_e_z(env, balance.PDPolicy(0.03, 0.1)) / none < 0.9
    # Feedback the other way round (lean back when the ZMP is forward) makes the ringing much worse ...
    assert mean_e_z(env, balance.PDPolicy(-0.1, 0.0)) > 1.5 * none
    # ... while tuned gains relax the ankles in time with the sway and damp it: l_ref does control z.
    tuned = balance.tune_pd(kps=(0.0, 0.4), kds=(-0.1, 0.0), seeds=(0, 1))
    assert (tuned["kp"], tuned["kd"]) == (0.4, -0.1)
    assert tuned["e_z"] < 0.6 * none
    assert tuned["grid"][(0.0, 0.0)] == pytest.approx(mean_e_z(env, seeds=(0, 1)))


def test_push_api():
    env = balance.make()
    env.reset(seed=0)
    with pytest.raises(ConfigError, match="unknown body 'hand'"):
        env.push((10.0, 0.0, 0.0), 0.2, body="hand")
    env.push((0.0, 0.0, 0.0), 0.0)  # nothing to do
    env.push((0.0, -20.0, 0.0), 0.3, body="torso")  # sideways, on the torso, over two steps
    _, _, _, _, info = env.step(np.full(8, balance.L_STAND))
    assert info["pushing"]
    _, _, _, _, info = env.step(np.full(8, balance.L_STAND))
    assert not info["pushing"]


def test_random_pushes_while_recording_are_marked_disturbed(tmp_path):
    cfg = tasks.task_config("balance")
    collect(
        "dpmpb.tasks.balance:make",
        cfg,
        "sp0_ao0",
        1,
        40,
        tmp_path,
        lambda i: lambda s, k: np.full(8, balance.L_STAND),
        seed=3,
        reset_options={"push_every": 8},
    )
    (ep,) = load_dataset(tmp_path, cfg).episodes
    rows = np.flatnonzero(ep.disturbed)
    assert len(rows) == 5 and set(np.diff(rows)) == {8}  # one push every 8 steps, from a random first step
    dz = np.abs(np.diff(ep.x[:, 0]))
    # Holding the standing targets, the ZMP rests until the first push, then jumps in every step marked.
    assert rows[0] > 1 and dz[: rows[0] - 1].max() < 1e-6 and dz[rows - 1].min() > 5e-3
    env = balance.make()
    for bad in (0, 2.5, True):
        with pytest.raises(ConfigError, match="push_every"):
            env.reset(options={"push_every": bad})
    env.reset(seed=0)
    assert not any(env.step(np.full(8, balance.L_STAND))[4]["disturbed"] for _ in range(30))


def test_a_hard_push_makes_it_fall_and_ends_the_episode():
    env = balance.make()
    env.reset(seed=0)
    env.push((150.0, 0.0, 0.0), 0.2)
    for _ in range(15):
        _, _, terminated, _, info = env.step(np.full(8, balance.L_STAND))
        if terminated:
            break
    assert terminated and info["fallen"]


# -- data collection ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["uniform", "walk"])
def test_random_motion_is_safe_and_informative(mode):
    rng = np.random.default_rng(0)
    lo, hi = balance.L_MIN, balance.L_MAX
    for condition in balance.CONDITIONS + balance.UNSEEN:
        env = gym.wrappers.PassiveEnvChecker(balance.make(condition))
        obs, _ = env.reset(seed=1)
        action, z = np.full(8, balance.L_STAND), []
        for _ in range(300):
            if mode == "uniform":
                action = rng.uniform(lo, hi, 8)
            else:  # a bounded random walk, steps up to 30 % of the range
                action = np.clip(action + rng.uniform(-0.3, 0.3, 8) * (hi - lo), lo, hi)
            obs, _, terminated, truncated, info = env.step(action.astype(np.float32))
            assert not terminated and not truncated, f"{condition} fell at t = {info['time']}"
            z.append(obs[0])
        assert np.isfinite(obs).all() and env.observation_space.contains(obs)
        assert np.std(z) > (0.015 if mode == "uniform" else 0.008), condition  # the ZMP moves by centimetres
        assert np.max(np.abs(z)) < 0.16  # and stays on the soles
