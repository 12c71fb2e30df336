"""The flexible hand: the env contract, and the physics the grasping experiment relies on."""

import re
from functools import cache
from itertools import pairwise

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dpmpb.tasks as tasks
from dpmpb.errors import ConfigError
from dpmpb.tasks import hand

ALL = hand.CONDITIONS + hand.UNSEEN
L, FT, TH, F = slice(0, 8), slice(8, 16), slice(16, 18), slice(18, 27)
FINGER_TOUCH = slice(21, 25)  # index and ring, proximal and distal


def random_actions(n, seed=0):
    return np.random.default_rng(seed).uniform(-hand.DL_MAX, hand.DL_MAX, size=(n, 8))


@cache
def grasp(condition):
    """The settled grasp's observation (seed 0: the same target jitter in every condition)."""
    return hand.make(condition).reset(seed=0)[0]


@cache
def rollout(condition, seed=0, n=150, action_seed=0):
    """Observations (n + 1, 27) and the infos of one episode of uniform random increments."""
    env = hand.make(condition)
    obs, info = env.reset(seed=seed)
    out, infos = [obs], [info]
    for a in random_actions(n, action_seed):
        obs, _, _, _, info = env.step(a)
        out.append(obs)
        infos.append(info)
    return np.array(out), infos


def test_module_contract():
    assert hand.DEFAULT_CONDITION in hand.CONDITIONS
    assert not set(hand.CONDITIONS) & set(hand.UNSEEN)
    for name in ALL:
        assert re.match(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$", name)
    with pytest.raises(ConfigError, match="cylinder_l"):
        hand.make("anvil")
    env = tasks.make("hand", "ball")
    assert env.condition == "ball" and env.dt == pytest.approx(0.2)


def test_passes_gymnasium_checker_and_matches_config():
    env = hand.make("hammer")
    check_env(env, skip_render_check=True)
    config = tasks.task_config("hand")
    assert env.observation_space.shape == (config.s_dim,) == (27,)
    assert env.action_space.shape == (config.u_dim,) == (8,)
    lo, hi = config.signal("dl_ref").bounds()
    np.testing.assert_allclose(env.action_space.low, lo)
    np.testing.assert_allclose(env.action_space.high, hi)
    assert config.env.period == pytest.approx(env.dt)
    assert config.env.entry == "dpmpb.tasks.hand:make"
    index = {name: idx for name, idx in config.env.observation.items()}
    assert [index[s] for s in ("l", "f", "theta", "F")] == [
        list(range(0, 8)),
        list(range(8, 16)),
        [16, 17],
        list(range(18, 27)),
    ]
    terms = {t.signal: t for t in config.control.objective}
    assert terms["F"].below > terms["F"].above == 1.0 and all(t.ref is None for t in terms.values())
    assert config.control.normalize_grad and config.control.horizon == 8


def test_reset_and_physics_are_deterministic_given_the_seed():
    a, _ = rollout("gripper", seed=3, n=20)
    env = hand.make("gripper")
    obs, _ = env.reset(seed=3)
    b = [obs] + [env.step(u)[0] for u in random_actions(20)]
    np.testing.assert_array_equal(a, np.array(b))
    c, _ = rollout("gripper", seed=4, n=20)
    assert np.abs(a[0] - c[0]).max() > 1e-4  # another seed, another jittered grasp


def test_touch_reads_contact_only_when_an_object_is_held():
    empty, _ = rollout("none")
    assert np.all(empty[:, F] == 0.0)
    for condition in ALL[1:]:
        assert grasp(condition)[F].sum() > 3.0, condition
        obs, _ = rollout(condition)
        assert (obs[:, F].sum(axis=1) > 0.5).mean() > 0.7, condition


def test_heavier_objects_sag_the_wrist_further():
    yaw = {c: grasp(c)[17] for c in ALL}  # ulnar deviation is negative; -0.039 (none) to -0.095 rad (hammer)
    lighter_to_heavier = ["none", "ball", "cylinder", "hammer_s", "hammer"]  # 0, 0.08, 0.15, 0.20, 0.40 kg
    for light, heavy in pairwise(lighter_to_heavier):
        assert yaw[light] > yaw[heavy] + 0.005, (light, heavy)
    assert yaw["hammer_s"] > yaw["gripper"] + 0.02  # 0.45 kg
    assert abs(yaw["cylinder"] - yaw["cylinder_l"]) < 0.003  # the same mass, another radius: the same sag


def test_thicker_objects_stop_the_fingers_earlier_and_press_harder():
    thin, thick = grasp("cylinder"), grasp("cylinder_l")  # same shape and mass, radius 18 vs 28 mm
    assert thick[4] > thin[4] + 0.005  # the finger flexor stays 5 mm longer
    assert thick[12] > thin[12] + 5.0  # and pulls 5 N harder
    assert thick[FINGER_TOUCH].sum() > thin[FINGER_TOUCH].sum() + 4.0  # 6.4 N on the fingers against 1.2 N
    # A ball presses on the centre of the palm, a handle across it on its edges.
    ball, handle = grasp("ball"), grasp("cylinder")
    assert ball[19] > 3.0 and ball[18] == ball[20] == 0.0
    assert handle[18] > 1.0 and handle[20] > 1.0 and handle[19] == 0.0


def test_same_actions_give_different_responses_in_each_condition():
    traces = {c: rollout(c)[0] for c in hand.CONDITIONS}
    for c in hand.CONDITIONS[1:]:
        theta_rms = np.sqrt(np.mean((traces[c][:, TH] - traces["none"][:, TH]) ** 2))
        tension_rms = np.sqrt(np.mean((traces[c][:, FT] - traces["none"][:, FT]) ** 2))
        assert theta_rms > 0.02 and tension_rms > 1.0, c


def test_a_model_of_the_empty_hand_is_surprised_by_a_grasp():
    """A linear one-step model fitted on the empty hand predicts it well and every grasp badly."""

    def pairs(obs, actions):
        return np.hstack([obs[:-1], actions, np.ones((len(actions), 1))]), obs[1:]

    pooled = np.concatenate([rollout(c)[0] for c in hand.CONDITIONS])
    scale = np.concatenate([np.full(s.stop - s.start, pooled[:, s].std()) for s in (L, FT, TH, F)])
    train = [pairs(rollout("none", seed=s, action_seed=s)[0], random_actions(150, s)) for s in (1, 2)]
    x, y = np.vstack([xy[0] for xy in train]), np.vstack([xy[1] for xy in train])
    w = np.linalg.solve(x.T @ x + 1e-6 * np.eye(x.shape[1]), x.T @ y)

    def error(condition, signal=slice(None)):
        xe, ye = pairs(rollout(condition)[0], random_actions(150))
        return np.sqrt(np.mean(((xe @ w - ye) / scale)[:, signal] ** 2))

    base = error("none")  # 0.03 in units of each signal's spread
    for condition in ALL[1:]:
        assert error(condition) > 10.0 * base, condition  # 0.47 (cylinder) to 0.98 (ball)
    for heavy in ("hammer", "gripper"):  # not only contact: the wrist's own dynamics change
        assert error(heavy, TH) > 2.0 * error("none", TH), heavy


def test_unseen_cylinder_l_lies_between_cylinder_and_gripper():
    """In a feature space of each condition's response to the same random motion (mean and spread of every
    signal, standardised), cylinder_l's nearest trained conditions are the cylinder and the gripper, and it
    projects inside the segment between them."""
    obs = {c: rollout(c)[0] for c in ALL}
    scale = np.concatenate(list(obs.values())).std(axis=0) + 1e-9
    feat = {c: np.concatenate([o.mean(axis=0), o.std(axis=0)]) / np.tile(scale, 2) for c, o in obs.items()}
    dist = {c: np.linalg.norm(feat[c] - feat["cylinder_l"]) for c in hand.CONDITIONS}
    assert set(sorted(dist, key=dist.get)[:2]) == {"cylinder", "gripper"}
    axis = feat["gripper"] - feat["cylinder"]
    t = (feat["cylinder_l"] - feat["cylinder"]) @ axis / (axis @ axis)
    assert 0.2 < t < 0.9


def push_trial(condition, gain):
    """Errors |theta - theta0|, |F - F0|, |l - l0| over 30 steps with the experiment's push, under the baseline
    feedback dl_ref = -gain * J @ (theta - theta0) on the wrist muscles (gain 0: no control)."""
    env = hand.make(condition)
    init, _ = env.reset(seed=0)
    env.push(hand.PUSH_FORCE, hand.PUSH_DURATION)
    errors, action, pushing = [], np.zeros(8), []
    for _ in range(30):
        obs, _, _, _, info = env.step(action)
        pushing.append(info["pushing"])
        e = obs[TH] - init[TH]
        errors.append([np.linalg.norm(e), np.linalg.norm(obs[F] - init[F]), np.linalg.norm(obs[L] - init[L])])
        action = np.zeros(8)
        action[:4] = -gain * env.moment_arms()[:4] @ e
    assert sum(pushing) == round(hand.PUSH_DURATION / env.dt) - 1  # the push spans 20 steps, then ends
    return np.array(errors)


@pytest.mark.parametrize("condition", ["none", "hammer", "cylinder", "ball"])
def test_push_perturbs_the_grasp_and_feedback_restores_it(condition):
    free, held = push_trial(condition, 0.0), push_trial(condition, 0.3)
    assert free[:, 0].max() > 0.06 and free[:, 2].max() > 0.002  # the wrist yields and the muscles stretch
    if condition != "none":
        assert free[:, 1].max() > 0.3  # and the object presses differently on the sensors
    # The muscles have the authority to hold the wrist: the hand loss's theta and l parts drop sharply, F's not up.
    assert held[:, 0].mean() < 0.35 * free[:, 0].mean()
    assert held[:, 2].mean() < 0.5 * free[:, 2].mean()
    assert held[:, 1].mean() <= 1.1 * free[:, 1].mean() + 1e-6
    # The hammer's inertia makes the wrist overshoot when the push starts; the light empty hand's does not.
    overshoot = free[:2, 0].max() / free[10, 0]
    if condition == "hammer":
        assert overshoot > 1.2
    if condition == "none":
        assert overshoot < 1.05


@pytest.mark.parametrize("condition", ALL)
def test_random_motion_is_safe_and_explores(condition):
    obs, infos = rollout(condition, seed=5, n=300, action_seed=5)
    env = hand.make(condition)
    assert np.all(np.isfinite(obs))
    assert all(env.observation_space.contains(o) for o in obs)
    targets = np.array([i["l_ref"] for i in infos])
    assert np.all(targets >= hand.TARGET_RANGE[:, 0]) and np.all(targets <= hand.TARGET_RANGE[:, 1])
    assert any(i["clipped"].any() for i in infos)  # the random walk reaches the target bounds, which hold
    limits = env.model.jnt_range[[env.model.joint(name).id for name in hand.WRIST]]
    assert np.all(obs[:, TH].min(axis=0) > limits[:, 0] - 0.02) and np.all(obs[:, TH].max(axis=0) < limits[:, 1] + 0.02)
    assert np.all(obs[:, TH].std(axis=0) > 0.1)  # the wrist explores both axes
    assert np.all(obs[:, L].std(axis=0) > 0.0005) and obs[:, FT].max() < 150.0
    assert max(np.abs(i["object_offset"]).max() for i in infos) < 0.01  # the object stays in the hand


def test_push_targets_a_named_body_and_ends():
    env, still = hand.make("none"), hand.make("none")
    env.reset(seed=0)
    still.reset(seed=0)
    env.push((0.0, 0.0, 3.0), 0.3, body="index_distal")  # lifting a fingertip bends the wrist back
    obs, _, _, _, info = env.step(np.zeros(8))
    assert info["pushing"] and obs[16] < still.step(np.zeros(8))[0][16] - 0.03
    _, _, _, _, info = env.step(np.zeros(8))
    assert not info["pushing"] and not env.data.xfrc_applied.any()


def test_open_hand_reset_and_bad_actions():
    env = hand.make("cylinder")
    open_obs, info = env.reset(seed=0, options={"grasp": False})
    np.testing.assert_allclose(info["l_ref"][4:], hand.OPEN_TARGET[4:], atol=env.target_jitter)
    assert open_obs[FINGER_TOUCH].sum() == 0.0 and open_obs[4] > grasp("cylinder")[4] + 0.02
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(8, np.nan))


def test_the_session_hand_model_recognises_new_grasps_offline(hand_model, tmp_path):
    """conftest's hand model (the empty hand and the hammer) names the object of new episodes as they stream in."""
    from dpmpb.collect import collect
    from dpmpb.data import load_dataset
    from dpmpb.experiments.hand import grasp_motion
    from dpmpb.online import OnlinePBUpdater, steps_to_recognize

    cfg = hand_model.config
    for i, obj in enumerate(("none", "hammer")):  # seeds the training data never used
        policy = lambda k, i=i: grasp_motion(cfg, seed=900 + 10 * i + k)
        collect("dpmpb.tasks.hand:make", cfg, obj, 2, 120, tmp_path / "new", policy, seed=900 + 10 * i)
    for ep in load_dataset(tmp_path / "new", cfg).episodes:
        classes = [r.cls for r in OnlinePBUpdater(hand_model).stream(ep.x)]
        since = steps_to_recognize(classes, ep.cls)
        assert since is not None and since <= 60, (ep.name, classes[-1], since)  # the buffer fills at step 20
