"""The run time (the paper's Data Collector and its consumers): a loop at a fixed control period over a robot.

Every step: read the newest observation -> anomaly score of its prediction error -> hand the previous step to the
Online PB Updater (a thread beside the loop, never waited on) -> controller (or a policy) -> send `u` -> log the
step. Steps that overrun the period, stale or missing observations and exceptions are counted and reported; a
controller or updater exception holds the last safe command; Ctrl-C or a crash keeps everything recorded.

The robot is anything implementing `Robot`: a Gymnasium environment through `GymRobot`, or a live bridge whose
observations arrive asynchronously with timestamps. `check_robot` tells an implementer what is wrong.

A robot with a camera (an image signal, SPEC section 11) hands its frames over with each observation
(`Observation.frames`, under the image signal's `camera` key); the loop encodes them with the model's autoencoder
into the signal's latent, one compiled call per frame, and logs the frames with the episode.
"""

from __future__ import annotations

import abc
import contextlib
import functools
import importlib
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb import frames as framefiles
from dpmpb.config import Config, EnvConfig
from dpmpb.data import DISTURBED, episode_columns, write_table
from dpmpb.errors import ConfigError, DpmpbError, RobotError
from dpmpb.images import sensed_state

Policy = Callable[..., np.ndarray]
"""A policy without a model: `policy(s, k) -> u`, the observed state `(S,)` and the step to the control `(U,)` in data
units. A policy that also names a parameter `info` (`policy(s, k, info)`) is handed the observation's `info` too (a
Gymnasium env's `info`: ground truth the state does not carry, such as the pose of an object a scripted teacher
must see; empty for a robot that reports none)."""


def wants_info(policy: Policy) -> bool:
    """Whether `policy` asks for the observation's `info` (it has a parameter named `info`)."""
    import inspect

    try:
        return "info" in inspect.signature(policy).parameters
    except (TypeError, ValueError):  # a builtin or C callable without a signature: the two-argument form
        return False


# -- the robot interface -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Observation:
    """One sensed state at robot time `stamp` (s).

    `s` `(S,)`: the numeric state signals (`Config.numeric_states`: all states unless the config has image signals)
    in the config's order and units; `frames`: the camera frames the image signals see.
    """

    s: np.ndarray
    stamp: float
    info: dict = field(default_factory=dict)
    """Anything else the robot reports (a Gymnasium env's `info`). `info["disturbed"]`, when present, is logged as the
    episode's `disturbed` column: true when something the model cannot see moved this observation (a push)."""
    frames: dict[str, np.ndarray] = field(default_factory=dict)
    """Camera key -> frame `(H, W, C)` uint8 (any size: resized); an image signal reads the key its `camera` names."""


class Robot(abc.ABC):
    """What the run time needs from a robot, simulated or live.

    Contract:
    - `period`: the control period in seconds (> 0).
    - `latest()` returns the newest observation (with a frame for each image signal's `camera`), or None while none
      has arrived; it never blocks. Observations may arrive asynchronously: the loop always takes the newest and
      treats one that is older than `max_age` (robot time) or already used as stale.
    - `send(u)` commands `u` `(U,)` (data units, the config's control-signal order, inside their ranges); it returns
      at once.
    - `now()` is the robot's clock in seconds; `wait_until(t)` returns once it has reached `t` (a live robot sleeps,
      a simulator steps its physics and makes the next observation available).
    - `close()` releases the robot.
    """

    period: float

    @abc.abstractmethod
    def latest(self) -> Observation | None:
        """The newest observation (never blocks)."""

    @abc.abstractmethod
    def send(self, u: np.ndarray) -> None:
        """Command `u` `(U,)`."""

    @abc.abstractmethod
    def now(self) -> float:
        """Robot clock (s)."""

    @abc.abstractmethod
    def wait_until(self, t: float) -> None:
        """Return once the robot clock has reached `t`."""

    def close(self) -> None:  # noqa: B027 (optional to override)
        """Release the robot (default: nothing to do)."""


def _unexpected(err: TypeError, name: str) -> bool:
    """Whether `err` says a callable was given the keyword argument `name` it does not take."""
    return f"unexpected keyword argument '{name}'" in str(err)


_RETRIED_WITHOUT = ("condition", "render_mode")
"""Arguments that dpmpb adds itself and that an environment may not take: made again without them."""


def _make_env(entry: str, kwargs: dict[str, Any]):
    """The environment `entry` made with `kwargs`; an import or argument failure of the maker as a ConfigError."""
    import gymnasium

    try:
        if ":" in entry and "/" not in entry.split(":")[0]:
            module_name, _, attr = entry.partition(":")
            try:
                factory = getattr(importlib.import_module(module_name), attr)
            except (ImportError, AttributeError) as err:
                raise ConfigError(f"--env {entry!r}: cannot import {attr!r} from {module_name!r} ({err})") from None
            return factory(**kwargs)
        import dpmpb.tasks  # noqa: F401  (registers the dpmpb/... ids)

        try:
            return gymnasium.make(entry, **kwargs)
        except gymnasium.error.Error as err:
            raise ConfigError(f"--env {entry!r}: {err}") from None
    except ModuleNotFoundError as err:
        hint = " (Gymnasium's MuJoCo robots: pip install 'gymnasium[mujoco]')" if err.name == "imageio" else ""
        raise ConfigError(
            f"--env {entry!r}: making it needs the Python module {err.name!r}, which is not installed; install it{hint}"
        ) from None
    except TypeError as err:
        given = [k for k in kwargs if k not in _RETRIED_WITHOUT and _unexpected(err, k)]
        if not given:
            raise  # not an argument of ours, or one that `resolve_env` / `resolve_robot_env` retry without
        raise ConfigError(
            f"--env {entry!r} takes no argument {given[0]!r} (from env.kwargs or --env-arg): {err}"
        ) from None


def resolve_env(entry: str, condition: str | None = None, **kwargs: Any):
    """A Gymnasium environment from a registered id or `package.module:callable` (given `condition` if set).

    An environment that takes no `condition` argument (any Gymnasium robot not written for dpmpb) is made without
    it: the condition then only names the class of what is recorded, and a note on stderr says so.
    """
    import gymnasium

    extra = dict(kwargs, **({"condition": condition} if condition is not None else {}))
    try:
        env = _make_env(entry, extra)
    except TypeError as err:
        if condition is None or not _unexpected(err, "condition"):
            raise
        _note_condition_label(entry, condition)
        env = _make_env(entry, kwargs)
    if not isinstance(env, gymnasium.Env):
        raise RobotError(f"--env {entry!r} returned a {type(env).__name__}, not a gymnasium.Env")
    return env


@functools.cache
def _note_condition_label(entry: str, condition: str) -> None:
    """Say once per environment and condition that the condition is a label only."""
    print(
        f"note: --env {entry!r} takes no 'condition' argument; {condition!r} names the episodes' class only "
        "(set what differs between conditions with --env-arg KEY=VALUE or the config's env.kwargs)",
        file=sys.stderr,
    )


def resolve_robot_env(entry: str, condition: str | None, config: Config):
    """`resolve_env` for `config`'s robot, made with the config's `env.kwargs` (and `render_mode="rgb_array"`).

    The render mode is asked for only with image signals: a camera missing from the observation is then rendered; an
    env factory without that parameter is made without it (and `GymRobot` refuses it if it has no frames).
    """
    kwargs = config.env.kwargs if config.env is not None else {}
    if not config.images:
        return resolve_env(entry, condition, **kwargs)
    try:
        return resolve_env(entry, condition, **kwargs, render_mode="rgb_array")
    except TypeError as err:
        if not _unexpected(err, "render_mode"):
            raise
        return resolve_env(entry, condition, **kwargs)


class GymRobot(Robot):
    """A Gymnasium environment as a robot: the config's `env` section maps its vectors onto the signals.

    Robot time is simulated time: `wait_until` steps the environment with the last command once per period.
    Image signals take their frames from a dict observation (`{"state": vector, "camera": frame}`: the vector is
    mapped by `env.observation`, the frame is read under the signal's `camera` key) or, when the observation has no
    such key, from `env.render()` (an env made with `render_mode="rgb_array"`).
    """

    def __init__(self, env, config: Config, env_config: EnvConfig | None = None, period: float | None = None):
        self.env = env
        self.config = config
        mapping = env_config or config.env
        if mapping is None or (config.numeric_states and not mapping.observation) or not mapping.action:
            raise ConfigError("the config needs an env section mapping observation and action vectors to signals")
        missing = [s.name for s in config.numeric_states if s.name not in mapping.observation]
        missing += [s.name for s in config.controls if s.name not in mapping.action]
        if missing:
            raise ConfigError(f"env section: no mapping for signal(s) {', '.join(missing)}")
        self._obs_idx = np.asarray(
            [i for s in config.numeric_states for i in mapping.observation[s.name]], dtype=int
        ).reshape(-1)
        self._cameras = sorted({s.camera for s in config.images})
        space = getattr(env, "observation_space", None)
        keys = set(getattr(space, "spaces", {}) or {})
        self._rendered = [c for c in self._cameras if c not in keys]
        if self._rendered and getattr(env, "render_mode", None) != "rgb_array":
            raise ConfigError(
                f"image signal camera key(s) {', '.join(map(repr, self._rendered))}: the environment's observation "
                f"has no such key ({', '.join(sorted(keys)) or 'not a dict observation'}) and it does not render "
                f"frames (render_mode {getattr(env, 'render_mode', None)!r}); make it with render_mode='rgb_array' or "
                "put the frame in a dict observation"
            )
        self._act_idx = np.concatenate([mapping.action[s.name] for s in config.controls]).astype(int)
        self.period = float(period or mapping.period or getattr(env.unwrapped, "dt", None) or 0.0)
        if self.period <= 0:
            raise ConfigError("the control period is unknown: set env.period in the config")
        self._n_action = int(np.prod(env.action_space.shape))
        if self._act_idx.max(initial=-1) >= self._n_action or len(set(self._act_idx)) != len(self._act_idx):
            raise ConfigError(
                f"env.action indices {self._act_idx.tolist()} do not fit the action vector of size {self._n_action}"
            )
        self._u = np.zeros(len(self._act_idx))
        self._obs: Observation | None = None
        self._clock = 0.0
        self.done = False
        self.last_info: dict = {}

    def reset(self, seed: int | None = None, options: dict | None = None) -> Observation:
        """Reset the environment; the first observation is at time 0."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._clock, self.done, self.last_info = 0.0, False, info
        self._obs = self._observe(obs, info)
        return self._obs

    def _observe(self, obs, info) -> Observation:
        frames = {}
        if isinstance(obs, dict):  # a gymnasium Dict observation: the numeric vector under "state", frames beside it
            frames = {c: np.array(obs[c]) for c in self._cameras if c in obs}
            if "state" not in obs and len(self._obs_idx):
                raise RobotError(f"dict observation has no 'state' vector (keys: {', '.join(map(str, obs))})")
            obs = obs.get("state", np.zeros(0))
        if self._rendered:
            frame = np.array(self.env.render())
            frames.update({c: frame for c in self._rendered})
        vec = np.asarray(obs, np.float64).ravel()
        if self._obs_idx.max(initial=-1) >= len(vec):
            raise RobotError(
                f"observation has {len(vec)} values but env.observation uses index {int(self._obs_idx.max())}"
            )
        return Observation(vec[self._obs_idx], self._clock, dict(info), frames)

    def latest(self) -> Observation | None:
        """The observation after the last environment step."""
        return self._obs

    def send(self, u: np.ndarray) -> None:
        """Hold `u` for the next environment steps."""
        self._u = np.asarray(u, np.float64)

    def now(self) -> float:
        """Simulated time (s)."""
        return self._clock

    def wait_until(self, t: float) -> None:
        """Step the environment with the held command until simulated time `t`."""
        while self._clock + 1e-9 < t and not self.done:
            action = np.zeros(self._n_action, np.float32)
            action[self._act_idx] = self._u
            obs, _, terminated, truncated, info = self.env.step(action.reshape(self.env.action_space.shape))
            self._clock += self.period
            self.done = bool(terminated or truncated)
            self.last_info = info
            self._obs = self._observe(obs, info)

    def close(self) -> None:
        """Close the environment."""
        self.env.close()


def check_robot(robot: Robot, config: Config, steps: int = 5) -> list[str]:
    """Exercise `robot` for a few periods and return what breaks the contract (empty: all fine).

    Checks the period, that observations have the config's state dimension and are finite, that timestamps advance,
    and that in-range commands are accepted. Like Gymnasium's `check_env`, for implementers of `Robot`.
    """
    problems: list[str] = []
    period = getattr(robot, "period", None)
    if not isinstance(period, int | float) or not period > 0:
        return [f"robot.period must be a positive number of seconds, got {period!r}"]
    lo = np.concatenate([s.bounds()[0] for s in config.controls])
    hi = np.concatenate([s.bounds()[1] for s in config.controls])
    names = [c for s in config.numeric_states for c in s.column_names]
    last = None
    for k in range(steps):
        try:
            obs = robot.latest()
        except Exception as err:
            return [*problems, f"latest() raised {type(err).__name__}: {err}"]
        if obs is None:
            problems.append(f"step {k}: latest() returned no observation")
        else:
            s = np.asarray(obs.s)
            if s.shape != (len(names),):
                return [
                    *problems,
                    f"step {k}: observation has shape {s.shape}, the config's states need "
                    f"({len(names)},): {', '.join(names)}",
                ]
            if config.images:
                try:
                    sensed_state(config, s, obs.frames, {})
                except RobotError as err:
                    return [*problems, f"step {k}: {err}"]
            bad = np.flatnonzero(~np.isfinite(s.astype(np.float64)))
            if bad.size:
                problems.append(f"step {k}: observation value {names[bad[0]]} is {s[bad[0]]} (not finite)")
            if last is not None and not obs.stamp > last:
                problems.append(f"step {k}: timestamp {obs.stamp} does not advance (previous {last})")
            last = obs.stamp
        try:
            robot.send(lo + (hi - lo) * (k % 3) / 2)
            robot.wait_until(robot.now() + robot.period)
        except Exception as err:
            return [*problems, f"step {k}: send()/wait_until() raised {type(err).__name__}: {err}"]
    return problems


# -- logging -------------------------------------------------------------------------------------------------
class EpisodeLog:
    """Rows of one run, written as an episode file in the standard layout (plus run-time columns).

    The file is rewritten atomically every `flush_every` steps and at the end, so a crash loses at most the last
    few steps and Ctrl-C loses nothing.
    """

    def __init__(self, path: str | Path | None, config: Config, flush_every: int = 200):
        self.path = None if path is None else Path(path)
        self.columns = episode_columns(config)
        self.flush_every = flush_every
        self.rows: list[np.ndarray] = []
        self.extra: dict[str, list] = {}
        # Image signals: their frames are the data (SPEC 11), in the .npz or as PNG files beside a .csv / .parquet.
        self.images = config.images
        self.frames: dict[str, list[np.ndarray]] = {s.name: [] for s in config.images}
        self._latent = {c for s in config.images for c in s.column_names}
        self._pngs = 0
        if self.path is not None and self.path.suffix.lower() != ".npz":
            # Import the writer now: importing it at the first rewrite held a live loop up for 0.4-0.7 s.
            import pyarrow.csv
            import pyarrow.parquet  # noqa: F401

    def append(self, x: np.ndarray, frames: dict[str, np.ndarray] | None = None, **extra: Any) -> None:
        """One step: `x` `(S + U,)`, each image signal's frame `(H, W, C)` (black if missing) and named extras."""
        self.rows.append(np.asarray(x, np.float64))
        for sig in self.images:
            given = (frames or {}).get(sig.name)
            self.frames[sig.name].append(np.zeros(sig.frame_shape, np.uint8) if given is None else given)
        n = len(self.rows)
        for k, v in extra.items():
            col = self.extra.setdefault(k, [np.nan] * (n - 1))
            col.append(v)
        for col in self.extra.values():
            if len(col) < n:
                col.append(np.nan)
        if self.path is not None and n % self.flush_every == 0:
            self.flush()

    def flush(self) -> None:
        """Write everything recorded so far (atomically)."""
        if self.path is None or not self.rows:
            return
        x = np.stack(self.rows)
        cols: dict[str, np.ndarray] = {n: x[:, i] for i, n in enumerate(self.columns) if n not in self._latent}
        for k, v in self.extra.items():
            cols[k] = np.asarray(v, dtype=object if any(isinstance(a, str) for a in v) else np.float64)
            if cols[k].dtype == object:
                cols[k] = np.asarray(["" if a is None or (isinstance(a, float) and np.isnan(a)) else str(a) for a in v])
        if self.path.suffix.lower() == ".npz":
            cols.update({name: np.stack(f) for name, f in self.frames.items()})
        elif self.images:  # the new frames' PNG files first: the table never lists a row without its frame
            for name, f in self.frames.items():
                folder = framefiles.frame_folder(self.path, name)
                for i in range(self._pngs, len(f)):
                    framefiles.write_png(folder / framefiles.png_name(i), f[i])
            self._pngs = len(x)
        write_table(self.path, cols)


# -- the online updater beside the loop ----------------------------------------------------------------------
class InlineUpdater:
    """Runs an `OnlinePBUpdater` inside the loop: one update per step, reproducible.

    For simulated robots that run faster than real time, where a thread would fall behind by an amount that depends
    on the machine.
    """

    def __init__(self, updater):
        self.updater = updater
        self.p = np.asarray(updater.p)
        self.cls, self.distance = updater.model.recognize(self.p)
        self.updates = 0
        self.errors: list[str] = []

    def _push(self, rows: list[tuple[np.ndarray, bool]]) -> None:
        try:
            for r, disturbed in rows[:-1]:
                self.updater.push(r, update=False, disturbed=disturbed)
            result = self.updater.push(rows[-1][0], disturbed=rows[-1][1])
            self.p, self.cls, self.distance = result.p, result.cls, result.distance
            self.updates += result.loss is not None
        except Exception as err:  # the loop goes on with the last good p
            self.errors.append(f"{type(err).__name__}: {err}")

    def put(self, row: np.ndarray, disturbed: bool = False) -> None:
        """Hand over one step `x = (s, u)` (its observation `disturbed` or not) and update."""
        self._push([(np.asarray(row, np.float64), bool(disturbed))])

    def close(self, wait: float = 10.0) -> None:
        """Nothing runs beside the loop."""


class BackgroundUpdater(InlineUpdater):
    """Runs an `OnlinePBUpdater` in a thread; the loop hands it rows and reads the newest `p`, never waiting.

    When updates are slower than the control period, the thread buffers every row and updates once on the newest.
    """

    def __init__(self, updater):
        super().__init__(updater)
        self._queue: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="dpmpb-pb-updater", daemon=True)
        self._thread.start()

    def put(self, row: np.ndarray, disturbed: bool = False) -> None:
        """Hand over one step `x = (s, u)` (its observation `disturbed` or not)."""
        self._queue.put((np.asarray(row, np.float64), bool(disturbed)))

    def _run(self) -> None:
        while True:
            row = self._queue.get()
            if row is None:
                return
            rows = [row]
            while True:  # catch up: buffer every row, update once on the newest
                try:
                    rows.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            stop = any(r is None for r in rows)
            rows = [r for r in rows if r is not None]
            if rows:
                self._push(rows)
            if stop:
                return

    def close(self, wait: float = 10.0) -> None:
        """Finish the pending rows (up to `wait` seconds) and stop the thread."""
        self._queue.put(None)
        self._thread.join(wait)


# -- the loop ------------------------------------------------------------------------------------------------
@dataclass
class RunReport:
    """What a run did."""

    steps: int = 0
    overruns: int = 0
    stale: int = 0
    errors: list[str] = field(default_factory=list)
    step_ms: list[float] = field(default_factory=list)
    anomalies: list[int] = field(default_factory=list)
    interrupted: bool = False
    ended_by_robot: bool = False

    @property
    def ms_per_step(self) -> float:
        """Median computation time of a step (ms)."""
        return float(np.median(self.step_ms)) if self.step_ms else 0.0


@contextlib.contextmanager
def stop_on_sigint(stop: threading.Event):
    """While inside, the first Ctrl-C (SIGINT) sets `stop` instead of raising; a second raises KeyboardInterrupt.

    A loop that checks `stop` at every step then ends at a step boundary, logs saved, whatever code the signal
    arrived in (a KeyboardInterrupt raised inside a library that catches everything would be lost). The handler is
    installed even where the process inherited SIGINT ignored (a script's `cmd &`, which ignores SIGINT, or
    `nohup`): Python then never raises KeyboardInterrupt, and a node such a script started ran on past the SIGINT
    meant to stop it (roslaunch and users stop nodes with SIGINT). Outside the main thread it changes nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class Runner:
    """The control loop over a robot, with optional model, controller, online updater and anomaly detector.

    Without a model (data collection) only `policy` and logging run. With a model the LSTM state is kept by
    running the network over the observed stream, every step's prediction error is scored if the model carries an
    anomaly calibration, and `updater` (an `OnlinePBUpdater`) moves `p`: in a thread beside the loop (`background`,
    default with `realtime`), or inline, once per step (default for simulated time: reproducible).
    """

    def __init__(
        self,
        robot: Robot,
        config: Config,
        model=None,
        controller=None,
        policy: Policy | None = None,
        updater=None,
        p: np.ndarray | None = None,
        refs: Callable[[int, Observation], Any] | None = None,
        log: EpisodeLog | None = None,
        realtime: bool = False,
        max_age: float | None = None,
        on_step: Callable[[int, dict], None] | None = None,
        background: bool | None = None,
    ):
        if controller is None and policy is None:
            raise ConfigError("the run time needs a controller or a policy")
        self.robot, self.config, self.model = robot, config, model
        self.controller, self.policy = controller, policy
        self._policy_info = policy is not None and wants_info(policy)
        self.refs, self.realtime, self.on_step = refs, realtime, on_step
        self.max_age = 1.5 * robot.period if max_age is None else max_age
        self.log = log or EpisodeLog(None, config)
        threaded = realtime if background is None else background
        self.background = None if updater is None else (BackgroundUpdater if threaded else InlineUpdater)(updater)
        self.fixed_p = None if p is None else np.asarray(p, np.float32)
        lo = np.concatenate([s.bounds()[0] for s in config.controls])
        hi = np.concatenate([s.bounds()[1] for s in config.controls])
        self.lo, self.hi = lo, hi
        self.safe_u = np.clip(np.zeros_like(lo), lo, hi)
        self.detector = None
        self._tracker = None
        self.autoencoders = {} if model is None else model.autoencoders
        self.prediction: np.ndarray | None = None
        """The newest one-step prediction of the observed step's outputs (data units, `model.outputs` order)."""
        self.stop = threading.Event()
        """Set (from any thread, or by Ctrl-C inside `stop_on_sigint`): the loop ends before its next step, as if
        interrupted, and writes its log."""
        if model is not None:
            from dpmpb.anomaly import AnomalyDetector, state_outputs

            if model.anomaly:
                self.detector = AnomalyDetector.from_model(model)
            self._state_cols = np.concatenate([np.arange(sl.start, sl.stop) for sl in state_outputs(model).values()])
            self._tracker = _Tracker(model)

    def warm_up(self, s: np.ndarray) -> None:
        """Compile what the loop calls (the LSTM tracker, the anomaly score, the online update) before it starts.

        A live robot does not wait: compiling inside the loop would overrun the first periods. The updater starts
        again from its initial p afterwards.
        """
        if self._tracker is None:
            return
        x = np.concatenate([np.asarray(s, np.float64), self.safe_u])
        p = self.p if self.p is not None else np.asarray(self.model.p, np.float32)
        pred, _ = self._tracker.advance(self._tracker.zero, x, p)
        if self.detector is not None:
            self._score(pred, np.asarray(s, np.float64), p)
        if self.background is not None:
            updater = self.background.updater
            p0 = np.asarray(updater.p)
            for i in range(updater.config.n_thre):
                updater.push(x, update=i == updater.config.n_thre - 1)
            updater.reset(p0)

    @property
    def p(self) -> np.ndarray | None:
        """The PB in use now: fixed, the online updater's newest, or the model's current."""
        if self.fixed_p is not None:
            return self.fixed_p
        if self.background is not None:
            return self.background.p
        return None if self.model is None else np.asarray(self.model.p, np.float32)

    def run(self, steps: int) -> RunReport:
        """Run `steps` control periods (fewer if the robot ends the episode); always writes the log."""
        report = RunReport()
        robot, period = self.robot, self.robot.period
        u_last = self.safe_u.copy()
        state = None if self._tracker is None else self._tracker.zero
        x_prev, pred, last_stamp, prev_disturbed = None, None, None, False
        sensed: tuple = (None, None, {})  # (observation, its s, its frames)
        wall0 = time.perf_counter()
        t0 = robot.now()
        try:
            for k in range(steps):
                if self.stop.is_set():
                    report.interrupted = True
                    break
                tick = t0 + k * period
                start = time.perf_counter()
                obs = robot.latest()
                fresh = obs is not None and obs.stamp != last_stamp and robot.now() - obs.stamp <= self.max_age
                if obs is None:
                    s_obs, frames = None, {}
                elif obs is not sensed[0]:  # a stale observation held by the robot is not encoded again
                    sensed = (obs, *self._sense(obs, k, report.errors if fresh else []))
                    s_obs, frames = sensed[1], sensed[2]
                if fresh and s_obs is None:
                    fresh = False
                extra: dict[str, Any] = {"time": tick, "stale": int(not fresh)}
                if obs is not None and DISTURBED in obs.info:  # the robot knows it was pushed: the trainer skips it
                    extra[DISTURBED] = int(bool(obs.info[DISTURBED]))
                if not fresh:  # hold the last command; the model's state waits for a real observation
                    report.stale += 1
                    u = u_last
                else:
                    last_stamp = obs.stamp
                    s_t = s_obs
                    p = self.p
                    u, state, pred = self._decide(k, obs, s_t, p, state, x_prev, u_last, report)
                    self.prediction = pred
                    if self.detector is not None and pred is not None:
                        scores = self._score(pred, s_t, p)
                        d = scores.pop("_all")
                        extra["d"] = d
                        extra.update({f"d_{name}": v for name, v in scores.items()})
                        if d > self.detector.calibration_for(p)[1]["_all"].threshold:
                            report.anomalies.append(k)
                    if self.background is not None and x_prev is not None:
                        self.background.put(x_prev, prev_disturbed)
                        extra.update(pb_class=self.background.cls, pb_distance=self.background.distance)
                    if p is not None:
                        extra.update({f"pb_{i}": float(v) for i, v in enumerate(p)})
                    x_prev, prev_disturbed = np.concatenate([s_t, u]), bool(extra.get(DISTURBED, 0))
                    u_last = u
                robot.send(u)
                elapsed = time.perf_counter() - start
                report.step_ms.append(1e3 * elapsed)
                overrun = elapsed > period
                report.overruns += overrun
                extra["overrun"] = int(overrun)
                s_log = s_obs if s_obs is not None else np.full(self.config.s_dim, np.nan)
                self.log.append(np.concatenate([s_log, u]), frames=frames, **extra)
                report.steps += 1
                if self.on_step is not None:
                    self.on_step(k, extra)
                if self.realtime:
                    sleep = wall0 + (k + 1) * period - time.perf_counter()
                    if sleep > 0:
                        time.sleep(sleep)
                robot.wait_until(tick + period)
                if getattr(robot, "done", False):
                    report.ended_by_robot = True
                    break
        except KeyboardInterrupt:
            report.interrupted = True
        finally:
            if self.background is not None:
                self.background.close()
                report.errors += [f"online PB updater: {e}" for e in self.background.errors]
            self.log.flush()
        return report

    def _sense(self, obs: Observation, k: int, errors: list[str]) -> tuple[np.ndarray | None, dict[str, np.ndarray]]:
        """(`s` `(S,)` of the observation, its image signals' frames at their size); s None if it is unusable.

        Image signals' frames are encoded by the model's autoencoders (their latents are NaN without a model). Why
        an observation is unusable is appended to `errors`.
        """
        frames: dict[str, np.ndarray] = {}
        try:
            if self.config.images:
                s, frames = sensed_state(self.config, obs.s, obs.frames, self.autoencoders)
            else:
                s = np.asarray(obs.s, np.float64)
                if s.shape != (self.config.s_dim,):
                    raise RobotError(f"observation {s!r} has shape {s.shape}, not ({self.config.s_dim},)")
        except DpmpbError as err:
            errors.append(f"step {k}: unusable observation: {err}")
            return None, frames
        check = np.ones(len(s), bool)
        if not self.autoencoders:  # recording without a model: the image signals' latents are NaN by design
            sl = self.config.slices()
            for sig in self.config.images:
                check[sl[sig.name]] = False
        if not np.all(np.isfinite(s[check])):
            errors.append(f"step {k}: unusable observation {np.asarray(obs.s)!r}")
            return None, frames
        return s, frames

    def _score(self, pred: np.ndarray, s_t: np.ndarray, p: np.ndarray) -> dict[str, float]:
        """Anomaly scores (`_all` and per signal) of the observed `s_t` against its one-step prediction `pred`."""
        idx = self.model.output_index()[self._state_cols]
        e = (pred[self._state_cols] - s_t[idx]) / self.model.normalizer.std[idx]
        return {name: float(v[0]) for name, v in self.detector.score(e[None], p).items()}

    def _decide(self, k, obs, s_t, p, state, x_prev, u_last, report):
        """(u[t], the LSTM state after `x_prev`, the prediction of x[t]'s outputs from `x_prev`).

        A failing controller or policy holds the last command; the state then advances without it.
        """
        u, pred, new_state = None, None, state
        if self.controller is not None:
            try:
                refs = self.refs(k, obs) if self.refs is not None else None
                cs = self.controller.step(state, s_t, p, refs=refs, x_prev=x_prev)
                if not np.all(np.isfinite(cs.u)):
                    raise RobotError(f"controller returned a non-finite command {cs.u}")
                u, new_state, pred = np.asarray(cs.u, np.float64), cs.state, cs.prediction
            except Exception as err:
                report.errors.append(f"step {k}: controller failed ({type(err).__name__}: {err}); held last command")
        else:
            try:
                u = self.policy(s_t, k, info=obs.info) if self._policy_info else self.policy(s_t, k)
                u = np.asarray(u, np.float64)
                if u.shape != u_last.shape or not np.all(np.isfinite(u)):
                    raise RobotError(f"policy returned {u!r}; expected {u_last.shape[0]} finite values")
            except Exception as err:
                report.errors.append(f"step {k}: policy failed ({type(err).__name__}: {err}); held last command")
                u = None
        if self._tracker is not None and (self.controller is None or u is None):
            pred, new_state = self._tracker.advance(state, x_prev, p)
        u = u_last if u is None else np.clip(u, self.lo, self.hi)
        return u, new_state, pred


class _Tracker:
    """Keeps the LSTM state over the observed stream when no controller does it."""

    def __init__(self, model):
        import jax
        import jax.numpy as jnp

        from dpmpb import network

        self.model = model
        layout, params = model.layout, model.params
        self.zero = network.zero_state(layout)
        mean, std = model.normalizer.mean, model.normalizer.std
        idx = model.output_index()

        @jax.jit
        def advance(state, x, p):
            (y, _), state = network.step(params, layout, (x - mean) / std, p, state)
            return y * std[idx] + mean[idx], state

        self._advance = advance
        self._jnp = jnp

    def advance(self, state, x_prev, p):
        """(prediction of the next row's outputs in data units, state after `x_prev`); (None, state) without it."""
        if x_prev is None:
            return None, state
        y, state = self._advance(state, self._jnp.asarray(x_prev, self._jnp.float32), self._jnp.asarray(p))
        return np.asarray(y, np.float64), state


def observed_costs(model, terms, x: np.ndarray, refs: dict | None = None) -> np.ndarray:
    """The objective of `terms` evaluated on the observed (not predicted) steps of `x` `(T, S + U)`, `(T - 2,)`.

    Entry `t - 2` scores `s[t]` and `u[t-1]` as a one-step horizon after row `t - 1`. Variance terms have no observed
    counterpart and are left out.
    """
    import jax
    import jax.numpy as jnp

    from dpmpb.objectives import Rollout, objective_from_terms

    config = model.config
    terms = [t for t in terms if t.term != "variance"]
    objective = objective_from_terms(
        terms, config, model.outputs, model.normalizer, horizon=1, where="objective", autoencoders=model.autoencoders
    )
    z = model.normalizer.encode(np.asarray(x, np.float64))
    s, u = z[:, : config.s_dim], z[:, config.s_dim :]
    given = objective.refs(refs)

    def one(t):
        rollout = Rollout(
            s=jax.lax.dynamic_slice_in_dim(s, t - 1, 2), u=jax.lax.dynamic_slice_in_dim(u, t - 2, 2), var=None, t=t
        )
        return objective(rollout, given)

    return np.asarray(jax.vmap(one)(jnp.arange(2, len(x))))


def initial_refs(config: Config, terms, first_s: np.ndarray, given: dict[str, np.ndarray] | None = None) -> dict:
    """References of the `target` terms that carry none: as `given`, else a state signal's first observed value.

    Grasp keeping, for one, holds the state the robot was in when control started.
    """
    given = given or {}
    sl = config.slices()
    refs = {}
    for t in terms:
        if t.term != "target" or t.ref is not None or t.ref_image is not None:
            continue
        if t.signal in given:
            refs[t.signal] = given[t.signal]
        elif t.signal in sl and config.signal(t.signal).kind != "control":
            refs[t.signal] = np.asarray(first_s)[sl[t.signal]]
    return refs


def summary(model, terms, runner: Runner, report: RunReport, refs: dict | None = None) -> dict[str, Any]:
    """What a controlled run did: steps, the objective on the observed steps, overruns, stale steps, anomalies."""
    x = np.stack(runner.log.rows) if runner.log.rows else np.zeros((0, model.config.s_dim + model.config.u_dim))
    costs = observed_costs(model, terms, x, refs) if len(x) > 2 else np.zeros(1)
    out = {
        "steps": report.steps,
        "objective_mean": float(costs.mean()),
        "objective_final": float(costs[-1]),
        "overruns": report.overruns,
        "ms_per_step": report.ms_per_step,
        "stale": report.stale,
        "anomalies": len(report.anomalies),
        "errors": len(report.errors),
        "interrupted": report.interrupted,
        "ended_by_robot": report.ended_by_robot,
    }
    if runner.background is not None:
        out.update(pb_class=runner.background.cls, pb=np.round(np.asarray(runner.background.p, float), 6).tolist())
    return out


def step_outputs(model, runner, extra: dict) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """(anomaly scores `_all` + per signal, one-step prediction per state output signal) of the step just run."""
    scores = {"_all": extra["d"]} if "d" in extra else {}
    scores.update({k[2:]: v for k, v in extra.items() if k.startswith("d_")})
    prediction = {}
    if runner.prediction is not None:
        for name, sl in model.output_slices().items():
            if model.config.signal(name).kind == "state":
                prediction[name] = np.asarray(runner.prediction)[sl]
    return scores, prediction
