"""Geometry of the parametric-bias space: class centroids, recognition, self-organisation measures, PCA.

PB should code the condition, not the episode. Two measures tell whether it does:

- leave-one-episode-out nearest-centroid accuracy: each `p_k` is classified by the nearest class centroid computed
  without it (episodes whose class has no other episode are not counted);
- the silhouette `mean_k (b_k - a_k) / max(a_k, b_k)`, with `a_k` the mean distance of `p_k` to its own class and `b_k`
  to the nearest other class (1: tight separate clusters, 0: overlapping, < 0: mixed up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LOW_ACCURACY = 0.9
LOW_SILHOUETTE = 0.25


def centroids(pb: np.ndarray, labels: list[str]) -> tuple[list[str], np.ndarray]:
    """(class names in order of first appearance, centroids `(C, P)`)."""
    classes = list(dict.fromkeys(labels))
    lab = np.asarray(labels)
    return classes, np.stack([pb[lab == c].mean(0) for c in classes])


def nearest(p: np.ndarray, classes: list[str], cents: np.ndarray) -> tuple[str, float]:
    """The class whose centroid is nearest to `p`, and the distance."""
    d = np.linalg.norm(cents - p, axis=-1)
    i = int(np.argmin(d))
    return classes[i], float(d[i])


def loo_accuracy(pb: np.ndarray, labels: list[str]) -> float | None:
    """Leave-one-episode-out nearest-centroid accuracy (None when no class has two episodes)."""
    lab = np.asarray(labels)
    hits, counted = 0, 0
    for k in range(len(lab)):
        rest = np.arange(len(lab)) != k
        if not np.any(lab[rest] == lab[k]):
            continue
        classes, cents = centroids(pb[rest], list(lab[rest]))
        hits += nearest(pb[k], classes, cents)[0] == lab[k]
        counted += 1
    return hits / counted if counted else None


def silhouette(pb: np.ndarray, labels: list[str]) -> float | None:
    """Mean silhouette of the `p_k` grouped by class (None with fewer than two classes)."""
    lab = np.asarray(labels)
    classes = list(dict.fromkeys(labels))
    if len(classes) < 2:
        return None
    dist = np.linalg.norm(pb[:, None] - pb[None], axis=-1)
    scores = []
    for k in range(len(lab)):
        own = (lab == lab[k]) & (np.arange(len(lab)) != k)
        if not own.any():
            scores.append(0.0)
            continue
        a = dist[k, own].mean()
        b = min(dist[k, lab == c].mean() for c in classes if c != lab[k])
        scores.append(0.0 if max(a, b) == 0 else (b - a) / max(a, b))
    return float(np.mean(scores))


@dataclass(frozen=True)
class Consistency:
    """How well the trained `p_k` group by class."""

    loo_accuracy: float | None
    silhouette: float | None

    @property
    def low(self) -> bool:
        """True when PB looks like an episode identifier rather than a condition code."""
        acc_low = self.loo_accuracy is not None and self.loo_accuracy < LOW_ACCURACY
        sil_low = self.silhouette is not None and self.silhouette < LOW_SILHOUETTE
        return acc_low or sil_low

    def as_dict(self) -> dict[str, float | None]:
        """JSON form."""
        return {"loo_accuracy": self.loo_accuracy, "silhouette": self.silhouette}


def consistency(pb: np.ndarray, labels: list[str]) -> Consistency:
    """Both measures for a PB table `(K, P)` and its episode classes."""
    return Consistency(loo_accuracy(pb, labels), silhouette(pb, labels))


def between(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Position of `p` projected on the line from `a` (0) to `b` (1)."""
    d = b - a
    return float((p - a) @ d / (d @ d))


def pca(points: np.ndarray, dims: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(origin `(P,)`, axes `(dims, P)`): PCA when `P > dims`; else PB's own axes (zero-padded) from the origin."""
    if points.shape[1] <= dims:
        return np.zeros(points.shape[1]), np.eye(dims, points.shape[1])
    mean = points.mean(0)
    _, _, vt = np.linalg.svd(points - mean, full_matrices=False)
    return mean, vt[:dims]
