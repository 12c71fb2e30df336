import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.config import ObjectiveTerm
from dpmpb.data import Normalizer
from dpmpb.errors import ConfigError
from dpmpb.objectives import Rollout, objective_from_terms, safe_l2

N = 4
CFG = synthetic.config()  # q (2), dq (2) states; tau (2) control
IDENTITY = Normalizer(np.zeros(6, np.float32), np.ones(6, np.float32))
# s rows: row 0 observed, rows 1..N predicted; columns q0 q1 dq0 dq1.
S = np.array(
    [[0.0, 0.0, 0.0, 0.0], [1.0, -1.0, 0.5, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 1.0]],
    np.float32,
)
# u rows: row 0 the control sent last, rows 1..N the candidates.
U = np.array([[0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]], np.float32)


def rollout(t=0, var=None):
    return Rollout(jnp.asarray(S), jnp.asarray(U), None if var is None else jnp.asarray(var), jnp.int32(t))


def build(*terms, normalizer=IDENTITY, outputs=("q", "dq"), cfg=CFG, horizon=N):
    return objective_from_terms([ObjectiveTerm(**t) for t in terms], cfg, list(outputs), normalizer, horizon)


def value(obj, refs=None, **kw):
    return float(obj(rollout(**kw), obj.refs(refs)))


def test_target_squared_and_l2_norms():
    ref = [1.0, 0.0]
    err = S[1:, :2] - np.array(ref)  # rows: (0,-1) (1,0) (-1,1) (0,1)
    sq = float(np.sum(err**2))
    assert sq == 5.0
    assert value(build({"term": "target", "signal": "q", "ref": ref, "norm": "squared"})) == pytest.approx(sq)
    assert value(build({"term": "target", "signal": "q", "ref": ref, "weight": 2.0})) == pytest.approx(2 * np.sqrt(5))


def test_asymmetric_weights_above_and_below_the_reference():
    # Errors of q against 0: 1, -1, 2, 0, 0, 1, 1, 1; at or above: squares sum to 8; below: (3 * -1)**2.
    obj = build({"term": "target", "signal": "q", "ref": 0.0, "norm": "squared", "above": 1.0, "below": 3.0})
    assert value(obj) == pytest.approx(8 + 9)


def test_per_dimension_weights_multiply_inside_the_norm():
    obj = build({"term": "minimize", "signal": "q", "dims": [2.0, 0.0], "norm": "squared"})
    assert value(obj) == pytest.approx(4 * (1 + 4 + 0 + 1))


def test_periodic_mask_is_shifted_by_the_control_step():
    obj = build({"term": "minimize", "signal": "q", "period": 2, "norm": "squared"})
    # t = 0: rows j with (j + 1) % 2 == 0 -> j = 1, 3: q rows (2,0) and (1,1).
    assert value(obj, t=0) == pytest.approx(4 + 2)
    # t = 1: rows j = 0, 2: (1,-1) and (0,1).
    assert value(obj, t=1) == pytest.approx(2 + 1)
    assert value(obj, t=2) == pytest.approx(value(obj, t=0))


def test_smooth_starts_from_the_current_value_and_start_skips_rows():
    # Differences of tau rows: (0.5,0) (0,1) (-1,0) (0,-1): squared 0.25 + 1 + 1 + 1.
    assert value(build({"term": "smooth", "signal": "tau", "norm": "squared"})) == pytest.approx(3.25)
    # start 1: the paper's u[3:T] - u[2:T-1], without the change from the sent control.
    assert value(build({"term": "smooth", "signal": "tau", "norm": "squared", "start": 1})) == pytest.approx(3.0)
    assert value(build({"term": "target", "signal": "q", "ref": 0.0, "norm": "squared", "start": 2})) == pytest.approx(
        1 + 2
    )


def test_maximize_is_the_negative_norm_and_controls_read_the_candidates():
    obj = build({"term": "maximize", "signal": "tau", "weight": 0.5})
    assert value(obj) == pytest.approx(-0.5 * np.sqrt(1 + 2 + 1 + 0))


def test_caller_supplied_and_sequence_references():
    seq = np.arange(2 * N, dtype=np.float32).reshape(N, 2)
    cfg_seq = build({"term": "target", "signal": "dq", "ref": seq.tolist(), "norm": "squared"})
    assert value(cfg_seq) == pytest.approx(float(np.sum((S[1:, 2:] - seq) ** 2)))
    caller = build({"term": "target", "signal": "dq", "norm": "squared"})
    assert value(caller, {"dq": [0.5, 0.0]}) == pytest.approx(float(np.sum((S[1:, 2:] - [0.5, 0.0]) ** 2)))
    assert value(caller, {"dq": seq}) == pytest.approx(value(cfg_seq))
    # A caller's reference overrides the configured one.
    assert value(cfg_seq, {"dq": 0.0}) == pytest.approx(float(np.sum(S[1:, 2:] ** 2)))
    with pytest.raises(ConfigError, match="pass refs="):
        caller.refs(None)
    with pytest.raises(ConfigError, match="shape"):
        caller.refs({"dq": np.zeros((N + 1, 2))})
    with pytest.raises(ConfigError, match="no target term reads 'q'"):
        caller.refs({"q": 0.0})


def test_terms_are_evaluated_in_data_units_when_asked():
    norm = Normalizer(np.array([1.0, 2.0, 0, 0, 0, 0], np.float32), np.array([2.0, 4.0, 1, 1, 1, 1], np.float32))
    data_q = S[1:, :2] * np.array([2.0, 4.0]) + np.array([1.0, 2.0])
    raw = build(
        {"term": "target", "signal": "q", "ref": [1.0, 2.0], "norm": "squared", "normalized": False}, normalizer=norm
    )
    assert value(raw) == pytest.approx(float(np.sum((data_q - [1.0, 2.0]) ** 2)))
    # Normalised (default): the data-unit reference is encoded like the predictions.
    z = build({"term": "target", "signal": "q", "ref": [1.0, 2.0], "norm": "squared"}, normalizer=norm)
    assert value(z) == pytest.approx(float(np.sum(S[1:, :2] ** 2)))


def test_variance_term_scores_the_predicted_variance():
    cfg = synthetic.config(model={"mean_variance": True})
    var = np.zeros_like(S)
    var[1:, 2:] = 0.5
    obj = build({"term": "variance", "signal": "dq", "weight": 0.3}, cfg=cfg)
    assert float(obj(rollout(var=var), {})) == pytest.approx(0.3 * np.sqrt(8 * 0.25))


def test_several_terms_add_up_and_report_each_value():
    obj = build(
        {"term": "minimize", "signal": "q", "norm": "squared"},
        {"term": "smooth", "signal": "tau", "norm": "squared", "weight": 2.0},
    )
    np.testing.assert_allclose(obj.values(rollout(), {}), [9, 2 * 3.25])
    assert value(obj) == pytest.approx(15.5)


def test_l2_norm_has_a_zero_gradient_at_zero():
    g = jax.grad(safe_l2)(jnp.zeros(3))
    np.testing.assert_array_equal(g, 0.0)
    np.testing.assert_allclose(jax.grad(safe_l2)(jnp.array([3.0, 4.0])), [0.6, 0.8], rtol=1e-6)


@pytest.mark.parametrize(
    ("term", "outputs", "cfg", "message"),
    [
        ({"term": "target", "signal": "dq", "ref": 0.0}, ("q",), CFG, "does not predict state signal 'dq'"),
        ({"term": "minimize", "signal": "dq"}, ("q",), CFG, r"objective\[0\] \(minimize dq\)"),
        ({"term": "variance", "signal": "q"}, ("q", "dq"), CFG, "mean-variance"),
        ({"term": "target", "signal": "nope", "ref": 0.0}, ("q", "dq"), CFG, "unknown signal 'nope'"),
        ({"term": "target", "signal": "q", "ref": [[0.0, 0.0]] * (N + 1)}, ("q", "dq"), CFG, "control horizon"),
    ],
)
def test_invalid_terms_are_refused_with_the_term_and_signal(term, outputs, cfg, message):
    with pytest.raises(ConfigError, match=message):
        build(term, outputs=outputs, cfg=cfg)
