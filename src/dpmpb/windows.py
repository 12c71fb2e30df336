"""Training windows over episodes: the padded array they are cut from, where they start, and cutting them.

A window is `n_burn + n_step + 1` consecutive rows of one normalised episode (`losses.py` scores it). The episodes
of a dataset are padded to one length, `(K, T_max, S + U)`, so that compiled code can gather windows by (episode,
start) without recompiling; `window_index` lists the starts, leaving out every window that would have to predict a
row an episode marks disturbed (`data.DISTURBED`). The Network Trainer, PB fitting and the Online PB Updater's
buffer all draw their windows here.
"""

from __future__ import annotations

import jax
import numpy as np

from dpmpb.config import Config
from dpmpb.data import Dataset, Normalizer, check_columns
from dpmpb.errors import DpmpbError


def pack(dataset: Dataset, normalizer: Normalizer) -> tuple[np.ndarray, np.ndarray]:
    """(normalised episodes padded to one length `(K, T_max, S + U)`, lengths `(K,)`)."""
    lengths = np.asarray([len(e) for e in dataset.episodes])
    x = np.zeros((len(lengths), lengths.max(), dataset.episodes[0].x.shape[1]), np.float32)
    for k, e in enumerate(dataset.episodes):
        x[k, : len(e)] = normalizer.encode(e.x)
    return x, lengths


def window_index(
    lengths: np.ndarray,
    width: int,
    stride: int = 1,
    disturbed: list[np.ndarray | None] | None = None,
    n_burn: int = 0,
) -> np.ndarray:
    """`(N, 2)` int32 rows (episode, start) of every window of `width` rows.

    `disturbed`: per episode, the rows a disturbance moved (`Episode.disturbed`, or None). A window that would have to
    predict one of them, rows `n_burn + 1 .. width - 1` of the window (the scored expansion), is left out; one that
    only observes it, in the burn-in, is kept.
    """
    rows = []
    for k, n in enumerate(lengths):
        starts = np.arange(0, int(n) - width + 1, stride)
        flags = None if disturbed is None else disturbed[k]
        if flags is not None and flags.any():
            hit = np.concatenate([[0], np.cumsum(flags[: int(n)], dtype=np.int64)])
            starts = starts[hit[starts + width] == hit[starts + n_burn + 1]]
        rows += [(k, int(s)) for s in starts]
    return np.asarray(rows, np.int32).reshape(-1, 2)


def dataset_windows(
    dataset: Dataset, normalizer: Normalizer, config: Config, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(`pack`'s padded episodes, `window_index` over them) for `config`'s training window, disturbed rows honoured.

    Raises if no window is left, or if the episodes were read with another config (`check_columns`).
    """
    check_columns(dataset, config)
    t = config.train
    width = t.n_burn + t.n_step + 1
    x, lengths = pack(dataset, normalizer)
    flags = [e.disturbed for e in dataset.episodes]
    index = window_index(lengths, width, stride, flags, 0 if t.burn_loss else t.n_burn)
    if not len(index):
        raise DpmpbError(
            f"no window of {width} rows (n_burn + n_step + 1) is free of rows marked disturbed in "
            f"{len(dataset.episodes)} episodes; mark fewer rows, record longer episodes or shorten train.n_step"
        )
    return x, index


def gather(x: jax.Array, index: jax.Array, width: int) -> jax.Array:
    """Windows `(B, width, D)` of `x` `(K, T, D)` at rows (episode, start) of `index` `(B, 2)`."""
    return jax.vmap(lambda k, s: jax.lax.dynamic_slice_in_dim(x[k], s, width, axis=0))(index[:, 0], index[:, 1])
