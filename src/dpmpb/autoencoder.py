"""The convolutional autoencoder of an image signal (SPEC section 11): a frame -> its latent z -> the frame again.

Pure JAX functions over a parameter pytree, like the network (`dpmpb.network`)::

    {"enc": [{"w": (3, 3, C_in, w_i), "b": (w_i,)}, ...],    3x3 convolutions, stride 2 (each halves the frame), ReLU
     "to_z": {"w": (h * w * w_L, latent), "b": (latent,)},    dense to the latent, linear
     "from_z": {"w": (latent, h * w * w_L), "b"},             dense back, ReLU
     "dec": [{"w": (w_i, 4 w_{i-1}), "b": (w_{i-1},)}, ...]}  2x2 transposed convolutions, stride 2, mirroring the
                                                               encoder; the last one to C channels, sigmoid

`h x w` is the frame after the encoder's halvings (4 x 4 for 64 x 64 frames and four widths); each decoder level
doubles it and crops to the size the encoder had there, so any frame size comes back exactly. A 2x2 transposed
convolution of stride 2 maps every pixel to its own 2x2 block, so it is written as a matrix product and a
depth-to-space reshape: XLA's transposed convolution is as fast forward, but its gradient was 30 times slower on a
CPU (650 ms against 20 ms for 32 frames of 64 x 64), and the decoder's gradient is most of a training step.
Frames are uint8 `(N, H, W, C)`, seen by the network as floats in [0, 1]; the loss is the mean squared error of the
reconstruction.

`Autoencoder` holds one trained autoencoder: `encode` and `decode` are one compiled call per chunk of frames (chunks
padded to a power of two, so that a handful of shapes is compiled once), `encode_frames` streams an episode's frames
from disk chunk by chunk. `fit` trains one on frames in memory (Adam; minibatches are drawn on the host, so the frames
are held once, as uint8).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpmpb.config import AutoencoderConfig, Signal
from dpmpb.errors import DpmpbError
from dpmpb.frames import CHUNK, Frames
from dpmpb.progress import Reporter

Params = dict[str, Any]
_DN = ("NHWC", "HWIO", "NHWC")
MAX_VAL_SAMPLE = 512
"""Validation frames scored after every epoch (the final figure covers every validation frame)."""


@dataclass(frozen=True)
class AELayout:
    """Static shape information of an autoencoder."""

    size: tuple[int, int]
    """`(H, W)` of the frames."""
    channels: int
    latent: int
    widths: tuple[int, ...]
    """Output channels of the encoder's convolutions."""

    @classmethod
    def of(cls, signal: Signal, config: AutoencoderConfig) -> AELayout:
        """The layout for `signal` with the configured widths."""
        h, w, c = signal.frame_shape
        return cls((h, w), c, int(signal.latent or 0), tuple(config.widths))

    @property
    def levels(self) -> list[tuple[int, int]]:
        """`(h, w)` of the frame before each encoder convolution, and after the last one (`len(widths) + 1`)."""
        out = [self.size]
        for _ in self.widths:
            h, w = out[-1]
            out.append((math.ceil(h / 2), math.ceil(w / 2)))
        return out

    @property
    def flat(self) -> int:
        """Size of the innermost feature map, `h * w * widths[-1]`."""
        h, w = self.levels[-1]
        return h * w * self.widths[-1]

    def mismatch(self, signal: Signal) -> str | None:
        """Why an autoencoder of this layout cannot encode `signal`'s frames, or None when it can."""
        h, w, c = signal.frame_shape
        mine = (*self.size, self.channels, self.latent)
        if mine != (h, w, c, signal.latent):
            return (
                f"it encodes {mine[0]} x {mine[1]} x {mine[2]} frames into {mine[3]} latents, the signal "
                f"{signal.name!r} has size [{h}, {w}], channels {c}, latent {signal.latent}"
            )
        return None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form (the model file's metadata)."""
        return {"size": list(self.size), "channels": self.channels, "latent": self.latent, "widths": list(self.widths)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AELayout:
        """Inverse of `as_dict`."""
        return cls(tuple(d["size"]), int(d["channels"]), int(d["latent"]), tuple(int(w) for w in d["widths"]))


def _uniform(key: jax.Array, shape: tuple[int, ...], fan_in: int) -> jax.Array:
    limit = np.sqrt(6.0 / fan_in)  # He-uniform: keeps ReLU activations' scale from layer to layer
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def init_params(key: jax.Array, layout: AELayout) -> Params:
    """Random initial weights for `layout`."""
    widths = layout.widths
    keys = iter(jax.random.split(key, 2 * len(widths) + 2))
    enc, c_in = [], layout.channels
    for w in widths:
        enc.append({"w": _uniform(next(keys), (3, 3, c_in, w), 9 * c_in), "b": jnp.zeros(w)})
        c_in = w
    outs = [*reversed(widths[:-1]), layout.channels]
    dec, c_in = [], widths[-1]
    for w in outs:
        dec.append({"w": _uniform(next(keys), (c_in, 4 * w), c_in), "b": jnp.zeros(w)})
        c_in = w
    return {
        "enc": enc,
        "to_z": {"w": _uniform(next(keys), (layout.flat, layout.latent), layout.flat), "b": jnp.zeros(layout.latent)},
        "from_z": {"w": _uniform(next(keys), (layout.latent, layout.flat), layout.latent), "b": jnp.zeros(layout.flat)},
        "dec": dec,
    }


def encode(params: Params, layout: AELayout, frames: jax.Array) -> jax.Array:
    """Latents `(N, latent)` of frames `(N, H, W, C)` (uint8, or floats in [0, 1])."""
    a = frames.astype(jnp.float32) / 255.0 if frames.dtype == jnp.uint8 else frames
    a = a - 0.5
    for layer in params["enc"]:
        a = jax.lax.conv_general_dilated(a, layer["w"], (2, 2), "SAME", dimension_numbers=_DN)
        a = jax.nn.relu(a + layer["b"])
    return a.reshape(a.shape[0], -1) @ params["to_z"]["w"] + params["to_z"]["b"]


def decode(params: Params, layout: AELayout, z: jax.Array) -> jax.Array:
    """Frames `(N, H, W, C)`, floats in [0, 1], from latents `(N, latent)`."""
    levels = layout.levels
    h, w = levels[-1]
    a = jax.nn.relu(z @ params["from_z"]["w"] + params["from_z"]["b"]).reshape(z.shape[0], h, w, layout.widths[-1])
    n = len(params["dec"])
    for i, layer in enumerate(params["dec"]):
        a = _depth_to_space(a @ layer["w"]) + layer["b"]
        th, tw = levels[n - 1 - i]
        a = a[:, :th, :tw]  # odd sizes: the encoder rounded up, so the doubled map is one row/column too large
        a = jax.nn.sigmoid(a) if i == n - 1 else jax.nn.relu(a)
    return a


def _depth_to_space(a: jax.Array) -> jax.Array:
    """`(N, h, w, 4 c)` -> `(N, 2 h, 2 w, c)`: channel block `(dy, dx)` of each pixel becomes its 2x2 block."""
    n, h, w, c4 = a.shape
    a = a.reshape(n, h, w, 2, 2, c4 // 4).transpose(0, 1, 3, 2, 4, 5)
    return a.reshape(n, 2 * h, 2 * w, c4 // 4)


def frame_errors(params: Params, layout: AELayout, frames: jax.Array) -> jax.Array:
    """Per-frame reconstruction MSE `(N,)` of uint8 frames `(N, H, W, C)`, in [0, 1] units."""
    target = frames.astype(jnp.float32) / 255.0
    recon = decode(params, layout, encode(params, layout, target))
    return jnp.mean((recon - target) ** 2, axis=(1, 2, 3))


_encode = jax.jit(encode, static_argnames="layout")
_decode = jax.jit(decode, static_argnames="layout")
_frame_errors = jax.jit(frame_errors, static_argnames="layout")


def _bucket(n: int) -> int:
    """Padded chunk length: the next power of two up to `CHUNK`, so few shapes are ever compiled."""
    return min(CHUNK, 1 << max(0, n - 1).bit_length())


def _chunked(fn, arrays: np.ndarray, *args) -> np.ndarray:
    """`fn(chunk, *args)` over `arrays` in padded chunks, concatenated along the first axis."""
    out = []
    for start in range(0, len(arrays), CHUNK):
        chunk = arrays[start : start + CHUNK]
        n = len(chunk)
        pad = _bucket(n) - n
        if pad:
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        out.append(np.asarray(fn(jnp.asarray(chunk), *args))[:n])
    return np.concatenate(out) if out else np.zeros((0,))


@dataclass
class Autoencoder:
    """One trained autoencoder: weights, layout and its training figures."""

    layout: AELayout
    params: Params
    report: dict[str, Any] = field(default_factory=dict)
    """val_mse, mean_frame_mse (predicting the training frames' mean frame), train_mse, frame counts, source."""
    sample: np.ndarray | None = None
    """A few validation frames `(n, H, W, C)` for the `ae.png` grid (not saved in the model file)."""

    def __post_init__(self) -> None:
        self._params = jax.device_put(self.params)  # once: a control step encodes one frame with them

    def encode(self, frames: np.ndarray) -> np.ndarray:
        """Latents `(N, latent)` float32 of uint8 frames `(N, H, W, C)` at the layout's size."""
        frames = np.asarray(frames)
        shape = (*self.layout.size, self.layout.channels)
        if frames.shape[1:] != shape:
            raise DpmpbError(f"frames of shape {frames.shape[1:]} given to an autoencoder of {shape} frames")
        if not len(frames):
            return np.zeros((0, self.layout.latent), np.float32)
        return _chunked(lambda c: _encode(self._params, self.layout, c), frames)

    def decode(self, z: np.ndarray) -> np.ndarray:
        """uint8 frames `(N, H, W, C)` from latents `(N, latent)`."""
        z = np.asarray(z, np.float32)
        if not len(z):
            return np.zeros((0, *self.layout.size, self.layout.channels), np.uint8)
        out = _chunked(lambda c: _decode(self._params, self.layout, c), z)
        return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)

    def errors(self, frames: np.ndarray) -> np.ndarray:
        """Per-frame reconstruction MSE `(N,)` of uint8 frames, in [0, 1] units."""
        return _chunked(lambda c: _frame_errors(self._params, self.layout, c), np.asarray(frames))

    def encode_frames(self, frames: Frames) -> np.ndarray:
        """Latents `(T, latent)` of an episode's frames, read from disk one chunk at a time."""
        parts = [self.encode(chunk) for chunk in frames.chunks()]
        return np.concatenate(parts) if parts else np.zeros((0, self.layout.latent), np.float32)


@dataclass(frozen=True)
class _Fit:
    layout: AELayout
    lr: float

    def optimizer(self) -> optax.GradientTransformation:
        return optax.adam(self.lr)


@functools.partial(jax.jit, static_argnames="spec")
def _train_step(spec: _Fit, params, opt_state, frames):
    """One Adam step on the minibatch `frames` `(B, H, W, C)` uint8; returns the loss before it.

    One compiled call per minibatch: a `lax.scan` over a segment of minibatches was 5 to 8 times slower per frame
    on XLA's CPU backend (4.5 to 8.6 against 0.9 ms, interleaved in one process).
    """
    value, grads = jax.value_and_grad(lambda p: frame_errors(p, spec.layout, frames).mean())(params)
    updates, opt_state = spec.optimizer().update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, value


def fit(
    frames: np.ndarray,
    layout: AELayout,
    config: AutoencoderConfig,
    seed: int,
    reporter: Reporter,
    label: str,
    val: np.ndarray | None = None,
    train_rows: np.ndarray | None = None,
) -> tuple[Autoencoder, list[dict[str, float]]]:
    """Train an autoencoder on uint8 `frames` `(N, H, W, C)` (only the rows `train_rows`, default all).

    Minibatches are gathered on the host from the one copy of the frames and converted to floats on the device.
    `val` `(V, H, W, C)`: frames scored after every epoch. Returns (autoencoder, per-epoch history).
    """
    rows = np.arange(len(frames)) if train_rows is None else np.asarray(train_rows)
    if not len(rows):
        raise DpmpbError(f"{label}: no frames to train on")
    batch = min(config.batch, len(rows))
    steps = max(1, math.ceil(len(rows) / batch))
    rng = np.random.default_rng(seed)
    spec = _Fit(layout, config.lr)
    params = init_params(jax.random.PRNGKey(seed), layout)
    # Start from the frames' mean colour (the last layer's bias, before the sigmoid), not from grey: the first
    # epochs then learn the scene instead of its background brightness.
    colour = frames[rows[:: max(1, len(rows) // 256)]].mean(axis=(0, 1, 2)) / 255.0
    params["dec"][-1]["b"] = jnp.asarray(np.log(np.clip(colour, 0.01, 0.99) / (1 - np.clip(colour, 0.01, 0.99))))
    opt_state = spec.optimizer().init(params)
    history = []
    with reporter.epochs(label, config.epochs) as advance:
        for epoch in range(config.epochs):
            # Every minibatch of one shape (one compiled step): the last one is filled up, as the trainer's is.
            perm = rows[rng.permutation(max(len(rows), steps * batch)) % len(rows)][: steps * batch]
            values = []
            for step in range(steps):
                if len(values) >= 2:  # without a wait every minibatch of the epoch is queued: a second copy of it
                    values[-2].block_until_ready()
                chunk = jnp.asarray(frames[np.sort(perm[step * batch : (step + 1) * batch])])
                params, opt_state, value = _train_step(spec, params, opt_state, chunk)
                values.append(value)
            row = {"epoch": epoch + 1, "loss": float(jnp.stack(values).mean())}
            if val is not None and len(val):
                row["val_loss"] = float(Autoencoder(layout, params).errors(val).mean())
            if not np.isfinite(row["loss"]):
                raise DpmpbError(f"{label}: the reconstruction loss became {row['loss']}; lower autoencoder.lr")
            history.append(row)
            advance(row)
    return Autoencoder(layout, jax.tree.map(np.asarray, params)), history
