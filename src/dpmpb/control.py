"""The Controller (SPEC section 6): forward propagation for a CTM, learned MPC for an STM.

STM: optimise the control sequence `u_seq = u[t:t+N]` by gradient descent through the expanded network. Start from
the previous solution shifted by one step (last step duplicated). Each of `n_epoch` epochs takes `g = dL/du_seq`
(or `g/|g|`), evaluates the candidates `clip(u_seq - gamma_i g)`, `gamma_i = gamma_max * 2**-i` (`i < n_batch`), as
one batch, and keeps the best one if it is better than `u_seq` (the `gamma = 0` candidate), so the loss never
rises. The network is the trainer's and the PB updater's: the same gradient step, taken with respect to `u`.

    ctrl = Controller(model)                  # objective from model.config.control
    ctrl.reset()
    out = ctrl.step(state, s_t, p, refs={"q": q_ref}, x_prev=x_prev)
    send(out.u); state = out.state            # LSTM state after x_prev, to pass back next step

The whole optimisation is one compiled call with fixed shapes (`stm_plan`, pure, usable inside other compiled code).
It is not `jax.grad` of `network.expand` but the same computation arranged for a small batch on a CPU:

- the gradient at the chosen candidate reuses that candidate's forward pass from the candidate batch: its
  activations are selected by index and back-propagated by the hand-written `_backward` (input gradients only), so
  an epoch is one batched forward and one single-sequence backward, not two forwards and a backward;
- the weights are used in place in both directions (`x @ W.T` contracts `W` directly): one copy, ~1.4 MB for the
  SPEC's benchmark network, which stays in a core's L2 cache;
- the first layer's PB and observed-state terms are computed once per call, the initial state's recurrent terms once
  for all candidates, and each LSTM's recurrent matmul as soon as its `h` is known, off the next step's critical path;
- the batched forward's time loop is unrolled (a scan copies every stored activation into a stacked buffer at every
  step), the single-sequence backward is a scan (unrolled, its code is larger and measured slower);
- an epoch whose candidates are all worse leaves `u_seq`, hence `g` and the candidates, unchanged, so every later
  epoch would repeat it: the loop stops there (same result; the remaining losses are filled in);
- on a CPU (`MpcSpec.native`, what `Controller` picks where `dpmpb.native.available()`), the two passes are native
  kernels called from inside the compiled loop: the same arithmetic for a handful of rows, register-blocked, on two
  threads (see `dpmpb.native`). `_forward` / `_backward` below are the JAX version of the same two passes.

`tests/test_control.py` checks the result against a plain step-by-step implementation over `network.expand`;
`benchmarks/control.py` times it on SPEC section 13's presets.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import dpmpb.native
from dpmpb import network
from dpmpb.config import ControlConfig
from dpmpb.model import Model
from dpmpb.network import Layout, Params, State
from dpmpb.objectives import Objective, Refs, Rollout, TermsObjective, objective_from_terms

FastParams = dict[str, jax.Array]
"""The network's weights split for control (`prepare`); every matrix appears once."""


@dataclass(frozen=True)
class MpcSpec:
    """The static part of the STM optimisation: what the compiled plan depends on besides array values."""

    layout: Layout
    horizon: int
    n_batch: int
    n_epoch: int
    gamma_max: float
    normalize_grad: bool
    lo: tuple[float, ...]
    """Lower control bounds `(U,)`, normalised units."""
    hi: tuple[float, ...]
    """Upper control bounds `(U,)`, normalised units."""
    native: bool = False
    """Run the forward and backward passes as the native CPU kernels (`dpmpb.native`; needs `prepare(native=True)`)."""
    restarts: int = 0
    """Random starts optimised besides the warm start (`restart_plans`, in `Controller.step`); the lowest final
    loss wins."""
    restart_seed: int = 0

    @property
    def gammas(self) -> np.ndarray:
        """Learning rates `(n_batch,)`: `gamma_max * 2**-i`."""
        return (self.gamma_max * 2.0 ** -np.arange(self.n_batch)).astype(np.float32)


class Plan(NamedTuple):
    """The result of one STM optimisation (normalised units)."""

    u_seq: jax.Array
    """`(N, U)` the optimised control sequence; `u_seq[0]` is sent."""
    y: jax.Array
    """`(N, N_out)` predicted outputs of the chosen sequence (means)."""
    var: jax.Array | None
    """`(N, N_out)` predicted variances (mean-variance models)."""
    losses: jax.Array
    """`(n_epoch + 1,)` the loss before the first epoch and after each epoch (never increasing)."""
    epochs: jax.Array
    """`()` epochs computed; the others would have repeated an epoch without improvement."""


# -- the network, split for control ------------------------------------------------------------------------------------
def prepare(params: Params, layout: Layout, native: bool = False) -> FastParams:
    """Weights for `stm_plan`: the first layer split by input, the LSTMs split into input and recurrent parts.

    `native`: also the one vector the native kernels read (`"packed"`).
    """
    s, u = layout.s_dim, layout.u_dim
    e3, l1 = layout.units[2], layout.units[3]
    w0, lstm1, lstm2 = params["enc"][0]["w"], params["lstm1"]["w"], params["lstm2"]["w"]
    pos, idx = layout.feedback()
    n_y = params["out"]["w"].shape[1]
    fp = {
        "w0s": w0[:s],
        "w0u": w0[s : s + u],
        "w0p": w0[s + u :],
        "b0": params["enc"][0]["b"],
        # y @ wfb: the first layer's response to the fed-back predictions (zero rows: variances, unfed outputs).
        "wfb": jnp.zeros((n_y, w0.shape[1]), w0.dtype).at[pos].set(w0[idx]),
        "w1": params["enc"][1]["w"],
        "b1": params["enc"][1]["b"],
        "w2": params["enc"][2]["w"],
        "b2": params["enc"][2]["b"],
        "l1x": lstm1[:e3],
        "l1h": lstm1[e3:],
        "bl1": params["lstm1"]["b"],
        "l2x": lstm2[:l1],
        "l2h": lstm2[l1:],
        "bl2": params["lstm2"]["b"],
        "d0": params["dec"][0]["w"],
        "bd0": params["dec"][0]["b"],
        "d1": params["dec"][1]["w"],
        "bd1": params["dec"][1]["b"],
        "d2": params["dec"][2]["w"],
        "bd2": params["dec"][2]["b"],
        "wo": params["out"]["w"],
        "bo": params["out"]["b"],
    }
    if native:
        fp["packed"] = dpmpb.native.pack(fp)
    return fp


def _tdot(x: jax.Array, w: jax.Array) -> jax.Array:
    """`x @ w.T`, contracting `w` in place (no transposed copy)."""
    return jax.lax.dot_general(x, w, (((x.ndim - 1,), (1,)), ((), ())))


def _cell(g: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
    i, f, gg, o = jnp.split(g, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(gg)
    return jax.nn.sigmoid(o) * jnp.tanh(c), c


def _cell_backward(
    g: jax.Array, c_prev: jax.Array, c: jax.Array, dh: jax.Array, dc: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(d gates, d c_prev) of `_cell` from its pre-activations `g` and cell states."""
    i, f, gg, o = jnp.split(g, 4, axis=-1)
    i, f, gg, o = jax.nn.sigmoid(i), jax.nn.sigmoid(f), jnp.tanh(gg), jax.nn.sigmoid(o)
    tc = jnp.tanh(c)
    dc = dc + dh * o * (1 - tc * tc)
    dgates = [dc * gg * i * (1 - i), dc * c_prev * f * (1 - f), dc * i * (1 - gg * gg), dh * tc * o * (1 - o)]
    return jnp.concatenate(dgates, -1), dc * f


class _Start(NamedTuple):
    """What every candidate shares: first-layer terms of p and the observed state, initial recurrent terms."""

    base0: jax.Array
    """`(e1,)` first-layer pre-activation of step 0 without u: p, b0 and the observed s[t]."""
    base1: jax.Array
    """`(e1,)` the same for later steps, where the fed-back dimensions of s come from `y @ wfb`."""
    r1: jax.Array
    """`(4 l1,)` LSTM1's recurrent pre-activation from the initial h1."""
    r2: jax.Array
    """`(4 l2,)` LSTM2's recurrent pre-activation from the initial h2."""
    c1: jax.Array
    """`(l1,)` LSTM1's initial cell state."""
    c2: jax.Array
    """`(l2,)` LSTM2's initial cell state."""


def _start(fp: FastParams, layout: Layout, state: State, s_t: jax.Array, p: jax.Array) -> _Start:
    h1, c1, h2, c2 = state
    _, idx = layout.feedback()
    const = p @ fp["w0p"] + fp["b0"]
    return _Start(
        base0=const + s_t @ fp["w0s"],
        base1=const + s_t.at[idx].set(0.0) @ fp["w0s"],
        r1=h1 @ fp["l1h"],
        r2=h2 @ fp["l2h"],
        c1=c1,
        c2=c2,
    )


def _forward(fp: FastParams, st: _Start, u: jax.Array) -> tuple[jax.Array, list[tuple]]:
    """Expand every candidate `u` `(B, N, U)`: (outputs `(B, N, N_y)`, per step the activations `_backward` needs).

    The time loop is unrolled: a scan would copy every activation into a stacked buffer at every step.
    """
    batch = u.shape[0]
    uw = u @ fp["w0u"]
    z_fb, r1, r2 = st.base0, st.r1, st.r2
    c1, c2 = jnp.broadcast_to(st.c1, (batch, st.c1.shape[-1])), jnp.broadcast_to(st.c2, (batch, st.c2.shape[-1]))
    ys, res = [], []
    for j in range(u.shape[1]):
        c1_prev, c2_prev = c1, c2
        a0 = jnp.tanh(uw[:, j] + z_fb)
        a1 = jnp.tanh(a0 @ fp["w1"] + fp["b1"])
        a2 = jnp.tanh(a1 @ fp["w2"] + fp["b2"])
        g1 = a2 @ fp["l1x"] + r1 + fp["bl1"]
        h1, c1 = _cell(g1, c1_prev)
        g2 = h1 @ fp["l2x"] + r2 + fp["bl2"]
        h2, c2 = _cell(g2, c2_prev)
        d0 = jnp.tanh(h2 @ fp["d0"] + fp["bd0"])
        d1 = jnp.tanh(d0 @ fp["d1"] + fp["bd1"])
        d2 = jnp.tanh(d1 @ fp["d2"] + fp["bd2"])
        y = d2 @ fp["wo"] + fp["bo"]
        # The next step's recurrent and feedback terms are off this step's critical path.
        z_fb, r1, r2 = st.base1 + y @ fp["wfb"], h1 @ fp["l1h"], h2 @ fp["l2h"]
        ys.append(y)
        res.append((a0, a1, a2, g1, g2, d0, d1, d2, c1_prev, c1, c2_prev, c2))
    return jnp.stack(ys, 1), res


def _backward(fp: FastParams, layout: Layout, res: list[tuple], k: jax.Array, dy: jax.Array) -> jax.Array:
    """d(loss)/d(u_seq) `(N, U)` of candidate `k` of `res`, given d(loss)/d(outputs) `dy` `(N, N_y)`."""
    l1, l2 = layout.units[3], layout.units[4]

    def body(carry, inp):
        dc1, dc2, dh1, dh2, d_fb = carry  # from step j + 1: cell states, recurrent h's, fed-back outputs
        (a0, a1, a2, g1, g2, d0, d1, d2, c1_prev, c1, c2_prev, c2), dy_j = inp
        g = _tdot(dy_j + d_fb, fp["wo"]) * (1 - d2 * d2)
        g = _tdot(g, fp["d2"]) * (1 - d1 * d1)
        g = _tdot(g, fp["d1"]) * (1 - d0 * d0)
        dg2, dc2 = _cell_backward(g2, c2_prev, c2, _tdot(g, fp["d0"]) + dh2, dc2)
        dg1, dc1 = _cell_backward(g1, c1_prev, c1, _tdot(dg2, fp["l2x"]) + dh1, dc1)
        g = _tdot(dg1, fp["l1x"]) * (1 - a2 * a2)
        g = _tdot(g, fp["w2"]) * (1 - a1 * a1)
        g = _tdot(g, fp["w1"]) * (1 - a0 * a0)
        return (dc1, dc2, _tdot(dg1, fp["l1h"]), _tdot(dg2, fp["l2h"]), _tdot(g, fp["wfb"])), g

    chosen = tuple(jnp.stack([step[i][k] for step in res]) for i in range(len(res[0])))  # (N, .) of candidate k
    init = (jnp.zeros(l1), jnp.zeros(l2), jnp.zeros(l1), jnp.zeros(l2), jnp.zeros(dy.shape[1]))
    _, dz = jax.lax.scan(body, init, (chosen, dy), reverse=True)
    return _tdot(dz, fp["w0u"])


# -- the optimisation ----------------------------------------------------------------------------------------------
def rollout_of(
    layout: Layout, y: jax.Array, u_seq: jax.Array, s_t: jax.Array, u_prev: jax.Array, t: jax.Array
) -> Rollout:
    """The `Rollout` of raw network outputs `y` `(N, N_y)` for the candidate `u_seq` `(N, U)`."""
    pos, idx = layout.feedback()
    n = layout.n_out
    s = jnp.tile(s_t, (y.shape[0] + 1, 1)).at[1:, idx].set(y[:, pos])
    var = None
    if layout.mean_variance:
        v = jax.nn.softplus(y[:, n:]) + layout.var_min
        var = jnp.zeros_like(s).at[1:, idx].set(v[:, pos])
    return Rollout(s, jnp.concatenate([u_prev[None], u_seq]), var, t)


def stm_plan(
    fp: FastParams,
    spec: MpcSpec,
    objective: Objective,
    state: State,
    s_t: jax.Array,
    p: jax.Array,
    u_init: jax.Array,
    u_prev: jax.Array,
    refs: Refs,
    t: jax.Array,
) -> Plan:
    """Optimise `u_seq` from `u_init` `(N, U)`: SPEC section 6's epochs, in normalised units (pure, jittable).

    `state`: LSTM state after the observed stream; `s_t` `(S,)` the observed state; `u_prev` `(U,)` the control sent
    last (smoothness terms); `refs`, `t`: passed to the objective.
    """
    lay = spec.layout
    lo, hi, gammas = jnp.asarray(spec.lo), jnp.asarray(spec.hi), jnp.asarray(spec.gammas)
    st = _start(fp, lay, state, s_t, p)
    if spec.native and ("packed" not in fp or not dpmpb.native.available()):
        why = "the native kernels are not available here" if "packed" in fp else "`fp` lacks the packed weights"
        raise ValueError(
            f"stm_plan: MpcSpec(native=True), but {why}: pass native=dpmpb.native.available() to both MpcSpec and "
            "prepare(params, layout, native=...)"
        )
    if spec.native:
        size = dpmpb.native.sizes(lay.u_dim, fp["wo"].shape[1], lay.units)
        start = jnp.concatenate([st.base0, st.base1, *state])

        def forward(u):
            return dpmpb.native.forward(fp["packed"], start, u, size)

        def backward(res, k, dy):
            return dpmpb.native.backward(fp["packed"], start, res, k, dy, size)
    else:

        def forward(u):
            return _forward(fp, st, u)

        def backward(res, k, dy):
            return _backward(fp, lay, res, k, dy)

    def loss(y, u):
        return objective(rollout_of(lay, y, u, s_t, u_prev, t), refs)

    def gradient(ys, res, k, u):
        dy, du = jax.grad(loss, (0, 1))(ys[k], u)
        g = backward(res, k, dy) + du
        if spec.normalize_grad:
            norm = jnp.sqrt(jnp.sum(g * g))
            g = jnp.where(norm > 0, g / jnp.where(norm > 0, norm, 1.0), 0.0)
        return g

    def epoch(u, y, value, g):
        cand = jnp.clip(u[None] - gammas[:, None, None] * g[None], lo, hi)
        y_all, res = forward(cand)
        values = jax.vmap(loss)(y_all, cand)
        k = jnp.argmin(values)
        better = values[k] < value
        chosen = (jnp.where(better, cand[k], u), jnp.where(better, y_all[k], y), jnp.minimum(values[k], value))
        return chosen, better, y_all, res, k

    ys, res = forward(u_init[None])
    y0 = ys[0]
    value0 = loss(y0, u_init)
    g0 = gradient(ys, res, 0, u_init)

    # One loop body for every epoch (one copy of the batched forward in the compiled code); all but the last end
    # with the gradient at the chosen candidate. An epoch without improvement ends the loop.
    def body(carry):
        e, u, y, value, g, losses, _ = carry
        (u, y, value), better, ys, res, k = epoch(u, y, value, g)
        losses = jnp.where(jnp.arange(spec.n_epoch + 1) > e, value, losses)
        g = jax.lax.cond(better & (e < spec.n_epoch - 1), lambda: gradient(ys, res, k, u), lambda: g)
        return e + 1, u, y, value, g, losses, better

    def more(carry):
        return (carry[0] < spec.n_epoch) & carry[-1]

    init = (jnp.int32(0), u_init, y0, value0, g0, jnp.full(spec.n_epoch + 1, value0), jnp.bool_(True))
    e, u, y, _, _, losses, _ = jax.lax.while_loop(more, body, init)
    n = lay.n_out
    var = jax.nn.softplus(y[:, n:]) + lay.var_min if lay.mean_variance else None
    return Plan(u, y[:, :n], var, losses, e)


def shift(u_seq: jax.Array) -> jax.Array:
    """Warm start: the previous solution shifted by one step, the last step duplicated."""
    return jnp.concatenate([u_seq[1:], u_seq[-1:]])


def restart_plans(spec: MpcSpec, t: jax.Array) -> jax.Array:
    """`(spec.restarts, N, U)` random starts for step `t` (normalised units, inside `[lo, hi]`).

    Each holds one uniform draw from the control ranges up to a random switch step in `[1, N)` and another after it
    (a single piece for `N = 1`): a move, then another, the shape most plans take. The draw depends on
    `spec.restart_seed` and `t` only, so a trial restarted with `Controller.reset` repeats.
    """
    n, u_dim = spec.horizon, len(spec.lo)
    lo, hi = jnp.asarray(spec.lo), jnp.asarray(spec.hi)
    key = jax.random.fold_in(jax.random.PRNGKey(spec.restart_seed), t)
    k_piece, k_switch = jax.random.split(key)
    pieces = jax.random.uniform(k_piece, (spec.restarts, 2, u_dim), minval=lo, maxval=hi)
    switch = jax.random.randint(k_switch, (spec.restarts, 1, 1), 1, max(n, 2))
    return jnp.where(jnp.arange(n)[None, :, None] < switch, pieces[:, :1], pieces[:, 1:])


def ctm_action(
    params: Params, layout: Layout, state: State, x_prev: jax.Array, p: jax.Array, lo: jax.Array, hi: jax.Array
) -> tuple[jax.Array, jax.Array, State]:
    """CTM control: u[t] is the u part of the network's output on `x_prev = x[t-1]` (normalised units).

    Returns (u[t] `(U,)` clipped to `[lo, hi]`, the output `(N_out,)`, the state after `x_prev`). Controls the model
    does not predict keep their value in `x_prev`.
    """
    (y, _), state = network.step(params, layout, x_prev, p, state)
    ctrl = [i for i, j in enumerate(layout.out_idx) if j >= layout.s_dim]
    cols = np.asarray([layout.out_idx[i] - layout.s_dim for i in ctrl], np.int32)
    u = x_prev[layout.s_dim :].at[cols].set(y[np.asarray(ctrl, np.int32)])
    return jnp.clip(u, lo, hi), y, state


# -- the stateful wrapper --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ControlStep:
    """One control step's result, in the data's units."""

    u: np.ndarray
    """`(U,)` the control to send now, u[t]."""
    state: State
    """The LSTM state after `x_prev` (pass it to the next step)."""
    prediction: np.ndarray | None
    """`(N_out,)` the network's one-step prediction of x[t]'s outputs from `x_prev` (None without `x_prev`)."""
    u_seq: np.ndarray | None = None
    """`(N, U)` the optimised sequence (STM)."""
    y_seq: np.ndarray | None = None
    """`(N, N_out)` predicted outputs x[t+1 .. t+N] of the sequence (STM)."""
    var_seq: np.ndarray | None = None
    """`(N, N_out)` their predicted variances (STM, mean-variance models)."""
    losses: np.ndarray | None = None
    """`(n_epoch + 1,)` the objective before the first epoch and after each (STM)."""
    epochs: int = 0
    """Epochs computed (STM); an epoch without improvement ends the optimisation, as repeating it would."""
    start: int = 0
    """Which start won (STM): 0 the warm start, i the i-th of `control.restarts` random ones."""


@dataclass(frozen=True)
class _Units:
    """Normalisation of x and of the outputs: the compiled step takes and returns the data's units."""

    mean: tuple[float, ...]
    std: tuple[float, ...]
    out_idx: tuple[int, ...]

    def x(self, x: jax.Array) -> jax.Array:
        d = x.shape[-1]
        return (x - np.asarray(self.mean[:d], np.float32)) / np.asarray(self.std[:d], np.float32)

    def u(self, z: jax.Array) -> jax.Array:
        d = z.shape[-1]
        return z * np.asarray(self.std[-d:], np.float32) + np.asarray(self.mean[-d:], np.float32)

    def u_inverse(self, u: np.ndarray) -> np.ndarray:
        d = u.shape[-1]
        return (u - np.asarray(self.mean[-d:], np.float32)) / np.asarray(self.std[-d:], np.float32)

    def out(self, z: jax.Array, power: int = 1) -> jax.Array:
        """Outputs (`power` 1) or their variances (`power` 2) in the data's units."""
        std = np.asarray(self.std, np.float32)[list(self.out_idx)]
        if power == 2:
            return z * std**2
        return z * std + np.asarray(self.mean, np.float32)[list(self.out_idx)]


class Controller:
    """Chooses u[t] at every step: CTM by forward propagation, STM by gradient descent on the horizon's controls.

    `objective`: a Python objective (`objective(rollout, refs) -> scalar`, see `dpmpb.objectives`) replacing the
    configured terms. The LSTM state and `p` come from the caller (the run time keeps them, the online updater
    moves `p`); the controller keeps only the warm start, the last sent control and the step counter. Every step is
    one call of one compiled function; nothing recompiles between steps.
    """

    def __init__(self, model: Model, control_config: ControlConfig | None = None, objective: Objective | None = None):
        self.model = model
        self.config = control_config or model.config.control
        self.structure = model.structure
        layout = model.layout
        norm = model.normalizer
        lo, hi = [], []
        for sig in model.config.controls:
            a, b = sig.bounds()
            lo += a
            hi += b
        self._units = _Units(tuple(norm.mean.tolist()), tuple(norm.std.tolist()), layout.out_idx)
        u_mean, u_std = norm.mean[layout.s_dim :], norm.std[layout.s_dim :]
        self._lo = ((np.asarray(lo) - u_mean) / u_std).astype(np.float32)
        self._hi = ((np.asarray(hi) - u_mean) / u_std).astype(np.float32)
        self._params = model.params
        # Constant arguments live on the device: a transfer per argument and call is a measurable part of a step.
        self._zero_state = jax.device_put(network.zero_state(layout))
        self._no_row = jax.device_put(np.zeros(layout.x_dim, np.float32))
        if self.structure == "STM":
            if objective is None:
                objective = objective_from_terms(
                    self.config.objective,
                    model.config,
                    model.outputs,
                    norm,
                    self.config.horizon,
                    autoencoders=model.autoencoders,
                )
            spec = MpcSpec(
                layout=layout,
                horizon=self.config.horizon,
                n_batch=self.config.n_batch,
                n_epoch=self.config.n_epoch,
                gamma_max=self.config.gamma_max,
                normalize_grad=self.config.normalize_grad,
                lo=tuple(self._lo.tolist()),
                hi=tuple(self._hi.tolist()),
                native=dpmpb.native.available(),
                restarts=self.config.restarts,
                restart_seed=self.config.restart_seed,
            )
            self._fp = prepare(model.params, layout, native=spec.native)
            self._call = functools.partial(_stm_call, spec, objective, self._units)
        else:
            self._call = functools.partial(_ctm_call, layout, self._units)
        self.objective = objective
        self._default_refs = {}
        if isinstance(objective, TermsObjective):
            complete = set(objective.ref_dims) <= set(objective.defaults)
            self._default_refs = jax.device_put(objective.refs()) if complete else None
        self.reset()

    def reset(self, u: np.ndarray | None = None) -> None:
        """Forget the warm start and restart the step count; hold `u` (data units; default the data's mean)."""
        z = np.zeros_like(self._lo) if u is None else np.asarray(self._units.u_inverse(np.asarray(u, np.float32)))
        self._u_prev = np.clip(z, self._lo, self._hi).astype(np.float32)
        self._u_seq = np.tile(self._u_prev, (self.config.horizon, 1))
        self._t = 0

    def refs(self, refs: Any = None) -> Refs:
        """The references of one step: for configured terms, `refs` over the configuration's (data units)."""
        if refs is None and self._default_refs is not None:
            return self._default_refs
        if isinstance(self.objective, TermsObjective):
            return self.objective.refs(refs)
        return refs

    def step(
        self,
        state: State | None,
        s_t: np.ndarray,
        p: np.ndarray | None = None,
        refs: Any = None,
        x_prev: np.ndarray | None = None,
    ) -> ControlStep:
        """Choose u[t] (data units).

        `state`: the LSTM state before `x_prev` (None: zero); `s_t` `(S,)` the observed state; `p` `(P,)` the PB
        (default `model.p`); `refs`: references of target terms without a configured one, `{signal: value, (dim,)
        or (N, dim)}` in data units (or the Python objective's pytree); `x_prev` `(S + U,)` the last observed row
        `(s[t-1], u[t-1])`, which advances the state. STM: the state after `x_prev` starts the expansion from `s_t`.
        CTM: u[t] is the output on `x_prev`; without `x_prev` the held control is sent.
        """
        state = self._zero_state if state is None else state
        p = np.asarray(self.model.p if p is None else p, np.float32)
        has_prev = x_prev is not None
        x = self._no_row if x_prev is None else np.asarray(x_prev, np.float32)
        if self.structure == "CTM":
            if not has_prev:
                return ControlStep(u=np.asarray(self._units.u(self._u_prev)), state=state, prediction=None)
            host, self._u_prev, state = self._call(self._params, state, x, p, self._lo, self._hi)
            host = _to_host(host)
            return ControlStep(u=host["u"], state=state, prediction=host["prediction"])
        host, self._u_seq, self._u_prev, state = self._call(
            self._params,
            self._fp,
            state,
            x,
            np.bool_(has_prev),
            np.asarray(s_t, np.float32),
            p,
            self._u_seq,
            self._u_prev,
            self.refs(refs),
            np.int32(self._t),
        )
        host = _to_host(host)
        self._t += 1
        return ControlStep(
            u=host["u_seq"][0],
            state=state,
            prediction=host["prediction"] if has_prev else None,
            u_seq=host["u_seq"],
            y_seq=host["y_seq"],
            var_seq=host.get("var_seq"),
            losses=host["losses"],
            epochs=int(host["epochs"]),
            start=int(host["start"]),
        )


def _to_host(tree: Any) -> Any:
    """`tree`'s arrays as NumPy arrays: what `jax.device_get` gives, without its per-call cost (about 0.1 ms a step)."""
    return jax.tree_util.tree_map(np.asarray, tree)


def _advance(params: Params, layout: Layout, state: State, x: jax.Array, p: jax.Array, has_prev: jax.Array):
    """(one-step output on `x`, the state after it) where `has_prev`, else (zeros, `state`) without computing."""

    def go(state):
        (y, _), new = network.step(params, layout, x, p, state)
        return y, new

    def hold(state):
        return jnp.zeros(layout.n_out), state

    return jax.lax.cond(has_prev, go, hold, state)


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _stm_call(spec, objective, units, params, fp, state, x_prev, has_prev, s_t, p, u_seq, u_prev, refs, t):
    lay = spec.layout
    y_prev, state = _advance(params, lay, state, units.x(x_prev), p, has_prev)
    plan_from = functools.partial(stm_plan, fp, spec, objective, state, units.x(s_t), p)
    if spec.restarts:
        # Every start optimised, the lowest final loss kept; the warm start (index 0) wins ties.
        starts = jnp.concatenate([shift(u_seq)[None], restart_plans(spec, t)])
        plans = jax.lax.map(lambda u0: plan_from(u0, u_prev, refs, t), starts)
        start = jnp.argmin(plans.losses[:, -1]).astype(jnp.int32)
        plan = jax.tree_util.tree_map(lambda a: a[start], plans)
    else:
        plan, start = plan_from(shift(u_seq), u_prev, refs, t), jnp.int32(0)
    host = {
        "u_seq": units.u(plan.u_seq),
        "y_seq": units.out(plan.y),
        "losses": plan.losses,
        "epochs": plan.epochs,
        "start": start,
        "prediction": units.out(y_prev),
    }
    if plan.var is not None:
        host["var_seq"] = units.out(plan.var, power=2)
    return host, plan.u_seq, plan.u_seq[0], state


@functools.partial(jax.jit, static_argnums=(0, 1))
def _ctm_call(layout, units, params, state, x_prev, p, lo, hi):
    u, y, state = ctm_action(params, layout, state, units.x(x_prev), p, lo, hi)
    return {"u": units.u(u), "prediction": units.out(y)}, u, state
