"""Robot logs in and out: rosbag1 (`.bag`) and rosbag2 (folders, sqlite3 or MCAP) through the `rosbags` library.

Import (`import_bag`): each bag becomes one episode `DATA/<condition>/<bag name>.<ext>`, read with the config's
topic map (`ros:`, `dpmpb.rosmsg`). Every mapped topic is resampled onto the control period `ros.period`:

- step `k` is at `t_k = t_first + (k + 1/2) * period`, where `t_first` is the first moment every mapped topic has a
  message; it holds the newest message of each topic logged at or before `t_k` (values as logged, never
  interpolated). Sampling in the middle of a period keeps a topic published once a period at its own step despite
  timing jitter (sampling at the publication times would pick the message before or after at random).
- the last step is the last one within half a period of the end of the topic that ends first;
- a step at which some topic has no message newer than at the step before is counted per topic (`stale`) and marked
  in the episode's `stale` column; the step times are its `time` column (bag time, s).

A bag without a mapped topic, with a mapped topic of another message type, with no message on one, or one that cannot
be read (truncated, not a bag) is refused by name. An image signal's topic is decoded onto the same grid (each
message picked decoded once) and written as the episode's frames: an array in the `.npz`, PNG files beside a `.csv` /
`.parquet` (SPEC section 11).

Export (`export_bag`): an episode's commands on the config's command topics, the model's one-step predictions
(`<ns>/prediction/<signal>`), the PB (`<ns>/pb`) and, when calibrated, the anomaly scores (`<ns>/anomaly`,
`<ns>/anomaly/<signal>`), stamped with the episode's `time` column, for viewing beside the robot's own log.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb import rosmsg
from dpmpb.config import Config
from dpmpb.data import EPISODE_SUFFIXES, min_length, read_table, write_episode
from dpmpb.errors import ConfigError, DataError

STORAGES = ("bag", "sqlite3", "mcap")
"""Bag formats `export_bag` writes: rosbag1, rosbag2 with sqlite3 or with MCAP storage."""


def _rosbags():
    try:
        import rosbags  # noqa: F401
    except ImportError:
        raise ConfigError(
            "reading and writing bags needs the rosbags package: pip install 'dpmpb[ros]' (or pip install rosbags)"
        ) from None
    from rosbags.typesys import Stores, get_typestore

    return get_typestore, Stores


# -- resampling --------------------------------------------------------------------------------------------------
def grid(first: float, last: float, period: float) -> np.ndarray:
    """Step times `t_k = first + (k + 1/2) period` up to `last + period / 2`, `(T,)`."""
    n = int(np.floor((last - first) / period + 1e-9)) + 1
    return first + (np.arange(max(n, 0)) + 0.5) * period


def newest(stamps: np.ndarray, times: np.ndarray) -> np.ndarray:
    """For each time, the index of the newest stamp at or before it (stamps sorted; -1 where none), `(T,)`."""
    return np.searchsorted(stamps, times, side="right") - 1


@dataclass
class TopicLog:
    """One topic of a bag: log times (s, sorted) and the entries' values per message, or the raw messages."""

    type: rosmsg.MsgType
    stamps: list[float] = field(default_factory=list)
    values: dict[str, list[np.ndarray]] = field(default_factory=dict)
    """Entry signal -> one `(dim,)` array per message (numeric topics)."""


@dataclass(frozen=True)
class Imported:
    """What `import_bag` wrote."""

    path: Path
    steps: int
    stale: dict[str, int]
    """Topic -> steps without a message newer than at the step before."""
    skipped: dict[str, int]
    """Topic -> messages never used (more than one logged within a step)."""
    start: float
    """Time of the first step (bag time, s)."""


def _open(path: Path, typestore):
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise DataError(f"{path}: bag not found")
    try:
        reader = AnyReader([path], default_typestore=typestore)
        reader.open()
    except Exception as err:  # rosbags raises its own reader errors, and struct/sqlite errors for truncated files
        kind = "rosbag2 folder" if path.is_dir() else "rosbag1 file"
        raise DataError(
            f"{path}: cannot read the {kind} ({type(err).__name__}: {err}); is it truncated or not a bag? "
            "(a rosbag1 file cut short can be repaired with `rosbag reindex`)"
        ) from None
    return reader


def read_topics(path: Path, config: Config) -> tuple[rosmsg.TopicMap, dict[str, TopicLog], Any]:
    """The numeric values of every mapped topic of a bag, per message, with their log times.

    Returns (topic map, topic -> log, the open reader for frames; the caller closes it). Refuses, naming the bag and
    the topic, a missing topic, a topic of another type and a topic without messages.
    """
    get_typestore, stores = _rosbags()
    topics = rosmsg.TopicMap(config)
    reader = _open(path, get_typestore(stores.ROS2_HUMBLE))
    try:
        wanted = {**topics.state_topics, **topics.command_topics}
        have = {c.topic: c for c in reader.connections}
        logs: dict[str, TopicLog] = {}
        for topic, msg_type in wanted.items():
            if topic not in have:
                listed = ", ".join(sorted(have)) or "none"
                raise DataError(f"{path}: no topic {topic} in the bag (its topics: {listed}); fix ros: in the config")
            logged = rosmsg.normalize(have[topic].msgtype)
            if logged != msg_type.name:
                raise DataError(
                    f"{path}: topic {topic} is {logged} in the bag, but the config maps it as {msg_type.name}"
                )
            logs[topic] = TopicLog(msg_type)
        entries = topics.numeric_entries
        numeric = [have[t] for t in logs if not logs[t].type.image]
        try:
            for conn, stamp, raw in reader.messages(connections=numeric):
                msg = reader.deserialize(raw, conn.msgtype)
                log = logs[conn.topic]
                log.stamps.append(stamp * 1e-9)
                for e in entries:
                    if e.topic == conn.topic:
                        log.values.setdefault(e.signal, []).append(e.read(msg))
            for topic in logs:
                if logs[topic].type.image:
                    logs[topic].stamps = [s * 1e-9 for _, s, _ in reader.messages(connections=[have[topic]])]
        except DataError as err:
            raise DataError(f"{path}: {err}") from None
        except Exception as err:  # a message cut off in the middle
            raise DataError(
                f"{path}: cannot read its messages ({type(err).__name__}: {err}); is it truncated?"
            ) from None
        empty = [t for t, log in logs.items() if not log.stamps]
        if empty:
            raise DataError(f"{path}: no messages on {', '.join(empty)} (an empty or cut-off recording?)")
        for log in logs.values():
            order = np.argsort(log.stamps, kind="stable")
            log.stamps = list(np.asarray(log.stamps)[order])
            log.values = {k: [v[i] for i in order] for k, v in log.values.items()}
        return topics, logs, reader
    except BaseException:
        reader.close()
        raise


def step_times(logs: dict[str, TopicLog], period: float, where: str) -> np.ndarray:
    """The resampling grid of a bag's topics (see the module docstring), `(T,)`."""
    first = max(log.stamps[0] for log in logs.values())
    last = min(log.stamps[-1] for log in logs.values())
    if last < first:
        raise DataError(f"{where}: the mapped topics never overlap in time (one ends before another starts)")
    return grid(first, last, period)


def import_bag(
    path: str | Path, config: Config, condition: str, root: str | Path, suffix: str = ".parquet"
) -> Imported:
    """One bag -> the episode `root/condition/<bag name><suffix>` (see the module docstring).

    Image signals' topics are decoded onto the same grid and written as the episode's frames (SPEC section 11: an
    array in the `.npz`, a PNG folder beside a `.csv` / `.parquet`).
    """
    path = Path(path)
    if suffix not in EPISODE_SUFFIXES:
        raise DataError(f"--format {suffix[1:]!r}: use csv, parquet or npz")
    topics, logs, reader = read_topics(path, config)
    try:
        times = step_times(logs, topics.period, str(path))
        need = min_length(config)
        if len(times) < need:
            raise DataError(
                f"{path}: {len(times)} steps of {topics.period} s where all mapped topics have messages; a training "
                f"window needs {need} (n_burn + n_step + 1)"
            )
        stale_any = np.zeros(len(times), bool)
        stale, skipped, picked = {}, {}, {}
        for topic, log in logs.items():
            idx = newest(np.asarray(log.stamps), times)
            no_fresh = np.r_[False, idx[1:] == idx[:-1]]
            stale[topic], stale_any = int(no_fresh.sum()), stale_any | no_fresh
            skipped[topic] = int(idx[-1] - idx[0] + 1 - len(np.unique(idx)))
            picked[topic] = idx
        frames = {
            name: _frames_at(reader, path, config.signal(name), e, picked[e.topic]) for name, e in topics.images.items()
        }
    finally:
        reader.close()
    values = {e.signal: np.stack(logs[e.topic].values[e.signal])[picked[e.topic]] for e in topics.numeric_entries}
    # An image signal's latent columns are not data (the frames are): any value, here NaN.
    x = np.concatenate([values.get(s.name, np.full((len(times), s.dim), np.nan)) for s in config.ordered], axis=1)
    name = path.name.removesuffix(".bag") if path.is_file() else path.name
    out = Path(root) / condition / f"{name}{suffix}"
    write_episode(out, x, config, {"time": times, "stale": stale_any.astype(np.int8)}, frames=frames)
    return Imported(out, len(times), stale, skipped, float(times[0]))


def _frames_at(reader, path: Path, signal, entry: rosmsg.Entry, idx: np.ndarray) -> np.ndarray:
    """The frames of an image topic's messages number `idx` `(T,)`, decoded once each: `(T, H, W, C)` uint8.

    `C` is the image signal's channels (grey signals: Pillow's conversion of the decoded RGB).
    """
    conn = next(c for c in reader.connections if c.topic == entry.topic)
    wanted, decoded = set(idx.tolist()), {}
    grey = signal.frame_shape[2] == 1
    for i, (c, _, raw) in enumerate(reader.messages(connections=[conn])):
        if i in wanted:
            where = f"{path}: {entry.where}, message {i}"
            frame = rosmsg.decode_image(reader.deserialize(raw, c.msgtype), entry.type, where)
            decoded[i] = rosmsg.grey(frame) if grey else frame
    shapes = {f.shape for f in decoded.values()}
    if len(shapes) > 1:
        raise DataError(f"{path}: {entry.where}: frames of different sizes {sorted(shapes)}")
    return np.stack([decoded[i] for i in idx])


def bag_frames(path: str | Path, config: Config, signal: str) -> tuple[np.ndarray, np.ndarray]:
    """The frames of an image signal's topic on the bag's step grid: (`(T, H, W, C)` uint8, step times `(T,)`).

    The same grid and hold-the-newest rule as the numeric signals of `import_bag` (which writes these frames with
    the episode); every frame is decoded once.
    """
    path = Path(path)
    topics, logs, reader = read_topics(path, config)
    try:
        if signal not in topics.images:
            raise ConfigError(f"{signal!r} is not an image signal mapped in ros.state")
        entry = topics.images[signal]
        times = step_times(logs, topics.period, str(path))
        idx = newest(np.asarray(logs[entry.topic].stamps), times)
        return _frames_at(reader, path, config.signal(signal), entry, idx), times
    finally:
        reader.close()


# -- writing bags ------------------------------------------------------------------------------------------------
class BagWriter:
    """Messages of the supported types into a rosbag1 file or a rosbag2 folder (sqlite3 or MCAP)."""

    def __init__(self, path: str | Path, storage: str = "bag"):
        get_typestore, stores = _rosbags()
        if storage not in STORAGES:
            raise ConfigError(f"--storage {storage!r}: use one of {', '.join(STORAGES)}")
        self.path, self.storage = Path(path), storage
        self.ros1 = storage == "bag"
        self.typestore = get_typestore(stores.ROS1_NOETIC if self.ros1 else stores.ROS2_HUMBLE)
        if self.path.exists():
            raise DataError(f"{self.path}: already exists; choose another output or remove it")
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self.writer = Writer(self.path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer(self.path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.connections: dict[str, Any] = {}

    def new(self, msg_type: rosmsg.MsgType | str, stamp: float) -> Any:
        """An empty message of `msg_type` (every field at its default), its header (if any) stamped `stamp`."""
        name = msg_type if isinstance(msg_type, str) else msg_type.name
        msg = self._default(rosmsg.normalize(name).replace("/", "/msg/", 1))
        if hasattr(msg, "header"):
            msg.header.stamp = self._time(stamp)
        return msg

    def _time(self, stamp: float):
        sec = int(np.floor(stamp))
        return self.typestore.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp - sec) * 1e9))

    def _default(self, typename: str) -> Any:
        from rosbags.typesys.store import Nodetype

        fields = self.typestore.fielddefs[typename][1]
        kwargs = {}
        for name, (kind, detail) in fields:
            if kind == Nodetype.NAME:
                kwargs[name] = self._default(detail)
            elif kind == Nodetype.BASE:
                kwargs[name] = "" if detail[0] == "string" else 0
            elif kind in (Nodetype.SEQUENCE, Nodetype.ARRAY):
                (sub_kind, sub), count = detail
                if sub_kind == Nodetype.BASE and sub[0] != "string":
                    kwargs[name] = np.zeros(count if kind == Nodetype.ARRAY else 0, _NUMPY[sub[0]])
                else:
                    kwargs[name] = [self._default(sub) if sub_kind == Nodetype.NAME else ""] * (
                        count if kind == Nodetype.ARRAY else 0
                    )
        return self.typestore.types[typename](**kwargs)

    def write(self, topic: str, msg: Any, stamp: float) -> None:
        """Log `msg` on `topic` at bag time `stamp` (s)."""
        typename = msg.__msgtype__
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, typename, typestore=self.typestore)
        serialize = self.typestore.serialize_ros1 if self.ros1 else self.typestore.serialize_cdr
        self.writer.write(self.connections[topic], round(stamp * 1e9), serialize(msg, typename))

    def close(self) -> None:
        """Finish the bag (its index and metadata)."""
        self.writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_NUMPY = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "uint8": np.uint8,
    "int8": np.int8,
    "uint16": np.uint16,
    "int16": np.int16,
    "uint32": np.uint32,
    "int32": np.int32,
    "uint64": np.uint64,
    "int64": np.int64,
    "float32": np.float32,
    "float64": np.float64,
}


def _float_array(writer: BagWriter, values: np.ndarray, stamp: float) -> Any:
    msg = writer.new("std_msgs/Float64MultiArray", stamp)
    msg.data = np.asarray(values, np.float64)
    return msg


def export_bag(
    model,
    episode_path: str | Path,
    output: str | Path,
    storage: str = "bag",
    p: np.ndarray | None = None,
    config: Config | None = None,
) -> dict[str, int]:
    """Write an episode's commands and the model's view of it into a bag; returns messages per topic.

    Step `t`'s command goes on the command topics at the episode's `time[t]` (or `t * period` without a `time`
    column); the one-step prediction of row `t` (from the rows before it, PB `p`, default the model's current), the
    PB and the anomaly scores of row `t` are stamped `time[t]` too, so they sit beside the observation they predict.
    """
    from dpmpb.data import load_episode

    config = config or model.config
    topics = rosmsg.TopicMap(config)
    episode = load_episode(episode_path, config, min_rows=2, encoders=model.autoencoders)
    table = read_table(Path(episode_path))
    times = np.asarray(table["time"], np.float64) if "time" in table else np.arange(len(episode)) * topics.period
    p = np.asarray(model.p if p is None else p, np.float32)
    pred = model.one_step(episode.x, p)
    ns = topics.ros.namespace.rstrip("/")
    s_dim = config.s_dim
    counts: dict[str, int] = {}
    detection = None
    if model.anomaly:
        from dpmpb.anomaly import AnomalyDetector

        detection = AnomalyDetector.from_model(model).detect(episode.x, p)
    with BagWriter(output, storage) as writer:

        def put(topic: str, msg: Any, stamp: float) -> None:
            writer.write(topic, msg, stamp)
            counts[topic] = counts.get(topic, 0) + 1

        scored = {} if detection is None else {int(row): i for i, row in enumerate(detection.steps)}
        for t, stamp in enumerate(times):
            for topic, msg in topics.command_messages(episode.x[t, s_dim:], writer.new, stamp).items():
                put(topic, msg, stamp)
            put(f"{ns}/pb", _float_array(writer, p, stamp), stamp)
            if t == 0:
                continue
            for name, sl in model.output_slices().items():
                if config.signal(name).kind == "state":
                    put(f"{ns}/prediction/{name}", _float_array(writer, pred[t - 1, sl], stamp), stamp)
            if t in scored:
                scores = {"": detection.distances} | {f"/{k}": v for k, v in detection.per_signal.items()}
                for suffix, values in scores.items():
                    msg = writer.new("std_msgs/Float64", stamp)
                    msg.data = float(values[scored[t]])
                    put(f"{ns}/anomaly{suffix}", msg, stamp)
    return counts
