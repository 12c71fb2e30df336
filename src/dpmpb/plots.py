"""PNG figures where a person would rather look than read: the PB map above all (matplotlib, Agg backend)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from dpmpb import pbspace
from dpmpb.fileio import atomic_path


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_pb(
    pb: np.ndarray,
    labels: Sequence[str],
    path: str | Path,
    episode_names: Sequence[str] | None = None,
    trajectories: Sequence[tuple[str, np.ndarray]] = (),
    points: Sequence[tuple[str, np.ndarray]] = (),
    title: str = "parametric bias",
) -> Path:
    """The PB map: one colour per class, episode labels, online trajectories (`-traj`) and extra points.

    `pb` `(K, P)`; with `P > 2` everything is projected on the first two principal components of `pb`.
    """
    origin, axes = pbspace.pca(pb, 2)

    def proj(a: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(a) - origin) @ axes.T

    xy = proj(pb)
    classes = list(dict.fromkeys(labels))
    cmap = plt.get_cmap("tab10" if len(classes) <= 10 else "tab20")
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    lab = np.asarray(labels)
    for i, c in enumerate(classes):
        sel = lab == c
        ax.scatter(xy[sel, 0], xy[sel, 1], color=cmap(i % cmap.N), label=c, s=36, edgecolor="k", linewidth=0.4)
        centre = xy[sel].mean(0)
        ax.annotate(c, centre, fontsize=9, weight="bold", xytext=(4, 4), textcoords="offset points")
    if episode_names is not None and len(episode_names) <= 60:
        for (x0, y0), name in zip(xy, episode_names, strict=True):
            ax.annotate(
                name.split("/")[-1],
                (x0, y0),
                fontsize=6,
                alpha=0.6,
                xytext=(2, -7),
                textcoords="offset points",
            )
    for j, (name, traj) in enumerate(trajectories):
        t = proj(traj)
        ax.plot(t[:, 0], t[:, 1], "--", lw=1.2, color=plt.get_cmap("Dark2")(j % 8), label=f"{name}-traj")
        ax.scatter(t[-1:, 0], t[-1:, 1], marker="x", s=60, color=plt.get_cmap("Dark2")(j % 8))
    for name, p in points:
        q = proj(p)[0]
        ax.scatter([q[0]], [q[1]], marker="*", s=160, color="k", zorder=5)
        ax.annotate(name, q, fontsize=9, xytext=(5, 5), textcoords="offset points")
    kind = "PCA of PB" if pb.shape[1] > 2 else "PB"
    ax.set_xlabel(f"{kind} 1")
    ax.set_ylabel(f"{kind} 2" if pb.shape[1] > 1 else "")
    ax.set_title(title)
    # Outside the axes: inside, with many classes and trajectories, it hides some of the points it names.
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_series(
    t: np.ndarray,
    panels: Sequence[tuple[str, Sequence[tuple[str, np.ndarray]]]],
    path: str | Path,
    title: str = "",
    hlines: Sequence[tuple[int, float, str]] = (),
    vlines: Sequence[float] = (),
    xlabel: str = "step",
) -> Path:
    """Stacked time plots: `panels` = [(y label, [(line label, values (T,) or (T, d)), ...]), ...] over `t`.

    `hlines`: (panel index, y, label) reference lines, e.g. an anomaly threshold; `vlines`: marked times; `xlabel`:
    what `t` counts.
    """
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 1.9 * len(panels) + 0.6), sharex=True, squeeze=False)
    for ax, (ylabel, lines) in zip(axes[:, 0], panels, strict=True):
        for label, values in lines:
            v = np.asarray(values)
            v = v[:, None] if v.ndim == 1 else v
            style = "--" if label.startswith("pred") else "-"
            for d in range(v.shape[1]):
                ax.plot(t[: len(v)], v[:, d], style, lw=1.0, label=f"{label}[{d}]" if v.shape[1] > 1 else label)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if len(lines) * 1 <= 8:
            ax.legend(fontsize=6, loc="upper right", ncol=2)
    for i, y, label in hlines:
        axes[i, 0].axhline(y, color="r", lw=1, ls=":", label=label)
        axes[i, 0].legend(fontsize=6, loc="upper right")
    for x in vlines:
        for ax in axes[:, 0]:
            ax.axvline(x, color="0.4", lw=0.8, ls=":")
    axes[-1, 0].set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_frames(
    rows: Sequence[tuple[str, np.ndarray]],
    path: str | Path,
    title: str = "",
    columns: Sequence[str] | None = None,
) -> Path:
    """A grid of camera frames: one row per `(label, frames (n, H, W, C) uint8)`, `columns` labels above.

    E.g. validation frames above their autoencoder's reconstructions (`ae.png`), or the real frames of an episode above
    the decoded predictions of a simulation.
    """
    n = max((len(f) for _, f in rows), default=0)
    fig, axes = plt.subplots(len(rows), max(n, 1), figsize=(1.25 * max(n, 1) + 1.2, 1.35 * len(rows) + 0.5))
    axes = np.asarray(axes).reshape(len(rows), max(n, 1))
    for r, (label, frames) in enumerate(rows):
        for c in range(axes.shape[1]):
            ax = axes[r, c]
            ax.set_xticks([])
            ax.set_yticks([])
            if c < len(frames):
                frame = np.asarray(frames[c])
                ax.imshow(frame[..., 0] if frame.shape[-1] == 1 else frame, cmap="gray", vmin=0, vmax=255)
            else:
                ax.axis("off")
            if r == 0 and columns is not None and c < len(columns):
                ax.set_title(columns[c], fontsize=7)
        axes[r, 0].set_ylabel(label, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return _save(fig, path)
