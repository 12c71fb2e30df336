"""The paper's Simulator: roll the model forward from an episode's first state with the episode's `u`.

The first `n_burn` steps are observed (the training convention), then predictions are fed back. The result is written
beside the data: a CSV with every data column, `pred_<column>` for each predicted one and a `rollout` flag, and a PNG.
A model with image signals also writes a strip of frames (`<png>.frames.png`): the episode's frames, their
autoencoder reconstructions and the decoded predicted latents, at steps of the rollout, so that a person can see
what the model expected the camera to show.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpmpb.data import Episode, episode_columns, write_table
from dpmpb.model import Model
from dpmpb.plots import plot_frames, plot_series

STRIP = 10
"""Steps shown in the frame strip."""


@dataclass(frozen=True)
class Simulation:
    """Predicted rows `1 .. T-1` of an episode's output columns, in data units."""

    episode: Episode
    pred: np.ndarray
    n_burn: int

    def errors(self, model: Model) -> dict[str, float]:
        """RMS error per output signal over the rolled-out steps (normalised units)."""
        idx = model.output_index()
        true = model.normalizer.encode(self.episode.x)[1:, idx]
        pred = (self.pred - model.normalizer.mean[idx]) / model.normalizer.std[idx]
        sq = (pred - true)[self.n_burn :] ** 2
        return {name: float(np.sqrt(sq[:, sl].mean())) for name, sl in model.output_slices().items()}


def simulate(model: Model, episode: Episode, p: np.ndarray | None = None) -> Simulation:
    """Roll `model` over `episode` with PB `p` (default: the model's current PB)."""
    n_burn = min(model.config.train.n_burn, len(episode) - 1)
    return Simulation(episode, model.simulate(episode.x, p, n_burn), n_burn)


def write_simulation(model: Model, sim: Simulation, csv_path: Path, png_path: Path | None) -> None:
    """The CSV (data and predictions side by side) and, if asked, the PNG."""
    names = episode_columns(model.config)
    x = sim.episode.x
    columns: dict[str, np.ndarray] = {"step": np.arange(len(x))}
    columns.update({n: x[:, i] for i, n in enumerate(names)})
    idx = model.output_index()
    padded = np.vstack([np.full((1, len(idx)), np.nan), sim.pred])
    for j, i in enumerate(idx):
        columns[f"pred_{names[i]}"] = padded[:, j]
    columns["rollout"] = (np.arange(len(x)) > sim.n_burn).astype(np.int8)
    write_table(csv_path, columns)
    if png_path is not None:
        sl = model.config.slices()
        panels = []
        for name, out_sl in model.output_slices().items():
            panels.append((name, [("data", x[:, sl[name]]), ("pred", padded[:, out_sl])]))
        plot_series(
            np.arange(len(x)),
            panels,
            png_path,
            title=f"simulation of {sim.episode.name} (rollout after step {sim.n_burn})",
            vlines=[sim.n_burn],
        )


def frames_path(png_path: Path) -> Path:
    """The frame strip beside a simulation PNG: `ep00.sim.png` -> `ep00.sim.frames.png`."""
    return png_path.with_suffix(".frames.png")


def write_frames(model: Model, sim: Simulation, path: Path, count: int = STRIP) -> Path | None:
    """Real frames, their reconstructions and the decoded predictions at `count` steps of the rollout (PNG).

    None when the model has no image signal. A signal that structure selection dropped has no predicted frames.
    """
    if not model.config.images:
        return None
    x = sim.episode.x
    steps = np.unique(np.linspace(sim.n_burn + 1, len(x) - 1, min(count, len(x) - 1 - sim.n_burn)).round().astype(int))
    out_sl = model.output_slices()
    rows = []
    for sig in model.config.images:
        ae = model.autoencoders[sig.name]
        real = sim.episode.frames[sig.name].take(steps)
        rows += [(f"{sig.name}: data", real), (f"{sig.name}: autoencoder", ae.decode(ae.encode(real)))]
        if sig.name in out_sl:
            rows.append((f"{sig.name}: predicted", ae.decode(sim.pred[steps - 1][:, out_sl[sig.name]])))
    return plot_frames(
        rows,
        path,
        title=f"{sim.episode.name}: frames, reconstructions, predictions (rollout after step {sim.n_burn})",
        columns=[f"step {t}" for t in steps],
    )
