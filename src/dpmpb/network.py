"""The DPMPB network `y[t+1] = h(x[t], p; W)` and its expansion, as pure JAX functions over a parameter pytree.

Layers `[N_in, e1, e2, e3, l1, l2, d1, d2, d3, N_out]`: three tanh FC layers, two LSTMs, three tanh FC layers and a
linear output. `N_in = S + U + P`. The output is the kept signals' dimensions of `x[t+1]` (all of `s` for STM, `s` and
`u` for CTM, or what structure selection kept), or a mean and a variance for each of them (mean-variance variant).

Expansion convention: a sequence of `n_burn` observed steps warms the LSTM state, then the expansion steps feed the
predicted state back as the next input while `u` comes from the given sequence (data in training, candidates in
control). With `feed_controls`, predicted controls are fed back too (a CTM rolling out its own policy). Everything is
in normalised units. `expand` is the one implementation that the trainer, PB fitting and the Online PB Updater (through
`losses.window_loss`, and the updater's own rollout), the simulator and the anomaly detector (`Model.simulate`,
`Model.one_step`) run. The STM controller follows the same convention (`n_burn = 0` from the observed state) with its
own forward and backward passes, arranged for a batch of candidates (`control._forward`, `control._backward`, and on a
CPU the native kernels); `tests/test_control.py` checks them against `jax.grad` through `expand`.

Parameters are a plain dict, so they map one-to-one onto safetensors names (`enc/0/w`, `lstm1/b`, ...)::

    {"enc": [{"w": (N_in, e1), "b": (e1,)}, ...], "lstm1": {"w": (e3 + l1, 4 l1), "b": (4 l1,)}, "lstm2": ...,
     "dec": [...], "out": {"w": (d3, N_out or 2 N_out), "b": ...}}
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Params = dict[str, Any]
State = tuple[jax.Array, jax.Array, jax.Array, jax.Array]
"""LSTM state `(h1, c1, h2, c2)`, each `(l1,)` or `(l2,)` (with leading batch axes where vmapped)."""


@dataclass(frozen=True)
class Layout:
    """Static shape information of a network: what goes in and what comes out."""

    s_dim: int
    u_dim: int
    pb_dim: int
    units: tuple[int, ...]
    out_idx: tuple[int, ...]
    """Indices into `x = (s, u)` of the output dimensions, ascending."""
    mean_variance: bool = False
    var_min: float = 1e-4

    @property
    def x_dim(self) -> int:
        """Dimension of x = (s, u)."""
        return self.s_dim + self.u_dim

    @property
    def n_out(self) -> int:
        """Number of predicted dimensions (means)."""
        return len(self.out_idx)

    def feedback(self, feed_controls: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(positions in the output, indices into x) of the predictions fed back during expansion."""
        pos = [i for i, j in enumerate(self.out_idx) if j < self.s_dim or feed_controls]
        return np.asarray(pos, dtype=np.int32), np.asarray([self.out_idx[i] for i in pos], dtype=np.int32)


def _dense_init(key: jax.Array, n_in: int, n_out: int) -> dict[str, jax.Array]:
    # LeCun-uniform keeps tanh activations in their linear range at the start, like Chainer's default.
    limit = np.sqrt(3.0 / n_in)
    return {"w": jax.random.uniform(key, (n_in, n_out), jnp.float32, -limit, limit), "b": jnp.zeros(n_out)}


def _lstm_init(key: jax.Array, n_in: int, n_hidden: int) -> dict[str, jax.Array]:
    p = _dense_init(key, n_in + n_hidden, 4 * n_hidden)
    # Forget-gate bias 1: remember by default at the start of training.
    p["b"] = p["b"].at[n_hidden : 2 * n_hidden].set(1.0)
    return p


def init_params(key: jax.Array, layout: Layout) -> Params:
    """Random initial weights for `layout`."""
    e1, e2, e3, l1, l2, d1, d2, d3 = layout.units
    keys = jax.random.split(key, 9)
    n_in = layout.x_dim + layout.pb_dim
    n_out = layout.n_out * (2 if layout.mean_variance else 1)
    return {
        "enc": [_dense_init(keys[0], n_in, e1), _dense_init(keys[1], e1, e2), _dense_init(keys[2], e2, e3)],
        "lstm1": _lstm_init(keys[3], e3, l1),
        "lstm2": _lstm_init(keys[4], l1, l2),
        "dec": [_dense_init(keys[5], l2, d1), _dense_init(keys[6], d1, d2), _dense_init(keys[7], d2, d3)],
        "out": _dense_init(keys[8], d3, n_out),
    }


def zero_state(layout: Layout, batch: tuple[int, ...] = ()) -> State:
    """All-zero LSTM state."""
    l1, l2 = layout.units[3], layout.units[4]
    z1, z2 = jnp.zeros((*batch, l1)), jnp.zeros((*batch, l2))
    return (z1, z1, z2, z2)


def _lstm(p: dict[str, jax.Array], x: jax.Array, h: jax.Array, c: jax.Array) -> tuple[jax.Array, jax.Array]:
    gates = jnp.concatenate([x, h], -1) @ p["w"] + p["b"]
    i, f, g, o = jnp.split(gates, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    return jax.nn.sigmoid(o) * jnp.tanh(c), c


def _dropout(x: jax.Array, key: jax.Array | None, rate: float) -> jax.Array:
    if key is None or rate == 0.0:
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), 0.0)


def step(
    params: Params,
    layout: Layout,
    x: jax.Array,
    p: jax.Array,
    state: State,
    dropout_key: jax.Array | None = None,
    dropout: float = 0.0,
) -> tuple[tuple[jax.Array, jax.Array | None], State]:
    """One step of h: `x` `(S + U,)`, `p` `(P,)` -> ((mean `(N_out,)`, variance or None), new state)."""
    keys = [None] * 6 if dropout_key is None else list(jax.random.split(dropout_key, 6))
    a = jnp.concatenate([x, p], -1)
    for i, layer in enumerate(params["enc"]):
        a = _dropout(jnp.tanh(a @ layer["w"] + layer["b"]), keys[i], dropout)
    h1, c1, h2, c2 = state
    h1, c1 = _lstm(params["lstm1"], a, h1, c1)
    h2, c2 = _lstm(params["lstm2"], h1, h2, c2)
    a = h2
    for i, layer in enumerate(params["dec"]):
        a = _dropout(jnp.tanh(a @ layer["w"] + layer["b"]), keys[3 + i], dropout)
    y = a @ params["out"]["w"] + params["out"]["b"]
    if layout.mean_variance:
        mean, raw = jnp.split(y, 2, axis=-1)
        return (mean, jax.nn.softplus(raw) + layout.var_min), (h1, c1, h2, c2)
    return (y, None), (h1, c1, h2, c2)


def expand(
    params: Params,
    layout: Layout,
    xs: jax.Array,
    p: jax.Array,
    n_burn: int = 0,
    state: State | None = None,
    feed_controls: bool = False,
    dropout_key: jax.Array | None = None,
    dropout: float = 0.0,
) -> tuple[tuple[jax.Array, jax.Array | None], State]:
    """Run h over a sequence with the expansion convention.

    `xs` `(T, S + U)`: inputs; steps `t <= n_burn` take `xs[t]` as it is (observed), later steps take `xs[t]` with the
    fed-back dimensions replaced by the prediction of the step before. Returns ((means `(T, N_out)`, variances or
    None), final state); row `t` predicts `x[t + 1]`'s output dimensions.
    """
    if state is None:
        state = zero_state(layout)
    pos, idx = layout.feedback(feed_controls)
    steps = jnp.arange(xs.shape[0])

    def body(carry, inp):
        st, prev = carry
        x, t = inp
        fed = x.at[idx].set(prev[pos]) if len(idx) else x
        x = jnp.where(t > n_burn, fed, x)
        key = None if dropout_key is None else jax.random.fold_in(dropout_key, t)
        (mean, var), st = step(params, layout, x, p, st, key, dropout)
        return (st, mean), (mean, var)

    prev0 = jnp.zeros(layout.n_out, xs.dtype)
    (state, _), (means, variances) = jax.lax.scan(body, (state, prev0), (xs, steps))
    return (means, variances), state


def burn_in(params: Params, layout: Layout, xs: jax.Array, p: jax.Array, state: State | None = None) -> State:
    """LSTM state after feeding the observed `xs` `(T, S + U)` (T may be 0)."""
    if state is None:
        state = zero_state(layout)
    if xs.shape[0] == 0:
        return state

    def body(st, x):
        _, st = step(params, layout, x, p, st)
        return st, None

    state, _ = jax.lax.scan(body, state, xs)
    return state
