"""The run time: loop, robot contract checker, stale observations, failures held safe, nothing lost on Ctrl-C."""

import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.data import load_episode, read_table
from dpmpb.errors import ConfigError
from dpmpb.frames import resize
from dpmpb.online import OnlinePBUpdater
from dpmpb.runtime import (
    EpisodeLog,
    GymRobot,
    Observation,
    Robot,
    Runner,
    check_robot,
    resolve_env,
    stop_on_sigint,
    wants_info,
)

CFG = synthetic.config()


def sim_robot(condition="m1", seed=0):
    robot = GymRobot(synthetic.make(condition), CFG)
    robot.reset(seed=seed)
    return robot


def random_policy(seed=0):
    rng = np.random.default_rng(seed)
    return lambda s, k: rng.uniform(-1, 1, 2)


class ListRobot(Robot):
    """A scripted robot: observation `k` is whatever `make_obs(k)` returns (None: nothing new arrived)."""

    period = 0.1

    def __init__(self, make_obs):
        self.make_obs, self.k, self.sent = make_obs, 0, []

    def latest(self):
        return self.make_obs(self.k)

    def send(self, u):
        self.sent.append(np.asarray(u))

    def now(self):
        return self.k * self.period

    def wait_until(self, t):
        self.k = round(t / self.period)


def test_checker_accepts_a_good_robot():
    assert check_robot(sim_robot(), CFG) == []


def test_checker_names_a_wrong_shaped_observation():
    robot = ListRobot(lambda k: Observation(np.zeros(3), k * 0.1))
    problems = check_robot(robot, CFG)
    assert len(problems) == 1 and "shape (3,)" in problems[0] and "q_0, q_1, dq_0, dq_1" in problems[0]


def test_checker_names_a_nan_and_a_stuck_clock():
    robot = ListRobot(lambda k: Observation(np.array([0.0, np.nan, 0.0, 0.0]), 1.0))
    problems = check_robot(robot, CFG)
    assert any("q_1 is nan (not finite)" in p for p in problems)
    assert any("timestamp 1.0 does not advance" in p for p in problems)


def test_checker_reports_a_robot_that_raises():
    class Broken(ListRobot):
        def send(self, u):
            raise OSError("bus off")

    problems = check_robot(Broken(lambda k: Observation(np.zeros(4), k * 0.1)), CFG)
    assert problems == ["step 0: send()/wait_until() raised OSError: bus off"]


def test_run_logs_every_step_in_the_standard_layout(tmp_path, syn_model):
    log = EpisodeLog(tmp_path / "m2" / "run.parquet", CFG)
    runner = Runner(
        sim_robot("m2", 1), CFG, model=syn_model, policy=random_policy(), updater=OnlinePBUpdater(syn_model), log=log
    )
    report = runner.run(120)
    assert report.steps == 120 and report.stale == 0 and not report.errors
    assert runner.background.updates == 120 - 1 - 19  # inline: one update per step once n_thre rows are buffered
    episode = load_episode(tmp_path / "m2" / "run.parquet", CFG)
    assert episode.cls == "m2" and episode.x.shape == (120, 6)
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "m2" / "run.parquet")
    assert {"time", "stale", "overrun", "d", "pb_0", "pb_1", "pb_class"} <= set(table.column_names)
    assert table.column("pb_class").to_pylist()[-1] == "m2"


def test_a_robot_that_reports_disturbances_gets_them_logged_and_skipped_by_the_updater(tmp_path, syn_model):
    """Observation k's info says whether a push moved it; the log gets the `disturbed` column, and the updater, fed
    row k one step later, never draws a window that would predict it."""
    rng = np.random.default_rng(0)
    obs = [Observation(s, 0.1 * k, {"disturbed": k % 25 == 10}) for k, s in enumerate(rng.normal(0, 0.3, (80, 4)))]
    updater = OnlinePBUpdater(syn_model)
    log = EpisodeLog(tmp_path / "m1" / "run.parquet", CFG)
    runner = Runner(ListRobot(lambda k: obs[k]), CFG, model=syn_model, policy=random_policy(), updater=updater, log=log)
    assert runner.run(80).steps == 80
    episode = load_episode(tmp_path / "m1" / "run.parquet", CFG)
    assert list(np.flatnonzero(episode.disturbed)) == [10, 35, 60]
    # The updater holds rows 0..78 (the last one is handed over at the next step) at the buffer's end.
    n_max = updater._spec.n_max
    assert list(np.flatnonzero(updater._marks)) == [n_max - 79 + r for r in (10, 35, 60)]


def test_stale_or_missing_observations_hold_the_command_and_never_block():
    def obs(k):
        if k < 3:
            return None  # nothing arrived yet
        if 10 <= k < 15:
            return Observation(np.zeros(4), 0.9)  # the sensor stopped: the same old message
        return Observation(np.full(4, 0.1 * k), k * 0.1)

    robot = ListRobot(obs)
    runner = Runner(robot, CFG, policy=lambda s, k: np.full(2, 0.01 * k))
    report = runner.run(20)
    assert report.steps == 20 and report.stale == 3 + 5
    np.testing.assert_array_equal(robot.sent[0], [0.0, 0.0])  # safe command before the first observation
    for k in range(10, 15):
        np.testing.assert_array_equal(robot.sent[k], robot.sent[9])
    np.testing.assert_allclose(robot.sent[15], [0.15, 0.15])


def test_a_policy_that_names_info_is_handed_the_observations_info():
    """A scripted teacher sees what the env reports beside the state (the pose of an object, say); a two-argument
    policy is called as before."""
    seen = []

    def teacher(s, k, info):
        seen.append((k, info["condition"], info["time"]))
        return np.full(2, 0.1)

    report = Runner(sim_robot("m3"), CFG, policy=teacher).run(5)
    assert report.steps == 5 and not report.errors
    assert [k for k, _, _ in seen] == list(range(5)) and {c for _, c, _ in seen} == {"m3"}
    np.testing.assert_allclose([t for _, _, t in seen], 0.1 * np.arange(5))  # each step's own info
    robot = ListRobot(lambda k: Observation(np.zeros(4), k * 0.1))  # a robot that reports nothing: empty info
    assert Runner(robot, CFG, policy=lambda s, k, info=None: np.full(2, len(info))).run(3).errors == []
    np.testing.assert_array_equal(robot.sent[-1], [0.0, 0.0])
    assert not wants_info(lambda s, k: s) and wants_info(teacher) and not wants_info(np.add)


def test_a_failing_controller_holds_the_last_safe_command(syn_model):
    class Flaky:
        def __init__(self):
            self.calls = 0

        def step(self, state, s_t, p, refs=None, x_prev=None):
            self.calls += 1
            if self.calls in (5, 6):
                raise FloatingPointError("diverged")
            from dpmpb.control import ControlStep

            return ControlStep(u=np.full(2, 0.1 * self.calls), state=state, prediction=None)

    robot = sim_robot()
    sent = []
    real_send = robot.send
    robot.send = lambda u: (sent.append(np.asarray(u)), real_send(u))
    report = Runner(robot, CFG, model=syn_model, controller=Flaky()).run(10)
    assert report.steps == 10 and len([e for e in report.errors if "controller failed" in e]) == 2
    np.testing.assert_allclose(sent[4], sent[3])
    np.testing.assert_allclose(sent[5], sent[3])
    np.testing.assert_allclose(sent[6], [0.7, 0.7])


def test_an_updater_exception_keeps_the_loop_and_the_last_pb(syn_model):
    updater = OnlinePBUpdater(syn_model)
    calls = {"n": 0}
    real = updater.push

    def push(row, update=True, disturbed=False):
        calls["n"] += 1
        if calls["n"] == 30:
            raise RuntimeError("out of memory")
        return real(row, update, disturbed)

    updater.push = push
    runner = Runner(sim_robot(), CFG, model=syn_model, policy=random_policy(), updater=updater)
    report = runner.run(60)
    assert report.steps == 60 and any("online PB updater: RuntimeError: out of memory" in e for e in report.errors)


def test_ctrl_c_loses_no_recorded_data(tmp_path):
    robot = sim_robot()
    real_wait = robot.wait_until

    def wait_until(t):
        if robot.now() >= 0.1 * 37 - 1e-9:
            raise KeyboardInterrupt
        real_wait(t)

    robot.wait_until = wait_until
    path = tmp_path / "m1" / "interrupted.csv"
    report = Runner(robot, CFG, policy=random_policy(), log=EpisodeLog(path, CFG, flush_every=10)).run(100)
    assert report.interrupted and report.steps == 38
    assert load_episode(path, CFG).x.shape == (38, 6)  # the step in flight was logged before the interrupt


@pytest.mark.parametrize("inherited", ["default", "ignored"])
def test_a_ctrl_c_ends_the_loop_inside_stop_on_sigint_wherever_it_lands(tmp_path, inherited):
    """Inside `stop_on_sigint` a Ctrl-C sets `Runner.stop`: the loop ends at the next step, as interrupted, with every
    step logged, even when it lands in code that swallows every exception (this robot's send()) and even when the
    process inherited SIGINT ignored (a script's `cmd &`: a ROS node started so ran 60 s past its SIGINT). The
    handler there before is back afterwards."""
    import os
    import signal
    import threading
    import time

    class Swallowing(ListRobot):
        def send(self, u):
            super().send(u)
            try:
                time.sleep(0.02)  # nearly all of a step: where the signal lands
            except BaseException:
                pass

    before = signal.signal(signal.SIGINT, signal.SIG_IGN if inherited == "ignored" else signal.default_int_handler)
    robot = Swallowing(lambda k: Observation(np.zeros(4), k * 0.1))
    path = tmp_path / "m1" / "ep.csv"
    runner = Runner(robot, CFG, policy=lambda s, k: np.zeros(2), log=EpisodeLog(path, CFG, flush_every=10))
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with stop_on_sigint(runner.stop):
            report = runner.run(500)  # 10 s if the Ctrl-C were lost
        after = signal.getsignal(signal.SIGINT)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, before)
    assert report.interrupted and 5 <= report.steps < 100, report.steps
    assert len(read_table(path)["time"]) == report.steps
    assert after is (signal.SIG_IGN if inherited == "ignored" else signal.default_int_handler)


def test_overruns_are_counted():
    import time

    class Fast(ListRobot):
        period = 0.05  # wide enough that a step without the sleep never overruns on a loaded machine

    robot = Fast(lambda k: Observation(np.zeros(4), k * 0.05))

    def slow(s, k):
        time.sleep(0.08 if k % 2 else 0.0)
        return np.zeros(2)

    report = Runner(robot, CFG, policy=slow).run(10)
    assert report.overruns == 5


def test_resolve_env_forms():
    assert resolve_env("dpmpb.synthetic:make", "m4").mass == 4.0
    assert resolve_env("dpmpb/PointMass-v0", "m2").unwrapped.mass == 2.0
    with pytest.raises(ConfigError, match="cannot import 'nothing'"):
        resolve_env("dpmpb.synthetic:nothing")
    with pytest.raises(ConfigError, match="no_such_env"):
        resolve_env("no_such_env-v0")


# -- robots with a camera (image signals) ------------------------------------------------------------------------
IMG = synthetic.image_config(size=16, latent=3)


def camera_robot(frames="observation", seed=0, **kwargs):
    robot = GymRobot(synthetic.make_camera("c1", frames=frames, **kwargs), IMG)
    robot.reset(seed=seed)
    return robot


def test_frames_come_from_a_dict_observation_or_from_render():
    from_obs, rendered = camera_robot(), camera_robot("render", render_mode="rgb_array")
    for _ in range(3):
        a, b = from_obs.latest(), rendered.latest()
        assert a.s.shape == (0,) and a.frames["camera"].shape == (64, 64, 3)
        np.testing.assert_array_equal(a.frames["camera"], synthetic.render_frame(from_obs.last_info["q"]))
        np.testing.assert_array_equal(a.frames["camera"], b.frames["camera"])  # the same seed, the same frames
        for robot in (from_obs, rendered):
            robot.send(np.array([0.8, -0.5]))
            robot.wait_until(robot.now() + robot.period)
    assert not np.array_equal(from_obs.latest().frames["camera"], camera_robot().latest().frames["camera"])
    assert (
        check_robot(camera_robot(), IMG) == []
        and check_robot(camera_robot("render", render_mode="rgb_array"), IMG) == []
    )


def test_a_camera_neither_observed_nor_rendered_is_refused():
    with pytest.raises(ConfigError, match=r"camera key\(s\) 'camera'.*render_mode None.*render_mode='rgb_array'"):
        GymRobot(synthetic.make_camera("c1", frames="render"), IMG)


def test_the_checker_names_a_missing_or_malformed_frame():
    robot = ListRobot(lambda k: Observation(np.zeros(0), k * 0.1, frames={"cam2": np.zeros((8, 8, 3), np.uint8)}))
    problems = check_robot(robot, IMG)
    assert problems == [
        "step 0: the observation has no frame under 'camera' for image signal 'z' (frames: 'cam2'); set the "
        "signal's camera: to the observation's key"
    ]
    robot = ListRobot(lambda k: Observation(np.zeros(0), k * 0.1, frames={"camera": np.zeros((8, 8, 4), np.uint8)}))
    assert "has shape (8, 8, 4); expected (height, width, 3)" in check_robot(robot, IMG)[0]


@pytest.mark.parametrize("suffix", [".npz", ".parquet"])
def test_recording_a_camera_logs_its_frames_and_a_crash_keeps_rows_and_frames_together(tmp_path, suffix):
    robot = camera_robot()
    shown = []
    real_wait = robot.wait_until

    def wait_until(t):
        shown.append(robot.latest().frames["camera"])
        if len(shown) == 27:
            raise KeyboardInterrupt
        real_wait(t)

    robot.wait_until = wait_until
    path = tmp_path / "c1" / f"rec{suffix}"
    report = Runner(robot, IMG, policy=random_policy(), log=EpisodeLog(path, IMG, flush_every=10)).run(50)
    assert report.interrupted and report.steps == 27 and not report.errors
    episode = load_episode(path, IMG, min_rows=2)
    expected = np.stack([resize(f, (16, 16, 3)) for f in shown])
    np.testing.assert_array_equal(episode.frames["z"].read(), expected)  # one frame per row, the frame of that row
    assert np.isnan(episode.x[:, :3]).all() and episode.x.shape == (27, 5)


def test_an_observation_without_its_frame_is_unusable_and_the_command_held():
    def obs(k):
        frames = {} if k in (4, 5) else {"camera": synthetic.render_frame([0.1 * k, 0.0], 16)}
        return Observation(np.zeros(0), k * 0.1, frames=frames)

    robot = ListRobot(obs)
    report = Runner(robot, IMG, policy=lambda s, k: np.full(2, 0.01 * k)).run(8)
    assert report.stale == 2 and len(report.errors) == 2 and "no frame under 'camera'" in report.errors[0]
    np.testing.assert_array_equal(robot.sent[5], robot.sent[3])


FACTORIES = """
import gymnasium
from gymnasium import spaces


class Plain(gymnasium.Env):
    observation_space = spaces.Box(-1, 1, (1,))
    action_space = spaces.Box(-1, 1, (1,))

    def __init__(self, gain=1.0):
        self.gain = gain


def plain(gain=1.0):
    return Plain(gain)


def needs_a_module(**kwargs):
    import dpmpb_no_such_module  # noqa: F401
"""


def test_making_an_env_names_what_is_wrong_and_labels_a_condition_it_does_not_take(tmp_path, monkeypatch, capsys):
    (tmp_path / "myrobots.py").write_text(FACTORIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    env = resolve_env("myrobots:plain", "heavy", gain=2.0)  # no `condition` parameter: made without it
    assert env.gain == 2.0
    assert "'heavy' names the episodes' class only" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="takes no argument 'mass'"):
        resolve_env("myrobots:plain", None, mass=2.0)
    with pytest.raises(ConfigError, match="needs the Python module 'dpmpb_no_such_module', which is not installed"):
        resolve_env("myrobots:needs_a_module")
