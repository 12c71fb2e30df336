"""The Online PB Updater recognises and adapts to the synthetic robot's mass from streamed data."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from dpmpb import pbspace, synthetic
from dpmpb.config import ObjectiveTerm
from dpmpb.data import Dataset, Episode
from dpmpb.errors import ConfigError, DataError
from dpmpb.model import make_layout
from dpmpb.online import (
    FIT_BATCH,
    OnlinePBUpdater,
    _update,
    fit_episode_pbs,
    fit_pb,
    own_rollout,
    prediction_loss,
    steps_to_recognize,
)
from dpmpb.trainer import train


@pytest.fixture(scope="module")
def held_out():
    rng = np.random.default_rng(2024)
    return [(name, synthetic.rollout(mass, 300, rng)) for name, mass in synthetic.MASSES.items() for _ in range(3)]


@pytest.fixture(scope="module")
def streamed(syn_model, held_out):
    out = []
    for name, x in held_out:
        updater = OnlinePBUpdater(syn_model)
        results = list(updater.stream(x))
        out.append((name, x, results))
    return out


def test_streaming_recognises_the_held_out_condition(syn_model, streamed):
    right = [results[-1].cls == name for name, _, results in streamed]
    assert np.mean(right) >= 0.9, [(n, r[-1].cls) for n, _, r in streamed]
    steps = [steps_to_recognize([r.cls for r in results], name) for name, _, results in streamed]
    print("steps to recognise:", steps)
    settled = [s for s in steps if s is not None]
    assert len(settled) >= 0.9 * len(steps) and max(settled) <= 150, steps


def test_adapted_pb_predicts_better_than_the_farthest_class(syn_model, streamed):
    _, cents = syn_model.centroids()
    for name, x, results in streamed:
        p = results[-1].p
        far = cents[np.argmax(np.linalg.norm(cents - syn_model.class_pb(name), axis=1))]
        episode = Episode("held", name, x)
        assert prediction_loss(syn_model, episode, p) < 0.5 * prediction_loss(syn_model, episode, far)


@pytest.mark.parametrize("first, second", [("m0.5", "m4"), ("m2", "m1")])
def test_a_switch_of_condition_moves_the_recognised_class(syn_model, first, second):
    rng = np.random.default_rng(7)
    x = np.concatenate(
        [synthetic.rollout(synthetic.MASSES[first], 250, rng), synthetic.rollout(synthetic.MASSES[second], 450, rng)]
    )
    updater = OnlinePBUpdater(syn_model)
    classes = [r.cls for r in updater.stream(x)]
    assert classes[249] == first
    steps = steps_to_recognize(classes, second, since=250)
    print(f"{first} -> {second}: recognised {steps} steps after the switch")
    assert steps is not None and steps <= 2 * syn_model.config.online.n_max


def test_each_episode_gets_the_p_that_fitting_it_alone_gives(syn_model, held_out):
    """`fit_episode_pbs` (the anomaly calibration's p per episode) is `fit_pb` per episode in one call: the same p at
    the full batch; at its default batch of 64 windows within 2% of the spread of the p_k, and as good a fit."""
    episodes = [Episode(f"{name}/{i}", name, x) for i, (name, x) in enumerate(held_out[::6])]
    alone = np.stack([fit_pb(syn_model, Dataset([e]))[0] for e in episodes])
    np.testing.assert_allclose(fit_episode_pbs(syn_model, episodes, batch=FIT_BATCH), alone, atol=1e-5)
    quick = fit_episode_pbs(syn_model, episodes)
    spread = np.linalg.norm(syn_model.pb - syn_model.pb.mean(0), axis=1).mean()
    assert np.abs(quick - alone).max() < 0.02 * spread, (quick, alone, spread)
    for e, p, q in zip(episodes, alone, quick, strict=True):
        assert prediction_loss(syn_model, e, q) < 1.01 * prediction_loss(syn_model, e, p)


def test_an_episode_without_a_window_has_no_p_of_its_own(syn_model, held_out):
    short = Episode("m1/short", "m1", held_out[0][1][:5])
    with pytest.raises(DataError, match=r"'m1/short' \(5 steps\) has no window"):
        fit_episode_pbs(syn_model, [Episode("m1/long", "m1", held_out[0][1]), short])


def test_buffer_and_thresholds(syn_model):
    updater = OnlinePBUpdater(syn_model)
    x = synthetic.rollout(1.0, 40, np.random.default_rng(0))
    results = list(updater.stream(x))
    start = max(syn_model.config.online.n_thre, 16)
    assert all(r.loss is None for r in results[: start - 1]) and all(r.loss is not None for r in results[start - 1 :])
    np.testing.assert_array_equal(results[0].p, syn_model.pb.mean(0))
    assert updater.count == 40
    updater.reset("m4")
    np.testing.assert_allclose(updater.p, syn_model.class_pb("m4"))
    assert updater.count == 0 and updater.history == []


def test_no_recompilation_inside_the_stream(syn_model):
    updater = OnlinePBUpdater(syn_model)
    x = synthetic.rollout(2.0, 260, np.random.default_rng(1))
    for row in x[:30]:
        updater.push(row)
    compiled = _update._cache_size()
    for row in x[30:]:  # buffer filling, full, then sliding: same shapes all along
        updater.push(row)
    assert _update._cache_size() == compiled
    other = OnlinePBUpdater(syn_model, p0=syn_model.class_pb("m1"))
    for row in x[:40]:
        other.push(row)
    assert _update._cache_size() == compiled


def test_window_longer_than_buffer_is_refused(syn_model):
    cfg = syn_model.config.online.model_copy(update={"n_max": 10, "n_thre": 5})
    with pytest.raises(ConfigError, match=r"online\.n_max"):
        OnlinePBUpdater(syn_model, config=cfg)


def test_a_python_term_on_the_own_rollout_moves_pb_toward_faster_motion(syn_model):
    """An `extra` callable: maximising the predicted velocity moves p from the streamed mass (m1) toward the lighter,
    faster one (m0.5), further than the prediction loss alone takes it."""
    x = synthetic.rollout(1.0, 120, np.random.default_rng(3))
    plain = OnlinePBUpdater(syn_model)
    list(plain.stream(x))

    def faster(mean, var):  # maximise the predicted velocity magnitude (dq is output dims 2:4)
        return -0.5 * (mean[:, 2:4] ** 2).mean()

    styled = OnlinePBUpdater(syn_model, extra=faster)
    list(styled.stream(x))
    m1, light = syn_model.class_pb("m1"), syn_model.class_pb("m0.5")
    print("toward m0.5:", pbspace.between(plain.p, m1, light), pbspace.between(styled.p, m1, light))
    assert pbspace.between(styled.p, m1, light) > pbspace.between(plain.p, m1, light) + 0.2


GAINS = {"slow": 0.4, "fast": 1.0}
"""The style classes: the synthetic feedback policy at two gains (the fast one's commands change faster)."""


def styled(gain):
    return lambda q, dq: gain * synthetic.feedback_policy(q, dq)


@pytest.fixture(scope="module")
def style_model():
    """A CTM of one plant driven by the feedback policy in two styles, `slow` and `fast`."""
    train_cfg = {"epochs": 25, "batch": 32, "structure": "CTM", "n_step": 5}
    cfg = synthetic.config(train=train_cfg, online={"fit_epochs": 20})  # few fits: anomaly calibration is not tested
    rng = np.random.default_rng(0)
    episodes = [
        Episode(f"{cls}/ep{i}", cls, synthetic.rollout(1.0, 120, rng, policy=styled(gain)))
        for cls, gain in GAINS.items()
        for i in range(4)
    ]
    return train(Dataset(episodes), cfg)


def with_online_objective(model, terms):
    online = model.config.online.model_copy(update={"objective": [ObjectiveTerm(**t) for t in terms]})
    return dataclasses.replace(model, config=model.config.model_copy(update={"online": online}))


@pytest.fixture(scope="module")
def style_updates(style_model):
    """{w1: p after streaming a new episode of the slow style with the configured style term of weight w1}."""
    stream = synthetic.rollout(1.0, 120, np.random.default_rng(9), policy=styled(GAINS["slow"]))
    out = {}
    for w1 in (0.0, -0.3):
        model = with_online_objective(style_model, [{"term": "smooth", "signal": "tau", "weight": w1, "start": 1}])
        updater = OnlinePBUpdater(model)
        list(updater.stream(stream))
        out[w1] = np.asarray(updater.p)
    plain = OnlinePBUpdater(style_model)  # no term at all
    list(plain.stream(stream))
    out[None] = np.asarray(plain.p)
    return out


def test_the_configured_motion_style_term_moves_pb_toward_the_fast_style(style_model, style_updates):
    """The paper's motion-style update from the config: online.objective = a `smooth` term on the command with w1 < 0
    (maximise the change of the predicted commands, `start: 1`). Streaming the slow style, p stays near the slow
    class with w1 = 0 and goes toward the fast one with w1 < 0. (If online.objective were ignored, both would stay.)"""
    assert style_model.structure == "CTM"
    slow, fast = style_model.class_pb("slow"), style_model.class_pb("fast")
    where = {w1: pbspace.between(p, slow, fast) for w1, p in style_updates.items()}
    print("slow -> fast:", where)  # measured 0.12 and 0.87
    assert where[0.0] < 0.35
    assert where[-0.3] > 0.6 and where[-0.3] > where[0.0] + 0.4
    assert where[None] == pytest.approx(where[0.0], abs=1e-5)  # no term at all: the same as w1 = 0


def steps_to_travel(model, p, seed, distance=2.0, steps=120):
    """Steps until the point mass driven by the CTM (forward propagation, PB `p`) has moved `distance` along q."""
    from dpmpb.control import Controller
    from dpmpb.runtime import EpisodeLog, GymRobot, Runner

    robot = GymRobot(synthetic.make("m1"), model.config)
    robot.reset(seed=seed)
    log = EpisodeLog(None, model.config)
    Runner(robot, model.config, model=model, controller=Controller(model), p=p, log=log).run(steps)
    q = np.stack(log.rows)[:, :2]
    path = np.cumsum(np.linalg.norm(np.diff(q, axis=0), axis=1))
    return int(np.argmax(path > distance)) + 1 if (path > distance).any() else steps + 1


def test_after_the_style_update_the_rolled_out_policy_reaches_its_goal_sooner(style_model, style_updates):
    """The style update's purpose: the CTM rolled out with the updated PB drives the plant faster. Goal: the point
    mass has travelled 2.0 along q (the true fast law gets there in 35-65 steps from these starts, the slow one in
    48-80 or not within 120). With w1 = -0.3 every one of eight starts gets there sooner than with the slow style's
    PB; with w1 = 0 the PB stays by the slow style's and so do the steps."""
    slow = style_model.class_pb("slow")
    p = {w1: style_updates[w1] for w1 in (0.0, -0.3)}
    steps = {
        k: np.array([steps_to_travel(style_model, v, s) for s in range(8)]) for k, v in (("before", slow), *p.items())
    }
    print(
        "steps to travel 2.0:", {k: v.tolist() for k, v in steps.items()}
    )  # measured 30-42, 29-38, and w1 = 0 as before
    assert np.sum(steps[-0.3] < steps["before"]) >= 7 and steps[-0.3].mean() < steps["before"].mean() - 2
    assert steps[0.0].mean() > steps["before"].mean() - 1


def test_the_own_rollout_holds_row_k_of_the_window_at_row_k():
    layout = make_layout(synthetic.config(), ["q", "tau"])  # a CTM that does not predict dq
    window = jnp.arange(4 * 6, dtype=jnp.float32).reshape(4, 6)
    mean = -jnp.arange(3 * 4, dtype=jnp.float32).reshape(3, 4) - 1  # rows predict window rows 1..3: q_0 q_1 tau_0 tau_1
    r = own_rollout(layout, window, mean, None)
    np.testing.assert_array_equal(r.s[0], window[0, :4])
    np.testing.assert_array_equal(r.u[0], window[0, 4:])
    np.testing.assert_array_equal(r.s[1:, :2], mean[:, :2])
    np.testing.assert_array_equal(r.s[1:, 2:], jnp.tile(window[0, 2:4], (3, 1)))  # dq is not predicted: held
    np.testing.assert_array_equal(r.u[1:], mean[:, 2:])
    assert r.var is None and int(r.t) == 0
    stm = make_layout(synthetic.config(), ["q", "dq"])
    r = own_rollout(stm, window, mean, None)
    np.testing.assert_array_equal(r.u, window[:, 4:])  # an STM's rollout takes the recorded controls


@pytest.mark.parametrize(
    ("term", "message"),
    [
        ({"term": "smooth", "signal": "tau", "weight": -0.3}, r"online.objective\[0\] \(smooth tau\).*STM"),
        ({"term": "target", "signal": "q"}, r"online.objective\[0\] \(target q\): give the target's ref"),
    ],
)
def test_online_terms_that_cannot_move_p_are_refused(syn_model, term, message):
    with pytest.raises(ConfigError, match=message):
        OnlinePBUpdater(with_online_objective(syn_model, [term]))


def test_marked_rows_are_never_predicted_by_an_update(syn_model):
    """Windows that would predict a row marked disturbed are not drawn (the trainer's rule); the valid part only."""
    updater = OnlinePBUpdater(syn_model)
    n_max, width, n_burn = updater._spec.n_max, updater._spec.width, updater._spec.n_burn
    x, flags = synthetic.kicked_rollout(1.0, n_max + 40, np.random.default_rng(7), every=40)
    results = list(updater.stream(x, flags))
    marked = n_max - len(x) + np.flatnonzero(flags)  # buffer rows now holding a marked row
    marked = marked[marked >= 0]
    starts = updater.window_starts()
    assert len(starts) and len(marked)
    scored = starts[:, None] + np.arange(n_burn + 1, width)[None]
    assert not np.isin(scored, marked).any()
    assert np.isin(marked, starts[:, None] + np.arange(n_burn + 1)[None]).all()  # still observed in burn-ins
    # Every row marked: no window is left, p waits.
    full = OnlinePBUpdater(syn_model)
    waiting = list(full.stream(x[:60], np.ones(60)))
    assert full.ready and all(r.loss is None for r in waiting) and np.array_equal(waiting[-1].p, waiting[0].p)
    # Unmarked, the same draws as before the marks existed: every start inside the valid rows.
    plain = OnlinePBUpdater(syn_model)
    list(plain.stream(x[:60]))
    np.testing.assert_array_equal(plain.window_starts(), np.arange(n_max - 60, n_max - width + 1))
    assert results[-1].loss is not None


def test_fitting_p_to_episodes_read_with_another_config_is_refused_by_name(syn_model, tmp_path):
    """Episodes read with another config (4 columns) given to the 6-column model's PB fitting and prediction loss:
    the error names the episode file and says to read it again, instead of a broadcast error from the padding."""
    from dpmpb.data import load_dataset

    root = synthetic.make_image_dataset(tmp_path / "data", episodes=1, steps=40, seed=1)
    dataset = load_dataset(root, synthetic.image_config(latent=2))  # z 2 + tau 2 columns
    expected = r"ep00\.npz: the episode has 4 columns, but the config's signals need 6 .*load_dataset"
    with pytest.raises(DataError, match=expected):
        list(fit_episode_pbs(syn_model, dataset.episodes))
    with pytest.raises(DataError, match=expected):
        fit_pb(syn_model, dataset)
    with pytest.raises(DataError, match=expected):
        prediction_loss(syn_model, dataset, syn_model.p)
