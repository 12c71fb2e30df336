"""The paper's Simulator: roll the model forward from an episode's first state with the episode's `u`.

The first `n_burn` steps are observed (the training convention), then predictions are fed back. The result is written
beside the data: a CSV with every data column, `pred_<column>` for each predicted one and a `rollout` flag, and a PNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dpmpb.data import Episode, episode_columns, write_table
from dpmpb.model import Model
from dpmpb.plots import plot_series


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
