"""Episodes on disk and in memory: the one place that reads and writes them, and the normaliser.

Layout: `DATA/<class>/<episode>.{csv,parquet,npz}`, one row per control step, one column per signal dimension
(`<signal>_<i>`, or the columns a signal lists). An episode is one recording under one fixed condition (its class).
In memory an episode is `x` of shape `(T, S + U)`: the state signals then the control signals, in config order
(`Config.ordered`), in the data's units.

An episode may carry a `disturbed` column (0 or 1): 1 marks a row whose observation was moved by something the model
cannot see and so cannot predict (a push on the robot, a collision, a person's hand). Training and PB fitting leave
out every window that would have to predict such a row (`windows.window_index`); a window whose observed burn-in
contains it is kept, so the model still learns what follows a disturbance. Anomaly calibration leaves out the
errors of such a row and of the n_burn rows after it.

An image signal (SPEC section 11) has no columns: its frames are an array in the `.npz` file or a folder of PNG files
beside a `.csv` / `.parquet` file (`dpmpb.frames`). `load_episode` checks them and keeps them on disk
(`Episode.frames`); its latent columns in `x` are filled by encoding them with the signal's autoencoder (`encoders`,
e.g. `model.autoencoders`) and are NaN until then (the trainer encodes after training the autoencoder).
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from dpmpb import frames as framefiles
from dpmpb.config import CLASS_NAME, Config
from dpmpb.errors import DataError
from dpmpb.fileio import atomic_write
from dpmpb.frames import FrameEncoder, Frames

EPISODE_SUFFIXES = (".csv", ".parquet", ".npz")
DISTURBED = "disturbed"
"""The optional episode column that marks disturbed rows (see the module docstring)."""


@dataclass(frozen=True)
class Episode:
    """One recording: `x` is `(T, S + U)` in the data's units, columns in `Config.ordered` order."""

    name: str
    """`<class>/<file stem>` for episodes read from a dataset folder."""
    cls: str
    """Class (condition) name."""
    x: np.ndarray
    path: Path | None = None
    disturbed: np.ndarray | None = None
    """`(T,)` bool: rows moved by a disturbance the model cannot see (the file's `disturbed` column), or None."""
    frames: Mapping[str, Frames] = field(default_factory=dict)
    """Image signal -> its frames, on disk, read on demand (`Frames.chunks`)."""

    def __len__(self) -> int:
        return int(self.x.shape[0])


@dataclass(frozen=True)
class Dataset:
    """Episodes of one or more classes, all read with the same config."""

    episodes: list[Episode]

    @property
    def classes(self) -> list[str]:
        """Class names in order of first appearance."""
        return list(dict.fromkeys(e.cls for e in self.episodes))

    @property
    def steps(self) -> int:
        """Total number of rows."""
        return sum(len(e) for e in self.episodes)

    def subset(self, indices: list[int]) -> Dataset:
        """The episodes at `indices`, in that order."""
        return Dataset([self.episodes[i] for i in indices])


def min_length(config: Config) -> int:
    """Shortest usable episode: one window of `n_burn + n_step + 1` rows."""
    return config.train.n_burn + config.train.n_step + 1


# -- reading ---------------------------------------------------------------------------------------------
def read_table(path: Path, skip: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Column name -> 1-D array, as stored (numeric or not); `.npz` arrays named in `skip` (frames) are not read."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                out: dict[str, np.ndarray] = {}
                for key in z.files:
                    if key in skip:
                        continue
                    arr = z[key]
                    if arr.ndim == 2:  # one array per signal, (T, dim)
                        for i in range(arr.shape[1]):
                            out[f"{key}_{i}"] = arr[:, i]
                    elif arr.ndim == 1:
                        out[key] = arr
                    else:
                        raise DataError(f"{path}: array {key!r} has {arr.ndim} dimensions; expected (T,) or (T, dim)")
                return out
        import pyarrow as pa

        if suffix == ".parquet":
            import pyarrow.parquet as pq

            table = pq.read_table(path)
        else:
            import pyarrow.csv as pacsv

            table = pacsv.read_csv(path)
    except DataError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile) as err:  # an .npz is a zip file
        raise DataError(f"{path}: cannot read the {suffix[1:]} file: {err}") from None
    except Exception as err:  # pyarrow raises its own ArrowInvalid & co.
        if type(err).__module__.startswith("pyarrow"):
            raise DataError(f"{path}: cannot read the {suffix[1:]} file: {err}") from None
        raise
    cols = {}
    for name, column in zip(table.column_names, table.columns, strict=True):
        if pa.types.is_integer(column.type) or pa.types.is_floating(column.type) or pa.types.is_boolean(column.type):
            cols[name] = column.to_numpy(zero_copy_only=False).astype(np.float64)
        else:
            cols[name] = np.asarray(column.to_pylist(), dtype=object)
    return cols


def _numeric(path: Path, column: str, values: np.ndarray) -> np.ndarray:
    if (values.dtype != object and np.issubdtype(values.dtype, np.number)) or values.dtype == bool:
        arr = values.astype(np.float64)
    else:
        arr = np.empty(len(values))
        for row, v in enumerate(values):
            try:
                arr[row] = float(v) if v is not None else math.nan
            except (TypeError, ValueError):
                raise DataError(
                    f"{path}: column {column!r}, row {row + 1}: {v!r} is not a number; every signal column must be "
                    "numeric"
                ) from None
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        row = int(bad[0])
        raise DataError(
            f"{path}: column {column!r}, row {row + 1}: value {arr[row]} is not finite ({bad.size} such rows); "
            "remove or interpolate missing samples before training"
        )
    return arr


def load_episode(
    path: str | Path,
    config: Config,
    cls: str | None = None,
    min_rows: int | None = None,
    encoders: Mapping[str, FrameEncoder] | None = None,
) -> Episode:
    """Read one episode file; the class defaults to the name of its folder.

    Raises a `DataError` naming the file and column for a missing column, a non-numeric or non-finite value,
    or an episode shorter than `min_rows` (default: one training window), and naming the file and frame for bad
    frames of an image signal. `encoders` (image signal -> autoencoder, e.g. `model.autoencoders`) fill the image
    signals' latent columns; without them they stay NaN.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: episode file not found")
    if path.suffix.lower() not in EPISODE_SUFFIXES:
        raise DataError(f"{path}: unsupported episode format {path.suffix!r}; use .csv, .parquet or .npz")
    table = read_table(path, skip=tuple(s.name for s in config.images))
    columns = []
    for sig in config.ordered:
        if sig.is_image:
            continue
        for col in sig.column_names:
            if col not in table:
                import difflib

                close = difflib.get_close_matches(col, list(table), n=1)
                hint = f"; did you mean {close[0]!r}?" if close else f"; the file has: {', '.join(list(table)[:12])}"
                raise DataError(
                    f"{path}: missing column {col!r} of signal {sig.name!r}{hint} (or set the signal's columns: "
                    "in the config)"
                )
            columns.append(_numeric(path, col, table[col]))
    lengths = {len(c) for c in columns}
    if len(lengths) > 1:
        raise DataError(f"{path}: columns have different lengths {sorted(lengths)}")
    x = np.stack(columns, axis=1) if columns else np.zeros((0, 0))
    frames = {}
    if config.images:  # latent columns of the image signals, NaN until their frames are encoded
        rows = len(x)
        frames = {s.name: framefiles.open_frames(path, s, rows) for s in config.images}
        sl = config.slices()
        full = np.full((rows, config.s_dim + config.u_dim), np.nan)
        full[:, [i for s in config.ordered if not s.is_image for i in range(sl[s.name].start, sl[s.name].stop)]] = x
        x = full
    need = min_length(config) if min_rows is None else min_rows
    if len(x) < need:
        raise DataError(
            f"{path}: episode has {len(x)} rows but needs at least {need} (n_burn + n_step + 1 = "
            f"{config.train.n_burn} + {config.train.n_step} + 1); record longer or shorten train.n_step/n_burn"
        )
    cls = cls or path.parent.name
    disturbed = None
    if DISTURBED in table:
        flags = _numeric(path, DISTURBED, table[DISTURBED])
        bad = np.flatnonzero((flags != 0) & (flags != 1))
        if bad.size:
            raise DataError(
                f"{path}: column {DISTURBED!r}, row {int(bad[0]) + 1}: {flags[bad[0]]:g} is not 0 or 1; it marks rows "
                "moved by a disturbance the model cannot see (1) and undisturbed rows (0)"
            )
        if len(flags) != len(x):
            raise DataError(f"{path}: column {DISTURBED!r} has {len(flags)} rows, the signals {len(x)}")
        disturbed = flags.astype(bool)
    episode = Episode(name=f"{cls}/{path.stem}", cls=cls, x=x, path=path, disturbed=disturbed, frames=frames)
    return episode if encoders is None else encode_frames(episode, config, encoders)


def encode_frames(episode: Episode, config: Config, encoders: Mapping[str, FrameEncoder]) -> Episode:
    """`episode` with each image signal's latent columns filled by encoding its frames with `encoders[signal]`."""
    if not config.images:
        return episode
    x = episode.x.copy()
    sl = config.slices()
    for sig in config.images:
        if sig.name not in encoders:
            raise DataError(
                f"{episode.path or episode.name}: no autoencoder for image signal {sig.name!r}; train a model on "
                "frames first (dpmpb train) and load episodes with its autoencoders"
            )
        x[:, sl[sig.name]] = encoders[sig.name].encode_frames(episode.frames[sig.name])
    return replace(episode, x=x)


def check_columns(dataset: Dataset, config: Config) -> None:
    """Refuse episodes read with another config: each episode's `x` must have the columns of `config`'s signals.

    A dataset is read for one config (`load_dataset`): an image signal's latent or a signal's dim decides its columns.
    The trainer checks before anything else reads the episodes (the autoencoders, the normaliser), and every cut
    into windows (`windows.dataset_windows`: PB fitting, prediction losses) checks again.
    """
    need = config.s_dim + config.u_dim
    for e in dataset.episodes:
        if e.x.ndim != 2 or e.x.shape[1] != need:
            got = e.x.shape[1] if e.x.ndim == 2 else f"shape {e.x.shape}"
            signals = ", ".join(f"{s.name} {s.dim}" for s in config.ordered)
            raise DataError(
                f"{e.path or e.name}: the episode has {got} columns, but the config's signals need {need} ({signals}); "
                "it was read with another config (another image latent or signal dim): read the episodes again with "
                "load_dataset(root, config) for this config"
            )


def load_dataset(root: str | Path, config: Config, encoders: Mapping[str, FrameEncoder] | None = None) -> Dataset:
    """Read `root/<class>/<episode>.{csv,parquet,npz}`; classes and episodes sorted by name.

    `encoders`: as `load_episode`.
    """
    root = Path(root)
    if not root.exists():
        raise DataError(f"{root}: dataset folder not found")
    if root.is_file():
        raise DataError(f"{root}: expected a dataset folder DATA/<class>/<episode>.csv, got a file")
    episodes = []
    class_dirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not class_dirs:
        loose = [p.name for p in root.iterdir() if p.suffix.lower() in EPISODE_SUFFIXES]
        hint = f" (found {len(loose)} episode files directly in it: put them in a class folder)" if loose else ""
        raise DataError(f"{root}: no data: expected class folders DATA/<class>/<episode>.csv{hint}")
    for d in class_dirs:
        if not CLASS_NAME.match(d.name):
            raise DataError(f"{d}: class folder name {d.name!r} must match {CLASS_NAME.pattern}")
        files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in EPISODE_SUFFIXES)
        if not files:
            raise DataError(f"{d}: empty class folder: no .csv, .parquet or .npz episodes; remove it or add episodes")
        episodes.extend(load_episode(f, config, cls=d.name, encoders=encoders) for f in files)
    return Dataset(episodes)


# -- writing ---------------------------------------------------------------------------------------------
def episode_columns(config: Config) -> list[str]:
    """Column names of `x`, in order (an image signal's are its latent's, `z_0 ...`, which files do not hold)."""
    return [c for s in config.ordered for c in s.column_names]


def write_table(path: str | Path, columns: dict[str, np.ndarray]) -> None:
    """Write named 1-D columns as .csv, .parquet or .npz (by suffix), atomically (.npz: any array, e.g. frames)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EPISODE_SUFFIXES:
        raise DataError(f"{path}: unsupported episode format {path.suffix!r}; use .csv, .parquet or .npz")

    def write(tmp: Path) -> None:
        if suffix == ".npz":
            with open(tmp, "wb") as f:
                np.savez(f, **{k: np.asarray(v) for k, v in columns.items()})
            return
        import pyarrow as pa

        table = pa.table({k: np.asarray(v) for k, v in columns.items()})
        if suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.write_table(table, tmp)
        else:
            import pyarrow.csv as pacsv

            pacsv.write_csv(table, tmp)

    atomic_write(path, write)


def write_episode(
    path: str | Path,
    x: np.ndarray,
    config: Config,
    extra: dict[str, np.ndarray] | None = None,
    frames: Mapping[str, np.ndarray] | None = None,
) -> None:
    """Write `x` `(T, S + U)` with the config's column names (plus `extra` columns), atomically.

    `frames`: image signal -> `(T, H, W, C)` uint8, written in SPEC section 11's layout for the suffix (an array in
    the `.npz`; a PNG folder beside a `.csv` / `.parquet`, written first). The image signals' latent columns of `x`
    are not written: the frames are the data.
    """
    path = Path(path)
    names = episode_columns(config)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(names):
        raise DataError(f"{path}: expected x of shape (T, {len(names)}), got {x.shape}")
    latent = {c for s in config.images for c in s.column_names}
    columns = {n: x[:, i] for i, n in enumerate(names) if n not in latent}
    columns.update(extra or {})
    given = dict(frames or {})
    missing = [s.name for s in config.images if s.name not in given]
    if missing:
        raise DataError(f"{path}: no frames given for image signal(s) {', '.join(missing)}")
    for sig in config.images:
        arr = framefiles.check_frames(given[sig.name], sig, len(x), str(path))
        if path.suffix.lower() == ".npz":
            columns[sig.name] = arr
        else:
            framefiles.write_png_folder(framefiles.frame_folder(path, sig.name), arr)
    write_table(path, columns)


# -- normalisation ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Normalizer:
    """Per-dimension z-score, `z = (x - mean) / std`, with statistics of the training data."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, dataset: Dataset, config: Config) -> Normalizer:
        """Mean and std over all rows; each std floored at `std_floor` x the largest std of its signal."""
        x = np.concatenate([e.x for e in dataset.episodes])
        if not np.isfinite(x).all():
            _not_finite(x)
        mean, std = x.mean(0), x.std(0)
        for sl in config.slices().values():
            top = std[sl].max()
            std[sl] = np.maximum(std[sl], max(top * config.train.std_floor, 1e-8))
        return cls(mean.astype(np.float32), std.astype(np.float32))

    def encode(self, x: np.ndarray) -> np.ndarray:
        """Data units -> normalised units (last axis = the x dimensions or a prefix of them)."""
        d = x.shape[-1]
        z = ((x - self.mean[:d]) / self.std[:d]).astype(np.float32)
        if not np.isfinite(z).all():
            _not_finite(x)
        return z

    def decode(self, z: np.ndarray) -> np.ndarray:
        """Normalised units -> data units."""
        d = z.shape[-1]
        return z * self.std[:d] + self.mean[:d]


def _not_finite(x: np.ndarray) -> None:
    # Values are checked finite when read, so this is an image signal's latent before its frames were encoded.
    cols = np.flatnonzero(~np.isfinite(np.reshape(x, (-1, x.shape[-1]))).any(0))
    raise DataError(
        f"x has non-finite values in dimension(s) {cols.tolist()[:8]}: an image signal's latent columns are filled "
        "by encoding its frames; load the episodes with the model's autoencoders "
        "(load_episode(path, model.config, encoders=model.autoencoders))"
    )
