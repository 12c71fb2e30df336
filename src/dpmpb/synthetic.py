"""A small synthetic robot whose true condition is known: a 2-D point mass on a stiffening spring, with damping.

`m q'' = tau - k q - k3 q^3 - c q'`, sampled at `DT`; the condition is the mass `m` (the load the robot carries).
Signals: `q` (2) position, `dq` (2) velocity, `tau` (2) force in [-1, 1]. The force comes from one of `POLICIES`:

- `random`: a uniform draw at every step, independent of everything (the data call for an STM);
- `walk`: a bounded random walk (`collect.random_motion`'s, steps of `WALK_STEP` of the range): exploration whose
  next command is the current one plus a little, so it is easy to predict yet says nothing about the plant (an STM);
- `feedback`: a smooth deterministic function of the sensed state, `feedback_policy` (a limit-cycle controller; the
  data call for a CTM);
- `saturated`: a non-smooth one, `saturated_policy` (the same law at a high gain, clipped: a CTM).

Used by the tests, the examples and the quick start::

    dpmpb synthetic data/ --config config.yaml && dpmpb train config.yaml data/ -o model.safetensors

A robot seen only through a camera (`make_image_dataset`, `image_config`, `CameraPlantEnv`): the mass moves in a
viscous fluid, `c q' = tau - k q - k3 q^3`, so that one frame shows its whole state; the condition is the drag `c`
(`DRAGS`). Each row's frame shows the mass as a bright blob at `q` on a dark canvas (`render_frame`); the only state
signal is the image `z`, and the condition must be told from how fast the blob follows the force. (The point mass
above would need its velocity inferred from a few frames, a harder problem than the images' plumbing.)
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import gymnasium
import numpy as np

from dpmpb.collect import random_motion
from dpmpb.config import Config, config_from_dict
from dpmpb.data import write_episode
from dpmpb.errors import ConfigError

DT = 0.1
K, K3, C = 1.0, 0.5, 0.3
MASSES = {"m0.5": 0.5, "m1": 1.0, "m2": 2.0, "m4": 4.0}
"""The trained conditions: class name -> mass."""
UNSEEN = {"m1.4": 1.4}
"""An intermediate mass (between m1 and m2 on a log scale) for generalisation tests."""
SETTLE = 300
"""Unrecorded steps before an episode starts (so that it does not begin with an artificial transient)."""
NOISE = 0.03
"""Std of the measurement noise on q and dq (a real sensor is never exact; anomaly thresholds rest on it)."""


WALK_STEP = 0.1
"""Step of the `walk` policy, as a fraction of the force range (the next force differs by at most 0.2)."""


def feedback_policy(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """A deterministic, smooth state feedback that sustains an oscillation (Van der Pol-like), inside [-0.8, 0.8]."""
    return 0.8 * np.tanh(1.0 * (1.0 - 4.0 * q**2) * dq - 0.3 * q)


def saturated_policy(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """`feedback_policy`'s law at twice the gain, clipped to [-0.8, 0.8] (a third of the time or more): not smooth."""
    return 0.8 * np.clip(2.0 * ((1.0 - 4.0 * q**2) * dq - 0.3 * q), -1.0, 1.0)


POLICIES = ("random", "walk", "feedback", "saturated")
"""How an episode's force is chosen (see the module docstring)."""


Policy = str | tuple[str, str] | Callable[[np.ndarray, np.ndarray], np.ndarray]
"""A name of `POLICIES`, a pair of names (one per force dimension) or a function `u(q, dq) -> tau`."""


def policy_for(policy: Policy, rng: np.random.Generator) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """`u(q, dq) -> tau` of one episode for a `Policy` (random ones draw from `rng`).

    A pair of names drives each force dimension by its own policy (the plant's two dimensions are independent).
    """
    if callable(policy):
        return policy
    if isinstance(policy, tuple | list):
        first, second = (policy_for(name, rng) for name in policy)
        return lambda q, dq: np.array([first(q, dq)[0], second(q, dq)[1]])
    if policy == "random":
        return lambda q, dq: rng.uniform(-1.0, 1.0, 2)
    if policy == "walk":
        walk = random_motion(config(), "walk", WALK_STEP, seed=int(rng.integers(2**31)))
        return lambda q, dq: walk(None, 0)
    if policy == "feedback":
        return feedback_policy
    if policy == "saturated":
        return saturated_policy
    raise ConfigError(f"unknown synthetic policy {policy!r}; policies are {', '.join(POLICIES)}")


def plant_step(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, mass: float) -> tuple[np.ndarray, np.ndarray]:
    """Advance the plant by one period `DT` under the force `tau` (clipped to [-1, 1])."""
    tau = np.clip(tau, -1.0, 1.0)
    substeps = 10
    h = DT / substeps
    for _ in range(substeps):  # semi-implicit Euler: stable for these stiffnesses
        acc = (tau - K * q - K3 * q**3 - C * dq) / mass
        dq = dq + h * acc
        q = q + h * dq
    return q, dq


def rollout(
    mass: float,
    steps: int,
    rng: np.random.Generator,
    policy: Policy = "random",
    noise: float = NOISE,
) -> np.ndarray:
    """One episode `(steps, 6)`: columns q_0, q_1, dq_0, dq_1, tau_0, tau_1; `tau[t]` acts between t and t + 1.

    The sensed q and dq carry Gaussian measurement noise of std `noise` (the controller sees the noisy values).
    The recording starts after `SETTLE` unrecorded steps of the same inputs, in the plant's usual operating range.
    """
    return _episode(mass, steps, rng, policy, noise)[0]


def kicked_rollout(
    mass: float, steps: int, rng: np.random.Generator, every: int = 20, kick: float = 1.0, noise: float = NOISE
) -> tuple[np.ndarray, np.ndarray]:
    """A random-input episode as `rollout`, kicked every `every` steps, and its `disturbed` column `(steps,)`.

    A kick adds +-`kick` to each velocity (a push the model cannot see); the column is 1 on each row a kick moved.
    """
    return _episode(mass, steps, rng, "random", noise, every, kick)


def _episode(
    mass: float,
    steps: int,
    rng: np.random.Generator,
    policy: Policy,
    noise: float,
    kick_every: int | None = None,
    kick: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(rows `(steps, 6)`, disturbed `(steps,)`) of `rollout`, with a kick every `kick_every` steps if given."""
    u = policy_for(policy, rng)
    q = rng.uniform(-0.5, 0.5, 2)
    dq = rng.uniform(-0.5, 0.5, 2)
    for _ in range(SETTLE):
        q, dq = plant_step(q, dq, u(q, dq), mass)
    rows, flags = [], np.zeros(steps)
    for t in range(steps):
        s = np.concatenate([q, dq]) + noise * rng.normal(size=4)
        tau = u(s[:2], s[2:])
        rows.append(np.concatenate([s, tau]))
        q, dq = plant_step(q, dq, tau, mass)
        if kick_every and t % kick_every == kick_every // 2 and t + 1 < steps:
            dq = dq + kick * rng.choice((-1.0, 1.0), 2)
            flags[t + 1] = 1
    return np.asarray(rows), flags


def make_dataset(
    root: str | Path,
    masses: dict[str, float] | None = None,
    episodes: int = 4,
    steps: int = 200,
    policy: Policy = "random",
    seed: int = 0,
    suffix: str = ".csv",
    noise: float = NOISE,
) -> Path:
    """Write `root/<class>/ep<i>.csv` for every mass; returns `root`."""
    root = Path(root)
    cfg = config()
    rng = np.random.default_rng(seed)
    for name, mass in (masses or MASSES).items():
        for i in range(episodes):
            write_episode(root / name / f"ep{i:02d}{suffix}", rollout(mass, steps, rng, policy, noise), cfg)
    return root


VIEW = 1.0
"""Half-width of the camera's view in q units: q in [-VIEW, VIEW] spans the canvas."""


def render_frame(q: np.ndarray, size: int = 64) -> np.ndarray:
    """The camera's view of the mass at `q` `(2,)`: a bright Gaussian blob on a dark canvas, `(size, size, 3)` uint8.

    `q[0]` moves the blob right, `q[1]` up; the blob's std is `size / 12` pixels.
    """
    centre = (np.asarray(q, np.float64)[:2] / VIEW * 0.5 + 0.5) * (size - 1)
    grid = np.arange(size)
    sigma = size / 12
    blob = np.exp(-0.5 * ((grid[None, :] - centre[0]) ** 2 + (grid[::-1, None] - centre[1]) ** 2) / sigma**2)
    colour = np.array([250.0, 190.0, 60.0])
    frame = 25.0 + blob[..., None] * (colour - 25.0)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


DRAGS = {"c0.5": 0.5, "c1": 1.0, "c2": 2.0}
"""The camera plant's conditions: class name -> drag `c` (the time constant of following a force, with `k = 1`)."""
HOLD = 0.2
"""Random motion of the camera plant: a new uniform force draw with this probability per step (held otherwise)."""


def drag_step(q: np.ndarray, tau: np.ndarray, drag: float) -> np.ndarray:
    """Advance the camera plant `c q' = tau - k q - k3 q^3` by one period `DT` under the force `tau` (clipped)."""
    tau = np.clip(tau, -1.0, 1.0)
    h = DT / 10
    for _ in range(10):
        q = q + h * (tau - K * q - K3 * q**3) / drag
    return q


def image_rollout(
    drag: float, steps: int, rng: np.random.Generator, size: int = 64
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode of the camera plant under held random forces: (q `(T, 2)`, tau `(T, 2)`, frames `(T, H, W, 3)`)."""
    q, tau = rng.uniform(-0.5, 0.5, 2), rng.uniform(-1.0, 1.0, 2)
    qs, taus = [], []
    for _ in range(steps):
        if rng.random() < HOLD:
            tau = rng.uniform(-1.0, 1.0, 2)
        qs.append(q)
        taus.append(tau)
        q = drag_step(q, tau, drag)
    qs = np.asarray(qs)
    return qs, np.asarray(taus), np.stack([render_frame(r, size) for r in qs])


def make_image_dataset(
    root: str | Path,
    drags: dict[str, float] | None = None,
    episodes: int = 4,
    steps: int = 150,
    size: int = 64,
    latent: int = 4,
    seed: int = 0,
    suffix: str = ".npz",
) -> Path:
    """Write the camera plant's episodes `root/<class>/ep<i>.npz` (or `.csv` / `.parquet` with PNG folders)."""
    root = Path(root)
    cfg = image_config(size=size, latent=latent)
    rng = np.random.default_rng(seed)
    for name, drag in (drags or DRAGS).items():
        for i in range(episodes):
            _, tau, frames = image_rollout(drag, steps, rng, size)
            x = np.concatenate([np.full((steps, latent), np.nan), tau], axis=1)
            write_episode(root / name / f"ep{i:02d}{suffix}", x, cfg, frames={"z": frames})
    return root


class PointMassEnv(gymnasium.Env):
    """The synthetic robot as a Gymnasium environment: observation (q, dq) with sensor noise, action tau."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, condition: str = "m1", noise: float = NOISE):
        masses = {**MASSES, **UNSEEN}
        if condition not in masses:
            try:
                masses[condition] = float(condition.removeprefix("m"))
            except ValueError:
                raise ConfigError(
                    f"unknown condition {condition!r}; conditions are {', '.join(masses)} (or m<mass>)"
                ) from None
        self.condition, self.mass, self.noise, self.dt = condition, masses[condition], noise, DT
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.time = 0.0

    def _obs(self) -> np.ndarray:
        return np.concatenate([self.q, self.dq]) + self.noise * self.np_random.normal(size=4)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start at a settled random state (`options={"q": [..], "dq": [..]}` sets it instead)."""
        super().reset(seed=seed)
        options = options or {}
        self.q = self.np_random.uniform(-0.5, 0.5, 2)
        self.dq = self.np_random.uniform(-0.5, 0.5, 2)
        if "q" in options or "dq" in options:
            self.q = np.asarray(options.get("q", self.q), float)
            self.dq = np.asarray(options.get("dq", self.dq), float)
        else:
            for _ in range(SETTLE):
                self.q, self.dq = plant_step(self.q, self.dq, self.np_random.uniform(-1, 1, 2), self.mass)
        self.time = 0.0
        return self._obs(), {"condition": self.condition, "time": 0.0}

    def step(self, action):
        """Apply the force for one period."""
        self.q, self.dq = plant_step(self.q, self.dq, np.asarray(action, float), self.mass)
        self.time += DT
        return self._obs(), 0.0, False, False, {"condition": self.condition, "time": self.time}


def make(condition: str = "m1", **kwargs) -> PointMassEnv:
    """A new `PointMassEnv` in `condition` (a class name of `MASSES`, `UNSEEN`, or `m<mass>`)."""
    return PointMassEnv(condition, **kwargs)


class CameraPlantEnv(gymnasium.Env):
    """The camera plant as a Gymnasium environment, seen only through its camera; action tau `(2,)`.

    `frames="observation"` (default): a dict observation `{"state": (0,) float32, "camera": (H, W, 3) uint8}`, the
    convention of dpmpb's image robots; `frames="render"`: an empty `(0,)` observation, the frame only from
    `render()` (make it with `render_mode="rgb_array"`), as a plain Gymnasium env gives it.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"]}

    def __init__(self, condition: str = "c1", size: int = 64, frames: str = "observation", render_mode=None):
        if condition not in DRAGS:
            raise ConfigError(f"unknown condition {condition!r}; conditions are {', '.join(DRAGS)}")
        if frames not in ("observation", "render"):
            raise ValueError(f"frames must be 'observation' or 'render', got {frames!r}")
        self.condition, self.drag, self.size, self.frames = condition, DRAGS[condition], size, frames
        self.render_mode, self.dt = render_mode, DT
        state = gymnasium.spaces.Box(-np.inf, np.inf, (0,), np.float32)
        camera = gymnasium.spaces.Box(0, 255, (size, size, 3), np.uint8)
        self.observation_space = (
            gymnasium.spaces.Dict({"state": state, "camera": camera}) if frames == "observation" else state
        )
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.q = np.zeros(2)

    def _obs(self):
        if self.frames == "render":
            return np.zeros(0, np.float32)
        return {"state": np.zeros(0, np.float32), "camera": render_frame(self.q, self.size)}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start at a random position (`options={"q": [..]}` sets it)."""
        super().reset(seed=seed)
        self.q = np.asarray((options or {}).get("q", self.np_random.uniform(-0.5, 0.5, 2)), float)
        return self._obs(), {"condition": self.condition, "q": self.q.copy()}

    def step(self, action):
        """Apply the force for one period."""
        self.q = drag_step(self.q, np.asarray(action, float), self.drag)
        return self._obs(), 0.0, False, False, {"condition": self.condition, "q": self.q.copy()}

    def render(self):
        """The camera's frame in `rgb_array` mode; None otherwise."""
        return render_frame(self.q, self.size) if self.render_mode == "rgb_array" else None


def make_camera(condition: str = "c1", **kwargs) -> CameraPlantEnv:
    """A new `CameraPlantEnv` in `condition` (a class name of `DRAGS`)."""
    return CameraPlantEnv(condition, **kwargs)


CONFIG = {
    "signals": [
        {"name": "q", "kind": "state", "dim": 2},
        {"name": "dq", "kind": "state", "dim": 2},
        {"name": "tau", "kind": "control", "dim": 2, "min": -1.0, "max": 1.0},
    ],
    "model": {"pb_dim": 2, "units": [32, 32, 32, 32, 32, 32, 32, 32], "mean_variance": False},
    "train": {"n_step": 10, "n_burn": 5, "batch": 64, "epochs": 60, "lr": 0.003, "l_thre": 0.3, "seed": 0},
    "env": {"observation": {"q": [0, 1], "dq": [2, 3]}, "action": {"tau": [0, 1]}, "entry": "dpmpb.synthetic:make"},
    "control": {
        "horizon": 8,
        "objective": [
            {"term": "target", "signal": "q", "weight": 1.0, "ref": [0.5, -0.2]},
            {"term": "smooth", "signal": "tau", "weight": 0.1},
        ],
    },
}


def config(**sections: dict) -> Config:
    """The synthetic robot's config; keyword arguments update whole sections' fields (e.g. `train={"epochs": 5}`)."""
    return _config(CONFIG, sections)


IMAGE_CONFIG = {
    "signals": [
        {"name": "z", "kind": "image", "size": [64, 64], "latent": 4},
        {"name": "tau", "kind": "control", "dim": 2, "min": -1.0, "max": 1.0},
    ],
    "model": {"pb_dim": 2, "units": [32, 32, 32, 32, 32, 32, 32, 32], "mean_variance": False},
    "train": {"n_step": 10, "n_burn": 5, "batch": 64, "epochs": 60, "lr": 0.003, "l_thre": 0.3, "pb_l2": 0.01},
    "autoencoder": {"epochs": 10},
    "env": {"observation": {}, "action": {"tau": [0, 1]}, "entry": "dpmpb.synthetic:make_camera"},
}


def image_config(size: int = 64, latent: int = 4, **sections: dict) -> Config:
    """The synthetic robot seen only through its camera: image signal `z` (`size` x `size`, `latent`) and `tau`."""
    raw = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in IMAGE_CONFIG.items()}
    raw["signals"] = [dict(raw["signals"][0], size=[size, size], latent=latent), raw["signals"][1]]
    return _config(raw, sections)


def _config(base: dict, sections: dict) -> Config:
    raw = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in base.items()}
    for name, values in sections.items():
        raw[name] = {**raw.get(name, {}), **values}
    return config_from_dict(raw, "dpmpb.synthetic")
