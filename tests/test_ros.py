"""The live ROS 1 node against simulated robots over real topics, with a master on 127.0.0.1 on a free port.

scripts/test.sh installs Debian's ROS packages and sets DPMPB_REQUIRE_ROS=1: then a missing rospy fails these tests
instead of skipping them.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from dpmpb import synthetic
from dpmpb.config import save_config
from dpmpb.data import load_episode, read_table
from dpmpb.errors import RobotError
from dpmpb.modelfile import save_model

try:
    import rosbag  # noqa: F401
    import rospy  # noqa: F401
except ImportError:
    if os.environ.get("DPMPB_REQUIRE_ROS") == "1":
        raise
    pytest.skip(
        "ROS 1 Python packages missing: apt-get install python3-rospy python3-rosmaster python3-std-msgs "
        "python3-sensor-msgs python3-geometry-msgs python3-rosbag (scripts/test.sh does) -- ROS TESTS NOT RUN",
        allow_module_level=True,
    )

DPMPB = [sys.executable, "-m", "dpmpb"]
SYN_ROS = {
    "period": 0.1,
    "state": [
        {"signal": "q", "topic": "/pm/joint_states", "type": "sensor_msgs/JointState", "field": "position"},
        {"signal": "dq", "topic": "/pm/joint_states", "type": "sensor_msgs/JointState", "field": "velocity"},
    ],
    "command": [{"signal": "tau", "topic": "/pm/cmd", "type": "std_msgs/Float64MultiArray"}],
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_master(tmp: Path) -> tuple[subprocess.Popen, dict]:
    port = free_port()
    env = dict(
        os.environ,
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_IP="127.0.0.1",
        ROS_HOME=str(tmp / "ros_home"),
        PYTHONUNBUFFERED="1",
    )
    log = open(tmp / f"master-{port}.log", "w")
    proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=log, stderr=log)
    import xmlrpc.client

    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        try:
            xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).getPid("/probe")
            return proc, env
        except OSError:
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError(f"rosmaster did not start on port {port}")


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 10) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="module")
def master(tmp_path_factory):
    proc, env = start_master(tmp_path_factory.mktemp("ros"))
    yield env
    stop(proc)


def spawn(args: list[str], env: dict, log: Path) -> subprocess.Popen:
    return subprocess.Popen(args, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)


RECORD = textwrap.dedent(
    """
    import sys, time, rospy
    from sensor_msgs.msg import JointState
    rospy.init_node("recorder", anonymous=True, disable_signals=True)
    def keep(m):  # one line a message, written at once: a recorder stopped by any signal has lost nothing
        sys.stdout.write(f"{m.header.stamp.to_sec()!r}\\n")
        sys.stdout.flush()
    sub = rospy.Subscriber(sys.argv[1], JointState, keep, queue_size=10**5)
    while True:
        time.sleep(0.1)
    """
)


class Recorder:
    """What the robot really published: the header stamps (its own clock) of every message on a JointState topic.

    A process of its own with a deep queue, so its own delays lose nothing; read after the run with `stamps()`.
    """

    def __init__(self, topic: str, env: dict, tmp: Path):
        self.out = tmp / f"record{topic.replace('/', '_')}.txt"
        self.proc = subprocess.Popen([sys.executable, "-c", RECORD, topic], env=env, stdout=open(self.out, "w"))

    def stamps(self) -> np.ndarray:
        stop(self.proc, signal.SIGKILL)
        text = self.out.read_text()
        complete = text[: text.rfind("\n") + 1]  # a line cut off by the kill is not a message
        return np.sort([float(line) for line in complete.splitlines()])


def robot_gaps(stamps: np.ndarray, times: np.ndarray) -> int:
    """Steps (after the first) in whose period `(time[k-1], time[k]]` the robot published no state at all.

    A step is stale when no new observation came since the step before; this is the robot's side of it: its
    process stalled, or froze. Whatever the node counts beyond it is the node's own doing (its loop late, a
    message lost), and a loaded machine adds only a little of that.
    """
    counts = np.searchsorted(stamps, times[1:], side="right") - np.searchsorted(stamps, times[:-1], side="right")
    return int((counts == 0).sum())


def last_json(path: Path) -> dict:
    lines = [line for line in path.read_text().splitlines() if line.startswith("{")]
    assert lines, path.read_text()[-3000:]
    return json.loads(lines[-1])


def test_without_rospy_dpmpb_ros_says_what_to_install(monkeypatch):
    from dpmpb import ros

    monkeypatch.setitem(sys.modules, "rospy", None)
    with pytest.raises(RobotError, match="apt-get install python3-rospy python3-rosmaster"):
        ros.rospy_module()


# -- the simulated hand over ROS -------------------------------------------------------------------------------
def test_collect_over_ros_records_what_the_robot_did(master, tmp_path):
    """Lockstep hand node + `dpmpb ros collect`: the episode equals the same commands replayed in the simulator."""
    from dpmpb.runtime import GymRobot, resolve_env
    from dpmpb.tasks import task_config

    sim = spawn([*DPMPB, "ros", "sim", "--env", "hand", "--condition", "hammer", "--seed", "3"], master, tmp_path / "s")
    try:
        cfg = tmp_path / "hand.yaml"
        save_config(task_config("hand"), cfg)
        args = ["ros", "collect", "--config", str(cfg), "--condition", "hammer", "-o", str(tmp_path / "data")]
        out = subprocess.run(
            [*DPMPB, *args, "--steps", "40", "--motion", "hold", "--json"], env=master, capture_output=True, text=True
        )
        assert out.returncode == 0, out.stderr[-3000:]
    finally:
        stop(sim, signal.SIGINT)
    config = task_config("hand")
    path = tmp_path / "data" / "hammer" / "ep000.parquet"
    ep = load_episode(path, config)
    stale = read_table(path)["stale"]
    assert len(ep) == 40 and stale.sum() <= 2
    robot = GymRobot(resolve_env("dpmpb.tasks.hand:make", "hammer"), config)
    s, S = [robot.reset(seed=3).s], config.s_dim
    for k in range(len(ep) - 1):
        robot.send(ep.x[k, S:])
        robot.wait_until(robot.now() + robot.period)
        s.append(robot.latest().s)
    fresh = stale == 0  # a stale row holds the observation before
    np.testing.assert_allclose(np.asarray(s)[fresh], ep.x[fresh, :S], rtol=0, atol=1e-6)


def control_args(model: Path, log: Path, steps: int) -> list[str]:
    return [*DPMPB, "ros", "control", str(model), "--steps", str(steps), "--log", str(log), "--json"]


@pytest.fixture(scope="module")
def hand_path(hand_model, tmp_path_factory):
    """The session's hand model (conftest.py: the empty hand and the hammer) as a file for the node."""
    path = tmp_path_factory.mktemp("hand") / "hand.safetensors"
    save_model(hand_model, path)
    return path


def test_control_at_10_hz_counts_overruns_and_stale_steps(master, hand_path, tmp_path):
    recorder = Recorder("/hand/joint_states", master, tmp_path)
    sim = spawn([*DPMPB, "ros", "sim", "--env", "hand", "--condition", "hammer"], master, tmp_path / "sim.log")
    node = spawn(control_args(hand_path, tmp_path / "ep.parquet", 100), master, tmp_path / "node.log")
    try:
        deadline = time.monotonic() + 120
        while not (tmp_path / "ep.parquet").exists() and time.monotonic() < deadline:
            time.sleep(0.2)  # the first rewrite of the episode, 20 steps in
        os.kill(sim.pid, signal.SIGSTOP)  # the robot freezes for a second: its topics go stale
        time.sleep(1.0)
        os.kill(sim.pid, signal.SIGCONT)
        assert node.wait(120) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        stop(node)
        stop(sim, signal.SIGINT)
    out = last_json(tmp_path / "node.log")
    assert out["steps"] == 100 and not out["interrupted"] and out["errors"] == 0, out  # the controller ran
    # 10 Hz: the median step takes well under a period; a step that took longer is counted (a loaded machine
    # stalls a few of them; a node that cannot keep up would overrun most).
    assert out["ms_per_step"] < 100 and isinstance(out["overruns"], int) and out["overruns"] < 25, out
    table = read_table(tmp_path / "ep.parquet")
    assert len(table["time"]) == 100 and int(table["stale"].sum()) == out["stale"]
    assert int(table["overrun"].sum()) == out["overruns"]
    assert np.all(np.diff(table["time"]) > 0.09) and np.median(np.diff(table["time"])) == pytest.approx(0.1, abs=1e-3)
    # Stale steps counted as the robot caused them: the second it was frozen (about ten periods) and whatever its
    # process stalled on a loaded machine, give or take a few of the node's own; a node that lost every other
    # message, or counted a held one as new, would be off by tens.
    gaps = robot_gaps(recorder.stamps(), table["time"])
    assert 8 <= gaps <= 30, gaps  # the freeze shows in what the robot published; otherwise it answered
    assert gaps - 2 <= out["stale"] <= gaps + 4, (out["stale"], gaps)


def test_sigint_and_a_dead_master_lose_no_recorded_step(hand_path, tmp_path):
    proc, env = start_master(tmp_path)
    recorder = Recorder("/hand/joint_states", env, tmp_path)
    sim = spawn([*DPMPB, "ros", "sim", "--env", "hand", "--condition", "none"], env, tmp_path / "sim.log")
    log = tmp_path / "ep.parquet"
    node = spawn(control_args(hand_path, log, 10**6), env, tmp_path / "node.log")
    try:
        deadline = time.monotonic() + 120
        while not log.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert log.exists(), (tmp_path / "node.log").read_text()[-3000:]
        stop(proc, signal.SIGKILL)  # the master dies; the node goes on over its open connections
        time.sleep(2.3)  # 23 steps more, not a multiple of the 20-step rewrite
        os.kill(node.pid, signal.SIGINT)
        assert node.wait(60) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        stop(node)
        stop(sim, signal.SIGINT)
        stop(proc)
    out = last_json(tmp_path / "node.log")
    assert out["interrupted"] and out["master_lost"]
    table = read_table(log)
    assert len(table["time"]) == out["steps"] >= 40
    gaps = robot_gaps(recorder.stamps(), table["time"])
    assert gaps < out["steps"] / 4 and out["stale"] <= gaps + 4, (out["stale"], gaps)  # it went on answering


# -- monitoring: recognition from the topics -----------------------------------------------------------------
PROBE = textwrap.dedent(
    """
    import json, sys, time, rospy
    from std_msgs.msg import Float64, Float64MultiArray, String
    rospy.init_node("probe", disable_signals=True)
    held, signal = sys.argv[1], sys.argv[2]
    got = {}
    def keep(name):
        def store(m):
            got.setdefault(name, m.data if isinstance(m.data, (str, float)) else list(m.data))
        return store
    subs = [rospy.Subscriber("/dpmpb/condition", String, keep("condition")),
            rospy.Subscriber("/dpmpb/pb", Float64MultiArray, keep("pb")),
            rospy.Subscriber("/dpmpb/anomaly", Float64, keep("anomaly")),
            rospy.Subscriber(f"/dpmpb/anomaly/{signal}", Float64, keep("anomaly_signal")),
            rospy.Subscriber(f"/dpmpb/prediction/{signal}", Float64MultiArray, keep("prediction_signal"))]
    hold = rospy.Publisher("/dpmpb/hold", String, queue_size=10)
    deadline = time.time() + 90
    while len(got) < 5 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(float(sys.argv[3]))
    for name in [held] * 20 + [""] * 5:  # hold a class for 2 s, then release it
        hold.publish(String(data=name))
        time.sleep(0.1)
    print(json.dumps(got))
    """
)


def live_and_offline(model, log: Path, table: dict, truth: str, init: str | None = None) -> tuple[int, int]:
    """Steps to recognise `truth` (and stay) live, from the log's `pb_class`, and offline, streaming the same rows
    through an updater that starts from the same p (`init`, default online.init).

    The live updater is a thread beside the loop: live row k has seen rows 0 .. k-1, so the offline classes are
    compared one row later. A stale row has no recognition of its own: the class of the row before holds.
    """
    from dpmpb.online import OnlinePBUpdater, steps_to_recognize

    episode = load_episode(log, model.config)
    p0 = None if init is None else model.initial_pb(init)
    offline = [r.cls for r in OnlinePBUpdater(model, p0=p0).stream(episode.x)]
    live = [str(c) for c in table["pb_class"]]
    for k in range(1, len(live)):
        live[k] = live[k] or live[k - 1]
    live = live[1:]
    assert offline[-1] == truth and live[-1] == truth, (offline[-1], live[-1])
    since_off, since_live = steps_to_recognize(offline[:-1], truth), steps_to_recognize(live, truth)
    assert since_off is not None and since_live is not None, (since_live, since_off)
    return since_live, since_off


def within_the_updates(model, out: dict, since_off: int, stale_before: int) -> float:
    """The step by which the live node has done the updates with which offline recognition settled, give or take
    two steps of the updater thread's lag.

    Offline, every row after the buffer holds `n_thre` updates p once. Live, a stale step hands the updater no row
    (`stale_before`: those before the live recognition), and the updater thread updates once on the newest of the
    rows that came while it was busy: a thread that kept up (as on an unloaded 2-core machine) updated at every row
    and the bound is `since_off + stale_before + 2`; one slowed down by a loaded machine updated every `r` rows, and
    needs `r` times the rows for the same updates. A node that lost rows, updated on wrong ones or stopped updating
    settles later than that, or never.
    """
    n_thre = model.config.online.n_thre
    rows = out["steps"] - out["stale"] - 1  # the rows the loop handed to the updater
    r = max(1.0, (rows - n_thre + 1) / max(out["pb_updates"], 1))
    return since_off + stale_before + 2 + max(since_off - n_thre + 1, 0) * (r - 1)


MONITOR_STEPS = 250
"""Periods (25 s) the hand is monitored: from the empty hand's p, offline recognition of the hammer took 110 steps on
the rows of one run (from the mean p it is the hammer from the start: with two classes that would test nothing)."""


def test_monitor_recognises_the_grasped_object_from_the_topics(master, hand_model, hand_path, tmp_path):
    """The hand holding the hammer as a ROS node, moved by someone else; `dpmpb ros monitor`, starting from the empty
    hand's p, recognises the hammer within the steps the offline recognition of the same rows needs, and publishes
    p, condition, anomaly and prediction topics; the hold topic holds and releases p."""
    sim_args = ["ros", "sim", "--env", "hand", "--condition", "hammer", "--motion", "return", "--step", "0.05"]
    sim = spawn([*DPMPB, *sim_args, "--seed", "7"], master, tmp_path / "sim.log")
    log = tmp_path / "monitor.parquet"
    recorder = Recorder("/hand/muscles", master, tmp_path)
    mon_args = ["ros", "monitor", str(hand_path), "--init", "none", "--steps", str(MONITOR_STEPS), "--log", str(log)]
    node = spawn([*DPMPB, *mon_args, "--json"], master, tmp_path / "node.log")
    try:  # hold the hammer's p for 2 s (3 s in), then release it
        probe = subprocess.run([sys.executable, "-c", PROBE, "hammer", "theta", "3"], env=master, capture_output=True,
                               text=True)  # fmt: skip
        assert node.wait(180) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        stop(node)
        stop(sim, signal.SIGINT)
    out = last_json(tmp_path / "node.log")
    table = read_table(log)
    gaps = robot_gaps(recorder.stamps(), table["time"])  # periods the robot's own process published nothing in
    # Stale steps as the robot caused them, give or take the node's own: on this 2-core machine loaded 10 times over,
    # its subscriber threads were held up for up to half a second now and then (14 stale steps against 2 robot gaps
    # in 250, and 32 against 11); a node that lost every other message would count over a hundred.
    assert out["steps"] == MONITOR_STEPS and out["errors"] == 0, out
    assert gaps - 2 <= out["stale"] <= gaps + 4 + MONITOR_STEPS // 10, (out["stale"], gaps)
    published = json.loads(probe.stdout.strip().splitlines()[-1])
    assert set(published) == {"condition", "pb", "anomaly", "anomaly_signal", "prediction_signal"}, published
    assert len(published["pb"]) == hand_model.pb.shape[1] and len(published["prediction_signal"]) == 2
    # The hold topic held p at the hammer's centroid for a while (the updater went on beside it), then released it.
    pb = np.stack([table[f"pb_{i}"] for i in range(hand_model.pb.shape[1])], axis=1)
    held = np.all(np.isclose(pb, hand_model.class_pb("hammer"), atol=1e-6), axis=1)
    assert 5 <= held.sum() < len(held) - 10 and not held[-1], held.sum()
    since_live, since_off = live_and_offline(hand_model, log, table, "hammer", init="none")
    bound = within_the_updates(hand_model, out, since_off, int(np.sum(table["stale"][1 : since_live + 2])))
    print(f"hammer recognised live after {since_live} steps, offline after {since_off} (bound {bound:.1f}, {out})")
    assert since_live <= bound, (since_live, since_off, bound, out)


# -- a bag written by Debian's rosbag ---------------------------------------------------------------------------
def test_a_bag_written_by_debians_rosbag_imports_as_logged(tmp_path):
    import rosbag as debian_rosbag
    from rospy import Time
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from dpmpb.bags import import_bag
    from dpmpb.config import config_from_dict

    rng = np.random.default_rng(5)
    x = synthetic.rollout(2.0, 60, rng)
    path = tmp_path / "run7.bag"
    with debian_rosbag.Bag(str(path), "w") as bag:
        for k, row in enumerate(x):
            t = 1000.0 + 0.1 * k + rng.uniform(-0.01, 0.01)
            bag.write("/pm/joint_states", JointState(position=row[:2], velocity=row[2:4]), Time.from_sec(t))
            bag.write("/pm/cmd", Float64MultiArray(data=row[4:]), Time.from_sec(t + 0.002))
    cfg = config_from_dict(synthetic.config().model_dump(mode="json") | {"ros": SYN_ROS})
    result = import_bag(path, cfg, "m2", tmp_path / "data")
    episode = load_episode(result.path, cfg)
    assert result.path == tmp_path / "data" / "m2" / "run7.parquet"
    assert len(episode) >= 58 and all(v == 0 for v in result.stale.values())
    np.testing.assert_array_equal(episode.x, x[: len(episode)])


# -- a camera over ROS -------------------------------------------------------------------------------------------
CAM_ROS = {
    "period": 0.1,
    "state": [{"signal": "z", "topic": "/cam/image", "type": "sensor_msgs/Image"}],
    "command": [{"signal": "tau", "topic": "/cam/cmd", "type": "std_msgs/Float64MultiArray"}],
}


def camera_frames(config, seed: int, steps: int) -> dict[bytes, list[int]]:
    """What `dpmpb ros sim --env dpmpb.synthetic:make_camera --motion hold --step 0.2 --seed SEED` shows, frame by
    frame: the bytes of each frame -> the steps it was shown at."""
    from dpmpb.collect import random_motion
    from dpmpb.runtime import GymRobot, resolve_robot_env

    robot = GymRobot(resolve_robot_env("dpmpb.synthetic:make_camera", "c1", config), config)
    obs, policy = robot.reset(seed=seed), random_motion(config, "hold", 0.2, seed + 1000)
    shown: dict[bytes, list[int]] = {}
    for k in range(steps):
        shown.setdefault(obs.frames["camera"].tobytes(), []).append(k)
        robot.send(np.clip(policy(obs.s, k), -1.0, 1.0))
        robot.wait_until(robot.now() + robot.period)
        obs = robot.latest()
    return shown


def test_a_camera_model_runs_on_image_messages_through_the_node(master, img_model, tmp_path):
    """The camera plant publishing sensor_msgs/Image; the node decodes each message into the observation's frame,
    the run time encodes it for the model (the PB updater runs on the latents) and logs the frame with its row."""
    from dpmpb.frames import open_frames

    cfg, ros_yaml, model_path = tmp_path / "cam.yaml", tmp_path / "cam_ros.yaml", tmp_path / "cam.safetensors"
    save_config(synthetic.image_config(), cfg)
    ros_yaml.write_text(yaml.safe_dump({"ros": CAM_ROS}))
    save_model(img_model, model_path)
    sim_args = ["ros", "sim", "--env", "dpmpb.synthetic:make_camera", "--condition", "c1", "--config", str(cfg)]
    sim_args += ["--ros-config", str(ros_yaml), "--motion", "hold", "--step", "0.2", "--seed", "3"]
    sim = spawn([*DPMPB, *sim_args], master, tmp_path / "sim.log")
    log = tmp_path / "cam.npz"
    mon_args = ["ros", "monitor", str(model_path), "--ros-config", str(ros_yaml), "--steps", "60", "--log", str(log)]
    node = spawn([*DPMPB, *mon_args, "--json"], master, tmp_path / "node.log")
    try:
        assert node.wait(180) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        stop(node)
        stop(sim, signal.SIGINT)
    out = last_json(tmp_path / "node.log")
    assert out["steps"] == 60 and out["errors"] == 0 and out["stale"] < 15, out  # an unencoded frame is an error
    table = read_table(log, skip=("z",))
    frames = open_frames(log, img_model.config.signal("z"), 60).read()
    # Every logged frame is one the camera showed, pixel for pixel, in the order it showed them.
    shown = camera_frames(img_model.config, 3, 5000)
    at = [shown.get(f.tobytes(), [None])[0] for f in frames]
    assert None not in at, at
    assert np.all(np.diff(at) >= 0) and np.sum(np.diff(at) == 1) >= 40, at
    fresh = table["stale"] == 0
    assert len(np.unique(frames[fresh].reshape(int(fresh.sum()), -1), axis=0)) >= 40  # the mass moves
    # The PB updater ran on the encoded frames: p moved away from where it started.
    pb = np.stack([table[f"pb_{i}"] for i in range(img_model.pb.shape[1])], axis=1)
    assert np.isfinite(pb[fresh]).all() and np.ptp(pb[fresh], axis=0).max() > 1e-3
