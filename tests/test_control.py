import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpmpb import network, synthetic
from dpmpb.config import ObjectiveTerm
from dpmpb.control import Controller, MpcSpec, prepare, stm_plan
from dpmpb.data import Normalizer, load_dataset
from dpmpb.errors import ConfigError
from dpmpb.model import Model, make_layout
from dpmpb.objectives import Rollout, objective_from_terms
from dpmpb.trainer import train

SMALL_UNITS = [8, 7, 6, 5, 4, 6, 7, 8]
TARGET = np.array([0.5, -0.2])  # the synthetic config's target for q
burn_in = jax.jit(network.burn_in, static_argnums=1)


def control_config(model, **update):
    """The synthetic config's controller with a larger step: gamma_max 1 (the default 0.1 converges slowly)."""
    return model.config.control.model_copy(update={"gamma_max": 1.0, **update})


def plain_plan(params, layout, objective, spec, state, s_t, p, u, u_prev, refs, t):
    """SPEC section 6 step by step: jax.grad through network.expand, explicit candidates, a Python loop."""
    n = u.shape[0]
    states = [i for i, j in enumerate(layout.out_idx) if j < layout.s_dim]
    cols = [layout.out_idx[i] for i in states]

    @jax.jit
    def loss(u):
        xs = jnp.concatenate([jnp.tile(s_t, (n, 1)), u], 1)
        (mean, var), _ = network.expand(params, layout, xs, p, n_burn=0, state=state)
        s = jnp.tile(s_t, (n + 1, 1)).at[1:, cols].set(mean[:, states])
        v = None if var is None else jnp.zeros_like(s).at[1:, cols].set(var[:, states])
        return objective(Rollout(s, jnp.concatenate([u_prev[None], u]), v, t), refs)

    grad = jax.jit(jax.grad(loss))
    value = float(loss(u))
    losses = [value]
    for _ in range(spec.n_epoch):
        g = grad(u)
        if spec.normalize_grad:
            g = g / jnp.linalg.norm(g)
        candidates = [
            jnp.clip(u - spec.gamma_max * 2.0**-i * g, jnp.array(spec.lo), jnp.array(spec.hi))
            for i in range(spec.n_batch)
        ]
        values = [float(loss(c)) for c in candidates]
        best = int(np.argmin(values))
        if values[best] < value:
            u, value = candidates[best], values[best]
        losses.append(value)
    return u, losses


CASES = {
    # dq is not predicted (structure selection dropped it): it stays an input, held at its observed value.
    "dropped state, normalised gradient": (
        {"units": SMALL_UNITS},
        ["q"],
        [
            {"term": "target", "signal": "q", "ref": [0.4, -0.3]},
            {"term": "smooth", "signal": "tau", "weight": 0.3, "norm": "squared"},
            {"term": "minimize", "signal": "tau", "weight": 0.1, "period": 2},
        ],
        True,
    ),
    "mean-variance with a variance term": (
        {"units": SMALL_UNITS, "mean_variance": True},
        ["q", "dq"],
        [
            {"term": "target", "signal": "q", "above": 1.0, "below": 2.0},
            {"term": "variance", "signal": "dq", "weight": 0.5},
            {"term": "smooth", "signal": "q", "weight": 0.2, "start": 1},
        ],
        False,
    ),
}


@pytest.mark.parametrize("native", [False, True], ids=["jax", "native"])
@pytest.mark.parametrize("case", list(CASES))
def test_compiled_plan_chooses_what_a_plain_implementation_chooses(case, native):
    model_cfg, outputs, terms, normalize = CASES[case]
    cfg = synthetic.config(model=model_cfg)
    layout = make_layout(cfg, outputs)
    params = jax.jit(network.init_params, static_argnums=1)(jax.random.PRNGKey(1), layout)
    norm = Normalizer(np.zeros(6, np.float32), np.ones(6, np.float32))
    horizon = 4
    objective = objective_from_terms([ObjectiveTerm(**t) for t in terms], cfg, outputs, norm, horizon)
    spec = MpcSpec(
        layout,
        horizon,
        n_batch=4,
        n_epoch=5,
        gamma_max=2.0,
        normalize_grad=normalize,
        lo=(-1.0, -0.5),
        hi=(1.0, 0.8),
        native=native,
    )
    keys = jax.random.split(jax.random.PRNGKey(2), 8)
    state = tuple(0.5 * jax.random.normal(k, (n,)) for k, n in zip(keys[:4], (5, 5, 4, 4), strict=True))
    s_t, p = jax.random.normal(keys[4], (4,)), jax.random.normal(keys[5], (2,))
    u0 = jnp.clip(0.3 * jax.random.normal(keys[6], (horizon, 2)), -0.5, 0.8)
    u_prev, t = jnp.array([0.2, -0.1]), jnp.int32(3)
    refs = {k: jnp.asarray(v) for k, v in objective.refs({"q": [0.3, 0.1]} if "variance" in case else None).items()}

    plan = jax.jit(lambda *a: stm_plan(prepare(params, layout, native=native), spec, objective, *a))(
        state, s_t, p, u0, u_prev, refs, t
    )
    u, losses = plain_plan(params, layout, objective, spec, state, s_t, p, u0, u_prev, refs, t)

    np.testing.assert_allclose(plan.u_seq, u, atol=2e-5)
    np.testing.assert_allclose(plan.losses, losses, rtol=2e-5)
    assert losses[-1] < losses[0]  # the case exercises real steps, not only the gamma = 0 candidate
    assert np.all(np.diff(np.asarray(plan.losses)) <= 0)


def test_an_epoch_without_improvement_ends_the_optimisation(syn_model):
    # With the held control and a pure smoothness objective, g = 0: every candidate equals u_seq.
    ctrl = Controller(syn_model, objective=lambda r, refs: jnp.sum((r.u[1:] - r.u[:-1]) ** 2))
    ctrl.reset(u=np.array([0.3, -0.4]))
    out = ctrl.step(None, np.zeros(4))
    assert out.epochs == 1
    np.testing.assert_array_equal(out.losses, 0.0)
    np.testing.assert_allclose(out.u, [0.3, -0.4], atol=1e-6)


def closed_loop(model, policy, steps, control=None, seed=0, mass_class="m1"):
    """Run the true plant (synthetic.plant_step) from a random state; returns (distances of q to TARGET, outputs)."""
    rng = np.random.default_rng(seed)
    mass, p = synthetic.MASSES[mass_class], model.class_pb(mass_class)
    q, dq = rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.3, 0.3, 2)
    rows = []
    for _ in range(8):  # recent observations under random input warm the LSTM state
        tau = rng.uniform(-1, 1, 2)
        rows.append(np.r_[q, dq, tau])
        q, dq = synthetic.plant_step(q, dq, tau, mass)
    z = jnp.asarray(model.normalizer.encode(np.asarray(rows[:-1])))
    state = burn_in(model.params, model.layout, z, jnp.asarray(p, jnp.float32))
    ctrl = Controller(model, control)
    x_prev, dist, outs = rows[-1], [], []
    for _ in range(steps):
        if policy == "controller":
            out = ctrl.step(state, np.r_[q, dq], p, x_prev=x_prev)
            state, tau = out.state, out.u
            outs.append(out)
        else:
            tau = np.zeros(2) if policy == "zero" else rng.uniform(-1, 1, 2)
        x_prev = np.r_[q, dq, tau]
        q, dq = synthetic.plant_step(q, dq, tau, mass)
        dist.append(np.linalg.norm(q - TARGET))
    return np.asarray(dist), outs


def test_stm_controller_drives_the_plant_to_the_target(syn_model):
    assert syn_model.structure == "STM"
    dist, outs = closed_loop(syn_model, "controller", 40, control_config(syn_model))
    zero, _ = closed_loop(syn_model, "zero", 40)
    rand, _ = closed_loop(syn_model, "random", 40)
    final = dist[-15:].mean()
    assert final < 0.1
    assert final < 0.25 * zero[-15:].mean() and final < 0.25 * rand[-15:].mean()
    losses = np.stack([o.losses for o in outs])
    assert np.all(np.diff(losses, axis=1) <= 0), "an epoch raised the objective"
    assert all(np.all(np.abs(o.u) <= 1.0) for o in outs)


def test_nothing_recompiles_between_control_steps(syn_model, caplog):
    ctrl = Controller(syn_model, control_config(syn_model))
    rng = np.random.default_rng(0)
    out = ctrl.step(None, np.zeros(4))
    x_prev = np.r_[np.zeros(4), out.u]
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        for _ in range(5):
            s = rng.normal(size=4)
            out = ctrl.step(out.state, s, rng.normal(size=2), refs={"q": rng.normal(size=2)}, x_prev=x_prev)
            x_prev = np.r_[s, out.u]
            assert out.prediction is not None
    assert not [r for r in caplog.records if "Compiling" in r.getMessage()]


def test_caller_references_reach_the_objective(syn_model):
    ctrl = Controller(syn_model, control_config(syn_model))  # the configured target of q is replaced per call
    up = ctrl.step(None, np.zeros(4), refs={"q": [1.0, 0.0]}).u_seq
    ctrl.reset()
    down = ctrl.step(None, np.zeros(4), refs={"q": [-1.0, 0.0]}).u_seq
    assert up[:, 0].mean() > down[:, 0].mean() + 0.1
    no_ref = control_config(syn_model, objective=[ObjectiveTerm(term="target", signal="q")])
    with pytest.raises(ConfigError, match="pass refs="):
        Controller(syn_model, no_ref).step(None, np.zeros(4))


def test_a_target_on_an_unpredicted_state_is_refused(syn_model):
    q_only = dataclasses.replace(syn_model, outputs=["q"])
    control = syn_model.config.control.model_copy(
        update={"objective": [ObjectiveTerm(term="target", signal="dq", ref=0.0)]}
    )
    with pytest.raises(ConfigError, match=r"control.objective\[0\] \(target dq\).*does not predict state signal 'dq'"):
        Controller(q_only, control)


@pytest.fixture(scope="module")
def ctm_model(tmp_path_factory):
    root = synthetic.make_dataset(
        tmp_path_factory.mktemp("ctm"), masses={"m1": 1.0}, episodes=6, steps=100, policy="feedback", seed=3
    )
    cfg = synthetic.config(train={"epochs": 30, "batch": 32, "structure": "CTM"})
    return train(load_dataset(root, cfg), cfg)


def test_ctm_controller_reproduces_the_demonstrated_feedback_policy(ctm_model):
    model: Model = ctm_model
    assert model.structure == "CTM"
    ctrl = Controller(model)
    rng = np.random.default_rng(7)
    q, dq = rng.uniform(-0.5, 0.5, 2), rng.uniform(-0.5, 0.5, 2)
    rows, sent, demo = [], [], []
    n_burn = model.config.train.n_burn
    for t in range(70):
        # The state comes from the last n_burn observed rows, as in the training windows: over a long stream
        # the LSTM state drifts away from what training saw.
        state = None
        if len(rows) > n_burn:
            z = jnp.asarray(model.normalizer.encode(np.asarray(rows[-n_burn - 1 : -1])))
            state = burn_in(model.params, model.layout, z, jnp.asarray(model.p, jnp.float32))
        out = ctrl.step(state, np.r_[q, dq], x_prev=rows[-1] if rows else None)
        policy = synthetic.feedback_policy(q, dq)
        tau = policy if t < 30 else out.u  # a demonstration first, then the CTM alone
        if t >= 30:
            sent.append(out.u)
            demo.append(policy)
        rows.append(np.r_[q, dq, tau])
        q, dq = synthetic.plant_step(q, dq, tau, synthetic.MASSES["m1"])
    sent, demo = np.asarray(sent), np.asarray(demo)
    rms = np.sqrt(np.mean((sent - demo) ** 2))
    assert rms < 0.6 * np.sqrt(np.mean(demo**2))
    assert np.corrcoef(sent.ravel(), demo.ravel())[0, 1] > 0.8


def double_well(r, refs):
    """Two wells per control element in normalised units: a local minimum at u = -1 (1.2 each), the global at +1."""
    u = r.u[1:]
    return jnp.sum((u * u - 1.0) ** 2 + 0.3 * (u - 1.0) ** 2)


def test_restarts_leave_the_basin_of_the_warm_start(syn_model):
    """From a warm start in the local well, gradient descent stays there; random restarts find the other one.

    The warm start is one of the starts and wins ties, so restarts never end at a higher loss."""
    hold = syn_model.normalizer.std[-2:] * -1.0 + syn_model.normalizer.mean[-2:]  # u = -1 in normalised units
    out = {}
    for n in (0, 16):
        ctrl = Controller(syn_model, control_config(syn_model, restarts=n), objective=double_well)
        ctrl.reset(u=hold)
        out[n] = ctrl.step(None, np.zeros(4))
    plain, restarted = out[0], out[16]
    assert plain.start == 0 and plain.losses[-1] > 0.9 * 1.2 * plain.u_seq.size  # stayed in the local well
    assert restarted.start > 0 and restarted.losses[-1] < 0.5 * plain.losses[-1]
    z = (restarted.u_seq - syn_model.normalizer.mean[-2:]) / syn_model.normalizer.std[-2:]
    assert (z > 0).mean() > 0.5  # most of the plan lies in the global well


def test_restarts_repeat_after_reset_and_compile_once(syn_model, caplog):
    ctrl = Controller(syn_model, control_config(syn_model, restarts=4))
    first = [ctrl.step(None, np.full(4, 0.1 * k)) for k in range(3)]
    ctrl.reset()
    with jax.log_compiles(), caplog.at_level(logging.WARNING):
        again = [ctrl.step(None, np.full(4, 0.1 * k)) for k in range(3)]
    assert not [r for r in caplog.records if "Compiling" in r.getMessage()]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_allclose(a.u_seq, b.u_seq, atol=1e-5)  # the native kernels' threads may sum in another order
        assert a.start == b.start
    other = Controller(syn_model, control_config(syn_model, restarts=4, restart_seed=1))
    assert any(np.abs(other.step(None, np.full(4, 0.1 * k)).u_seq - a.u_seq).max() > 1e-3 for k, a in enumerate(first))


def test_restarts_never_end_above_the_warm_start_alone(syn_model):
    rng = np.random.default_rng(3)
    for _ in range(4):
        s, p = rng.normal(size=4), rng.normal(size=2)
        u = {n: Controller(syn_model, control_config(syn_model, restarts=n)).step(None, s, p) for n in (0, 6)}
        assert u[6].losses[-1] <= u[0].losses[-1] + 1e-6
