"""The run time as a ROS 1 node (rospy): a live robot behind the config's topic map.

`RosRobot` implements the run time's `Robot` over topics, so the same `Runner` loop, stale counting, overrun
counting and episode log serve a ROS robot as they serve a simulated one:

- `latest()` is the newest message of every state topic, read through the topic map; its stamp is the arrival time
  of the oldest of them (an observation is as old as its oldest part), so a topic that stops makes the step stale.
  An image signal's topic (`sensor_msgs/Image`, `CompressedImage`) is decoded into the observation's frame, which
  the run time encodes with the model's autoencoder.
- `send(u)` publishes `u` on the command topics; in *listen* mode (`monitor`, teaching from a topic) nothing is
  published and `command()` reads back the newest command someone else sent.
- the clock is ROS time; `wait_until` sleeps. In listen mode the loop's steps fall half a period after the robot's
  messages, the rule `dpmpb import bag` resamples by: a robot that publishes once a period is read in the middle of
  its period, never at the instant it publishes, so a message late by up to half a period, or a step of the node
  late by up to half a period, still pairs each message with its own step. (Read just before the robot publishes,
  measured on this machine loaded five times over its two cores: 4 % of steps stale; in the middle: 1 %.)

`NodeTopics` publishes what the node knows on its own topics (`ros.namespace`, default `/dpmpb`): `pb`
(Float64MultiArray), `condition` (String, the recognised class), `anomaly` and `anomaly/<signal>` (Float64),
`prediction/<signal>` (Float64MultiArray, the one-step prediction of the step just observed); it takes `hold`
(String): a class name (or `mean`) holds that PB, an empty string releases it to the online updater.

rospy is imported lazily: without it `dpmpb ros` says what to install.
"""

from __future__ import annotations

import importlib
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb import rosmsg
from dpmpb.config import Config, RosConfig
from dpmpb.errors import DataError, RobotError
from dpmpb.images import sensed_state
from dpmpb.runtime import Observation, Robot, step_outputs

PHASE_SPAN = 1.0
"""Seconds of message arrivals a listening node takes the robot's phase from (`RosRobot.phase`)."""

INSTALL = (
    "dpmpb ros needs ROS 1's Python packages (rospy). On Debian: apt-get install python3-rospy python3-rosmaster "
    "python3-std-msgs python3-sensor-msgs python3-geometry-msgs, then let the virtual environment see them: "
    "echo /usr/lib/python3/dist-packages > .venv/lib/python3.11/site-packages/ros-dist-packages.pth "
    "(on a ROS Noetic install, source /opt/ros/noetic/setup.bash instead); see docs/ros.md"
)


def rospy_module():
    """The `rospy` module, or a `RobotError` that says what to install."""
    try:
        import rospy
    except ImportError:
        raise RobotError(INSTALL) from None
    return rospy


def message_class(type_name: str) -> type:
    """The rospy (genpy) class of a message type, e.g. `sensor_msgs/JointState`."""
    package, _, name = rosmsg.normalize(type_name).partition("/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        debian = "python3-" + package.replace("_", "-")
        raise RobotError(f"no ROS message class {type_name} (install {debian}, or source your ROS setup)") from None


def new_message(msg_type: rosmsg.MsgType | str, stamp: float) -> Any:
    """An empty rospy message, its header (if any) stamped `stamp` (s)."""
    rospy = rospy_module()
    msg = message_class(msg_type if isinstance(msg_type, str) else msg_type.name)()
    if hasattr(msg, "header"):
        msg.header.stamp = rospy.Time.from_sec(stamp)
    return msg


def init_node(name: str) -> Any:
    """Start the node (once per process). SIGINT stays ours (rospy's handler off): `run` stops its loop on it."""
    rospy = rospy_module()
    import rosgraph

    if not rosgraph.is_master_online():
        raise RobotError(
            f"no ROS master at {rosgraph.get_master_uri()}: start one (roscore, or rosmaster --core) or set "
            "ROS_MASTER_URI"
        )
    rospy.init_node(name, anonymous=False, disable_signals=True)
    return rospy


class MasterWatch:
    """Notices a master that goes away: the node goes on over its existing connections, and says so at the end."""

    def __init__(self, every: float = 1.0):
        self.lost_at: float | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(every,), name="dpmpb-master-watch", daemon=True)
        self._thread.start()

    def _run(self, every: float) -> None:
        import rosgraph

        while not self._stop.wait(every):
            if self.lost_at is None and not rosgraph.is_master_online():
                self.lost_at = time.time()

    def close(self) -> None:
        """Stop watching."""
        self._stop.set()


class RosRobot(Robot):
    """A robot behind ROS topics, read and commanded through the config's topic map (see the module docstring)."""

    def __init__(self, config: Config, ros: RosConfig | None = None, listen: bool = False):
        self.rospy = rospy_module()
        self.topics = rosmsg.TopicMap(config, ros)
        self.period = self.topics.period
        self.listen = listen
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[Any, float]] = {}
        self._arrivals: deque[float] = deque(maxlen=1000)
        self._decoded: tuple[tuple, dict[str, np.ndarray]] = ((), {})
        watched = dict(self.topics.state_topics)
        if listen:
            watched.update(self.topics.command_topics)
        self.watched = list(watched)
        self._subs = [
            self.rospy.Subscriber(topic, message_class(t.name), self._receive, callback_args=topic, queue_size=1)
            for topic, t in watched.items()
        ]
        self._pubs = (
            {}
            if listen
            else {
                topic: self.rospy.Publisher(topic, message_class(t.name), queue_size=1)
                for topic, t in self.topics.command_topics.items()
            }
        )

    def _receive(self, msg: Any, topic: str) -> None:
        now = self.rospy.get_time()
        with self._lock:
            self._latest[topic] = (msg, now)
            self._arrivals.append(now)

    def phase(self, span: float = PHASE_SPAN) -> float | None:
        """When in its period (s, in `[0, period)`) the robot's messages arrive, or None before any.

        The circular mean of the arrival times (mod the period) of every watched topic's messages over the last `span`
        seconds, taken again over those within a quarter period of it.

        One arrival would do for a robot that never stalls; on a loaded machine the one taken may be late by half a
        period, and every step after it would then sit next to the robot's messages instead of between them.
        """
        with self._lock:
            recent = [t for t in self._arrivals if t >= self.now() - span]
        if not recent:
            return None
        angle = 2 * np.pi * (np.asarray(recent) % self.period) / self.period
        mean = np.arctan2(np.sin(angle).mean(), np.cos(angle).mean())
        # Once more without the arrivals a quarter period or more away: a robot catching up after a stall publishes
        # off its beat, and those would pull the mean.
        near = angle[np.cos(angle - mean) > np.cos(np.pi / 2)]
        if len(near):
            mean = np.arctan2(np.sin(near).mean(), np.cos(near).mean())
        return float(mean % (2 * np.pi)) / (2 * np.pi) * self.period

    def _snapshot(self, topics: list[str]) -> dict[str, tuple[Any, float]] | None:
        with self._lock:
            if any(t not in self._latest for t in topics):
                return None
            return {t: self._latest[t] for t in topics}

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Block until every topic has a message and every command topic a subscriber.

        In listen mode then wait until half a period after the instant in its period at which the robot's messages
        usually arrive (`phase`; see the module docstring). Raises a `RobotError` naming what did not come.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self._snapshot(self.watched)
            listeners = all(p.get_num_connections() > 0 for p in self._pubs.values())
            if got is not None and listeners:
                if self.listen:  # the next instant half a period after the robot's messages, as they usually come
                    heard = self.now() - self._arrivals[0]
                    if heard < PHASE_SPAN:  # just started: a span of arrivals to take their phase from
                        time.sleep(PHASE_SPAN - heard)
                    phase = self.phase()
                    target = math.floor(self.now() / self.period) * self.period + phase + self.period / 2
                    target += max(0, math.ceil((self.now() - target) / self.period)) * self.period
                    self.wait_until(target)
                return
            time.sleep(0.01)
        with self._lock:
            silent = [t for t in self.watched if t not in self._latest]
        deaf = [t for t, p in self._pubs.items() if p.get_num_connections() == 0]
        raise RobotError(
            f"after {timeout:.0f} s: "
            + "; ".join(
                ([f"no message on {', '.join(silent)}"] if silent else [])
                + ([f"nobody subscribes to {', '.join(deaf)}"] if deaf else [])
            )
            + " (is the robot running, and does ros: in the config name its topics?)"
        )

    def _read(self, read: Callable[[dict], np.ndarray], got: dict[str, tuple[Any, float]]) -> np.ndarray:
        try:
            return read({t: m for t, (m, _) in got.items()})
        except DataError as err:  # an index beyond the message, a wrong length: the topic map is wrong
            raise RobotError(str(err)) from None

    def latest(self) -> Observation | None:
        """The newest state (stamp: arrival of its oldest part), or None until every state topic has spoken.

        Image topics' messages are decoded into `Observation.frames` under their signals' camera keys (the run time
        encodes them); a message already decoded is not decoded again.
        """
        got = self._snapshot(list(self.topics.state_topics))
        if got is None:
            return None
        s = self._read(self.topics.state, got)
        frames = {}
        if self.topics.images:
            msgs = tuple(got[e.topic][0] for e in self.topics.images.values())
            done = self._decoded[0]
            if len(msgs) != len(done) or any(a is not b for a, b in zip(msgs, done, strict=True)):
                self._decoded = (msgs, self._read_frames(got))
            frames = self._decoded[1]
        return Observation(s, min(stamp for _, stamp in got.values()), frames=frames)

    def _read_frames(self, got: dict[str, tuple[Any, float]]) -> dict[str, np.ndarray]:
        try:
            return self.topics.frames({t: m for t, (m, _) in got.items()})
        except DataError as err:  # an encoding we do not read, a truncated image
            raise RobotError(str(err)) from None

    def command(self) -> np.ndarray | None:
        """Listen mode: the newest command someone else sent, `(U,)`, or None before the first one."""
        got = self._snapshot(list(self.topics.command_topics))
        return None if got is None else self._read(self.topics.command, got)

    def send(self, u: np.ndarray) -> None:
        """Publish `u` on the command topics (listen mode: nothing)."""
        if self.listen:
            return
        for topic, msg in self.topics.command_messages(u, new_message, self.now()).items():
            self._pubs[topic].publish(msg)

    def now(self) -> float:
        """ROS time (s)."""
        return self.rospy.get_time()

    def wait_until(self, t: float) -> None:
        """Sleep until ROS time `t`; a node shut down by ROS ends the run as Ctrl-C does (the log is kept)."""
        while True:
            if self.rospy.is_shutdown():
                raise KeyboardInterrupt
            left = t - self.now()
            if left <= 0:
                return
            time.sleep(min(left, 0.05))

    def close(self) -> None:
        """Unsubscribe and unadvertise."""
        for sub in self._subs:
            sub.unregister()
        for pub in self._pubs.values():
            pub.unregister()


class NodeTopics:
    """The node's own topics (see the module docstring); `hold` calls `on_hold(name)` (an empty name: release)."""

    def __init__(self, namespace: str, signals: list[str], on_hold: Callable[[str], None] | None = None):
        rospy = rospy_module()
        ns = namespace.rstrip("/")
        arr, flt, txt = (message_class(n) for n in ("std_msgs/Float64MultiArray", "std_msgs/Float64", rosmsg.STRING))
        self._arr, self._flt, self._txt = arr, flt, txt
        self.pb = rospy.Publisher(f"{ns}/pb", arr, queue_size=1)
        self.condition = rospy.Publisher(f"{ns}/condition", txt, queue_size=1, latch=True)
        self.anomaly = rospy.Publisher(f"{ns}/anomaly", flt, queue_size=1)
        self.anomaly_of = {s: rospy.Publisher(f"{ns}/anomaly/{s}", flt, queue_size=1) for s in signals}
        self.prediction_of = {s: rospy.Publisher(f"{ns}/prediction/{s}", arr, queue_size=1) for s in signals}
        self._hold = None
        if on_hold is not None:
            self._hold = rospy.Subscriber(f"{ns}/hold", txt, lambda m: on_hold(m.data.strip()), queue_size=10)
        self._last_condition: str | None = None

    def publish(
        self,
        p: np.ndarray | None,
        condition: str | None,
        scores: dict[str, float],
        prediction: dict[str, np.ndarray],
    ) -> None:
        """One step's `p`, recognised condition, anomaly scores (`_all` and per signal) and predictions."""
        if p is not None:
            self.pb.publish(self._arr(data=[float(v) for v in p]))
        if condition is not None and condition != self._last_condition:
            self.condition.publish(self._txt(data=condition))
            self._last_condition = condition
        for name, d in scores.items():
            pub = self.anomaly if name == "_all" else self.anomaly_of.get(name)
            if pub is not None:
                pub.publish(self._flt(data=float(d)))
        for name, values in prediction.items():
            if name in self.prediction_of:
                self.prediction_of[name].publish(self._arr(data=[float(v) for v in values]))

    def close(self) -> None:
        """Unadvertise."""
        for pub in [self.pb, self.condition, self.anomaly, *self.anomaly_of.values(), *self.prediction_of.values()]:
            pub.unregister()
        if self._hold is not None:
            self._hold.unregister()


def default_log(mode: str) -> Path:
    """`dpmpb-ros-<mode>-<date>-<time>.parquet` in the working folder."""
    return Path(f"dpmpb-ros-{mode}-{time.strftime('%Y%m%d-%H%M%S')}.parquet")


# -- the node's runs ----------------------------------------------------------------------------------------------
def run(
    config: Config,
    steps: int,
    log_path: str | Path | None,
    model=None,
    controller=None,
    policy=None,
    updater=None,
    p: np.ndarray | None = None,
    refs: dict | None = None,
    listen: bool = False,
    on_step: Callable[[int, dict, Any], None] | None = None,
    ready_timeout: float = 30.0,
    warm_up: Callable[[np.ndarray], None] | None = None,
):
    """Run the run time's loop as a ROS node for `steps` periods (or until Ctrl-C / SIGINT).

    Returns (runner, report, the time the master went away or None).

    `listen`: publish no command; with no `policy` the newest command on the command topics is recorded as `u`.
    `warm_up(s)` runs once every topic has spoken, before the first period (compile the controller), with the first
    sensed state `s` `(S,)` (image signals' frames encoded by the model's autoencoders).
    `on_step(k, extra, runner)` after every step. The episode log is rewritten every `ros.flush_every` steps and at
    the end, whatever ends the run.
    """
    from dpmpb.runtime import EpisodeLog, Runner, stop_on_sigint

    if config.ros is None:
        raise RobotError("the config has no ros section: give --ros-config FILE with the topic map (docs/ros.md)")
    rospy = init_node(config.ros.node)
    robot = RosRobot(config, listen=listen)
    if listen and policy is None:
        policy = lambda s, k: robot.command()
    node = None
    runner: Runner | None = None

    def hold(name: str) -> None:
        if runner is None:
            return
        if not name:
            runner.fixed_p = None
            return
        try:
            runner.fixed_p = np.asarray(model.initial_pb(name), np.float32)
        except Exception as err:
            rospy.logwarn(f"dpmpb: {config.ros.namespace}/hold {name!r} ignored ({err})")

    if model is not None:
        state_outputs = [s for s in model.outputs if model.config.signal(s).kind == "state"]
        node = NodeTopics(config.ros.namespace, state_outputs, on_hold=hold)

    def step(k: int, extra: dict) -> None:
        if node is not None:
            scores, prediction = step_outputs(model, runner, extra)
            held = runner.fixed_p is not None
            condition = model.recognize(runner.p)[0] if held else extra.get("pb_class")
            node.publish(runner.p, condition, scores, prediction)
        if on_step is not None:
            on_step(k, extra, runner)

    watch = MasterWatch()
    try:
        runner = Runner(
            robot,
            config,
            model=model,
            controller=controller,
            policy=policy,
            updater=updater,
            p=p,
            refs=None if refs is None else (lambda k, obs: refs or None),  # `warm_up` may fill refs later
            log=EpisodeLog(log_path, config, flush_every=config.ros.flush_every),
            realtime=False,
            background=True,
            max_age=config.ros.max_age,
            on_step=step,
        )
        robot.wait_ready(ready_timeout)
        first = robot.latest()
        s_first = first.s  # the sensed state: with image signals, their frames encoded (NaN without a model)
        if config.images:
            s_first = sensed_state(config, first.s, first.frames, runner.autoencoders)[0]
        runner.warm_up(s_first)
        if warm_up is not None:
            warm_up(s_first)
        if listen:  # compiling took a while: meet the robot's period in its middle again
            robot.wait_ready(ready_timeout)
        with stop_on_sigint(runner.stop):
            report = runner.run(steps)
    finally:
        watch.close()
        if node is not None:
            node.close()
        robot.close()
        rospy.signal_shutdown("dpmpb: run ended")
    return runner, report, watch.lost_at


def builtin_ros_section(task: str) -> dict | None:
    """The `ros` section shipped for a built-in robot (`dpmpb/tasks/configs/<task>.ros.yaml`), or None."""
    from importlib import resources

    import yaml

    path = resources.files("dpmpb.tasks").joinpath("configs", f"{task}.ros.yaml")
    return yaml.safe_load(path.read_text())["ros"] if path.is_file() else None


def simulate(
    entry: str,
    config: Config,
    condition: str | None = None,
    motion: str | None = None,
    step: float = 0.3,
    seed: int = 0,
    steps: int | None = None,
    node_name: str = "dpmpb_sim",
) -> int:
    """A simulated robot as a ROS node: it publishes the state topics of the config's topic map and moves.

    Without `motion` (lockstep, like a simulator stepped by its controller) every message on the first command topic
    advances the environment one step with that command, and the new state is published at once. With `motion`
    (`uniform`, `hold`, `walk`, `return`: `dpmpb.collect.random_motion`) it drives itself once a period: it
    publishes the state, then the command it draws on the command topics (as a teleoperated robot's command topic
    shows it), then steps, so a listener reads each state with the command that follows it. A robot with a camera
    (image signals in the config) publishes each observation's frame on the image signals' topics with its state.
    Ends after `steps` steps or on Ctrl-C / shutdown; returns the steps simulated.
    """
    from dpmpb.collect import random_motion
    from dpmpb.runtime import GymRobot, resolve_robot_env

    rospy = init_node(node_name)
    topics = rosmsg.TopicMap(config)
    robot = GymRobot(resolve_robot_env(entry, condition, config), config)
    obs = robot.reset(seed=seed)
    lock = threading.Lock()
    state_pubs = {t: rospy.Publisher(t, message_class(m.name), queue_size=1) for t, m in topics.state_topics.items()}
    command_pubs = {}
    count = [0]

    def publish_state(o: Observation) -> None:
        """The observation's numeric states and (a camera robot) its frames, on the state topics."""
        now = rospy.get_time()
        messages = topics.state_messages(o.s, new_message, now) | topics.image_messages(o.frames, new_message, now)
        for topic, msg in messages.items():
            state_pubs[topic].publish(msg)

    def advance(u: np.ndarray) -> Observation:
        robot.send(np.clip(u, *_bounds(config)))
        robot.wait_until(robot.now() + robot.period)
        count[0] += 1
        return robot.latest()

    try:
        if motion is None:
            first = next(iter(topics.command_topics))
            latest: dict[str, Any] = {}

            def on_command(msg: Any, topic: str) -> None:
                with lock:
                    latest[topic] = msg
                    if topic != first or len(latest) < len(topics.command_topics):
                        return
                    if steps is not None and count[0] >= steps:
                        return
                    try:
                        u = topics.command(latest)
                    except DataError as err:
                        rospy.logerr(f"dpmpb sim: {err}")
                        return
                    publish_state(advance(u))

            subs = [
                rospy.Subscriber(t, message_class(m.name), on_command, callback_args=t, queue_size=10)
                for t, m in topics.command_topics.items()
            ]
            # Until the controller's first command, repeat the state so that late subscribers get it.
            while not rospy.is_shutdown() and (steps is None or count[0] < steps):
                if count[0] == 0:
                    with lock:
                        publish_state(obs)
                time.sleep(0.1 if count[0] == 0 else 0.05)
            for sub in subs:
                sub.unregister()
        else:
            command_pubs = {
                t: rospy.Publisher(t, message_class(m.name), queue_size=1) for t, m in topics.command_topics.items()
            }
            policy = random_motion(config, motion, step, seed + 1000)
            tick = rospy.get_time()
            k = 0
            while not rospy.is_shutdown() and (steps is None or k < steps):
                publish_state(obs)
                u = policy(obs.s, k)
                for topic, msg in topics.command_messages(u, new_message, rospy.get_time()).items():
                    command_pubs[topic].publish(msg)
                obs = advance(u)
                k += 1
                tick += topics.period
                time.sleep(max(0.0, tick - rospy.get_time()))
    except KeyboardInterrupt:
        pass
    finally:
        robot.close()
        rospy.signal_shutdown("dpmpb sim: ended")
    return count[0]


def _bounds(config: Config) -> tuple[np.ndarray, np.ndarray]:
    from dpmpb.collect import control_bounds

    return control_bounds(config)
