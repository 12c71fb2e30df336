"""The Online PB Updater recognises and adapts to the synthetic robot's mass from streamed data."""

import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.data import Episode
from dpmpb.errors import ConfigError
from dpmpb.online import OnlinePBUpdater, _update, prediction_loss, steps_to_recognize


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


def test_motion_style_term_moves_pb_along_the_speed_axis(syn_model):
    """The paper's motion-style update: an extra term on the model's own rollout changes where p goes."""
    x = synthetic.rollout(1.0, 120, np.random.default_rng(3))
    plain = OnlinePBUpdater(syn_model)
    list(plain.stream(x))

    def faster(mean, var):  # maximise the predicted velocity magnitude (dq is output dims 2:4)
        return -0.5 * (mean[:, 2:4] ** 2).mean()

    styled = OnlinePBUpdater(syn_model, extra=faster)
    list(styled.stream(x))
    assert not np.allclose(plain.p, styled.p)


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
