"""A trained DPMPB: the network weights with everything needed to use them (what the model file holds).

model = dpmpb.load_model("hand.safetensors")
pred = model.simulate(episode.x)            # the paper's Simulator: (T - 1, N_out) in data units
cls, dist = model.recognize(model.p)        # nearest trained p_k's class
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb import network, pbspace
from dpmpb.autoencoder import Autoencoder
from dpmpb.config import Config
from dpmpb.data import Normalizer
from dpmpb.errors import DpmpbError
from dpmpb.network import Layout, Params


def make_layout(config: Config, outputs: list[str]) -> Layout:
    """The network layout of `config` predicting the signals `outputs`."""
    sl = config.slices()
    idx = sorted(i for name in outputs for i in range(sl[name].start, sl[name].stop))
    m = config.model
    return Layout(
        s_dim=config.s_dim,
        u_dim=config.u_dim,
        pb_dim=m.pb_dim,
        units=tuple(m.units),
        out_idx=tuple(idx),
        mean_variance=m.mean_variance,
        var_min=m.var_min,
    )


@functools.partial(jax.jit, static_argnames=("layout", "n_burn", "feed_controls"))
def _expand(params, layout, xs, p, n_burn, feed_controls=False):
    (mean, _), _ = network.expand(params, layout, xs, p, n_burn, feed_controls=feed_controls)
    return mean


@dataclass
class Model:
    """Weights, PB table, normalisation, structure and diagnostics of one trained network."""

    config: Config
    params: Params
    normalizer: Normalizer
    pb: np.ndarray
    """`(K, P)`: row k is episode k's p_k."""
    episodes: list[str]
    episode_classes: list[str]
    p: np.ndarray
    """The current PB `(P,)` (updated online, saved with `adapt --save`)."""
    structure: str
    """`STM` or `CTM`."""
    outputs: list[str]
    """Signals the network predicts, in config order."""
    losses: dict[str, float]
    """Per-signal loss L_n of the structure-selection run (normalised units)."""
    report: dict[str, Any] = field(default_factory=dict)
    """Training figures: final_loss, val_loss, no_change_loss, pb_consistency, validation episodes."""
    anomaly: dict[str, np.ndarray] = field(default_factory=dict)
    """Anomaly-detector statistics (`mu`, `sigma`, `threshold`, per signal), empty until calibrated."""
    autoencoders: dict[str, Autoencoder] = field(default_factory=dict)
    """Image signal -> the autoencoder that turns its frames into its latent (SPEC section 11); empty without one.
    Pass it to `load_episode(..., encoders=model.autoencoders)`."""

    @property
    def layout(self) -> Layout:
        """The network's static shape information."""
        return make_layout(self.config, self.outputs)

    @property
    def classes(self) -> list[str]:
        """Class names of the PB table, in order of first appearance."""
        return list(dict.fromkeys(self.episode_classes))

    def centroids(self) -> tuple[list[str], np.ndarray]:
        """(class names, centroids `(C, P)`) of the PB table."""
        return pbspace.centroids(self.pb, self.episode_classes)

    def class_pb(self, name: str) -> np.ndarray:
        """Centroid of class `name`'s p_k."""
        classes, cents = self.centroids()
        if name not in classes:
            raise DpmpbError(f"unknown class {name!r}; the model's classes are {', '.join(classes)}")
        return cents[classes.index(name)]

    def initial_pb(self, init: str) -> np.ndarray:
        """`mean` of the p_k, `zeros`, or a class centroid."""
        if init == "mean":
            return self.pb.mean(0)
        if init == "zeros":
            return np.zeros(self.pb.shape[1], np.float32)
        return self.class_pb(init)

    def recognize(self, p: np.ndarray) -> tuple[str, float]:
        """Nearest trained class of `p` (by class centroid) and the distance."""
        return pbspace.nearest(np.asarray(p), *self.centroids())

    def output_slices(self) -> dict[str, slice]:
        """Output signal -> its slice of the network output."""
        out, i = {}, 0
        for s in self.config.ordered:
            if s.name in self.outputs:
                out[s.name] = slice(i, i + s.dim)
                i += s.dim
        return out

    def output_index(self) -> np.ndarray:
        """Indices into x of the output dimensions."""
        return np.asarray(self.layout.out_idx)

    def _decode_out(self, z: np.ndarray) -> np.ndarray:
        idx = self.output_index()
        return z * self.normalizer.std[idx] + self.normalizer.mean[idx]

    def _pb_or_current(self, p: np.ndarray | None) -> jax.Array:
        return jnp.asarray(self.p if p is None else p, jnp.float32)

    def simulate(self, x: np.ndarray, p: np.ndarray | None = None, n_burn: int | None = None) -> np.ndarray:
        """The Simulator: predictions of rows `1 .. T-1` of `x` `(T, S + U)`, `(T - 1, N_out)`, in data units.

        The first `n_burn` steps (default: the training convention) are observed, then the model rolls forward with
        the data's `u`.
        """
        n_burn = self.config.train.n_burn if n_burn is None else n_burn
        z = jnp.asarray(self.normalizer.encode(np.asarray(x, np.float64)))
        mean = _expand(self.params, self.layout, z[:-1], self._pb_or_current(p), min(n_burn, len(x) - 1))
        return self._decode_out(np.asarray(mean))

    def one_step(self, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """Teacher-forced one-step predictions of rows `1 .. T-1` from the observed `x` `(T, S + U)`."""
        z = jnp.asarray(self.normalizer.encode(np.asarray(x, np.float64)))
        mean = _expand(self.params, self.layout, z[:-1], self._pb_or_current(p), len(x))
        return self._decode_out(np.asarray(mean))
