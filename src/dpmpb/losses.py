"""The prediction loss of one window, shared by the Network Trainer, the Online PB Updater and PB fitting.

A window is `n_burn + n_step + 1` consecutive rows of normalised `x`. The network is expanded over its first
`n_burn + n_step` rows (burn-in, then feedback of the predicted state) and scored against rows `1 ..` on the output
dimensions: MSE, or the Gaussian negative log-likelihood for mean-variance models. The trainer differentiates it with
respect to `(W, p_k)`, the PB updater with respect to `p` alone.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb.network import Layout, Params, expand

LOG_2PI = float(np.log(2 * np.pi))


def window_errors(
    params: Params,
    layout: Layout,
    window: jax.Array,
    p: jax.Array,
    n_burn: int,
    dropout_key: jax.Array | None = None,
    dropout: float = 0.0,
) -> tuple[jax.Array, jax.Array, jax.Array | None]:
    """Prediction of one window `(W, S + U)`: (errors `(W - 1, N_out)`, targets, variances or None).

    Row `t` of the errors is `prediction - x[t + 1]` on the output dimensions.
    """
    (mean, var), _ = expand(params, layout, window[:-1], p, n_burn, dropout_key=dropout_key, dropout=dropout)
    target = window[1:, np.asarray(layout.out_idx)]
    return mean - target, target, var


def scored_rows(n_rows: int, n_burn: int, burn_loss: bool) -> np.ndarray:
    """Weights `(n_rows,)` of the rows that count: the expansion steps, and the burn-in ones if asked."""
    w = np.zeros(n_rows, np.float32)
    w[0 if burn_loss else n_burn :] = 1.0
    return w / w.sum()


def persistence_mse(windows: np.ndarray, s_dim: int, n_burn: int, burn_loss: bool = False) -> np.ndarray:
    """Per-dimension MSE `(S + U,)` of persistence over windows `(B, W, S + U)`, on the rows `window_loss` scores.

    Persistence predicts that a dimension keeps the latest value the network is given of it at that step: row `t`'s
    prediction of `x[t + 1]` is `u[t]` for a control (the window's `u` is an input at every step) and `s[min(t,
    n_burn)]` for a state (observed during the burn-in; the expansion feeds back predictions, so the last state it
    sees is row `n_burn`'s). It is what the network scores without learning anything about the robot.
    """
    windows = np.asarray(windows, np.float64)
    n = windows.shape[1] - 1
    pred = windows[:, :-1].copy()
    pred[:, :, :s_dim] = windows[:, np.minimum(np.arange(n), n_burn), :s_dim]
    rows = scored_rows(n, n_burn, burn_loss)
    return np.einsum("t,btd->d", rows, (pred - windows[:, 1:]) ** 2) / windows.shape[0]


def window_loss(
    params: Params,
    layout: Layout,
    window: jax.Array,
    p: jax.Array,
    n_burn: int,
    burn_loss: bool = False,
    dropout_key: jax.Array | None = None,
    dropout: float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """(loss, per-output-dimension MSE `(N_out,)`) of one window; the loss is MSE or Gaussian NLL."""
    err, _, var = window_errors(params, layout, window, p, n_burn, dropout_key, dropout)
    rows = jnp.asarray(scored_rows(err.shape[0], n_burn, burn_loss))
    sq = err**2
    mse_dims = rows @ sq
    if var is None:
        return mse_dims.mean(), mse_dims
    nll = 0.5 * (jnp.log(var) + sq / var + LOG_2PI)
    return (rows @ nll).mean(), mse_dims


def batch_loss(
    params: Params,
    layout: Layout,
    windows: jax.Array,
    pbs: jax.Array,
    n_burn: int,
    burn_loss: bool = False,
    dropout_key: jax.Array | None = None,
    dropout: float = 0.0,
    weights: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Mean (loss, per-dimension MSE) over windows `(B, W, S + U)` with PBs `(B, P)`; `weights` `(B,)` mask padding."""
    keys = None if dropout_key is None else jax.random.split(dropout_key, windows.shape[0])

    def one(window, p, key):
        return window_loss(params, layout, window, p, n_burn, burn_loss, key, dropout)

    losses, mse = jax.vmap(one)(windows, pbs, keys)
    if weights is None:
        return losses.mean(), mse.mean(0)
    total = jnp.maximum(weights.sum(), 1e-9)
    return (weights @ losses) / total, (weights @ mse) / total
