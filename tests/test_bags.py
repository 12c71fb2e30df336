"""Bags in and out through rosbags: rosbag2 (sqlite3, MCAP) and rosbag1, resampling, refusals, training on bags."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="pip install -e '.[ros]' (scripts/test.sh does)")

from dpmpb import synthetic
from dpmpb.bags import BagWriter, export_bag, import_bag
from dpmpb.config import config_from_dict
from dpmpb.data import load_dataset, load_episode, read_table
from dpmpb.errors import DataError
from dpmpb.rosmsg import TopicMap

ROS = {
    "period": 0.1,
    "state": [
        {"signal": "q", "topic": "/pm/joint_states", "type": "sensor_msgs/JointState", "field": "position"},
        {"signal": "dq", "topic": "/pm/joint_states", "type": "sensor_msgs/JointState", "field": "velocity"},
    ],
    "command": [{"signal": "tau", "topic": "/pm/cmd", "type": "std_msgs/msg/Float64MultiArray"}],
}


def ros_config(**train):
    raw = synthetic.config(train=train or {"epochs": 20}).model_dump(mode="json")
    return config_from_dict(raw | {"ros": ROS})


def write_bag(path, x, storage, rng, drop=(), start=50.0):
    """One row a period as a robot logs it: the state, then the command 2 ms later, with 10 ms of jitter."""
    topics = TopicMap(ros_config())
    with BagWriter(path, storage) as bag:
        for k, row in enumerate(x):
            t = start + 0.1 * k + rng.uniform(-0.01, 0.01)
            if k not in drop:
                for topic, msg in topics.state_messages(row[:4], bag.new, t).items():
                    bag.write(topic, msg, t)
            for topic, msg in topics.command_messages(row[4:], bag.new, t + 0.002).items():
                bag.write(topic, msg, t + 0.002)
    return path


@pytest.mark.parametrize(("storage", "name"), [("sqlite3", "run_sqlite"), ("mcap", "run_mcap"), ("bag", "run1.bag")])
def test_bags_import_into_episodes_whose_values_match_the_messages(tmp_path, storage, name):
    rng = np.random.default_rng(1)
    x = synthetic.rollout(1.0, 80, rng)
    path = write_bag(tmp_path / name, x, storage, rng, drop={30, 31})
    result = import_bag(path, ros_config(), "m1", tmp_path / "data")
    episode = load_episode(result.path, ros_config())
    table = read_table(result.path)
    assert result.path.name == f"{name.removesuffix('.bag')}.parquet" and len(episode) >= 78
    # Values as logged: a step without a fresh state holds the newest one; nothing is interpolated.
    expected = x[: len(episode)].copy()
    expected[30:32, :4] = x[29, :4]
    np.testing.assert_array_equal(episode.x, expected)
    assert result.stale == {"/pm/joint_states": 2, "/pm/cmd": 0}
    np.testing.assert_array_equal(np.flatnonzero(table["stale"]), [30, 31])
    np.testing.assert_allclose(np.diff(table["time"]), 0.1)


def test_bags_without_a_topic_with_another_type_empty_or_truncated_are_refused(tmp_path):
    rng = np.random.default_rng(2)
    x = synthetic.rollout(1.0, 40, rng)
    good = write_bag(tmp_path / "good.bag", x, "bag", rng)
    cfg = ros_config()
    other = config_from_dict(cfg.model_dump(mode="json") | {"ros": {**ROS, "command": [{**ROS["command"][0],
                             "topic": "/pm/effort"}]}})  # fmt: skip
    with pytest.raises(DataError, match=r"good.bag: no topic /pm/effort in the bag \(its topics: /pm/cmd, /pm/joint"):
        import_bag(good, other, "m1", tmp_path / "data")
    wrong = config_from_dict(cfg.model_dump(mode="json") | {"ros": {**ROS, "command": [{**ROS["command"][0],
                             "type": "geometry_msgs/Twist", "field": ["linear.x", "linear.y"]}]}})  # fmt: skip
    with pytest.raises(DataError, match=r"topic /pm/cmd is std_msgs/Float64MultiArray in the bag, but the config maps"):
        import_bag(good, wrong, "m1", tmp_path / "data")
    with BagWriter(tmp_path / "empty.bag", "bag") as bag:
        bag.write("/pm/cmd", bag.new("std_msgs/Float64MultiArray", 1.0), 1.0)
    with pytest.raises(DataError, match=r"empty.bag: no topic /pm/joint_states"):
        import_bag(tmp_path / "empty.bag", cfg, "m1", tmp_path / "data")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(DataError, match=r"cut.bag: cannot read the rosbag1 file .* truncated"):
        import_bag(cut, cfg, "m1", tmp_path / "data")
    short = write_bag(tmp_path / "short.bag", x[:8], "bag", rng)
    with pytest.raises(DataError, match=r"short.bag: 7 steps .* a training window needs 16"):
        import_bag(short, cfg, "m1", tmp_path / "data")
    assert not (tmp_path / "data").exists()


def test_a_model_trained_on_imported_bags_recognises_a_held_out_bag(tmp_path):
    from dpmpb.online import OnlinePBUpdater
    from dpmpb.trainer import train

    cfg = ros_config(epochs=25, seed=0)
    rng = np.random.default_rng(3)
    storages = ["sqlite3", "mcap", "bag"]
    for cls in ("m0.5", "m4"):
        for i, storage in enumerate(storages):
            x = synthetic.rollout(synthetic.MASSES[cls], 200, rng)
            suffix = ".bag" if storage == "bag" else ""
            import_bag(write_bag(tmp_path / "bags" / f"{cls}-{i}{suffix}", x, storage, rng), cfg, cls, tmp_path / "d")
    model = train(load_dataset(tmp_path / "d", cfg), cfg)
    for cls in ("m0.5", "m4"):
        x = synthetic.rollout(synthetic.MASSES[cls], 150, rng)
        held_out = import_bag(write_bag(tmp_path / "held" / cls, x, "mcap", rng), cfg, cls, tmp_path / "held_out")
        episode = load_episode(held_out.path, cfg)
        assert list(OnlinePBUpdater(model).stream(episode.x))[-1].cls == cls

    # Export: the commands as logged, one prediction per step after the first, the PB on every step.
    out = tmp_path / "view"
    counts = export_bag(model, held_out.path, out, "mcap", model.class_pb("m4"))
    assert counts["/pm/cmd"] == len(episode) and counts["/dpmpb/prediction/q"] == len(episode) - 1
    assert counts["/dpmpb/pb"] == len(episode) and counts["/dpmpb/anomaly"] > 0
    back = import_bag(out, config_from_dict(cfg.model_dump(mode="json") | {"ros": {**ROS, "state": [
        {"signal": "q", "topic": "/dpmpb/prediction/q", "type": "std_msgs/Float64MultiArray"},
        {"signal": "dq", "topic": "/dpmpb/prediction/dq", "type": "std_msgs/Float64MultiArray"}]}}),
        "m4", tmp_path / "exported")  # fmt: skip
    predicted = load_episode(back.path, cfg).x
    one_step = model.one_step(episode.x, model.class_pb("m4"))
    np.testing.assert_allclose(predicted[:, :4], one_step[: len(predicted), :4], rtol=0, atol=1e-5)
    np.testing.assert_array_equal(predicted[:, 4:], episode.x[1 : len(predicted) + 1, 4:])


CAMERA_ROS = {
    "period": 0.1,
    "state": [{"signal": "z", "topic": "/cam/image", "type": "sensor_msgs/Image"}],
    "command": [{"signal": "tau", "topic": "/pm/cmd", "type": "std_msgs/Float64MultiArray"}],
}


@pytest.mark.parametrize(
    ("storage", "image_type", "suffix"),
    [("mcap", "sensor_msgs/Image", ".npz"), ("bag", "sensor_msgs/CompressedImage", ".parquet")],
)
def test_a_bag_with_an_image_topic_imports_into_an_episode_whose_frames_are_the_messages(
    tmp_path, storage, image_type, suffix
):
    """The camera plant logged as Image (raw rgb8) or CompressedImage (PNG) messages: frames exactly as logged."""
    from dpmpb.frames import open_frames

    cam = dict(CAMERA_ROS, state=[dict(CAMERA_ROS["state"][0], type=image_type)])
    cfg = config_from_dict(synthetic.image_config().model_dump(mode="json") | {"ros": cam})
    topics = TopicMap(cfg)
    rng = np.random.default_rng(4)
    _, tau, frames = synthetic.image_rollout(1.0, 40, rng)
    path = tmp_path / ("cam.bag" if storage == "bag" else "cam")
    with BagWriter(path, storage) as bag:
        for k in range(len(tau)):
            t = 10.0 + 0.1 * k + rng.uniform(-0.01, 0.01)
            if k != 20:  # a frame the camera dropped: the step holds the one before
                for topic, msg in topics.image_messages({"camera": frames[k]}, bag.new, t).items():
                    bag.write(topic, msg, t)
            for topic, msg in topics.command_messages(tau[k], bag.new, t + 0.002).items():
                bag.write(topic, msg, t + 0.002)
    result = import_bag(path, cfg, "c1", tmp_path / "data", suffix)
    assert result.path == tmp_path / "data" / "c1" / f"cam{suffix}" and result.stale["/cam/image"] == 1
    episode = load_episode(result.path, cfg)  # no encoder: the latent columns stay NaN, the frames are the data
    assert len(episode) >= 38 and np.isnan(episode.x[:, :4]).all()
    np.testing.assert_array_equal(episode.x[:, 4:], tau[: len(episode)])
    expected = frames[: len(episode)].copy()
    expected[20] = frames[19]
    stored = open_frames(result.path, cfg.signal("z"), len(episode)).read()
    np.testing.assert_array_equal(stored, expected)
    if suffix == ".parquet":  # SPEC 11's PNG folder beside the table
        assert len(list((tmp_path / "data" / "c1" / "cam.z").glob("*.png"))) == len(episode)
