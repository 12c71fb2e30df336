"""Data collection: random motion or teaching, recorded by the run time into `DATA/<condition>/<episode>.parquet`.

With an image signal the default is `.npz`: one file per episode holds the frames (SPEC section 11's `(T, H, W, 3)`
array) and the numeric columns together, rewritten atomically, so a crash or Ctrl-C never leaves frames and rows
that disagree, and it reads back faster than PNG files (no decoding). `.parquet` / `.csv` write a PNG per frame into
`<episode>.<signal>/` beside the table (frames a person can open one by one).

Random motion (the paper's (1)) draws inside each control range: `uniform` draws a new command every step, `hold`
keeps each uniform draw for a random number of steps (a new one with probability `step` at each step), `walk` is a
bounded random walk whose steps are `step` times the range, `return` draws uniformly less `step` times the sum of the
commands so far (for a command that changes a target: the target wanders around where it started). Teaching (the
paper's (2)) is a callable policy (`package.module:callable`), or a person at the keyboard or with a gamepad
(`pip install 'dpmpb[gamepad]'`).
"""

from __future__ import annotations

import importlib
import os
import select
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dpmpb.config import Config
from dpmpb.errors import ConfigError, RobotError
from dpmpb.progress import Reporter
from dpmpb.runtime import EpisodeLog, GymRobot, Policy, Runner, RunReport, resolve_robot_env


def control_bounds(config: Config) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of u, `(U,)` each, in data units."""
    lo = np.concatenate([s.bounds()[0] for s in config.controls])
    hi = np.concatenate([s.bounds()[1] for s in config.controls])
    return lo, hi


def random_motion(config: Config, kind: str = "uniform", step: float = 0.1, seed: int = 0) -> Policy:
    """A random-motion policy inside the config's control ranges (`random_policy` between `control_bounds`)."""
    return random_policy(*control_bounds(config), kind, step, seed)


def random_policy(lo: np.ndarray, hi: np.ndarray, kind: str = "uniform", step: float = 0.1, seed: int = 0) -> Policy:
    """A random-motion policy inside `[lo, hi]` (`(U,)` each): `uniform`, `hold`, `walk` or `return` draws.

    `hold`: a new uniform draw with probability `step` at each step (held for 1 / `step` steps on average), so the
    data also shows the robot settling under a constant command, between the jumps. The next command stays
    unpredictable: the best one-step prediction, `(1 - step) * u[t-1] + step * mean`, still errs by `step * (2 -
    step)` of a uniform draw's variance (0.51 at 0.3), so structure selection keeps it out of the outputs (an STM)
    for `step` well above 0.11 at the paper's L_thre = 0.2. `walk`: steps of `step` times the range, reflected at
    the range's ends, so it keeps exploring instead of sticking to a bound. `return`: for a command that is the
    change of a target (the hand's `dl_ref`), uniform draws less `step` times the drift (the sum of the commands so
    far), so the target wanders about its start with a time constant of 1 / `step` steps instead of random-walking
    into a corner of its range.
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        return lambda s, k: rng.uniform(lo, hi)
    if kind not in ("walk", "hold", "return"):
        raise ConfigError(f"--motion must be 'uniform', 'hold', 'walk' or 'return', got {kind!r}")
    if not 0 < step <= 1:
        raise ConfigError(
            f"--step must be in (0, 1] (walk: a fraction of each control range; hold: the probability of a new "
            f"draw per step; return: the pull back per step), got {step}"
        )
    if kind == "return":
        drift, tau = np.zeros(len(lo)), 1.0 / step

        def back(s: np.ndarray, k: int) -> np.ndarray:
            nonlocal drift
            u = np.clip(rng.uniform(lo, hi) - drift / tau, lo, hi)
            drift = drift + u
            return u

        return back
    u = rng.uniform(lo, hi)

    def hold(s: np.ndarray, k: int) -> np.ndarray:
        nonlocal u
        if k > 0 and rng.random() < step:
            u = rng.uniform(lo, hi)
        return u.copy()

    def walk(s: np.ndarray, k: int) -> np.ndarray:
        nonlocal u
        u = u + rng.uniform(-1.0, 1.0, len(lo)) * step * (hi - lo)
        u = np.where(u > hi, 2 * hi - u, u)  # reflect at the bounds
        u = np.where(u < lo, 2 * lo - u, u)
        return np.clip(u, lo, hi)

    return hold if kind == "hold" else walk


def load_policy(entry: str, config: Config) -> Policy:
    """A teaching policy from `package.module:callable`.

    Either `policy(s, k) -> u`, or a factory taking the config and returning one (called when its only parameter is
    named `config`).
    """
    import inspect

    module_name, _, attr = entry.partition(":")
    if not attr:
        raise ConfigError(f"--teach {entry!r}: give package.module:callable (or 'keyboard')")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"--teach {entry!r}: cannot import {attr!r} from {module_name!r} ({err})") from None
    params = list(inspect.signature(obj).parameters)
    return obj(config) if params == ["config"] else obj


class KeyboardTeacher:
    """A person drives the robot from a terminal.

    For control dimension `i`, key `UP[i]` raises the command by `step` times its range and `DOWN[i]` lowers it;
    space sets every command to the middle of its range; the command is held between key presses. Reads whatever
    keys arrived since the last step, never waiting.
    """

    UP = "qwertyuiop"
    DOWN = "asdfghjkl;"

    def __init__(self, config: Config, fd: int | None = None, step: float = 0.1):
        self.lo, self.hi = control_bounds(config)
        if len(self.lo) > len(self.UP):
            raise ConfigError(f"keyboard teaching drives at most {len(self.UP)} control dimensions, not {len(self.lo)}")
        self.fd = sys.stdin.fileno() if fd is None else fd
        self.step = step
        self.u = (self.lo + self.hi) / 2
        self._saved = None

    def help(self) -> str:
        """Which keys move which dimension."""
        return (
            ", ".join(f"{self.UP[i]}/{self.DOWN[i]}: u[{i}] up/down" for i in range(len(self.lo))) + ", space: centre"
        )

    def __enter__(self) -> KeyboardTeacher:
        if os.isatty(self.fd):  # keys one at a time, without echo, while teaching
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def __call__(self, s: np.ndarray, k: int) -> np.ndarray:
        """The command after the keys pressed since the last step."""
        while select.select([self.fd], [], [], 0)[0]:
            key = os.read(self.fd, 1).decode(errors="ignore")
            if not key:
                break
            if key == " ":
                self.u = (self.lo + self.hi) / 2
            elif key in self.UP[: len(self.lo)]:
                i = self.UP.index(key)
                self.u[i] += self.step * (self.hi[i] - self.lo[i])
            elif key in self.DOWN[: len(self.lo)]:
                i = self.DOWN.index(key)
                self.u[i] -= self.step * (self.hi[i] - self.lo[i])
            self.u = np.clip(self.u, self.lo, self.hi)
        return self.u.copy()


def default_suffix(config: Config) -> str:
    """`.npz` for a config with an image signal (see the module docstring), else `.parquet`."""
    return ".npz" if config.images else ".parquet"


class Gamepad:
    """A game controller, read through pygame's joystick module (the optional extra `dpmpb[gamepad]`), never waiting.

    No window is needed: SDL's video driver defaults to "dummy" and joystick events are taken without focus, so it
    works from a terminal or over SSH. `read()` gives the axes in [-1, 1] (a dead zone of `deadzone` around the rest
    position reads 0, the rest of the travel is rescaled to stay continuous) and the buttons.

    `sticks` names the axes of the left stick (x, y) and the right stick (x, y): by default (0, 1, 3, 4) on a pad with
    six or more axes (the Linux layout of Xbox-style pads, whose triggers are axes 2 and 5) and (0, 1, 2, 3)
    otherwise. Pushing a stick right or down reads positive, as SDL reports it.
    """

    def __init__(self, index: int = 0, deadzone: float = 0.1, sticks: tuple[int, int, int, int] | None = None):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError:
            raise ConfigError("gamepad teaching needs pygame: pip install 'dpmpb[gamepad]'") from None
        self._pygame = pygame
        pygame.display.init()
        pygame.joystick.init()
        count = pygame.joystick.get_count()
        if not 0 <= index < count:
            raise RobotError(
                f"no gamepad {index}: {count} found (plug one in; on Linux the user needs read access to "
                "/dev/input/event*)"
            )
        self.joystick = pygame.joystick.Joystick(index)
        self.name = self.joystick.get_name()
        n_axes = self.joystick.get_numaxes()
        self.sticks = tuple(sticks) if sticks is not None else ((0, 1, 3, 4) if n_axes >= 6 else (0, 1, 2, 3))
        if len(self.sticks) != 4 or max(self.sticks) >= n_axes:
            raise ConfigError(f"gamepad {self.name!r} has {n_axes} axes; sticks {self.sticks} do not fit")
        self.deadzone = float(deadzone)

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """(axes `(n_axes,)` in [-1, 1] with the dead zone applied, buttons `(n_buttons,)` bool), as of now."""
        self._pygame.event.pump()
        js = self.joystick
        axes = np.array([js.get_axis(i) for i in range(js.get_numaxes())], dtype=np.float64)
        magnitude = np.clip((np.abs(axes) - self.deadzone) / (1.0 - self.deadzone), 0.0, 1.0)
        buttons = np.array([bool(js.get_button(i)) for i in range(js.get_numbuttons())], dtype=bool)
        return np.sign(axes) * magnitude, buttons

    def stick_values(self, axes: np.ndarray) -> np.ndarray:
        """The two sticks `(4,)` from `read()`'s axes: left x, left y, right x, right y."""
        return axes[list(self.sticks)]

    def close(self) -> None:
        """Release the controller."""
        self.joystick.quit()


class GamepadTeacher:
    """A person drives the robot with a gamepad: the sticks move the commands, held between moves.

    The four stick axes (left x, left y, right x, right y) drive four control dimensions at a time, a bank: a full
    deflection for one step moves a command by `step` times its range (up raises it, right raises it). The
    shoulder buttons (4 and 5) select the previous and next bank of four dimensions, button 0 centres every command.
    """

    BANK_DOWN, BANK_UP, CENTRE = 4, 5, 0

    def __init__(self, config: Config, gamepad: Gamepad, step: float = 0.1):
        self.lo, self.hi = control_bounds(config)
        self.gamepad = gamepad
        self.step = float(step)
        self.u = (self.lo + self.hi) / 2
        self.bank = 0
        self._held: np.ndarray | None = None

    @property
    def dims(self) -> list[int]:
        """The control dimensions the sticks drive now."""
        return [i for i in range(4 * self.bank, 4 * self.bank + 4) if i < len(self.lo)]

    def help(self) -> str:
        """What moves what."""
        banks = (len(self.lo) + 3) // 4
        sticks = "sticks (left x, left y, right x, right y) move u[0..3]"
        if banks > 1:
            sticks += f", or u[4b..4b+3] in bank b (buttons {self.BANK_DOWN}/{self.BANK_UP}: bank down/up)"
        return f"{sticks}, button {self.CENTRE}: centre"

    def __call__(self, s: np.ndarray, k: int) -> np.ndarray:
        """The command after the sticks' and buttons' state now."""
        axes, buttons = self.gamepad.read()
        pressed = buttons if self._held is None else buttons & ~self._held  # a press counts once, not while held
        self._held = buttons
        banks = (len(self.lo) + 3) // 4
        if len(buttons) > self.BANK_UP:
            self.bank = (self.bank + int(pressed[self.BANK_UP]) - int(pressed[self.BANK_DOWN])) % banks
        if len(buttons) > self.CENTRE and pressed[self.CENTRE]:
            self.u = (self.lo + self.hi) / 2
        sticks = self.gamepad.stick_values(axes) * np.array([1.0, -1.0, 1.0, -1.0])  # stick up raises
        for i, v in zip(self.dims, sticks, strict=False):
            self.u[i] += v * self.step * (self.hi[i] - self.lo[i])
        self.u = np.clip(self.u, self.lo, self.hi)
        return self.u.copy()


def next_episode_paths(root: Path, condition: str, n: int, suffix: str = ".parquet") -> list[Path]:
    """`n` new episode paths in `root/condition/`, numbered after the episodes already there."""
    folder = root / condition
    taken = {p.stem for p in folder.glob("ep*")} if folder.exists() else set()
    out, i = [], 0
    while len(out) < n:
        name = f"ep{i:03d}"
        if name not in taken:
            out.append(folder / f"{name}{suffix}")
        i += 1
    return out


def collect(
    entry: str,
    config: Config,
    condition: str | None,
    episodes: int,
    steps: int,
    root: str | Path,
    policy_factory: Callable[[int], Policy],
    seed: int = 0,
    realtime: bool = False,
    reporter: Reporter | None = None,
    reset_options: dict | None = None,
    suffix: str | None = None,
) -> list[tuple[Path, RunReport]]:
    """Record `episodes` episodes of `steps` steps each; `policy_factory(i)` gives episode i's policy.

    `suffix`: the episode format (`.parquet`, `.csv`, `.npz`; default `default_suffix`).
    """
    reporter = reporter or Reporter.quiet()
    root = Path(root)
    label = condition or "default"
    results = []
    paths = next_episode_paths(root, label, episodes, suffix or default_suffix(config))
    with reporter.steps(f"collecting {label}", episodes * steps) as advance:
        for i, path in enumerate(paths):
            env = resolve_robot_env(entry, condition, config)
            robot = GymRobot(env, config)
            robot.reset(seed=seed + i, options=reset_options)
            runner = Runner(
                robot,
                config,
                policy=policy_factory(i),
                log=EpisodeLog(path, config),
                realtime=realtime,
                on_step=lambda k, extra: advance(),
            )
            try:
                report = runner.run(steps)
            finally:
                robot.close()
            results.append((path, report))
            if report.interrupted:
                break
    return results
