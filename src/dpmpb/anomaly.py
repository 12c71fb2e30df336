"""The Anomaly Detector: Mahalanobis distance of the one-step prediction error.

On normal data the one-step errors `e_t = s_pred_t - s_t` (normalised units, the state signals the model predicts,
the LSTM state running over the stream) give a mean `mu` and a covariance `Sigma` (plus a ridge). Then
`d_t = sqrt((e_t - mu)' Sigma^-1 (e_t - mu))`, for all state signals together and for each one on its own, and a step
is anomalous when `d_t` exceeds the threshold: mean + `sigma` std of `d` on the calibration data (or a given value).

How large a normal error is depends on the condition (a light mass moves faster than a heavy one; a grasped tool
adds contact noise), so besides the pooled calibration of the paper there is one per class (`anomaly.per_class`):
a stream is scored with the calibration of the class its PB is nearest to, or the pooled one for a class without
calibration episodes.

Training calibrates it (`trainer.calibrate_anomaly`) on episodes the weights were not fitted to (the validation
split), each with a `p` fitted to it: errors on training windows underestimate what the robot will see.
The first `n_burn` steps of a stream warm the LSTM state and are not scored.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dpmpb.config import AnomalyConfig
from dpmpb.data import Episode
from dpmpb.errors import DpmpbError, ModelFileError
from dpmpb.model import Model

ALL = "_all"
"""Group name of the joint score over all predicted state signals (signal names start with a letter)."""
POOLED = "_pooled"
"""Calibration over all classes together (class names start with a letter or digit)."""


def state_outputs(model: Model) -> dict[str, slice]:
    """Predicted state signal -> its slice of the output."""
    states = {s.name for s in model.config.states}
    return {k: v for k, v in model.output_slices().items() if k in states}


def one_step_errors(model: Model, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
    """`e_t = s_pred_t - s_t` for rows `1 .. T-1` of `x`, on the predicted state dimensions, normalised `(T-1, E)`."""
    pred = model.one_step(x, p)
    idx = model.output_index()
    err = (pred - x[1:, idx]) / model.normalizer.std[idx]
    cols = np.concatenate([np.arange(sl.start, sl.stop) for sl in state_outputs(model).values()])
    return err[:, cols]


def _normal_errors(model: Model, episode: Episode, p: np.ndarray, warm: int) -> np.ndarray:
    """One-step errors of `episode`, less its first `warm` rows and each disturbed row with the `warm` after it.

    A disturbance is not normal, and the LSTM state needs as long to settle after one as at the start.
    """
    err = one_step_errors(model, episode.x, p)  # err[i] predicts row i + 1
    keep = np.arange(len(err)) >= warm
    if episode.disturbed is not None:
        recent = np.convolve(episode.disturbed.astype(float), np.ones(warm + 1))[: len(episode.x)] > 0
        keep &= ~recent[1:]
    return err[keep]


@dataclass(frozen=True)
class Group:
    """Calibration of one score: the columns of `e` it covers, `mu`, `Sigma^-1` and the threshold."""

    columns: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    inv: np.ndarray
    threshold: float
    d_mean: float
    d_std: float

    @classmethod
    def fit(cls, errors: np.ndarray, columns: np.ndarray, cfg: AnomalyConfig) -> Group:
        """`mu`, `Sigma` (with the ridge) and the threshold from normal errors `(N, E)`."""
        e = errors[:, columns]
        mu = e.mean(0)
        sigma = np.atleast_2d(np.cov(e, rowvar=False)) + cfg.ridge * np.eye(len(columns))
        inv = np.linalg.inv(sigma)
        d = cls(columns, mu, sigma, inv, 0.0, 0.0, 0.0).distance(errors)
        threshold = cfg.threshold if cfg.threshold is not None else float(d.mean() + cfg.sigma * d.std())
        return cls(columns, mu, sigma, inv, threshold, float(d.mean()), float(d.std()))

    def distance(self, e: np.ndarray) -> np.ndarray:
        """`d` for errors `(T, E)` (or `(E,)`)."""
        v = np.atleast_2d(e)[:, self.columns] - self.mu
        return np.sqrt(np.maximum(np.einsum("ti,ij,tj->t", v, self.inv, v), 0.0))


@dataclass(frozen=True)
class Detection:
    """Scores of one stream: `d` per scored step for all signals and per signal, and the anomalous steps."""

    steps: np.ndarray
    """Row index of each scored step (the row whose prediction error was scored)."""
    distances: np.ndarray
    per_signal: dict[str, np.ndarray]
    threshold: float
    thresholds: dict[str, float]
    calibration: str
    """Which calibration scored it: a class name or `_pooled`."""

    @property
    def anomalies(self) -> list[int]:
        """Rows where `d` exceeds the threshold."""
        return [int(s) for s in self.steps[self.distances > self.threshold]]

    @property
    def first_anomaly(self) -> int | None:
        """The first anomalous row, or None."""
        a = self.anomalies
        return a[0] if a else None

    def signal_anomalies(self, name: str) -> list[int]:
        """Rows where signal `name`'s own score exceeds its threshold."""
        return [int(s) for s in self.steps[self.per_signal[name] > self.thresholds[name]]]

    def rate(self) -> float:
        """Fraction of scored steps flagged."""
        return float(np.mean(self.distances > self.threshold)) if len(self.distances) else 0.0


Calibration = dict[str, Group]
"""Score group (`_all` or a signal name) -> its calibration."""


class AnomalyDetector:
    """Mahalanobis-distance anomaly scores, calibrated on normal data and stored in the model file."""

    def __init__(self, model: Model, calibrations: dict[str, Calibration]):
        self.model = model
        self.calibrations = calibrations
        """`_pooled` and, with `anomaly.per_class`, each calibrated class -> its groups."""
        self.warmup = model.config.train.n_burn

    # -- calibration -----------------------------------------------------------------------------------------
    @classmethod
    def calibrate(
        cls,
        model: Model,
        episodes: Sequence[Episode],
        pbs: Sequence[np.ndarray],
        config: AnomalyConfig | None = None,
    ) -> AnomalyDetector:
        """Calibrate on normal `episodes`, each predicted with its own PB from `pbs` (per class by `Episode.cls`)."""
        cfg = config or model.config.anomaly
        if not episodes:
            raise DpmpbError("anomaly calibration needs at least one normal episode")
        warm = model.config.train.n_burn
        errors = [_normal_errors(model, e, p, warm) for e, p in zip(episodes, pbs, strict=True)]
        groups: dict[str, np.ndarray] = {ALL: np.arange(errors[0].shape[1])}
        if cfg.per_signal:
            offset = 0
            for name, sl in state_outputs(model).items():
                groups[name] = np.arange(offset, offset + sl.stop - sl.start)
                offset += sl.stop - sl.start
        sets = {POOLED: np.concatenate(errors)}
        if cfg.per_class:
            for c in dict.fromkeys(e.cls for e in episodes):
                sets[c] = np.concatenate([err for err, e in zip(errors, episodes, strict=True) if e.cls == c])
        dims = errors[0].shape[1]
        calibrations = {}
        for name, err in sets.items():
            if len(err) < max(2 * dims, 20):
                if name == POOLED:
                    raise DpmpbError(
                        f"anomaly calibration needs more normal steps: {len(err)} scored steps for {dims} error "
                        "dimensions; give longer or more episodes"
                    )
                continue  # too few steps of this class for its own calibration: it uses the pooled one
            calibrations[name] = {g: Group.fit(err, cols, cfg) for g, cols in groups.items()}
        return cls(model, calibrations)

    # -- storage in the model file ---------------------------------------------------------------------------
    def store(self) -> None:
        """Put the calibration into `model.anomaly` (saved with the model file as `anomaly/<set>/<group>/...`)."""
        out = {}
        for name, groups in self.calibrations.items():
            for g, c in groups.items():
                out[f"{name}/{g}/columns"] = c.columns
                out[f"{name}/{g}/mu"] = c.mu
                out[f"{name}/{g}/sigma"] = c.sigma
                out[f"{name}/{g}/stats"] = np.array([c.threshold, c.d_mean, c.d_std])
        self.model.anomaly = {k: np.asarray(v, np.float32) for k, v in out.items()}

    @classmethod
    def from_model(cls, model: Model) -> AnomalyDetector:
        """The detector stored in `model` (a `DpmpbError` if it was never calibrated)."""
        a = model.anomaly
        if f"{POOLED}/{ALL}/mu" not in a:
            raise DpmpbError("the model has no anomaly calibration; run `dpmpb calibrate MODEL NORMAL_EPISODES...`")
        n_err = sum(sl.stop - sl.start for sl in state_outputs(model).values())
        calibrations: dict[str, Calibration] = {}
        for key in a:
            parts = key.split("/")
            if len(parts) != 3 or parts[2] != "mu":
                continue
            name, g, _ = parts
            try:
                cols = a[f"{name}/{g}/columns"].astype(int)
                sigma = a[f"{name}/{g}/sigma"].astype(np.float64)
                threshold, d_mean, d_std = (float(v) for v in a[f"{name}/{g}/stats"])
                ok = a[key].shape == (len(cols),) and sigma.shape == (len(cols),) * 2 and cols.max() < n_err
            except (KeyError, ValueError):
                ok = False
            if not ok:
                raise ModelFileError(
                    f"the model's anomaly calibration {name}/{g} is incomplete or inconsistent; recalibrate with "
                    "`dpmpb calibrate`"
                )
            group = Group(cols, a[key].astype(np.float64), sigma, np.linalg.inv(sigma), threshold, d_mean, d_std)
            calibrations.setdefault(name, {})[g] = group
        order = [ALL] + [s.name for s in model.config.states]  # signal order of the config, not the file's
        calibrations = {n: {g: c[g] for g in order if g in c} for n, c in calibrations.items()}
        return cls(model, calibrations)

    # -- scoring ---------------------------------------------------------------------------------------------
    def calibration_for(self, p: np.ndarray | None = None) -> tuple[str, Calibration]:
        """(name, groups) of the calibration that scores a stream predicted with `p` (default: the current PB)."""
        cls, _ = self.model.recognize(self.model.p if p is None else p)
        name = cls if cls in self.calibrations else POOLED
        return name, self.calibrations[name]

    @property
    def threshold(self) -> float:
        """Threshold of the pooled joint score."""
        return self.calibrations[POOLED][ALL].threshold

    def score(self, e: np.ndarray, p: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Group -> `d` for errors `(T, E)` of a stream predicted with `p`."""
        return {name: g.distance(e) for name, g in self.calibration_for(p)[1].items()}

    def detect(self, x: np.ndarray, p: np.ndarray | None = None) -> Detection:
        """Score a whole episode `x` `(T, S + U)` with PB `p` (default: the model's current PB)."""
        e = one_step_errors(self.model, x, p)[self.warmup :]
        name, groups = self.calibration_for(p)
        scores = {g: c.distance(e) for g, c in groups.items()}
        return Detection(
            steps=np.arange(self.warmup + 1, len(x)),
            distances=scores[ALL],
            per_signal={k: v for k, v in scores.items() if k != ALL},
            threshold=groups[ALL].threshold,
            thresholds={k: g.threshold for k, g in groups.items() if k != ALL},
            calibration=name,
        )
