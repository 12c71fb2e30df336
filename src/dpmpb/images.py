"""Image signals end to end (SPEC section 11): the autoencoders before the network, and frames wherever they enter.

- `prepare` (the Network Trainer's first step when the config has an image signal): for every image signal an
  autoencoder trained on the training episodes' frames and validated on the validation episodes' (reconstruction
  MSE against predicting the mean training frame), or reused from another model file (`autoencoder.reuse`); then
  the dataset with its latent columns filled in. The training frames are held once, as uint8; everything else is
  read from disk one chunk at a time.
- `sensed_state`: a robot's observation (numeric states and frames) -> `s` `(S,)`, each frame encoded by one
  compiled call.
- `image_reference`: a goal picture (an objective's `ref_image`) -> the latent reference of its target term.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from dpmpb.autoencoder import MAX_VAL_SAMPLE, AELayout, Autoencoder, fit
from dpmpb.config import Config, Signal
from dpmpb.data import Dataset, Episode, encode_frames
from dpmpb.errors import ConfigError, DpmpbError, RobotError
from dpmpb.frames import CHUNK, fit_frame
from dpmpb.modelfile import load_model
from dpmpb.progress import Reporter

PREVIEW = 8
"""Frames shown in the `ae.png` grid."""


# -- before the network ---------------------------------------------------------------------------------------------
def prepare(
    dataset: Dataset, config: Config, train_idx: Sequence[int], val_idx: Sequence[int], reporter: Reporter
) -> tuple[dict[str, Autoencoder], Dataset]:
    """(image signal -> its autoencoder, `dataset` with the latents filled in); `({}, dataset)` without images.

    `train_idx` / `val_idx`: the trainer's split by episode, so that the autoencoder is validated on the episodes the
    network is validated on.
    """
    if not config.images:
        return {}, dataset
    for e in dataset.episodes:
        missing = [s.name for s in config.images if s.name not in e.frames]
        if missing:
            raise DpmpbError(
                f"episode {e.name} has no frames of image signal(s) {', '.join(missing)}; read episodes with "
                "load_episode / load_dataset, which find them on disk"
            )
    train_eps = [dataset.episodes[i] for i in train_idx]
    val_eps = [dataset.episodes[i] for i in val_idx]
    reused = _reused(config, reporter)
    autoencoders = {}
    for sig in config.images:
        _say_resized(dataset.episodes, sig, reporter)
        if sig.name in reused:
            ae = reused[sig.name]
            if val_eps:  # its figures on this dataset's validation episodes (else they stay its source's)
                val, mean = _evaluate(ae, sig, val_eps, _mean_frame(train_eps, sig))
                ae.report = {
                    **ae.report,
                    "val_mse": val,
                    "mean_frame_mse": mean,
                    "val_frames": _count(val_eps, sig),
                    "validation": f"{len(val_eps)} validation episodes",
                }
                ae.sample = _sample(val_eps, sig, PREVIEW)
        else:
            ae = _train(sig, train_eps, val_eps, config, reporter)
        _say_quality(sig, ae, reporter)
        autoencoders[sig.name] = ae
    encoded = Dataset([encode_frames(e, config, autoencoders) for e in dataset.episodes])
    return autoencoders, encoded


def _count(episodes: Sequence[Episode], sig: Signal) -> int:
    return sum(e.frames[sig.name].count for e in episodes)


def _say_resized(episodes: Sequence[Episode], sig: Signal, reporter: Reporter) -> None:
    sizes = sorted({e.frames[sig.name].stored for e in episodes if e.frames[sig.name].resized})
    if sizes:
        n = sum(e.frames[sig.name].resized for e in episodes)
        shown = ", ".join(f"{h} x {w}" for h, w in sizes[:3])
        reporter.info(
            f"image signal {sig.name!r}: the frames of {n} episode(s) are {shown} pixels, resized to "
            f"{sig.size[0]} x {sig.size[1]} (the signal's size) as they are read"
        )


def _gather(episodes: Sequence[Episode], sig: Signal) -> np.ndarray:
    """Every frame of `episodes` in one uint8 array `(N, H, W, C)`, filled chunk by chunk (the one copy)."""
    out = np.empty((_count(episodes, sig), *sig.frame_shape), np.uint8)
    i = 0
    for e in episodes:
        for chunk in e.frames[sig.name].chunks():
            out[i : i + len(chunk)] = chunk
            i += len(chunk)
    return out


def _sample(episodes: Sequence[Episode], sig: Signal, n: int) -> np.ndarray:
    """Up to `n` frames evenly spaced over `episodes`, read chunk by chunk."""
    total = _count(episodes, sig)
    want = np.unique(np.linspace(0, total - 1, min(n, total)).round().astype(int)) if total else np.zeros(0, int)
    picked, start = [], 0
    for e in episodes:
        frames = e.frames[sig.name]
        mine = want[(want >= start) & (want < start + frames.count)] - start
        if len(mine):
            picked.append(frames.take(mine))
        start += frames.count
    return np.concatenate(picked) if picked else np.zeros((0, *sig.frame_shape), np.uint8)


def _mean_frame(episodes: Sequence[Episode], sig: Signal) -> np.ndarray:
    """The mean frame `(H, W, C)` in [0, 1] units."""
    total = np.zeros(sig.frame_shape)
    for e in episodes:
        for chunk in e.frames[sig.name].chunks():
            total += chunk.sum(0, dtype=np.float64)
    return total / max(1, _count(episodes, sig)) / 255.0


def _evaluate(ae: Autoencoder, sig: Signal, episodes: Sequence[Episode], mean: np.ndarray) -> tuple[float, float]:
    """(reconstruction MSE, MSE of predicting `mean`) over every frame of `episodes`, in [0, 1] units."""
    errors, baseline = [], []
    for e in episodes:
        for chunk in e.frames[sig.name].chunks():
            errors.append(ae.errors(chunk))
            baseline.append(((chunk / 255.0 - mean) ** 2).mean(axis=(1, 2, 3)))
    return float(np.concatenate(errors).mean()), float(np.concatenate(baseline).mean())


def _train(
    sig: Signal, train_eps: Sequence[Episode], val_eps: Sequence[Episode], config: Config, reporter: Reporter
) -> Autoencoder:
    seed = config.train.seed
    layout = AELayout.of(sig, config.autoencoder)
    frames = _gather(train_eps, sig)
    rng = np.random.default_rng(seed)
    if val_eps:
        rows, held = np.arange(len(frames)), None
        val = _sample(val_eps, sig, MAX_VAL_SAMPLE)
        source = f"{len(val_eps)} validation episodes"
    else:  # no validation episodes: hold out a tenth of the frames (of the same episodes: an optimistic figure)
        perm = rng.permutation(len(frames))
        held, rows = np.sort(perm[: max(1, len(frames) // 10)]), np.sort(perm[max(1, len(frames) // 10) :])
        val = frames[held[:MAX_VAL_SAMPLE]]
        source = "held-out frames of the training episodes (no validation episodes: optimistic)"
    if not len(rows):
        raise DpmpbError(f"image signal {sig.name!r}: too few frames ({len(frames)}) to train its autoencoder")
    reporter.info(
        f"autoencoder of {sig.name!r}: {len(rows)} training frames of {sig.size[0]} x {sig.size[1]} x "
        f"{sig.channels}, latent {sig.latent}, convolution widths {list(layout.widths)}"
    )
    ae, history = fit(frames, layout, config.autoencoder, seed, reporter, f"autoencoder ({sig.name})", val, rows)
    mean = np.zeros(sig.frame_shape)
    for start in range(0, len(rows), CHUNK):
        mean += frames[rows[start : start + CHUNK]].sum(0, dtype=np.float64)
    mean /= len(rows) * 255.0
    if held is None:
        del frames
        val_mse, mean_mse = _evaluate(ae, sig, val_eps, mean)
        n_val = _count(val_eps, sig)
    else:
        val_frames = frames[held]
        val_mse = float(ae.errors(val_frames).mean())
        mean_mse = float(((val_frames / 255.0 - mean) ** 2).mean())
        n_val = len(held)
    ae.report = {
        "val_mse": val_mse,
        "mean_frame_mse": mean_mse,
        "train_mse": history[-1]["loss"],
        "frames": len(rows),
        "val_frames": n_val,
        "validation": source,
        "epochs": len(history),
        "history": history,
    }
    ae.sample = val[np.linspace(0, len(val) - 1, min(PREVIEW, len(val))).round().astype(int)] if len(val) else None
    return ae


def _say_quality(sig: Signal, ae: Autoencoder, reporter: Reporter) -> None:
    r = ae.report
    if "val_mse" not in r:
        return
    ratio = r["val_mse"] / max(r["mean_frame_mse"], 1e-12)
    reporter.info(
        f"autoencoder of {sig.name!r}: validation reconstruction MSE {r['val_mse']:.5f} against "
        f"{r['mean_frame_mse']:.5f} for predicting the mean frame ({100 * ratio:.1f}%), {r['val_frames']} frames"
    )
    if ratio > 0.5:
        reporter.warn(
            f"the autoencoder of {sig.name!r} reconstructs its validation frames hardly better than their mean frame "
            f"({100 * ratio:.0f}% of its error): raise autoencoder.epochs, give more episodes, or a larger latent"
        )


def _reused(config: Config, reporter: Reporter) -> dict[str, Autoencoder]:
    """The autoencoders of the model file `autoencoder.reuse`, checked against the config's image signals."""
    path = config.autoencoder.reuse
    if path is None:
        return {}
    source = load_model(path)
    if not source.autoencoders:
        raise ConfigError(f"autoencoder.reuse: {path} holds no autoencoder (its model has no image signal)")
    out = {}
    for sig in config.images:
        ae = source.autoencoders.get(sig.name)
        if ae is None and len(source.autoencoders) == 1 and len(config.images) == 1:
            ae = next(iter(source.autoencoders.values()))
        if ae is None:
            raise ConfigError(
                f"autoencoder.reuse: {path} has no autoencoder for image signal {sig.name!r} (it has "
                f"{', '.join(source.autoencoders)})"
            )
        why = ae.layout.mismatch(sig)
        if why:
            raise ConfigError(f"autoencoder.reuse: the autoencoder in {path} cannot encode {sig.name!r}: {why}")
        out[sig.name] = Autoencoder(ae.layout, ae.params, {**ae.report, "reused_from": str(path)})
        reporter.info(f"image signal {sig.name!r}: reusing the autoencoder of {path}")
    return out


# -- where frames enter at run time -----------------------------------------------------------------------------
def sensed_state(
    config: Config, numeric: np.ndarray, frames: Mapping[str, np.ndarray], autoencoders: Mapping[str, Autoencoder]
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(`s` `(S,)`, image signal -> its frame `(H, W, C)`) from a robot's numeric states and camera frames.

    `numeric` `(S_numeric,)`: `Config.numeric_states`; `frames`: camera key -> frame. Each image signal's frame (under
    its `camera`) is resized to the signal's size and encoded by its autoencoder; without one (recording, no model
    yet) its latent is NaN. Raises `RobotError` for a missing or malformed frame.
    """
    sl = config.slices()
    s = np.full(config.s_dim, np.nan)
    numeric = np.asarray(numeric, np.float64).ravel()
    cols = [i for sig in config.numeric_states for i in range(sl[sig.name].start, sl[sig.name].stop)]
    if numeric.shape != (len(cols),):
        raise RobotError(
            f"the observation's numeric states have shape {numeric.shape}; the config's need ({len(cols)},): "
            + ", ".join(c for sig in config.numeric_states for c in sig.column_names)
        )
    s[cols] = numeric
    fitted = {}
    for sig in config.images:
        fitted[sig.name] = frame = camera_frame(frames, sig)
        if sig.name in autoencoders:
            s[sl[sig.name]] = autoencoders[sig.name].encode(frame[None])[0]
    return s, fitted


def camera_frame(frames: Mapping[str, np.ndarray], sig: Signal) -> np.ndarray:
    """The frame of image signal `sig` from a camera key -> frame mapping, at the signal's size and channels."""
    if sig.camera not in frames:
        have = ", ".join(map(repr, frames)) or "none"
        raise RobotError(
            f"the observation has no frame under {sig.camera!r} for image signal {sig.name!r} (frames: {have}); set "
            "the signal's camera: to the observation's key"
        )
    return fit_frame(frames[sig.camera], sig, f"observation[{sig.camera!r}]")


def image_reference(path: str | Path, sig: Signal, autoencoder: Autoencoder, where: str) -> np.ndarray:
    """The latent `(latent,)` of the goal picture at `path` (a PNG or any image PIL reads), for a target term."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{where}: ref_image {str(path)!r} not found (a path relative to the working directory)")
    try:
        with Image.open(path) as img:
            frame = np.asarray(img.convert("RGB" if sig.channels == 3 else "L"), np.uint8)
    except (UnidentifiedImageError, OSError, ValueError) as err:
        raise ConfigError(f"{where}: ref_image {path} is not a readable image ({err})") from None
    try:
        return autoencoder.encode(fit_frame(frame, sig, str(path))[None])[0]
    except RobotError as err:
        raise ConfigError(f"{where}: {err}") from None
