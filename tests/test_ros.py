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
    import json, sys, time, rospy
    from sensor_msgs.msg import JointState
    rospy.init_node("recorder", anonymous=True, disable_signals=True)
    stamps = []
    sub = rospy.Subscriber(sys.argv[1], JointState, lambda m: stamps.append(m.header.stamp.to_sec()), queue_size=10**5)
    try:
        while True:
            time.sleep(0.1)
    except KeyboardInterrupt:
        print(json.dumps(stamps), flush=True)
    """
)


class Recorder:
    """What the robot really published: the header stamps (its own clock) of every message on a JointState topic.

    A process of its own with a deep queue, so its own delays lose nothing; read after the run with `stamps()`.
    """

    def __init__(self, topic: str, env: dict, tmp: Path):
        self.out = tmp / f"record{topic.replace('/', '_')}.json"
        self.proc = subprocess.Popen([sys.executable, "-c", RECORD, topic], env=env, stdout=open(self.out, "w"))

    def stamps(self) -> np.ndarray:
        stop(self.proc, signal.SIGINT)
        return np.sort(json.loads(self.out.read_text().strip().splitlines()[-1]))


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
@pytest.fixture(scope="module")
def hand_model(tmp_path_factory):
    """A small hand model (STM, few epochs): enough to close the loop, not to grasp well."""
    from dpmpb.collect import collect, random_motion
    from dpmpb.config import config_from_dict
    from dpmpb.data import load_dataset
    from dpmpb.tasks import task_config
    from dpmpb.trainer import train

    tmp = tmp_path_factory.mktemp("hand")
    raw = task_config("hand").model_dump(mode="json")
    raw["model"]["units"] = [16] * 8
    raw["train"].update(epochs=3, select_epochs=1, structure="STM", n_step=3, n_burn=2)
    cfg = config_from_dict(raw)
    for cond in ("none", "hammer"):
        collect("dpmpb.tasks.hand:make", cfg, cond, 2, 60, tmp / "data", lambda i: random_motion(cfg, "hold", 0.3, i))
    path = tmp / "hand.safetensors"
    save_model(train(load_dataset(tmp / "data", cfg), cfg), path)
    return path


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


def test_control_at_10_hz_counts_overruns_and_stale_steps(master, hand_model, tmp_path):
    recorder = Recorder("/hand/joint_states", master, tmp_path)
    sim = spawn([*DPMPB, "ros", "sim", "--env", "hand", "--condition", "hammer"], master, tmp_path / "sim.log")
    node = spawn(control_args(hand_model, tmp_path / "ep.parquet", 100), master, tmp_path / "node.log")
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


def test_sigint_and_a_dead_master_lose_no_recorded_step(hand_model, tmp_path):
    proc, env = start_master(tmp_path)
    recorder = Recorder("/hand/joint_states", env, tmp_path)
    sim = spawn([*DPMPB, "ros", "sim", "--env", "hand", "--condition", "none"], env, tmp_path / "sim.log")
    log = tmp_path / "ep.parquet"
    node = spawn(control_args(hand_model, log, 10**6), env, tmp_path / "node.log")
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
    got = {}
    def keep(name):
        def store(m):
            got.setdefault(name, m.data if isinstance(m.data, (str, float)) else list(m.data))
        return store
    subs = [rospy.Subscriber("/dpmpb/condition", String, keep("condition")),
            rospy.Subscriber("/dpmpb/pb", Float64MultiArray, keep("pb")),
            rospy.Subscriber("/dpmpb/anomaly", Float64, keep("anomaly")),
            rospy.Subscriber("/dpmpb/anomaly/q", Float64, keep("anomaly_q")),
            rospy.Subscriber("/dpmpb/prediction/q", Float64MultiArray, keep("prediction_q"))]
    hold = rospy.Publisher("/dpmpb/hold", String, queue_size=10)
    deadline = time.time() + 90
    while len(got) < 5 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)
    for name in [sys.argv[1]] * 20 + [""] * 5:  # hold a class for 2 s, then release it
        hold.publish(String(data=name))
        time.sleep(0.1)
    print(json.dumps(got))
    """
)


def test_monitor_recognises_the_condition_from_the_topics(master, syn_model, tmp_path):
    """A self-driving point mass (m2) on ROS; `dpmpb ros monitor` recognises it as fast as offline recognition."""
    from dpmpb.online import OnlinePBUpdater, steps_to_recognize

    model_path, ros_yaml = tmp_path / "syn.safetensors", tmp_path / "ros.yaml"
    save_model(syn_model, model_path)
    ros_yaml.write_text(yaml.safe_dump({"ros": SYN_ROS}))
    cfg = tmp_path / "syn.yaml"
    save_config(synthetic.config(), cfg)
    sim_args = ["ros", "sim", "--env", "dpmpb.synthetic:make", "--condition", "m2", "--config", str(cfg)]
    sim = spawn([*DPMPB, *sim_args, "--ros-config", str(ros_yaml), "--motion", "uniform"], master, tmp_path / "s")
    log = tmp_path / "monitor.parquet"
    recorder = Recorder("/pm/joint_states", master, tmp_path)
    mon_args = ["ros", "monitor", str(model_path), "--ros-config", str(ros_yaml), "--steps", "120"]
    node = spawn([*DPMPB, *mon_args, "--log", str(log), "--json"], master, tmp_path / "node.log")
    try:
        probe = subprocess.run([sys.executable, "-c", PROBE, "m0.5"], env=master, capture_output=True, text=True)
        assert node.wait(120) == 0, (tmp_path / "node.log").read_text()[-3000:]
    finally:
        stop(node)
        stop(sim, signal.SIGINT)
    out = last_json(tmp_path / "node.log")
    table = read_table(log)
    gaps = robot_gaps(recorder.stamps(), table["time"])  # periods the robot's own process published nothing in
    assert out["steps"] == 120 and gaps - 2 <= out["stale"] <= gaps + 4, (out["stale"], gaps)
    published = json.loads(probe.stdout.strip().splitlines()[-1])
    assert set(published) == {"condition", "pb", "anomaly", "anomaly_q", "prediction_q"}
    assert len(published["pb"]) == syn_model.pb.shape[1] and len(published["prediction_q"]) == 2

    # The same rows offline: the live updater (a thread beside the loop) recognises m2 within the steps offline
    # recognition needs, give or take the thread's lag of a step or two. Live row k has seen rows 0 .. k-1.
    episode = load_episode(log, syn_model.config)
    offline = [r.cls for r in OnlinePBUpdater(syn_model).stream(episode.x)]
    live = [str(c) for c in table["pb_class"]]
    for k in range(1, len(live)):  # a stale row has no recognition of its own: the class of the row before holds
        live[k] = live[k] or live[k - 1]
    live = live[1:]
    assert offline[-1] == "m2" and live[-1] == "m2" and out["class"] == "m2"
    since_off, since_live = steps_to_recognize(offline[:-1], "m2"), steps_to_recognize(live, "m2")
    assert since_off is not None and since_live is not None and since_live <= since_off + 2, (since_live, since_off)
    # The hold topic held p at m0.5's centroid for a while (the updater went on beside it), then released it.
    pb = np.stack([table[f"pb_{i}"] for i in range(syn_model.pb.shape[1])], axis=1)
    held = np.all(np.isclose(pb, syn_model.class_pb("m0.5"), atol=1e-6), axis=1)
    assert 5 <= held.sum() < len(held) - 10 and not held[-1]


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
