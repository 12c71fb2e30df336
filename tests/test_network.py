import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpmpb import network
from dpmpb.network import Layout

LAYOUT = Layout(s_dim=3, u_dim=2, pb_dim=2, units=(8, 7, 6, 5, 4, 6, 7, 8), out_idx=(0, 1, 2))


def params(layout=LAYOUT, seed=0):
    return network.init_params(jax.random.PRNGKey(seed), layout)


def test_parameter_shapes_follow_the_ten_layers():
    p = params()
    assert p["enc"][0]["w"].shape == (3 + 2 + 2, 8)
    assert p["lstm1"]["w"].shape == (6 + 5, 20) and p["lstm2"]["w"].shape == (5 + 4, 16)
    assert p["dec"][0]["w"].shape == (4, 6) and p["out"]["w"].shape == (8, 3)


def test_expansion_feeds_predictions_back_after_burn_in():
    p, pb = params(), jnp.zeros(2)
    xs = jax.random.normal(jax.random.PRNGKey(1), (9, 5))
    (mean, var), _ = network.expand(p, LAYOUT, xs, pb, n_burn=3)
    assert mean.shape == (9, 3) and var is None
    # Observed states after the first expansion step are ignored: they are replaced by predictions ...
    changed = xs.at[5:, :3].add(10.0)
    (mean2, _), _ = network.expand(p, LAYOUT, changed, pb, n_burn=3)
    np.testing.assert_allclose(mean, mean2, atol=1e-6)
    # ... but the state that starts the expansion (row n_burn) and the controls are inputs.
    (mean3, _), _ = network.expand(p, LAYOUT, xs.at[3, 0].add(1.0), pb, n_burn=3)
    assert not np.allclose(mean[3:], mean3[3:])
    (mean4, _), _ = network.expand(p, LAYOUT, xs.at[7, 4].add(1.0), pb, n_burn=3)
    np.testing.assert_allclose(mean[:7], mean4[:7], atol=1e-6)
    assert not np.allclose(mean[7:], mean4[7:])


def test_expansion_equals_stepping_by_hand():
    p, pb = params(), jnp.array([0.3, -0.2])
    xs = jax.random.normal(jax.random.PRNGKey(2), (6, 5))
    (mean, _), state = network.expand(p, LAYOUT, xs, pb, n_burn=2)
    st, prev, rows = network.zero_state(LAYOUT), None, []
    for t in range(6):
        x = xs[t] if t <= 2 else xs[t].at[:3].set(prev)
        (prev, _), st = network.step(p, LAYOUT, x, pb, st)
        rows.append(prev)
    np.testing.assert_allclose(mean, jnp.stack(rows), atol=1e-5)
    for a, b in zip(state, st, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)


def test_pb_changes_the_prediction():
    p = params()
    xs = jnp.ones((4, 5))
    (a, _), _ = network.expand(p, LAYOUT, xs, jnp.zeros(2))
    (b, _), _ = network.expand(p, LAYOUT, xs, jnp.ones(2))
    assert not np.allclose(a, b)


def test_mean_variance_output_is_positive_and_floored():
    lay = Layout(3, 2, 2, LAYOUT.units, (0, 1, 2), mean_variance=True, var_min=1e-3)
    p = params(lay)
    (mean, var), _ = network.expand(p, lay, jnp.ones((4, 5)) * 50, jnp.zeros(2))
    assert mean.shape == var.shape == (4, 3)
    assert float(var.min()) >= 1e-3


def test_ctm_can_feed_its_own_controls_back():
    lay = Layout(3, 2, 2, LAYOUT.units, (0, 1, 2, 3, 4))
    p = params(lay)
    xs = jax.random.normal(jax.random.PRNGKey(3), (6, 5))
    (a, _), _ = network.expand(p, lay, xs, jnp.zeros(2), feed_controls=True)
    (b, _), _ = network.expand(p, lay, xs.at[2:, 3:].add(5.0), jnp.zeros(2), feed_controls=True)
    np.testing.assert_allclose(a, b, atol=1e-6)  # data controls ignored after the first step
    (c, _), _ = network.expand(p, lay, xs.at[2:, 3:].add(5.0), jnp.zeros(2), feed_controls=False)
    assert not np.allclose(a, c)


@pytest.mark.parametrize("rate", [0.0, 0.5])
def test_dropout_only_with_a_key(rate):
    p = params()
    xs = jnp.ones((4, 5))
    (a, _), _ = network.expand(p, LAYOUT, xs, jnp.zeros(2))
    (b, _), _ = network.expand(p, LAYOUT, xs, jnp.zeros(2), dropout_key=jax.random.PRNGKey(0), dropout=rate)
    assert np.allclose(a, b) == (rate == 0.0)
