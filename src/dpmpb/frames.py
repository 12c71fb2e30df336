"""Camera frames of image signals on disk (SPEC section 11): found, checked, read in chunks, resized, written.

An episode carries the frames of an image signal `z` in one of two layouts, beside its numeric columns:

- `DATA/<class>/<episode>.npz`: an array `z` of shape `(T, H, W, C)` uint8 (`(T, H, W)` for one channel) next to
  one 1-D array per numeric column;
- `DATA/<class>/<episode>.{csv,parquet}` plus a folder `DATA/<class>/<episode>.z/` of PNG files `000000.png`,
  `000001.png`, ..., one per row.

`open_frames` checks what can be checked without decoding every pixel: the frame count against the rows, the array's
shape and type, each PNG's header (size and channel count). A frame that fails to decode later is refused naming its
file. Nothing is held in memory: `Frames.chunks(n)` reads `n` frames at a time, resized to the signal's `size`, so a
dataset of any number of frames is encoded in the memory of one chunk. `data.py`, the one place that reads episodes,
calls these functions; so does the run time for the frames of a live observation (`fit_frame`).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from dpmpb.config import Signal
from dpmpb.errors import DataError, RobotError
from dpmpb.fileio import atomic_path

CHUNK = 256
"""Frames read (and encoded) at a time."""

_MODES = {3: ("RGB", {"RGB", "P"}), 1: ("L", {"L", "1", "P"})}
"""Channels -> (the PIL mode frames are converted to, the modes that convert without losing what a camera saw)."""
_BANDS = {"RGBA": 4, "LA": 2, "CMYK": 4, "YCbCr": 3, "I;16": 1, "I": 1, "F": 1}


def png_name(i: int) -> str:
    """File name of frame `i` in a PNG folder: `000017.png`."""
    return f"{i:06d}.png"


def frame_folder(episode: Path, signal: str) -> Path:
    """The PNG folder of `signal` beside a `.csv` / `.parquet` episode: `<episode>.<signal>/`."""
    return episode.with_name(f"{episode.stem}.{signal}")


@dataclass(frozen=True)
class Frames:
    """The frames of one image signal in one episode, read on demand: `(T, H, W, C)` uint8 at the signal's size."""

    path: Path
    """The `.npz` file, or the PNG folder."""
    signal: str
    count: int
    """T: the number of frames (one per row)."""
    stored: tuple[int, int]
    """`(height, width)` of the frames on disk."""
    shape: tuple[int, int, int]
    """`(H, W, C)` of the frames `chunks` yields: the signal's size and channels."""

    @property
    def resized(self) -> bool:
        """True when the frames on disk have another size than the signal's and are resized as they are read."""
        return self.stored != self.shape[:2]

    def chunks(self, n: int = CHUNK) -> Iterator[np.ndarray]:
        """Consecutive blocks of up to `n` frames `(n, H, W, C)` uint8, in order."""
        if self.path.is_dir():
            for start in range(0, self.count, n):
                yield np.stack([self._png(i) for i in range(start, min(start + n, self.count))])
            return
        with zipfile.ZipFile(self.path) as zf, zf.open(f"{self.signal}.npy") as f:
            _npy_header(f)
            h, w = self.stored
            per = h * w * self.shape[2]
            for start in range(0, self.count, n):
                k = min(n, self.count - start)
                buf = f.read(k * per)
                if len(buf) != k * per:
                    raise DataError(
                        f"{self.path}: array {self.signal!r} ends at frame {start + len(buf) // per} of {self.count}; "
                        "the file is truncated"
                    )
                block = np.frombuffer(buf, np.uint8).reshape(k, h, w, -1)
                yield block if not self.resized else np.stack([resize(fr, self.shape) for fr in block])

    def take(self, indices: Sequence[int]) -> np.ndarray:
        """The frames at `indices` (ascending) `(n, H, W, C)`, read chunk by chunk."""
        want = np.asarray(indices, int)
        out, start = [], 0
        for chunk in self.chunks():
            sel = want[(want >= start) & (want < start + len(chunk))]
            out += [chunk[i - start] for i in sel]
            start += len(chunk)
        return np.stack(out) if out else np.zeros((0, *self.shape), np.uint8)

    def read(self) -> np.ndarray:
        """Every frame `(T, H, W, C)` uint8 (for small episodes; `chunks` keeps the memory of one chunk)."""
        return np.concatenate(list(self.chunks()), axis=0)

    def _png(self, i: int) -> np.ndarray:
        from PIL import Image

        path = self.path / png_name(i)
        try:
            with Image.open(path) as img:
                img = img.convert(_MODES[self.shape[2]][0])
                if img.size != (self.shape[1], self.shape[0]):
                    img = img.resize((self.shape[1], self.shape[0]), Image.Resampling.BILINEAR)
                arr = np.asarray(img, np.uint8)
        except (OSError, ValueError, SyntaxError) as err:
            raise DataError(f"{path}: frame {i} of image signal {self.signal!r} cannot be decoded ({err})") from None
        return arr.reshape(self.shape)


class FrameEncoder(Protocol):
    """What turns an episode's frames into latents: an image signal's autoencoder (`dpmpb.autoencoder`)."""

    def encode_frames(self, frames: Frames) -> np.ndarray:
        """Latents `(T, latent)` of every frame, read chunk by chunk."""
        ...


def resize(frame: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
    """One frame `(h, w, C)` uint8 resized (bilinear, antialiased) to `shape` `(H, W, C)`."""
    from PIL import Image

    img = Image.fromarray(frame[..., 0] if shape[2] == 1 else frame)
    out = np.asarray(img.resize((shape[1], shape[0]), Image.Resampling.BILINEAR), np.uint8)
    return out.reshape(shape)


def fit_frame(frame: object, signal: Signal, where: str) -> np.ndarray:
    """A live frame (a robot's observation) as `(H, W, C)` uint8 at the signal's size; `RobotError` naming `where`.

    Takes `(h, w, C)` or `(h, w)` uint8 (or floats in [0, 1]) of any size: resized like frames on disk.
    """
    shape = signal.frame_shape
    arr = np.asarray(frame)
    if arr.ndim == 2:
        arr = arr[..., None]
    if arr.ndim != 3 or arr.shape[2] != shape[2]:
        raise RobotError(
            f"{where}: the frame of image signal {signal.name!r} has shape {np.shape(frame)}; expected (height, width, "
            f"{shape[2]}) ({'RGB' if shape[2] == 3 else 'grey'}, the signal's channels)"
        )
    if arr.dtype != np.uint8:
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(np.isfinite(arr)):
            raise RobotError(f"{where}: the frame of {signal.name!r} is {arr.dtype}; give uint8 (or floats in [0, 1])")
        arr = np.clip(np.rint(arr * 255.0), 0, 255).astype(np.uint8)
    return arr if arr.shape == shape else resize(arr, shape)


# -- finding and checking -----------------------------------------------------------------------------------------
def _npy_header(f) -> tuple[tuple[int, ...], bool, np.dtype]:
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(f)
    return np.lib.format.read_array_header_2_0(f)


def _npz_frames(path: Path, signal: Signal, rows: int) -> Frames:
    name = signal.name
    h, w, c = signal.frame_shape
    try:
        with zipfile.ZipFile(path) as zf:
            if f"{name}.npy" not in zf.namelist():
                arrays = ", ".join(n.removesuffix(".npy") for n in zf.namelist())
                raise DataError(
                    f"{path}: no array {name!r} with the frames of image signal {name!r} (arrays: {arrays}); an .npz "
                    f"episode holds them as {name}: (T, H, W, {c}) uint8"
                )
            with zf.open(f"{name}.npy") as f:
                shape, fortran, dtype = _npy_header(f)
    except (zipfile.BadZipFile, OSError, ValueError) as err:
        raise DataError(f"{path}: cannot read the frames of image signal {name!r}: {err}") from None
    if len(shape) == 3 and c == 1:
        shape = (*shape, 1)
    if len(shape) != 4 or shape[3] != c:
        raise DataError(
            f"{path}: array {name!r} has shape {shape}; the frames of image signal {name!r} are (T, height, width, {c})"
            f" ({c} channel{'s' if c > 1 else ''}: the signal's channels)"
        )
    if dtype != np.uint8 or fortran:
        raise DataError(f"{path}: array {name!r} is {dtype}{' (Fortran order)' if fortran else ''}; frames are uint8")
    if shape[0] != rows:
        raise DataError(f"{path}: array {name!r} has {shape[0]} frames but the episode has {rows} rows; one per row")
    return Frames(path, name, rows, (shape[1], shape[2]), (h, w, c))


def _png_frames(episode: Path, signal: Signal, rows: int) -> Frames:
    from PIL import Image, UnidentifiedImageError

    name, shape = signal.name, signal.frame_shape
    folder = frame_folder(episode, name)
    if not folder.is_dir():
        raise DataError(
            f"{episode}: no frames of image signal {name!r}: expected the folder {folder}/ with PNG files "
            f"{png_name(0)}, {png_name(1)}, ... (one per row)"
        )
    pngs = {p.name for p in folder.iterdir() if p.suffix.lower() == ".png"}
    if len(pngs) != rows:
        raise DataError(f"{folder}: {len(pngs)} PNG frames but the episode {episode.name} has {rows} rows; one per row")
    stored = None
    first = png_name(0)
    for i in range(rows):
        path = folder / png_name(i)
        if path.name not in pngs:
            raise DataError(f"{path}: frame {i} is missing; frames are numbered {png_name(0)} .. {png_name(rows - 1)}")
        try:
            with Image.open(path) as img:
                size, mode = (img.height, img.width), img.mode
        except (UnidentifiedImageError, OSError, ValueError) as err:
            raise DataError(f"{path}: frame {i} of image signal {name!r} is not a readable PNG ({err})") from None
        if mode not in _MODES[shape[2]][1]:
            bands = _BANDS.get(mode, "?")
            raise DataError(
                f"{path}: frame {i} has mode {mode} ({bands} channels); image signal {name!r} takes channels: "
                f"{shape[2]} ({_MODES[shape[2]][0]}); save the frames as {_MODES[shape[2]][0]}"
            )
        if stored is None:
            stored = size
        elif size != stored:
            raise DataError(
                f"{path}: frame {i} is {size[0]} x {size[1]} pixels but {first} is {stored[0]} x {stored[1]}; the "
                "frames of an episode have one size"
            )
    return Frames(folder, name, rows, stored or shape[:2], shape)


def open_frames(episode: Path, signal: Signal, rows: int) -> Frames:
    """The frames of image signal `signal` in `episode` (`.npz`: its array; `.csv` / `.parquet`: the PNG folder).

    Raises a `DataError` naming the file and the frame for a missing array or folder, a frame count other than
    `rows`, a wrong shape, type or channel count, or an unreadable PNG.
    """
    if episode.suffix.lower() == ".npz":
        return _npz_frames(episode, signal, rows)
    return _png_frames(episode, signal, rows)


# -- writing ---------------------------------------------------------------------------------------------------------
def check_frames(frames: np.ndarray, signal: Signal, rows: int, where: str) -> np.ndarray:
    """`frames` as `(T, h, w, C)` uint8 with `T == rows` and the signal's channels; `DataError` naming `where`."""
    arr = np.asarray(frames)
    c = signal.frame_shape[2]
    if arr.ndim == 3 and c == 1:
        arr = arr[..., None]
    if arr.ndim != 4 or arr.shape[3] != c or arr.dtype != np.uint8:
        raise DataError(
            f"{where}: frames of image signal {signal.name!r} must be (T, height, width, {c}) uint8, got {arr.shape} "
            f"{arr.dtype}"
        )
    if arr.shape[0] != rows:
        raise DataError(f"{where}: {arr.shape[0]} frames of {signal.name!r} for {rows} rows; one per row")
    return arr


def write_png(path: Path, frame: np.ndarray) -> None:
    """One frame `(H, W, C)` uint8 as a PNG file, atomically."""
    from PIL import Image

    img = Image.fromarray(frame[..., 0] if frame.shape[-1] == 1 else frame)
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG")


def write_png_folder(folder: Path, frames: np.ndarray) -> None:
    """All frames `(T, H, W, C)` as `folder/000000.png ...`, replacing the folder as a whole.

    Written into a temporary folder beside it, then renamed: a crash leaves the old folder or the new one.
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        for i, frame in enumerate(frames):
            write_png(tmp / png_name(i), frame)
        old = None
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
