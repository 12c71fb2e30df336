"""What dpmpb knows about ROS message types, shared by the live node, the bag import and the bag export.

No ROS import here: a message is any object with the type's attributes, so the same code reads and fills the
messages of rospy (genpy classes), of the `rosbags` library (dataclasses) and of Debian's `rosbag`.

Field syntax of a topic-map entry (`ros.state` / `ros.command` in the config):

| type | `field` | values |
|---|---|---|
| `sensor_msgs/JointState` | `position` (default), `velocity`, `effort` | one per joint (`index`, `names` pick) |
| `std_msgs/Float64MultiArray`, `std_msgs/Float32MultiArray` | `data` (default) | all of `data` (`index` picks) |
| `std_msgs/Float64` | `data` (default) | one |
| `geometry_msgs/Twist` | `linear`, `angular` (x, y, z) or leaves (`linear.x`); a list concatenates | 3 per vector |
| `sensor_msgs/Image`, `sensor_msgs/CompressedImage` | none | one frame `(H, W, 3)` uint8, for an image signal |

`index` selects from the values in order (absent: all of them); `names` (JointState only) selects joints by their
names in each message's `name` list. Type names are accepted in the ROS 1 form (`sensor_msgs/JointState`) and the
ROS 2 form (`sensor_msgs/msg/JointState`).
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpmpb.errors import DataError

XYZ = ("x", "y", "z")


@dataclass(frozen=True)
class MsgType:
    """One supported message type: which fields hold numbers and how many."""

    name: str
    """ROS 1 form, `package/Type`."""
    arrays: tuple[str, ...] = ()
    """Variable-length numeric arrays (one value per element)."""
    vectors: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Nested fixed-size vectors: field -> its leaves (`linear` -> x, y, z)."""
    scalars: tuple[str, ...] = ()
    """Single numbers at the top level."""
    default: tuple[str, ...] = ()
    """The field(s) read when an entry names none."""
    image: str | None = None
    """`raw` or `compressed` for image messages, else None."""
    float32: bool = False
    """The arrays hold float32 (written as such)."""

    @property
    def ros2(self) -> str:
        """The ROS 2 form, `package/msg/Type` (also the `rosbags` type name)."""
        package, _, name = self.name.partition("/")
        return f"{package}/msg/{name}"

    def fields(self) -> list[str]:
        """Every field name an entry may give."""
        out = list(self.arrays) + list(self.scalars)
        for v, leaves in self.vectors.items():
            out += [v] + [f"{v}.{c}" for c in leaves]
        return out

    def length(self, name: str) -> int | None:
        """Values a field gives: fixed for vectors and scalars, None for arrays (known from the message)."""
        if name in self.arrays:
            return None
        if name in self.vectors:
            return len(self.vectors[name])
        return 1


TYPES: dict[str, MsgType] = {
    t.name: t
    for t in (
        MsgType("sensor_msgs/JointState", arrays=("position", "velocity", "effort"), default=("position",)),
        MsgType("std_msgs/Float64MultiArray", arrays=("data",), default=("data",)),
        MsgType("std_msgs/Float32MultiArray", arrays=("data",), default=("data",), float32=True),
        MsgType("std_msgs/Float64", scalars=("data",), default=("data",)),
        MsgType("geometry_msgs/Twist", vectors={"linear": XYZ, "angular": XYZ}, default=("linear", "angular")),
        MsgType("sensor_msgs/Image", image="raw"),
        MsgType("sensor_msgs/CompressedImage", image="compressed"),
    )
}
"""The supported message types by ROS 1 name."""

STRING = "std_msgs/String"
"""The type of the node's condition topics (not a signal type)."""


def normalize(type_name: str) -> str:
    """`sensor_msgs/msg/JointState` or `sensor_msgs/JointState` -> `sensor_msgs/JointState`."""
    parts = type_name.strip().split("/")
    if len(parts) == 3 and parts[1] == "msg":
        parts = [parts[0], parts[2]]
    return "/".join(parts)


def lookup(type_name: str) -> MsgType | None:
    """The supported type of that name (either form), or None."""
    return TYPES.get(normalize(type_name))


def field_list(msg_type: MsgType, given: str | list[str] | None) -> tuple[str, ...]:
    """The fields an entry reads: as given (one or a list), or the type's default."""
    if given is None:
        return msg_type.default
    return (given,) if isinstance(given, str) else tuple(given)


def fixed_length(msg_type: MsgType, fields: tuple[str, ...]) -> int | None:
    """Total values of `fields`, None when one of them is a variable-length array."""
    lengths = [msg_type.length(f) for f in fields]
    return None if any(n is None for n in lengths) else sum(lengths)


# -- reading ---------------------------------------------------------------------------------------------------
def _get(msg: Any, path: str) -> Any:
    for part in path.split("."):
        msg = getattr(msg, part)
    return msg


def read_values(msg: Any, msg_type: MsgType, fields: tuple[str, ...]) -> np.ndarray:
    """All values of `fields` in `msg`, concatenated, `(n,)` float64."""
    out = []
    for f in fields:
        if f in msg_type.vectors:
            out += [float(_get(msg, f"{f}.{c}")) for c in msg_type.vectors[f]]
        elif f in msg_type.arrays:
            out += list(np.asarray(_get(msg, f), np.float64).ravel())
        else:
            out.append(float(_get(msg, f)))
    return np.asarray(out, np.float64)


def select(
    values: np.ndarray,
    msg: Any,
    index: list[int] | None,
    names: list[str] | None,
    where: str,
) -> np.ndarray:
    """The values an entry keeps: by `index`, by joint `names` (the message's `name` list) or all.

    Raises a `DataError` naming `where` (topic and field) for an index beyond the message or a missing joint.
    """
    if names is not None:
        have = list(getattr(msg, "name", []) or [])
        missing = [n for n in names if n not in have]
        if missing:
            raise DataError(f"{where}: joint(s) {', '.join(missing)} not in the message's names {have}")
        index = [have.index(n) for n in names]
    if index is None:
        return values
    bad = [i for i in index if i >= len(values)]
    if bad:
        raise DataError(
            f"{where}: index {bad[0]} is out of range: the message has {len(values)} value(s); fix the entry's index"
        )
    return values[np.asarray(index, int)]


# -- writing ---------------------------------------------------------------------------------------------------
def write_values(msg: Any, msg_type: MsgType, fields: tuple[str, ...], values: np.ndarray) -> None:
    """Set `fields` of `msg` from `values` (their concatenation, as `read_values` gives them)."""
    values = np.asarray(values, np.float64)
    i = 0
    for f in fields:
        if f in msg_type.vectors:
            target = _get(msg, f)
            for c in msg_type.vectors[f]:
                setattr(target, c, float(values[i]))
                i += 1
        elif f in msg_type.arrays:
            _set(msg, f, _array(msg, f, values[i:], msg_type.float32))
            i = len(values)
        else:
            _set(msg, f, float(values[i]))
            i += 1


def _set(msg: Any, path: str, value: Any) -> None:
    head, _, leaf = path.rpartition(".")
    setattr(_get(msg, head) if head else msg, leaf, value)


def _array(msg: Any, path: str, values: np.ndarray, float32: bool) -> Any:
    """`values` in the container type the message uses: numpy for `rosbags`, a list for genpy."""
    current = _get(msg, path)
    if isinstance(current, np.ndarray):
        return values.astype(np.float32 if float32 else np.float64)
    return [float(v) for v in values]


def fill_array(length: int, parts: list[tuple[list[int] | None, np.ndarray]]) -> np.ndarray:
    """One array field assembled from entries that each write their values at their `index` (None: from 0)."""
    out = np.zeros(length)
    for index, values in parts:
        out[np.arange(len(values)) if index is None else np.asarray(index, int)] = values
    return out


# -- images ----------------------------------------------------------------------------------------------------
RAW_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "8UC3", "mono16", "16UC1")
"""`sensor_msgs/Image` encodings `decode_image` turns into RGB frames."""


def decode_image(msg: Any, msg_type: MsgType | str, where: str = "image") -> np.ndarray:
    """An image message as an RGB frame `(H, W, 3)` uint8.

    Raw images: `rgb8`, `bgr8` (channels swapped), `rgba8`, `bgra8` (alpha dropped), `mono8` / `8UC1` (grey,
    repeated into three channels), `8UC3` (taken as bgr8, OpenCV's order), `mono16` / `16UC1` (scaled linearly from
    [0, 65535] to [0, 255], then grey). Row padding (`step` larger than the row) is dropped. Compressed images: any
    format Pillow reads (jpeg, png). Anything else raises a `DataError` naming `where`.
    """
    msg_type = lookup(msg_type) if isinstance(msg_type, str) else msg_type
    if msg_type is None or msg_type.image is None:
        raise DataError(f"{where}: not an image message type")
    if msg_type.image == "compressed":
        return decode_compressed(bytes(_buffer(msg.data)), where)
    encoding = str(msg.encoding)
    if encoding not in RAW_ENCODINGS:
        raise DataError(f"{where}: image encoding {encoding!r} is not supported; use one of {', '.join(RAW_ENCODINGS)}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    depth = 2 if encoding in ("mono16", "16UC1") else 1
    channels = {"rgba8": 4, "bgra8": 4, "rgb8": 3, "bgr8": 3, "8UC3": 3}.get(encoding, 1)
    data = _buffer(msg.data)
    if step < w * channels * depth or len(data) < h * step:
        raise DataError(
            f"{where}: image of {w}x{h} {encoding} needs {h} rows of at least {w * channels * depth} bytes, got "
            f"step {step} and {len(data)} bytes (truncated message?)"
        )
    rows = data[: h * step].reshape(h, step)[:, : w * channels * depth]
    if depth == 2:
        order = ">" if int(getattr(msg, "is_bigendian", 0)) else "<"
        grey = rows.copy().view(f"{order}u2").reshape(h, w)
        return np.repeat(((grey.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)[..., None], 3, axis=2)
    pixels = rows.reshape(h, w, channels)
    if channels == 1:
        return np.repeat(pixels, 3, axis=2)
    if encoding in ("bgr8", "bgra8", "8UC3"):
        pixels = pixels[..., [2, 1, 0]]
    return np.ascontiguousarray(pixels[..., :3])


def grey(frame: np.ndarray) -> np.ndarray:
    """An RGB frame `(H, W, 3)` as grey `(H, W, 1)` uint8, as Pillow converts it (a grey image's RGB gives it back)."""
    from PIL import Image

    return np.asarray(Image.fromarray(frame).convert("L"), np.uint8)[..., None]


def decode_compressed(data: bytes, where: str = "image") -> np.ndarray:
    """JPEG or PNG bytes as an RGB frame `(H, W, 3)` uint8."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as img:
            return np.asarray(img.convert("RGB"), np.uint8)
    except (UnidentifiedImageError, OSError) as err:
        raise DataError(f"{where}: cannot decode the compressed image ({err})") from None


def _buffer(data: Any) -> np.ndarray:
    if isinstance(data, np.ndarray):
        return data.astype(np.uint8, copy=False).ravel()
    return np.frombuffer(bytes(data), np.uint8)


def encode_image(msg: Any, msg_type: MsgType, frame: np.ndarray, fmt: str = "png") -> None:
    """Fill an image message from an RGB frame `(H, W, 3)` or a grey one `(H, W)` / `(H, W, 1)`, uint8.

    Raw: rgb8 (grey: mono8); compressed: `fmt` (png or jpeg).
    """
    frame = np.ascontiguousarray(frame, np.uint8)
    if frame.ndim == 3 and frame.shape[2] == 1:
        frame = frame[..., 0]
    if msg_type.image == "compressed":
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(frame).save(buf, format=fmt.upper())
        msg.format = fmt
        msg.data = _bytes_like(msg.data, buf.getvalue())
        return
    channels = 1 if frame.ndim == 2 else 3
    msg.height, msg.width = frame.shape[:2]
    msg.encoding, msg.is_bigendian, msg.step = ("mono8" if channels == 1 else "rgb8"), 0, frame.shape[1] * channels
    msg.data = _bytes_like(msg.data, frame.tobytes())


def _bytes_like(current: Any, raw: bytes) -> Any:
    return np.frombuffer(raw, np.uint8).copy() if isinstance(current, np.ndarray) else raw


# -- the topic map ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Entry:
    """One validated `ros.state` / `ros.command` entry."""

    signal: str
    topic: str
    type: MsgType
    fields: tuple[str, ...]
    index: list[int] | None
    names: list[str] | None
    dim: int
    """The signal's dimension (for an image signal: 0, it gives a frame)."""

    @property
    def where(self) -> str:
        """How errors name it."""
        fields = f" {', '.join(self.fields)}" if self.fields else ""
        return f"topic {self.topic} ({self.type.name}{fields}, signal {self.signal})"

    def read(self, msg: Any) -> np.ndarray:
        """The signal's values `(dim,)` from a message of this entry's topic."""
        values = select(read_values(msg, self.type, self.fields), msg, self.index, self.names, self.where)
        if len(values) != self.dim:
            raise DataError(
                f"{self.where}: the message has {len(values)} value(s) but signal {self.signal!r} has dim {self.dim}; "
                "pick the right ones with index: [...] (or names: for a JointState)"
            )
        return values


NewMessage = Any
"""A callable `(MsgType, stamp seconds) -> empty message` (rospy's or the `rosbags` classes, header stamped)."""


class TopicMap:
    """The config's `ros` section, resolved: which topic gives or takes which part of `x = (s, u)`.

    `state(latest)` / `command(latest)` read the numeric states `(S_numeric,)` / `u` `(U,)` from the newest message
    of each topic; `command_messages(u)` / `state_messages(s)` build the messages to publish or to write to a bag.
    Image signals' entries are kept apart in `images` (signal -> entry); they give frames, not values (`frames`,
    `image_messages`).
    """

    def __init__(self, config, ros=None):
        from dpmpb.errors import ConfigError

        ros = ros or config.ros
        if ros is None:
            raise ConfigError(
                "the config has no ros section: add ros: {period: ..., state: [...], command: [...]} (docs/ros.md)"
            )
        self.ros = ros
        by_signal = {e.signal: e for e in [*ros.state, *ros.command]}

        def entry(name: str, dim: int) -> Entry:
            e = by_signal[name]
            msg_type = lookup(e.type)
            fields = () if msg_type.image else field_list(msg_type, e.field)
            return Entry(name, e.topic, msg_type, fields, e.index, e.names, dim)

        self.images = {s.name: entry(s.name, 0) for s in config.images}
        self.cameras = {s.name: s.camera for s in config.images}
        """Image signal -> the camera key its frame goes under in an observation (`Observation.frames`)."""
        self._grey = {s.name: s.frame_shape[2] == 1 for s in config.images}
        self.state_entries = [entry(s.name, s.dim) for s in config.numeric_states]
        self.command_entries = [entry(s.name, s.dim) for s in config.controls]

    @property
    def numeric_entries(self) -> list[Entry]:
        """The entries that give values (numeric states, then commands), in `x`'s order."""
        return [*self.state_entries, *self.command_entries]

    @property
    def period(self) -> float:
        """The control period (s)."""
        return self.ros.period

    @staticmethod
    def _topics(entries: list[Entry]) -> dict[str, MsgType]:
        return {e.topic: e.type for e in entries}

    @property
    def state_topics(self) -> dict[str, MsgType]:
        """Topic -> type of every topic the state (numeric and image) comes from."""
        return self._topics([*self.state_entries, *self.images.values()])

    @property
    def command_topics(self) -> dict[str, MsgType]:
        """Topic -> type of every command topic."""
        return self._topics(self.command_entries)

    @staticmethod
    def _read(entries: list[Entry], latest: dict[str, Any]) -> np.ndarray:
        return np.concatenate([e.read(latest[e.topic]) for e in entries]) if entries else np.zeros(0)

    def state(self, latest: dict[str, Any]) -> np.ndarray:
        """The numeric states `(S_numeric,)` (`Config.numeric_states`) from the newest message of every state topic.

        `latest`: topic -> message. Image signals' topics give frames instead (`frames`).
        """
        return self._read(self.state_entries, latest)

    def frames(self, latest: dict[str, Any]) -> dict[str, np.ndarray]:
        """Camera key -> the decoded frame `(H, W, 3)` uint8 of every image signal (`latest`: topic -> message)."""
        out = {}
        for name, e in self.images.items():
            frame = decode_image(latest[e.topic], e.type, e.where)
            out[self.cameras[name]] = grey(frame) if self._grey[name] else frame
        return out

    def image_messages(self, frames: dict[str, np.ndarray], new: NewMessage, stamp: float) -> dict[str, Any]:
        """Messages carrying the frames (camera key -> `(H, W, 3)` uint8) on the image topics (a simulated camera)."""
        out = {}
        for name, e in self.images.items():
            msg = new(e.type, stamp)
            encode_image(msg, e.type, frames[self.cameras[name]])
            out[e.topic] = msg
        return out

    def command(self, latest: dict[str, Any]) -> np.ndarray:
        """`u` `(U,)` read back from the newest message of every command topic."""
        return self._read(self.command_entries, latest)

    def state_messages(self, s: np.ndarray, new: NewMessage, stamp: float) -> dict[str, Any]:
        """Messages carrying `s` `(S,)` on the state topics (a simulated robot, an export)."""
        return self._messages(self.state_entries, s, new, stamp)

    def command_messages(self, u: np.ndarray, new: NewMessage, stamp: float) -> dict[str, Any]:
        """Messages carrying `u` `(U,)` on the command topics."""
        return self._messages(self.command_entries, u, new, stamp)

    @staticmethod
    def _messages(entries: list[Entry], x: np.ndarray, new: NewMessage, stamp: float) -> dict[str, Any]:
        x = np.asarray(x, np.float64)
        offsets = np.cumsum([0] + [e.dim for e in entries])
        by_topic: dict[str, list[tuple[Entry, np.ndarray]]] = {}
        for e, a, b in zip(entries, offsets[:-1], offsets[1:], strict=True):
            by_topic.setdefault(e.topic, []).append((e, x[a:b]))
        out = {}
        for topic, parts in by_topic.items():
            msg_type = parts[0][0].type
            msg = new(msg_type, stamp)
            joints = list(dict.fromkeys(n for e, _ in parts for n in e.names or []))
            if joints:
                msg.name = joints
            per_field: dict[str, list[tuple[list[int] | None, np.ndarray]]] = {}
            for e, values in parts:
                index = [joints.index(n) for n in e.names] if e.names else e.index
                if msg_type.length(e.fields[0]) is None:  # an array field stands alone in its entry
                    per_field.setdefault(e.fields[0], []).append((index, values))
                    continue
                # fixed-size fields: position p of their concatenation is field f's value p - offset(f)
                positions = np.arange(len(values)) if index is None else np.asarray(index, int)
                offset = 0
                for f in e.fields:
                    n = msg_type.length(f)
                    mine = (positions >= offset) & (positions < offset + n)
                    if mine.any():
                        per_field.setdefault(f, []).append(((positions[mine] - offset).tolist(), values[mine]))
                    offset += n
            for f, chunks in per_field.items():
                n = msg_type.length(f)
                if n is None:
                    n = max((max(i) + 1 if i is not None else len(v)) for i, v in chunks)
                write_values(msg, msg_type, (f,), fill_array(n, chunks))
            out[topic] = msg
        return out
