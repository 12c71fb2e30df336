"""LeRobot datasets in and out (the v3.0 layout), with pyarrow only: no `lerobot`, no `datasets`, no pandas.

The layout (LeRobot's documentation, docs/source/lerobot-dataset-v3.mdx, and its writer, src/lerobot/datasets/):

- `meta/info.json`: `codebase_version` (`v3.0`), `fps`, `features` (name -> `dtype`, `shape`, `names`), the path
  templates `data_path` (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`) and `video_path`, totals;
- `meta/tasks.parquet`: one row per task, its text as the (pandas) index `task` and its `task_index`;
- `meta/episodes/chunk-XXX/file-XXX.parquet`: one row per episode: `episode_index`, `tasks` (list of text),
  `length`, `data/chunk_index`, `data/file_index`, `dataset_from_index`, `dataset_to_index`, ...;
- `data/chunk-XXX/file-XXX.parquet`: one row per frame, many episodes per file: a column per feature (a vector
  feature is a list column), plus `timestamp`, `frame_index`, `episode_index`, `index`, `task_index`;
- camera features: `dtype: image` (PNG/JPEG bytes in the data files, a struct `{bytes, path}`) or `dtype: video`
  (MP4 files under `videos/`).

Import (`import_lerobot`): each episode becomes `DATA/<condition>/<name>.<ext>`, its signals read through the
config's feature map (`config.lerobot_map`: by default the state signals fill `observation.state` and the control
signals `action`, in config order); the condition is the episode's task or the value of a column (constant over the
episode), turned into a class name. Every other scalar feature is kept as a column of the episode (e.g. `disturbed`,
`next.reward`); `timestamp` becomes the `time` column unless the dataset has its own `time`. An image signal's
frames come from an image feature (`lerobot.images`, default `observation.images.<camera>`), decoded
(`episode_frames`) and written as the episode's frames (SPEC section 11); video features are not decoded.

Export (`export_lerobot`): a dataset folder `DATA/<class>/<episode>` as one data file, the classes as the tasks, the
signals as float64 features (so a round trip keeps every value), each image signal's frames as an image feature
(PNG, lossless, at the signal's size), every other column of the episodes as a scalar feature, and the episode's
name in the episodes table (`dpmpb/episode`) so that an import gives it back.
"""

from __future__ import annotations

import json
import math
import re
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb.config import CLASS_NAME, Config, lerobot_images, lerobot_map
from dpmpb.errors import DataError
from dpmpb.rosmsg import decode_compressed, grey

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
TASKS_PATH = "meta/tasks.parquet"
STATS_PATH = "meta/stats.json"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
FRAME_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
"""The columns LeRobot adds to every frame."""
EPISODE_NAME = "dpmpb/episode"
"""Episodes-table column of an export: the episode's `<class>/<file stem>`, so that an import names it back."""
CAMERA = ("image", "video")
NUMERIC = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "bool")


# -- reading ---------------------------------------------------------------------------------------------------
@dataclass
class LeRobotDataset:
    """The metadata of a LeRobot v3 dataset at `root` (the frames are read per episode, `episode_table`)."""

    root: Path
    info: dict
    tasks: dict[int, str]
    """task_index -> the task's text."""
    episodes: list[dict]
    """One row of `meta/episodes` per episode, sorted by `episode_index`."""

    @property
    def features(self) -> dict[str, dict]:
        """Feature name -> `{dtype, shape, names}` (info.json)."""
        return self.info["features"]

    @property
    def fps(self) -> float:
        """Frames per second."""
        return float(self.info["fps"])

    def where(self, episode: dict) -> str:
        """`ROOT: episode N`, for messages."""
        return f"{self.root}: episode {episode['episode_index']}"

    def data_file(self, episode: dict) -> Path:
        """The data file holding `episode`'s frames."""
        template = self.info.get("data_path") or DATA_PATH
        try:
            rel = template.format(
                chunk_index=int(episode["data/chunk_index"]), file_index=int(episode["data/file_index"])
            )
        except (KeyError, ValueError, TypeError) as err:
            raise DataError(
                f"{INFO_PATH}: data_path {template!r} or the episode's data/chunk_index, data/file_index do not "
                f"give a file ({err})"
            ) from None
        return self.root / rel

    def episode_table(self, episode: dict, columns: list[str]) -> dict[str, Any]:
        """`columns` of `episode`'s frames in frame order (pyarrow arrays), checked against its `length`."""
        import pyarrow.compute as pc

        path = self.data_file(episode)
        table = _read_parquet(path, [*dict.fromkeys(["episode_index", "frame_index", *columns])])
        rows = table.filter(pc.equal(table["episode_index"], int(episode["episode_index"])))
        order = np.argsort(rows["frame_index"].to_numpy(), kind="stable")
        rows = rows.take(order)
        frames = rows["frame_index"].to_numpy()
        length = int(episode.get("length", len(frames)))
        if len(frames) != length or not np.array_equal(frames, np.arange(length)):
            raise DataError(
                f"{self.where(episode)}: {path.relative_to(self.root)} holds {len(frames)} of its frames, "
                f"meta/episodes says length {length} (frame_index should run 0 .. {length - 1}); is the file "
                "incomplete?"
            )
        return {c: rows[c].combine_chunks() for c in columns}


def _read_parquet(path: Path, columns: list[str] | None = None):
    import pyarrow.parquet as pq

    if not path.is_file():
        raise DataError(f"{path}: file not found (the LeRobot dataset is incomplete)")
    try:
        schema = pq.read_schema(path)
        if columns is not None:
            missing = [c for c in columns if c not in schema.names]
            if missing:
                raise DataError(
                    f"{path}: no column {', '.join(map(repr, missing))} (its columns: {', '.join(schema.names)})"
                )
        return pq.read_table(path, columns=columns)
    except DataError:
        raise
    except Exception as err:  # pyarrow's ArrowInvalid & co. for a truncated or foreign file
        raise DataError(f"{path}: cannot read the parquet file ({type(err).__name__}: {err})") from None


def read_dataset(root: str | Path) -> LeRobotDataset:
    """Read the metadata of a LeRobot v3 dataset; refuse, naming the file, what is missing or of another version."""
    root = Path(root)
    info_path = root / INFO_PATH
    if not info_path.is_file():
        raise DataError(f"{root}: not a LeRobot dataset (no {INFO_PATH}); give the folder that holds meta/ and data/")
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as err:
        raise DataError(f"{info_path}: cannot read it as JSON ({err})") from None
    if not isinstance(info, dict):
        raise DataError(f"{info_path}: expected a JSON object")
    version = str(info.get("codebase_version", ""))
    if not re.fullmatch(r"v3(\.\d+)*", version):
        raise DataError(
            f"{info_path}: codebase_version {version or 'missing'!r}; dpmpb reads the LeRobot v3 layout "
            "(convert older datasets with python -m lerobot.scripts.convert_dataset_v21_to_v30)"
        )
    for key in ("fps", "features"):
        if key not in info:
            raise DataError(f"{info_path}: no {key!r}")
    if not isinstance(info["features"], dict):
        raise DataError(f"{info_path}: 'features' must map feature names to {{dtype, shape}}")
    try:
        fps = float(info["fps"])
    except (TypeError, ValueError):
        fps = math.nan
    if not fps > 0:
        raise DataError(f"{info_path}: fps {info['fps']!r} must be a positive number")
    tasks = _read_tasks(root / TASKS_PATH) if (root / TASKS_PATH).exists() else {}
    episode_files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))
    if not episode_files:
        raise DataError(f"{root}: no meta/episodes/chunk-*/file-*.parquet (the episodes table of the v3 layout)")
    episodes: list[dict] = []
    for path in episode_files:
        table = _read_parquet(path)
        if "episode_index" not in table.column_names:
            raise DataError(f"{path}: no column 'episode_index'")
        keep = [c for c in table.column_names if not c.startswith("stats/")]
        episodes.extend(table.select(keep).to_pylist())
    episodes.sort(key=lambda e: int(e["episode_index"]))
    indices = [int(e["episode_index"]) for e in episodes]
    if len(set(indices)) != len(indices):
        raise DataError(f"{root}: meta/episodes lists an episode_index twice")
    return LeRobotDataset(root, info, tasks, episodes)


def _read_tasks(path: Path) -> dict[int, str]:
    """task_index -> text. pandas writes the text as the index: a column `task` (or `__index_level_0__`)."""
    table = _read_parquet(path)
    meta = table.schema.metadata or {}
    index_columns = json.loads(meta[b"pandas"]).get("index_columns", []) if b"pandas" in meta else []
    names = [c for c in (*[c for c in index_columns if isinstance(c, str)], "task", "__index_level_0__")]
    text = next((c for c in names if c in table.column_names and c != "task_index"), None)
    if "task_index" not in table.column_names or text is None:
        raise DataError(
            f"{path}: expected the columns task_index and task (its columns: {', '.join(table.column_names)})"
        )
    return {int(i): str(t) for i, t in zip(table["task_index"].to_pylist(), table[text].to_pylist(), strict=True)}


def _vectors(array, dim: int, where: str) -> np.ndarray:
    """A scalar or list column as `(T, dim)` float64; refuses nulls, rows of another length and non-finite values."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if array.null_count:
        raise DataError(f"{where}: {array.null_count} missing (null) values")
    kind = array.type
    if pa.types.is_list(kind) or pa.types.is_large_list(kind) or pa.types.is_fixed_size_list(kind):
        lengths = pc.list_value_length(array).to_numpy(zero_copy_only=False)
        bad = np.flatnonzero(lengths != dim)
        if bad.size:
            raise DataError(f"{where}: frame {int(bad[0])} has {int(lengths[bad[0]])} values, the feature {dim}")
        flat = array.flatten()
        if flat.null_count:
            raise DataError(f"{where}: {flat.null_count} missing (null) values")
        values = flat.to_numpy(zero_copy_only=False).astype(np.float64).reshape(-1, dim)
    elif pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_boolean(kind):
        if dim != 1:
            raise DataError(f"{where}: a scalar column, but the feature has {dim} values")
        values = array.to_numpy(zero_copy_only=False).astype(np.float64)[:, None]
    else:
        raise DataError(f"{where}: a column of {kind}, not numbers")
    bad = np.argwhere(~np.isfinite(values))
    if bad.size:
        raise DataError(f"{where}: frame {int(bad[0][0])} value {int(bad[0][1])} is {values[tuple(bad[0])]}")
    return values


def _feature_dim(dataset: LeRobotDataset, name: str, where: str) -> int:
    spec = dataset.features.get(name)
    if spec is None:
        listed = ", ".join(dataset.features)
        raise DataError(
            f"{dataset.root}: no feature {name!r} for {where} (its features: {listed}); fix lerobot: in the config"
        )
    dtype, shape = spec.get("dtype"), list(spec.get("shape") or [1])
    if dtype in CAMERA or dtype not in NUMERIC or len(shape) != 1:
        raise DataError(
            f"{dataset.root}: feature {name!r} ({dtype}, shape {shape}) is not a vector of numbers; {where} needs one"
        )
    return int(shape[0])


def class_name(value: Any, where: str) -> str:
    """A task text or column value as a condition name (`Pick the cube` -> `Pick_the_cube`); refuses an empty one."""
    text = format(value, "g") if isinstance(value, float) else str(value)
    name = re.sub(r"[^A-Za-z0-9_.+-]+", "_", text.strip()).strip("_.+-")
    if not CLASS_NAME.match(name):
        raise DataError(f"{where}: {value!r} gives no usable condition name (letters, digits, _ . + -)")
    return name


@dataclass(frozen=True)
class Imported:
    """One episode `import_lerobot` wrote."""

    episode_index: int
    path: Path
    condition: str
    steps: int


def import_lerobot(
    root: str | Path,
    config: Config,
    condition_from: str,
    out: str | Path,
    suffix: str = ".parquet",
) -> list[Imported]:
    """Every episode of the dataset at `root` -> `out/<condition>/<name><suffix>` (see the module docstring).

    `condition_from`: `task` (the episode's task) or a column of the episodes table or of the data files (constant
    over the episode). Refuses, by name, a dataset that is not v3, a mapped feature it lacks or of another size, a
    missing or short data file, missing or non-finite values, an episode without one condition, and two different
    conditions that give one class name; a refused dataset writes nothing.
    """
    from dpmpb.data import EPISODE_SUFFIXES, min_length, write_episode

    if suffix not in EPISODE_SUFFIXES:
        raise DataError(f"--format {suffix[1:]!r}: use csv, parquet or npz")
    dataset = read_dataset(root)
    if not dataset.episodes:
        raise DataError(f"{dataset.root}: meta/episodes lists no episode")
    mapping = lerobot_map(config)
    dims = {f: _feature_dim(dataset, f, f"signal(s) {', '.join(s for s, _ in parts)}") for f, parts in mapping.items()}
    for feature, parts in mapping.items():
        for signal, index in parts:
            if max(index) >= dims[feature]:
                raise DataError(
                    f"{dataset.root}: signal {signal!r} takes {feature}[{max(index)}], but the feature has "
                    f"{dims[feature]} values; fix lerobot: in the config"
                )
    extras = [
        name
        for name, spec in dataset.features.items()
        if name not in mapping
        and name not in FRAME_COLUMNS
        and spec.get("dtype") not in CAMERA
        and list(spec.get("shape") or [1]) == [1]
    ]
    images = lerobot_images(config)
    for signal, feature in images.items():
        _image_feature(dataset, feature, signal)
    columns_of = {s.name: s for s in config.signals}
    names: dict[str, Any] = {}
    done = []
    need = min_length(config)
    for episode in dataset.episodes:
        where = dataset.where(episode)
        raw = _raw_condition(dataset, episode, condition_from)
        condition = class_name(raw, where)
        if names.setdefault(condition, raw) != raw:
            raise DataError(
                f"{where}: {raw!r} and {names[condition]!r} both give the condition {condition!r}; rename one, or "
                "use --condition-from with another column"
            )
        stamped = "timestamp" in dataset.features
        table = dataset.episode_table(episode, [*mapping, *extras, *(["timestamp"] if stamped else [])])
        parts = {}
        for feature, entries in mapping.items():
            values = _vectors(table[feature], dims[feature], f"{where}, feature {feature!r}")
            for signal, index in entries:
                parts[signal] = values[:, index]
        frames = {}
        for signal, feature in images.items():
            frames[signal] = episode_frames(dataset, feature, int(episode["episode_index"]))
            if config.signal(signal).frame_shape[2] == 1:
                frames[signal] = np.stack([grey(f) for f in frames[signal]])
        n = len(next(iter(parts.values())))
        # An image signal's latent columns are not data (its frames are): any value, here NaN.
        x = np.concatenate([parts.get(s.name, np.full((n, s.dim), np.nan)) for s in config.ordered], axis=1)
        if len(x) < need:
            raise DataError(f"{where}: {len(x)} frames; a training window needs {need} (n_burn + n_step + 1)")
        extra = {}
        for name in extras:
            column = table[name]
            if column.null_count == len(column):  # absent from this episode when it was exported
                continue
            extra[name] = column.to_numpy(zero_copy_only=False)
        if "time" not in extra:
            stamps = table["timestamp"].to_numpy(zero_copy_only=False) if stamped else np.arange(len(x)) / dataset.fps
            extra["time"] = np.asarray(stamps, np.float64)
        clash = sorted(set(extra) & {c for s in columns_of.values() for c in s.column_names})
        if clash:
            raise DataError(f"{where}: feature(s) {', '.join(clash)} have the name of a signal's column")
        path = Path(out) / condition / f"{_episode_name(episode)}{suffix}"
        done.append((Imported(int(episode["episode_index"]), path, condition, len(x)), x, extra, frames))
    for imported, x, extra, frames in done:  # only once every episode has been read: a refused dataset writes nothing
        write_episode(imported.path, x, config, extra, frames=frames)
    return [imported for imported, *_ in done]


def _raw_condition(dataset: LeRobotDataset, episode: dict, condition_from: str) -> Any:
    where = dataset.where(episode)
    if condition_from == "task":
        tasks = episode.get("tasks")
        if tasks is None:
            values = dataset.episode_table(episode, ["task_index"])["task_index"].to_numpy()
            ids = sorted({int(v) for v in values})
            missing = [i for i in ids if i not in dataset.tasks]
            if missing:
                raise DataError(f"{where}: task_index {missing[0]} is not in {TASKS_PATH}")
            tasks = [dataset.tasks[i] for i in ids]
        tasks = list(tasks)
        if len(tasks) != 1:
            raise DataError(
                f"{where}: {len(tasks)} tasks {tasks}; an episode is one condition (use --condition-from COLUMN)"
            )
        return tasks[0]
    if condition_from in episode:
        return episode[condition_from]
    if condition_from in dataset.features or condition_from in FRAME_COLUMNS:
        values = dataset.episode_table(episode, [condition_from])[condition_from].to_pylist()
        distinct = list(dict.fromkeys(v[0] if isinstance(v, list) and len(v) == 1 else v for v in values))
        if len(distinct) != 1:
            raise DataError(
                f"{where}: column {condition_from!r} takes {len(distinct)} values in one episode ({distinct[:4]}); "
                "an episode is one condition"
            )
        return distinct[0]
    known = [c for c in dataset.episodes[0] if not c.startswith(("data/", "meta/", "videos/"))]
    raise DataError(
        f"--condition-from {condition_from!r}: no such column in {dataset.root}'s episodes table "
        f"({', '.join(known)}) or features ({', '.join(dataset.features)}); use task or one of them"
    )


def _episode_name(episode: dict) -> str:
    given = episode.get(EPISODE_NAME)
    if given:
        stem = str(given).rsplit("/", 1)[-1]
        if CLASS_NAME.match(stem):
            return stem
    return f"episode_{int(episode['episode_index']):06d}"


def _image_feature(dataset: LeRobotDataset, feature: str, signal: str) -> dict:
    """The spec of the image feature giving image signal `signal`; refuses a missing, video or non-image one."""
    spec = dataset.features.get(feature)
    if spec is None:
        cameras = [f for f, v in dataset.features.items() if v.get("dtype") in CAMERA] or ["none"]
        raise DataError(
            f"{dataset.root}: no feature {feature!r} for image signal {signal!r} (its camera features: "
            f"{', '.join(cameras)}); map it with lerobot: images: [{{signal: {signal}, feature: ...}}] in the config"
        )
    if spec.get("dtype") == "video":
        raise DataError(
            f"{dataset.root}: feature {feature!r} (image signal {signal!r}) is stored as MP4 video ({VIDEO_PATH}); "
            "dpmpb reads frames stored as images (dtype image) only: decode the video to frames first"
        )
    if spec.get("dtype") != "image":
        raise DataError(
            f"{dataset.root}: feature {feature!r} is {spec.get('dtype')}, not an image feature (for {signal!r})"
        )
    return spec


def episode_frames(dataset: LeRobotDataset | str | Path, feature: str, episode_index: int) -> np.ndarray:
    """The frames of an image feature in one episode, `(T, H, W, 3)` uint8 (PNG/JPEG bytes or files decoded).

    Refuses, naming the feature, a feature that is not an image one, a video feature (MP4: dpmpb has no video
    decoder), frames of different sizes and undecodable bytes.
    """
    dataset = dataset if isinstance(dataset, LeRobotDataset) else read_dataset(dataset)
    spec = dataset.features.get(feature)
    if spec is None:
        raise DataError(f"{dataset.root}: no feature {feature!r} (its features: {', '.join(dataset.features)})")
    if spec.get("dtype") == "video":
        raise DataError(
            f"{dataset.root}: feature {feature!r} is stored as MP4 video ({VIDEO_PATH}); dpmpb reads frames stored "
            "as images (dtype image) only: decode the video to frames first"
        )
    if spec.get("dtype") != "image":
        raise DataError(f"{dataset.root}: feature {feature!r} is {spec.get('dtype')}, not an image feature")
    episode = next((e for e in dataset.episodes if int(e["episode_index"]) == episode_index), None)
    if episode is None:
        raise DataError(f"{dataset.root}: no episode {episode_index}")
    cells = dataset.episode_table(episode, [feature])[feature].to_pylist()
    frames = []
    for k, cell in enumerate(cells):
        where = f"{dataset.where(episode)}, {feature}, frame {k}"
        data = cell.get("bytes") if isinstance(cell, dict) else cell
        if not data and isinstance(cell, dict) and cell.get("path"):
            path = dataset.root / cell["path"]
            if not path.is_file():
                raise DataError(f"{where}: image file {path} not found")
            data = path.read_bytes()
        if not data:
            raise DataError(f"{where}: no image bytes")
        frames.append(decode_compressed(bytes(data), where))
    shapes = sorted({f.shape for f in frames})
    if len(shapes) > 1:
        raise DataError(f"{dataset.where(episode)}: {feature} frames of different sizes {shapes}")
    return np.stack(frames) if frames else np.zeros((0, 0, 0, 3), np.uint8)


# -- writing ---------------------------------------------------------------------------------------------------
def export_lerobot(data: str | Path, config: Config, out: str | Path, fps: float | None = None) -> dict[str, Any]:
    """A dataset folder `DATA/<class>/<episode>` as a LeRobot v3 dataset at `out` (see the module docstring).

    `fps`: frames per second (default: 1 / the config's `ros.period` or `env.period`). `out` must not exist; it
    appears whole or not at all. Returns a summary (episodes, frames, tasks, features).
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from dpmpb.data import load_dataset, read_table

    out = Path(out)
    if out.exists():
        raise DataError(f"{out}: already exists; choose another output or remove it")
    period = (config.ros.period if config.ros else None) or (config.env.period if config.env else None)
    if fps is None:
        if period is None:
            raise DataError("the frame rate is unknown: give --fps (or set ros.period or env.period in the config)")
        fps = 1.0 / period
    if not fps > 0:
        raise DataError(f"--fps {fps}: must be positive")
    fps_value: float | int = round(fps) if abs(fps - round(fps)) < 1e-6 else float(fps)
    dataset = load_dataset(data, config)
    mapping = lerobot_map(config)
    slices = config.slices()
    tasks = dataset.classes
    signal_columns = {c for s in config.signals for c in s.column_names}

    # Columns beyond the signals, each a scalar feature (absent from an episode: null there).
    images = lerobot_images(config)
    extra_tables = [read_table(e.path, skip=tuple(images)) for e in dataset.episodes]
    extra_names = list(dict.fromkeys(c for t in extra_tables for c in t if c not in signal_columns))
    reserved = sorted(set(extra_names) & (set(FRAME_COLUMNS) | set(mapping) | set(images.values())))
    if reserved:
        raise DataError(f"{data}: episode column(s) {', '.join(reserved)} have the name of a LeRobot column or feature")

    columns: dict[str, Any] = {}
    for feature, parts in mapping.items():
        width = max(max(index) for _, index in parts) + 1
        owned = sorted(i for _, index in parts for i in index)
        if owned != list(range(width)):
            gap = sorted(set(range(width)) - set(owned))[0]
            raise DataError(f"lerobot: no signal takes {feature}[{gap}]; a feature exported is filled without gaps")
        values = np.zeros((dataset.steps, width))
        for signal, index in parts:
            values[:, index] = np.concatenate([e.x[:, slices[signal]] for e in dataset.episodes])
        columns[feature] = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel(), pa.float64()), width)
    lengths = [len(e) for e in dataset.episodes]
    starts = np.cumsum([0, *lengths])
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    episode_index = np.repeat(np.arange(len(lengths)), lengths)
    task_index = np.repeat([tasks.index(e.cls) for e in dataset.episodes], lengths)
    columns["timestamp"] = pa.array((frame_index / fps).astype(np.float32))
    columns["frame_index"] = pa.array(frame_index.astype(np.int64))
    columns["episode_index"] = pa.array(episode_index.astype(np.int64))
    columns["index"] = pa.array(np.arange(dataset.steps, dtype=np.int64))
    columns["task_index"] = pa.array(task_index.astype(np.int64))
    features: dict[str, dict] = {}
    for feature, parts in mapping.items():
        names = [""] * len(columns[feature][0])
        for signal, index in parts:
            for i, col in zip(index, config.signal(signal).column_names, strict=True):
                names[i] = col
        features[feature] = {"dtype": "float64", "shape": [len(names)], "names": names}
    for signal, feature in images.items():
        columns[feature] = _image_column([e.frames[signal] for e in dataset.episodes])
        features[feature] = {
            "dtype": "image",
            "shape": list(config.signal(signal).frame_shape),
            "names": ["height", "width", "channels"],
        }
    for name in extra_names:
        cells = [t.get(name) for t in extra_tables]
        text = any(c is not None and c.dtype == object for c in cells)
        values = [
            [None] * n if c is None else (c.astype(str).tolist() if text else c.astype(np.float64).tolist())
            for c, n in zip(cells, lengths, strict=True)
        ]
        columns[name] = pa.array([v for part in values for v in part], pa.string() if text else pa.float64())
        features[name] = {"dtype": "string" if text else "float64", "shape": [1], "names": None}
    for name, dtype in zip(FRAME_COLUMNS, ("float32", "int64", "int64", "int64", "int64"), strict=True):
        features[name] = {"dtype": dtype, "shape": [1], "names": None}

    episodes = {
        "episode_index": pa.array(np.arange(len(lengths), dtype=np.int64)),
        "tasks": pa.array([[e.cls] for e in dataset.episodes], pa.list_(pa.string())),
        "length": pa.array(np.asarray(lengths, np.int64)),
        "data/chunk_index": pa.array(np.zeros(len(lengths), np.int64)),
        "data/file_index": pa.array(np.zeros(len(lengths), np.int64)),
        "dataset_from_index": pa.array(starts[:-1].astype(np.int64)),
        "dataset_to_index": pa.array(starts[1:].astype(np.int64)),
        "meta/episodes/chunk_index": pa.array(np.zeros(len(lengths), np.int64)),
        "meta/episodes/file_index": pa.array(np.zeros(len(lengths), np.int64)),
        EPISODE_NAME: pa.array([e.name for e in dataset.episodes], pa.string()),
    }
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": None,
        "total_episodes": len(lengths),
        "total_frames": int(dataset.steps),
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps_value,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
    }
    stats = {
        name: _stats(_as_matrix(columns[name]))
        for name, spec in features.items()
        if spec["dtype"] not in ("string", "image")
    }

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        (tmp / "data" / "chunk-000").mkdir(parents=True)
        (tmp / INFO_PATH).write_text(json.dumps(info, indent=4) + "\n")
        (tmp / STATS_PATH).write_text(json.dumps(stats, indent=4) + "\n")
        pq.write_table(_tasks_table(tasks), tmp / TASKS_PATH)
        pq.write_table(pa.table(episodes), tmp / EPISODES_PATH.format(chunk_index=0, file_index=0))
        pq.write_table(pa.table(columns), tmp / DATA_PATH.format(chunk_index=0, file_index=0))
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "root": str(out),
        "episodes": len(lengths),
        "frames": int(dataset.steps),
        "tasks": tasks,
        "fps": fps_value,
        "features": list(features),
    }


def _image_column(episodes: list) -> Any:
    """The frames of every episode (`dpmpb.frames.Frames` each) as LeRobot's image column: `{bytes: PNG, path}`."""
    import io

    import pyarrow as pa
    from PIL import Image

    cells = []
    for frames in episodes:
        for chunk in frames.chunks():
            for frame in chunk:
                buf = io.BytesIO()
                Image.fromarray(frame[..., 0] if frame.shape[2] == 1 else frame).save(buf, format="PNG")
                cells.append({"bytes": buf.getvalue(), "path": None})
    return pa.array(cells, pa.struct([("bytes", pa.binary()), ("path", pa.string())]))


def _tasks_table(tasks: list[str]):
    """`meta/tasks.parquet` as LeRobot's pandas writes it: `task_index`, and the text as the index named `task`."""
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }
    table = pa.table({"task_index": pa.array(np.arange(len(tasks), dtype=np.int64)), "task": pa.array(tasks)})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _as_matrix(array) -> np.ndarray:
    import pyarrow as pa

    if pa.types.is_fixed_size_list(array.type):
        return array.flatten().to_numpy(zero_copy_only=False).reshape(len(array), -1).astype(np.float64)
    return array.to_numpy(zero_copy_only=False).astype(np.float64)[:, None]


def _stats(values: np.ndarray) -> dict[str, list[float]]:
    """LeRobot's `meta/stats.json` entry of a feature: min, max, mean, std per value, over the frames that have it."""
    finite = np.isfinite(values).all(axis=1)
    if not finite.any():  # a column absent from every episode
        return {"count": [0]}
    v = values[finite]
    return {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0).tolist(),
        "std": v.std(axis=0).tolist(),
        "count": [len(v)],
    }
