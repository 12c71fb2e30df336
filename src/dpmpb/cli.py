"""The `dpmpb` command line.

    dpmpb train CONFIG DATA -o MODEL     train a model (structure selection, PB, per-signal losses)
    dpmpb inspect MODEL                  what a model file holds
    dpmpb simulate MODEL EPISODE         roll the model forward over an episode (CSV + PNG)
    dpmpb plot-pb MODEL -o pb.png        the PB map

Every command that takes `--json` prints one JSON object as its last line of stdout (human output then goes to
stderr). Bad input ends with `error: ...` naming the file, field or argument, and exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from dpmpb.errors import DpmpbError
from dpmpb.progress import Reporter

app = typer.Typer(
    name="dpmpb",
    help="Deep Predictive Model with Parametric Bias: learn, adapt, control, detect.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object as the last line of stdout.")]


def _reporter(as_json: bool, quiet: bool = False) -> Reporter:
    return Reporter.quiet() if quiet else Reporter.terminal(stderr=as_json)


def _emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, default=_jsonable) + "\n")
    sys.stdout.flush()


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"not JSON serialisable: {type(v).__name__}")


def _floats(a: np.ndarray) -> list:
    return np.round(np.asarray(a, np.float64), 6).tolist()


# -- commands ----------------------------------------------------------------------------------------------
@app.command()
def train(
    config: Annotated[Path, typer.Argument(help="YAML config (signals, model, train, ...).")],
    data: Annotated[Path, typer.Argument(help="Dataset folder DATA/<class>/<episode>.{csv,parquet,npz}.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Model file to write (.safetensors).")],
    epochs: Annotated[int | None, typer.Option(help="Override train.epochs.", min=1)] = None,
    seed: Annotated[int | None, typer.Option(help="Override train.seed.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Also write the PB map to this PNG.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Train a DPMPB on recorded episodes: structure selection, W and p_k jointly, PB self-organisation check."""
    from dpmpb.config import load_config
    from dpmpb.data import load_dataset
    from dpmpb.modelfile import save_model
    from dpmpb.trainer import train as run_train

    cfg = load_config(config)
    if epochs is not None:
        cfg.train.epochs = epochs
    if seed is not None:
        cfg.train.seed = seed
    dataset = load_dataset(data, cfg)
    rep = _reporter(as_json)
    model = run_train(dataset, cfg, rep)
    save_model(model, output)
    rep.info(f"model written to {output}")
    if plot is not None:
        _plot_pb(model, plot)
        rep.info(f"PB map written to {plot}")
    if as_json:
        r = model.report
        _emit(
            {
                "structure": model.structure,
                "losses": model.losses,
                "kept": model.outputs,
                "final_loss": r["final_loss"],
                "val_loss": r.get("val_loss"),
                "no_change_loss": r.get("no_change_loss"),
                "classes": model.classes,
                "pb_consistency": r["pb_consistency"],
                "warnings": rep.warnings,
                "model": str(output),
            }
        )


@app.command()
def inspect(
    model_path: Annotated[Path, typer.Argument(metavar="MODEL", help="Model file.")],
    as_json: JsonOpt = False,
) -> None:
    """Show what a model file holds: structure, signals, classes, PB table, losses."""
    from rich.table import Table

    from dpmpb.modelfile import load_model

    model = load_model(model_path)
    cfg = model.config
    if as_json:
        _emit(
            {
                "structure": model.structure,
                "signals": [s.model_dump(mode="json") for s in cfg.signals],
                "outputs": model.outputs,
                "classes": model.classes,
                "pb": _floats(model.pb),
                "episode_classes": model.episode_classes,
                "episodes": model.episodes,
                "current_pb": _floats(model.p),
                "losses": model.losses,
                "report": {k: v for k, v in model.report.items() if k != "history"},
                "anomaly_calibrated": bool(model.anomaly),
            }
        )
        return
    rep = Reporter.terminal()
    rep.info(f"[bold]{model_path}[/bold]: {model.structure}, outputs {', '.join(model.outputs)}")
    t = Table(title="signals")
    for col in ("signal", "kind", "dim", "range", "L_n"):
        t.add_column(col)
    for s in cfg.signals:
        rng = f"[{s.min}, {s.max}]" if s.kind == "control" else ""
        loss = model.losses.get(s.name)
        t.add_row(s.name, s.kind, str(s.dim), rng, "" if loss is None else f"{loss:.3f}")
    rep.table(t)
    t = Table(title=f"parametric bias (P = {model.pb.shape[1]})")
    t.add_column("class")
    t.add_column("episodes", justify="right")
    t.add_column("centroid")
    classes, cents = model.centroids()
    for c, cent in zip(classes, cents, strict=True):
        t.add_row(c, str(model.episode_classes.count(c)), np.array2string(cent, precision=3))
    rep.table(t)
    near, dist = model.recognize(model.p)
    rep.info(f"current PB {np.array2string(model.p, precision=3)}: nearest class {near} (distance {dist:.3f})")
    r = model.report
    if r:
        cons = r.get("pb_consistency", {})

        def num(v):
            return "n/a" if v is None else f"{v:.3f}"

        rep.info(
            f"final loss {num(r.get('final_loss'))}, validation loss {num(r.get('val_loss'))} (no change: "
            f"{num(r.get('no_change_loss'))}), PB leave-one-out accuracy {num(cons.get('loo_accuracy'))}, "
            f"silhouette {num(cons.get('silhouette'))}"
        )


@app.command()
def simulate(
    model_path: Annotated[Path, typer.Argument(metavar="MODEL", help="Model file.")],
    episode: Annotated[Path, typer.Argument(help="Episode file (.csv, .parquet, .npz).")],
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="CSV to write (default: ./<episode>.sim.csv).")
    ] = None,
    png: Annotated[Path | None, typer.Option(help="PNG to write (default: beside the CSV).")] = None,
    pb: Annotated[str | None, typer.Option(help="PB to use: a class name, 'mean' or 'current' (default).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Roll the model forward from the episode's first state with the episode's u (the paper's Simulator)."""
    from dpmpb.data import load_episode
    from dpmpb.modelfile import load_model
    from dpmpb.simulator import simulate as run_sim
    from dpmpb.simulator import write_simulation

    model = load_model(model_path)
    ep = load_episode(episode, model.config, min_rows=model.config.train.n_burn + 2)
    p = None if pb in (None, "current") else model.initial_pb(pb)
    sim = run_sim(model, ep, p)
    output = output or Path(f"{episode.stem}.sim.csv")
    png = png or output.with_suffix(".png")
    write_simulation(model, sim, output, png)
    errors = sim.errors(model)
    if as_json:
        _emit({"csv": str(output), "png": str(png), "steps": len(ep), "rms_error": errors})
    else:
        rep = Reporter.terminal()
        rep.info(f"wrote {output} and {png}")
        rep.info("RMS error of the rollout (normalised): " + ", ".join(f"{k} {v:.3f}" for k, v in errors.items()))


def _plot_pb(model, path: Path, trajectories=(), points=()) -> None:
    from dpmpb.plots import plot_pb

    plot_pb(
        model.pb,
        model.episode_classes,
        path,
        episode_names=model.episodes,
        trajectories=trajectories,
        points=points,
        title=f"PB map ({model.structure}, {len(model.classes)} classes)",
    )


@app.command("plot-pb")
def plot_pb_cmd(
    model_path: Annotated[Path, typer.Argument(metavar="MODEL", help="Model file.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path("pb.png"),
) -> None:
    """The PB map: the trained p_k, one colour per class (PCA to 2-D when pb_dim > 2)."""
    from dpmpb.modelfile import load_model

    model = load_model(model_path)
    _plot_pb(model, output, points=[("current", model.p)])
    Reporter.terminal().info(f"PB map written to {output}")


@app.command()
def synthetic(
    output: Annotated[Path, typer.Argument(help="Dataset folder to write.")],
    config_out: Annotated[Path | None, typer.Option("--config", help="Also write its config YAML here.")] = None,
    policy: Annotated[str, typer.Option(help="'random' inputs (STM data) or 'feedback' (CTM data).")] = "random",
    episodes: Annotated[int, typer.Option(help="Episodes per mass.", min=1)] = 4,
    steps: Annotated[int, typer.Option(help="Steps per episode.", min=2)] = 200,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
) -> None:
    """Write a small synthetic dataset (a point mass on a spring, four masses) to try dpmpb on."""
    from dpmpb import synthetic as syn
    from dpmpb.config import save_config

    if policy not in ("random", "feedback"):
        raise DpmpbError(f"--policy must be 'random' or 'feedback', got {policy!r}")
    syn.make_dataset(output, episodes=episodes, steps=steps, policy=policy, seed=seed)
    if config_out is not None:
        save_config(syn.config(), config_out)
    Reporter.terminal().info(f"wrote {len(syn.MASSES) * episodes} episodes to {output}")


def main() -> None:
    """Entry point: run the app, turning user errors into one clean message and exit status 2."""
    try:
        app()
    except DpmpbError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
