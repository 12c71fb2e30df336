"""The ros: section of the config, the topic map over messages, and image decoding (no ROS needed)."""

from __future__ import annotations

import copy
import io
from types import SimpleNamespace

import numpy as np
import pytest

from dpmpb import rosmsg
from dpmpb.config import config_from_dict
from dpmpb.errors import ConfigError, DataError

SIGNALS = [
    {"name": "pos", "kind": "state", "dim": 3},
    {"name": "vel", "kind": "state", "dim": 3},
    {"name": "act", "kind": "control", "dim": 2, "min": -1.0, "max": 1.0},
]
ISSUE_FORM = {
    "period": 0.05,
    "state": [
        {"signal": "pos", "topic": "/joint_states", "type": "sensor_msgs/JointState", "field": "position",
         "index": [0, 1, 2]},
        {"signal": "vel", "topic": "/joint_states", "type": "sensor_msgs/JointState", "field": "velocity"},
    ],
    "command": [{"signal": "act", "topic": "/cmd", "type": "std_msgs/Float64MultiArray", "field": "data"}],
}  # fmt: skip


def config(ros=ISSUE_FORM, signals=SIGNALS):
    return config_from_dict({"signals": signals, "ros": ros}, "robot.yaml")


def joint_state(position=(), velocity=(), effort=(), name=()):
    return SimpleNamespace(name=list(name), position=list(position), velocity=list(velocity), effort=list(effort))


def test_the_issue_form_is_accepted_and_reads_a_joint_state():
    topics = rosmsg.TopicMap(config())
    msg = joint_state(position=[1, 2, 3, 4], velocity=[5, 6, 7])
    np.testing.assert_array_equal(topics.state({"/joint_states": msg}), [1, 2, 3, 5, 6, 7])
    assert list(topics.state_topics) == ["/joint_states"] and list(topics.command_topics) == ["/cmd"]


def edit(path, **changes):
    ros = copy.deepcopy(ISSUE_FORM)
    section, i = path
    ros[section][i].update(changes)
    return ros


@pytest.mark.parametrize(
    ("ros", "message"),
    [
        (edit(("state", 0), type="sensor_msgs/JointStat"), "ros.state[0] (pos): unknown message type"),
        (edit(("state", 0), field="positon"), "has no field 'positon'; did you mean 'position'?"),
        (edit(("state", 0), index=[0, 1]), "ros.state[0] (pos): 2 indices but signal 'pos' has dim 3"),
        (edit(("state", 1), signal="pos"), "ros.state[1] (pos): signal 'pos' is mapped twice"),
        (edit(("state", 1), signal="speed"), "ros.state[1] (speed): unknown signal 'speed'"),
        (edit(("command", 0), signal="vel"), "ros.command[0] (vel): 'vel' is a state signal"),
        (
            edit(("command", 0), type="geometry_msgs/Twist", field="linear", index=[0, 3]),
            "ros.command[0] (act): index 3 is out of range: linear has 3 value(s)",
        ),
        (edit(("command", 0), type="geometry_msgs/Twist", field="angular"), "3 values but signal 'act' has dim 2"),
        (
            edit(("state", 0), type="sensor_msgs/Image", field=None, index=None),
            "sensor_msgs/Image carries camera frames, but 'pos' is a numeric state signal",
        ),
        (edit(("state", 0), names=["a", "b", "c"]), "give index or names, not both"),
        (edit(("state", 0), extra=1), "ros.state[0] (pos).extra: unknown key 'extra'"),
        (edit(("state", 1), topic="/cmd"), "ros.command[0] (act): topic /cmd is also mapped as sensor_msgs/JointState"),
        ({"period": 0.05, "state": ISSUE_FORM["state"]}, "ros: no topic for signal(s) act"),
        ({**ISSUE_FORM, "period": 0}, "ros.period"),
    ],
)
def test_every_bad_entry_is_refused_by_name(ros, message):
    with pytest.raises(ConfigError) as err:
        config(ros)
    assert "robot.yaml" in str(err.value) and message in str(err.value)


def test_command_topics_shared_by_signals_need_disjoint_indices():
    signals = [*SIGNALS, {"name": "grip", "kind": "control", "dim": 1, "min": 0.0, "max": 1.0}]
    ros = copy.deepcopy(ISSUE_FORM)
    ros["command"][0]["index"] = [0, 1]
    ros["command"].append({"signal": "grip", "topic": "/cmd", "type": "std_msgs/Float64MultiArray", "index": [1]})
    with pytest.raises(ConfigError, match=r"grip and act both write /cmd data\[1\]"):
        config(ros, signals)
    ros["command"][1]["index"] = [2]
    topics = rosmsg.TopicMap(config(ros, signals))
    msg = topics.command_messages(np.array([0.1, 0.2, 0.3]), lambda t, stamp: SimpleNamespace(layout=0, data=[]), 0)
    assert msg["/cmd"].data == [0.1, 0.2, 0.3]
    np.testing.assert_array_equal(topics.command(msg), [0.1, 0.2, 0.3])


def test_an_index_beyond_the_message_is_refused_when_it_arrives():
    topics = rosmsg.TopicMap(config())
    with pytest.raises(DataError, match=r"topic /joint_states .*position.*index 2 is out of range: the message has 2"):
        topics.state({"/joint_states": joint_state(position=[1, 2], velocity=[5, 6, 7])})
    with pytest.raises(DataError, match=r"the message has 2 value.* signal 'vel' has dim 3"):
        topics.state({"/joint_states": joint_state(position=[1, 2, 3], velocity=[5, 6])})


def test_twist_fields_joint_names_and_round_trips_through_messages():
    signals = [
        {"name": "v", "kind": "state", "dim": 2},
        {"name": "q", "kind": "state", "dim": 2},
        {"name": "F", "kind": "state", "dim": 1},
        {"name": "cmd", "kind": "control", "dim": 2, "min": -1.0, "max": 1.0},
    ]
    ros = {
        "period": 0.1,
        "state": [
            {"signal": "v", "topic": "/odom", "type": "geometry_msgs/msg/Twist", "field": ["linear.x", "angular.z"]},
            {"signal": "q", "topic": "/js", "type": "sensor_msgs/JointState", "names": ["elbow", "wrist"]},
            {"signal": "F", "topic": "/force", "type": "std_msgs/Float64"},
        ],
        "command": [{"signal": "cmd", "topic": "/cmd_vel", "type": "geometry_msgs/Twist", "field": "linear",
                     "index": [0, 2]}],
    }  # fmt: skip
    topics = rosmsg.TopicMap(config(ros, signals))

    def new(t, stamp):
        vec = lambda: SimpleNamespace(x=0.0, y=0.0, z=0.0)
        return {
            "geometry_msgs/Twist": lambda: SimpleNamespace(linear=vec(), angular=vec()),
            "sensor_msgs/JointState": lambda: joint_state(),
            "std_msgs/Float64": lambda: SimpleNamespace(data=0.0),
        }[t.name]()

    s = np.array([0.5, -0.25, 1.0, 2.0, 7.0])
    messages = topics.state_messages(s, new, 0.0)
    assert messages["/js"].name == ["elbow", "wrist"] and messages["/odom"].angular.z == -0.25
    np.testing.assert_array_equal(topics.state(messages), s)
    reordered = joint_state(position=[9.0, 2.0, 1.0], name=["base", "wrist", "elbow"])
    np.testing.assert_array_equal(topics.state({**messages, "/js": reordered})[2:4], [1.0, 2.0])
    with pytest.raises(DataError, match=r"joint\(s\) elbow not in the message's names"):
        topics.state({**messages, "/js": joint_state(position=[1.0], name=["wrist"])})
    cmd = topics.command_messages(np.array([0.3, -0.4]), new, 0.0)["/cmd_vel"]
    assert (cmd.linear.x, cmd.linear.y, cmd.linear.z) == (0.3, 0.0, -0.4)


# -- images ------------------------------------------------------------------------------------------------------
FRAME = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3) * 3


def raw(encoding, pixels, pad=0, bigendian=0):
    pixels = np.ascontiguousarray(pixels)
    rows = pixels.reshape(pixels.shape[0], -1).view(np.uint8)
    data = np.concatenate([rows, np.full((rows.shape[0], pad), 255, np.uint8)], axis=1)
    h, w = pixels.shape[:2]
    return SimpleNamespace(
        height=h, width=w, encoding=encoding, step=data.shape[1], is_bigendian=bigendian, data=data.tobytes()
    )


@pytest.mark.parametrize(
    ("encoding", "pixels", "expected"),
    [
        ("rgb8", FRAME, FRAME),
        ("bgr8", FRAME[..., ::-1], FRAME),
        ("rgba8", np.concatenate([FRAME, np.full((4, 5, 1), 9, np.uint8)], axis=2), FRAME),
        ("bgra8", np.concatenate([FRAME[..., ::-1], np.full((4, 5, 1), 9, np.uint8)], axis=2), FRAME),
        ("mono8", FRAME[..., :1], np.repeat(FRAME[..., :1], 3, axis=2)),
        ("16UC1", FRAME[..., :1].astype("<u2") * 257, np.repeat(FRAME[..., :1], 3, axis=2)),
    ],
)
def test_raw_images_decode_to_rgb_frames(encoding, pixels, expected):
    msg = raw(encoding, pixels, pad=3)  # rows padded beyond the pixels: the padding is dropped
    out = rosmsg.decode_image(msg, "sensor_msgs/Image")
    assert out.dtype == np.uint8 and out.shape == (4, 5, 3)
    np.testing.assert_array_equal(out, expected)


def test_big_endian_depth_rosbags_arrays_and_refusals():
    big = raw("16UC1", FRAME[..., :1].astype(">u2") * 257, bigendian=1)
    np.testing.assert_array_equal(rosmsg.decode_image(big, "sensor_msgs/Image")[..., 0], FRAME[..., 0])
    as_array = raw("rgb8", FRAME)
    as_array.data = np.frombuffer(as_array.data, np.uint8)  # rosbags gives numpy arrays
    np.testing.assert_array_equal(rosmsg.decode_image(as_array, "sensor_msgs/Image"), FRAME)
    with pytest.raises(DataError, match="cam: image encoding 'yuv422' is not supported"):
        rosmsg.decode_image(raw("yuv422", FRAME), "sensor_msgs/Image", "cam")
    cut = raw("rgb8", FRAME)
    cut.data = cut.data[:-7]
    with pytest.raises(DataError, match="truncated message"):
        rosmsg.decode_image(cut, "sensor_msgs/Image")


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_images_decode(fmt):
    from PIL import Image

    smooth = np.broadcast_to(np.linspace(0, 250, 16, dtype=np.uint8)[None, :, None], (8, 16, 3)).copy()
    buf = io.BytesIO()
    Image.fromarray(smooth).save(buf, format=fmt.upper(), **({"quality": 95} if fmt == "jpeg" else {}))
    out = rosmsg.decode_image(SimpleNamespace(format=fmt, data=buf.getvalue()), "sensor_msgs/CompressedImage")
    assert out.shape == (8, 16, 3)
    assert np.abs(out.astype(int) - smooth).max() <= (0 if fmt == "png" else 8)
    with pytest.raises(DataError, match="cannot decode the compressed image"):
        rosmsg.decode_image(SimpleNamespace(format=fmt, data=b"not an image"), "sensor_msgs/CompressedImage")


def test_encode_then_decode_keeps_a_frame():
    for name in ("sensor_msgs/Image", "sensor_msgs/CompressedImage"):
        msg = SimpleNamespace(height=0, width=0, encoding="", is_bigendian=0, step=0, format="", data=b"")
        rosmsg.encode_image(msg, rosmsg.lookup(name), FRAME)
        np.testing.assert_array_equal(rosmsg.decode_image(msg, name), FRAME)
