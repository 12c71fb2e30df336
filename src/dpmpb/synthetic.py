"""A small synthetic robot whose true condition is known: a 2-D point mass on a stiffening spring, with damping.

`m q'' = tau - k q - k3 q^3 - c q'`, sampled at `DT`; the condition is the mass `m` (the load the robot carries).
Signals: `q` (2) position, `dq` (2) velocity, `tau` (2) force in [-1, 1]. With `policy="random"` the force is drawn
uniformly at every step (so the data call for an STM); with `policy="feedback"` it is a deterministic function of the
state (a limit-cycle controller, so the data call for a CTM). Used by the tests, the examples and the quick start::

    dpmpb synthetic data/ --config config.yaml && dpmpb train config.yaml data/ -o model.safetensors
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dpmpb.config import Config, config_from_dict
from dpmpb.data import write_episode

DT = 0.1
K, K3, C = 1.0, 0.5, 0.3
MASSES = {"m0.5": 0.5, "m1": 1.0, "m2": 2.0, "m4": 4.0}
"""The trained conditions: class name -> mass."""
UNSEEN = {"m1.4": 1.4}
"""An intermediate mass (between m1 and m2 on a log scale) for generalisation tests."""


def feedback_policy(q: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """A deterministic state feedback that sustains an oscillation (Van der Pol-like), clipped to [-1, 1]."""
    return np.clip(1.5 * (1.0 - q**2) * dq - 0.2 * q, -1.0, 1.0)


def rollout(mass: float, steps: int, rng: np.random.Generator, policy: str = "random") -> np.ndarray:
    """One episode `(steps, 6)`: columns q_0, q_1, dq_0, dq_1, tau_0, tau_1; `tau[t]` acts between t and t + 1."""
    q = rng.uniform(-0.5, 0.5, 2)
    dq = rng.uniform(-0.5, 0.5, 2)
    rows = []
    substeps = 10
    h = DT / substeps
    for _ in range(steps):
        tau = rng.uniform(-1.0, 1.0, 2) if policy == "random" else feedback_policy(q, dq)
        rows.append(np.concatenate([q, dq, tau]))
        for _ in range(substeps):  # semi-implicit Euler: stable for these stiffnesses
            acc = (tau - K * q - K3 * q**3 - C * dq) / mass
            dq = dq + h * acc
            q = q + h * dq
    return np.asarray(rows)


def make_dataset(
    root: str | Path,
    masses: dict[str, float] | None = None,
    episodes: int = 4,
    steps: int = 200,
    policy: str = "random",
    seed: int = 0,
    suffix: str = ".csv",
) -> Path:
    """Write `root/<class>/ep<i>.csv` for every mass; returns `root`."""
    root = Path(root)
    cfg = config()
    rng = np.random.default_rng(seed)
    for name, mass in (masses or MASSES).items():
        for i in range(episodes):
            write_episode(root / name / f"ep{i:02d}{suffix}", rollout(mass, steps, rng, policy), cfg)
    return root


CONFIG = {
    "signals": [
        {"name": "q", "kind": "state", "dim": 2},
        {"name": "dq", "kind": "state", "dim": 2},
        {"name": "tau", "kind": "control", "dim": 2, "min": -1.0, "max": 1.0},
    ],
    "model": {"pb_dim": 2, "units": [32, 32, 32, 32, 32, 32, 32, 32], "mean_variance": False},
    "train": {"n_step": 10, "n_burn": 5, "batch": 64, "epochs": 60, "lr": 0.003, "l_thre": 0.3, "seed": 0},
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
    raw = {k: (dict(v) if isinstance(v, dict) else list(v)) for k, v in CONFIG.items()}
    for name, values in sections.items():
        raw[name] = {**raw.get(name, {}), **values}
    return config_from_dict(raw, "dpmpb.synthetic")
