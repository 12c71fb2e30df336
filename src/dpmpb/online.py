"""Moving only p: offline PB fitting of a new condition (and, with the buffer, the Online PB Updater).

Both take the trainer's window loss and differentiate it with respect to `p` alone, the weights W frozen.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpmpb.data import Dataset
from dpmpb.losses import batch_loss
from dpmpb.model import Model
from dpmpb.network import Layout
from dpmpb.trainer import gather, pack, window_index

FIT_BATCH = 512


@functools.partial(jax.jit, static_argnames=("layout", "n_burn", "width", "burn_loss"))
def _fit_loop(params, layout, x, index, rows, p0, lr, n_burn, width, burn_loss):
    opt = optax.adam(lr)

    def loss(p, r):
        windows = gather(x, index[r], width)
        return batch_loss(params, layout, windows, jnp.broadcast_to(p, (len(r), p.shape[0])), n_burn, burn_loss)[0]

    def one(carry, r):
        p, opt_state = carry
        value, g = jax.value_and_grad(loss)(p, r)
        updates, opt_state = opt.update(g, opt_state, p)
        return (optax.apply_updates(p, updates), opt_state), value

    (p, _), values = jax.lax.scan(one, (p0, opt.init(p0)), rows)
    return p, values


def fit_pb(
    model: Model,
    dataset: Dataset,
    epochs: int | None = None,
    lr: float = 0.01,
    init: str | np.ndarray | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fit one p to all windows of `dataset`'s episodes with W frozen (Adam, `epochs` steps).

    Returns (p `(P,)`, loss per step). `init`: 'mean', 'zeros', a class name or a vector (default: online.init).
    """
    cfg = model.config
    epochs = epochs or cfg.online.fit_epochs
    width = cfg.train.n_burn + cfg.train.n_step + 1
    x, lengths = pack(dataset, model.normalizer)
    index = window_index(lengths, width, 1)
    rng = np.random.default_rng(seed)
    batch = min(len(index), FIT_BATCH)
    rows = np.stack([rng.permutation(len(index))[:batch] for _ in range(epochs)]).astype(np.int32)
    init = cfg.online.init if init is None else init
    p0 = model.initial_pb(init) if isinstance(init, str) else np.asarray(init)
    layout: Layout = model.layout
    p, values = _fit_loop(
        model.params,
        layout,
        jnp.asarray(x),
        jnp.asarray(index),
        jnp.asarray(rows),
        jnp.asarray(p0, jnp.float32),
        jnp.float32(lr),
        cfg.train.n_burn,
        width,
        cfg.train.burn_loss,
    )
    return np.asarray(p), np.asarray(values)
