"""What long-running work tells a person: progress bars, tables and warnings (rich), or nothing at all.

Library functions take a `Reporter`; the CLI passes one that draws on the terminal, the Python API defaults to a
quiet one. With `--json` the CLI sends all of it to stderr so that stdout holds only the JSON line.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

if TYPE_CHECKING:
    from dpmpb.model import Model


class Reporter:
    """Progress and tables on a rich console, or silence (`Reporter.quiet()`)."""

    def __init__(self, console: Console | None):
        self.console = console
        self.warnings: list[str] = []

    @classmethod
    def quiet(cls) -> Reporter:
        """A reporter that shows nothing (warnings are still collected in `.warnings`)."""
        return cls(None)

    @classmethod
    def terminal(cls, stderr: bool = False) -> Reporter:
        """A reporter drawing on stdout (or stderr)."""
        return cls(Console(file=sys.stderr if stderr else sys.stdout, highlight=False))

    def info(self, text: str) -> None:
        """A line of information."""
        if self.console:
            self.console.print(text)

    def warn(self, text: str) -> None:
        """A warning: shown, and kept in `.warnings`."""
        self.warnings.append(text)
        if self.console:
            self.console.print(f"[yellow]warning:[/yellow] {text}")

    def table(self, table: Table) -> None:
        """Show a rich table."""
        if self.console:
            self.console.print(table)

    @contextlib.contextmanager
    def epochs(self, label: str, total: int) -> Iterator[Callable[[dict[str, float]], None]]:
        """A progress bar over `total` epochs; the yielded function advances it with the epoch's figures."""
        if self.console is None:
            yield lambda row: None
            return
        columns = [
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[figures]}"),
            TimeRemainingColumn(),
        ]
        with Progress(*columns, console=self.console, transient=False) as bar:
            task = bar.add_task(label, total=total, figures="")

            def advance(row: dict[str, float]) -> None:
                figures = "  ".join(f"{k} {v:.4f}" for k, v in row.items() if k != "epoch")
                bar.update(task, advance=1, figures=figures)

            yield advance

    @contextlib.contextmanager
    def steps(self, label: str, total: int | None) -> Iterator[Callable[..., None]]:
        """A progress bar over steps; the yielded function advances it (`advance(n=1, **fields)`)."""
        if self.console is None:
            yield lambda n=1, **fields: None
            return
        columns = [
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[f]}"),
        ]
        with Progress(*columns, console=self.console) as bar:
            task = bar.add_task(label, total=total, f="")

            def advance(n: int = 1, **fields: Any) -> None:
                bar.update(task, advance=n, f="  ".join(f"{k} {v}" for k, v in fields.items()))

            yield advance

    def structure(
        self,
        losses: dict[str, float],
        kept: list[str],
        structure: str,
        l_thre: float,
        persistence: dict[str, float] | None = None,
        ratio: float | None = None,
    ) -> None:
        """The L_n table and the STM/CTM decision, as the paper reports them, with each signal's persistence loss.

        `ratio`: the `train.persistence_ratio` a control signal's L_n must stay under (None: the paper's plain
        threshold rule).
        """
        if self.console is None:
            return
        if losses:
            rule = f"L_n < {l_thre}" + (f"; a control also L_n < {ratio} x persistence" if ratio is not None else "")
            t = Table(title=f"structure selection (kept: {rule})")
            t.add_column("n")
            t.add_column("signal")
            t.add_column("L_n", justify="right")
            if persistence:
                t.add_column("persistence", justify="right")
                t.add_column("L_n / persistence", justify="right")
            t.add_column("output")
            for i, (name, loss) in enumerate(losses.items(), 1):
                row = [str(i), name, f"{loss:.3f}"]
                if persistence:
                    base = persistence[name]
                    row += [f"{base:.3f}", f"{loss / base:.2f}" if base > 0 else "inf"]
                t.add_row(*row, "kept" if name in kept else "removed")
            self.table(t)
        self.info(f"network structure: [bold]{structure}[/bold] (output: {', '.join(kept)})")

    def summary(self, model: Model) -> None:
        """Final figures of a training run."""
        if self.console is None:
            return
        r = model.report
        t = Table(title="training result")
        t.add_column("figure")
        t.add_column("value", justify="right")
        epochs = len(r.get("history", []))
        if r.get("epoch", epochs) != epochs:
            t.add_row("weights of epoch (lowest validation loss)", f"{r['epoch']} of {epochs}")
        t.add_row("final training loss", f"{r['final_loss']:.4f}")
        if "val_loss" in r:
            t.add_row("validation loss", f"{r['val_loss']:.4f}")
            t.add_row("validation loss of 'no change'", f"{r['no_change_loss']:.4f}")
        cons = r["pb_consistency"]
        for k, label in (
            ("loo_accuracy", "PB leave-one-out class accuracy"),
            ("silhouette", "PB silhouette"),
        ):
            t.add_row(label, "n/a" if cons[k] is None else f"{cons[k]:.3f}")
        for name, ae in model.autoencoders.items():
            if "val_mse" in ae.report:
                t.add_row(f"autoencoder {name}: validation reconstruction MSE", f"{ae.report['val_mse']:.5f}")
                t.add_row(f"autoencoder {name}: MSE of the mean frame", f"{ae.report['mean_frame_mse']:.5f}")
        self.table(t)
