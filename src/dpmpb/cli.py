"""The `dpmpb` command line.

    dpmpb train CONFIG DATA -o MODEL     train a model (structure selection, PB, per-signal losses)
    dpmpb inspect MODEL                  what a model file holds
    dpmpb simulate MODEL EPISODE         roll the model forward over an episode (CSV + PNG)
    dpmpb plot-pb MODEL -o pb.png        the PB map (with --traj: online PB trajectories)
    dpmpb adapt MODEL EPISODE            stream an episode through the Online PB Updater
    dpmpb recognize MODEL EPISODE        which trained condition an episode is in
    dpmpb fit-pb MODEL EPISODE...        the PB of a new condition (W frozen), optionally added as a class
    dpmpb detect MODEL EPISODE           anomaly scores of an episode
    dpmpb calibrate MODEL EPISODE...     recalibrate the anomaly detector on normal episodes
    dpmpb collect --env ROBOT -o DATA    record episodes by random motion or teaching
    dpmpb control MODEL --env ROBOT      closed-loop control with the model (or a --baseline)
    dpmpb experiment TASK [--quick]      one of the paper's experiments on a simulated robot
    dpmpb demo                           the whole method on the simulated hand (the main job)
    dpmpb ros control|monitor|collect    the run time as a ROS 1 node (and `dpmpb ros sim`, a simulated robot)
    dpmpb import bag|lerobot             robot logs and datasets as episodes
    dpmpb export bag|lerobot             episodes (and the model's view of them) as bags and datasets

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
ModelArg = Annotated[Path, typer.Argument(metavar="MODEL", help="Model file.")]
StreamArg = Annotated[Path, typer.Argument(help="Episode file streamed step by step.")]
InitOpt = Annotated[str | None, typer.Option(help="Initial p: 'mean', 'zeros' or a class (default: online.init).")]
ViewOpt = Annotated[
    str | None,
    typer.Option("--view", help="Live view: 'rerun' (the Rerun viewer) or 'rerun:FILE.rrd' (save a recording)."),
]


def _open_view(spec: str | None, model):
    """(the Rerun view of `--view`, the model's anomaly detector for its thresholds), or (None, None)."""
    if spec is None:
        return None, None
    from dpmpb.view import RerunView

    detector = None
    if model.anomaly:
        from dpmpb.anomaly import AnomalyDetector

        detector = AnomalyDetector.from_model(model)
    return RerunView(spec, model), detector


def _close_view(viewer, rep: Reporter) -> None:
    if viewer is not None:
        viewer.close()
        if viewer.path is not None:
            rep.info(f"Rerun recording written to {viewer.path}")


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
    autoencoder: Annotated[
        Path | None,
        typer.Option("--autoencoder", help="Reuse this model file's autoencoder(s) (sets autoencoder.reuse)."),
    ] = None,
    ae_plot: Annotated[
        Path | None,
        typer.Option(help="Image signals: PNG, validation frames above reconstructions (default: MODEL.ae.png)."),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Train a DPMPB on recorded episodes: structure selection, W and p_k jointly, PB self-organisation check.

    With image signals, their autoencoder is trained (or reused) first, on the same training episodes.
    """
    from dpmpb.config import load_config
    from dpmpb.data import load_dataset
    from dpmpb.modelfile import save_model
    from dpmpb.trainer import train as run_train

    cfg = load_config(config)
    if epochs is not None:
        cfg.train.epochs = epochs
    if seed is not None:
        cfg.train.seed = seed
    if autoencoder is not None:
        cfg.autoencoder.reuse = str(autoencoder)
    dataset = load_dataset(data, cfg)
    rep = _reporter(as_json)
    model = run_train(dataset, cfg, rep)
    save_model(model, output)
    rep.info(f"model written to {output}")
    if plot is not None:
        _plot_pb(model, plot)
        rep.info(f"PB map written to {plot}")
    ae_png = _plot_autoencoders(model, ae_plot or output.with_suffix(".ae.png"))
    if ae_png is not None:
        rep.info(f"autoencoder frames and reconstructions written to {ae_png}")
    if as_json:
        r = model.report
        _emit(
            {
                "structure": model.structure,
                "losses": model.losses,
                "persistence": r.get("persistence", {}),
                "inferable": r.get("inferable"),
                "kept": model.outputs,
                "final_loss": r["final_loss"],
                "val_loss": r.get("val_loss"),
                "no_change_loss": r.get("no_change_loss"),
                "epoch": r.get("epoch"),
                "history": r.get("history", []),
                "classes": model.classes,
                "pb_consistency": r["pb_consistency"],
                "autoencoders": _ae_figures(model),
                "warnings": rep.warnings,
                "model": str(output),
            }
        )


def _ae_figures(model) -> dict[str, dict]:
    """Image signal -> its autoencoder's layout and reconstruction figures (no per-epoch history)."""
    return {
        name: {"layout": ae.layout.as_dict(), **{k: v for k, v in ae.report.items() if k != "history"}}
        for name, ae in model.autoencoders.items()
    }


def _plot_autoencoders(model, path: Path) -> Path | None:
    """`ae.png`: for each image signal, validation frames above their reconstructions; None without samples."""
    from dpmpb.plots import plot_frames

    rows, figures = [], []
    for name, ae in model.autoencoders.items():
        if ae.sample is None or not len(ae.sample):
            continue
        rows += [(f"{name}: frames", ae.sample), (f"{name}: reconstructed", ae.decode(ae.encode(ae.sample)))]
        if "val_mse" in ae.report:
            figures.append(f"{name}: MSE {ae.report['val_mse']:.2g}, mean frame {ae.report['mean_frame_mse']:.2g}")
    if not rows:
        return None
    return plot_frames(rows, path, title="validation frames and their reconstructions; " + "; ".join(figures))


@app.command()
def inspect(
    model_path: ModelArg,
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
                "persistence": model.report.get("persistence", {}),
                "report": {k: v for k, v in model.report.items() if k != "history"},
                "anomaly_calibrated": bool(model.anomaly),
                "autoencoders": _ae_figures(model),
            }
        )
        return
    rep = Reporter.terminal()
    rep.info(f"[bold]{model_path}[/bold]: {model.structure}, outputs {', '.join(model.outputs)}")
    persistence = model.report.get("persistence", {})
    t = Table(title="signals (L_n and the loss of persistence, normalised units)")
    for col in ("signal", "kind", "dim", "range", "L_n", "persistence", "output"):
        t.add_column(col)
    for s in cfg.signals:
        rng = f"[{s.min}, {s.max}]" if s.kind == "control" else ""
        if s.is_image:
            rng = f"{s.size[0]} x {s.size[1]} x {s.channels} frames"
        loss, base = model.losses.get(s.name), persistence.get(s.name)
        kept = "kept" if s.name in model.outputs else "removed"
        t.add_row(s.name, s.kind, str(s.dim), rng, _num(loss, ""), _num(base, ""), kept)
    rep.table(t)
    rule = model.report.get("inferable")
    if rule:
        ratio = rule["persistence_ratio"]
        also = f", a control also below {ratio} x persistence" if rule["rule"] == "persistence" else ""
        rep.info(f"structure selection kept signals with L_n < {rule['l_thre']}{also}")
    for name, ae in model.autoencoders.items():
        r = ae.report
        fig = f"validation MSE {r['val_mse']:.5f}, mean frame {r['mean_frame_mse']:.5f}" if "val_mse" in r else ""
        rep.info(f"autoencoder of {name}: widths {list(ae.layout.widths)}, latent {ae.layout.latent}; {fig}")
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
        rep.info(
            f"final loss {_num(r.get('final_loss'))}, validation loss {_num(r.get('val_loss'))} (no change: "
            f"{_num(r.get('no_change_loss'))}), PB leave-one-out accuracy {_num(cons.get('loo_accuracy'))}, "
            f"silhouette {_num(cons.get('silhouette'))}"
        )


def _num(v: float | None, missing: str = "n/a") -> str:
    return missing if v is None else f"{v:.3f}"


@app.command()
def simulate(
    model_path: ModelArg,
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
    from dpmpb.simulator import frames_path, write_frames, write_simulation
    from dpmpb.simulator import simulate as run_sim

    model = load_model(model_path)
    ep = load_episode(episode, model.config, min_rows=model.config.train.n_burn + 2, encoders=model.autoencoders)
    p = None if pb in (None, "current") else model.initial_pb(pb)
    sim = run_sim(model, ep, p)
    output = output or Path(f"{episode.stem}.sim.csv")
    png = png or output.with_suffix(".png")
    write_simulation(model, sim, output, png)
    strip = write_frames(model, sim, frames_path(png))
    errors = sim.errors(model)
    if as_json:
        _emit(
            {
                "csv": str(output),
                "png": str(png),
                "frames_png": None if strip is None else str(strip),
                "steps": len(ep),
                "rms_error": errors,
            }
        )
    else:
        rep = Reporter.terminal()
        rep.info(f"wrote {output} and {png}" + ("" if strip is None else f" and {strip}"))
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
    model_path: ModelArg,
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path("pb.png"),
    traj: Annotated[
        list[Path] | None, typer.Option("--traj", help="PB trajectory CSV from `adapt -o` (repeatable).")
    ] = None,
) -> None:
    """The PB map: the trained p_k, one colour per class (PCA to 2-D when pb_dim > 2), online trajectories."""
    from dpmpb.modelfile import load_model
    from dpmpb.online import read_trajectory

    model = load_model(model_path)
    trajectories = [(t.stem, read_trajectory(t, model.pb.shape[1])) for t in traj or []]
    _plot_pb(model, output, trajectories=trajectories, points=[("current", model.p)])
    Reporter.terminal().info(f"PB map written to {output}")


def _episodes(paths: list[Path], model) -> list:
    """Episode files, class folders (their episodes) or dataset folders (all their episodes), encoded for `model`."""
    from dpmpb.data import EPISODE_SUFFIXES, load_dataset, load_episode

    config, enc = model.config, model.autoencoders
    out = []
    for path in paths:
        if path.is_dir() and any(p.suffix.lower() in EPISODE_SUFFIXES for p in path.iterdir() if p.is_file()):
            files = [f for f in sorted(path.iterdir()) if f.is_file() and f.suffix.lower() in EPISODE_SUFFIXES]
            out += [load_episode(f, config, encoders=enc) for f in files]
        elif path.is_dir():
            out += load_dataset(path, config, encoders=enc).episodes
        else:
            out.append(load_episode(path, config, encoders=enc))
    return out


def _stream(model, episode, init: str | None, rep: Reporter, live: bool):
    """Push the episode through the online updater, with a live table; returns the step results."""
    from rich.live import Live
    from rich.table import Table

    from dpmpb.online import OnlinePBUpdater

    updater = OnlinePBUpdater(model, p0=None if init is None else model.initial_pb(init))

    def table(r):
        t = Table(title=f"online PB update: {episode.name}")
        for col in ("step", "PB", "nearest class", "distance", "update loss"):
            t.add_column(col)
        t.add_row(
            f"{r.step + 1}/{len(episode)}",
            np.array2string(r.p, precision=3),
            r.cls,
            f"{r.distance:.3f}",
            "(buffer filling)" if r.loss is None else f"{r.loss:.4f}",
        )
        return t

    results = []
    if not live or rep.console is None:
        return list(updater.stream(episode.x, episode.disturbed))
    with Live(console=rep.console, refresh_per_second=8) as view:
        for r in updater.stream(episode.x, episode.disturbed):
            results.append(r)
            if r.step % 5 == 0 or r.step == len(episode) - 1:
                view.update(table(r))
    return results


@app.command()
def adapt(
    model_path: ModelArg,
    episode: StreamArg,
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Write the PB trajectory CSV here.")] = None,
    save: Annotated[bool, typer.Option("--save", help="Write the final p into the model file.")] = False,
    init: InitOpt = None,
    view: ViewOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Stream an episode through the Online PB Updater: PB, nearest class and prediction error as it adapts.

    With `--view`, every step's PB, class and observation go to Rerun, beside the one-step predictions (and anomaly
    scores) of the final PB.
    """
    from dpmpb.data import load_episode
    from dpmpb.modelfile import load_model, save_model
    from dpmpb.online import write_trajectory

    model = load_model(model_path)
    ep = load_episode(episode, model.config, encoders=model.autoencoders)
    rep = _reporter(as_json)
    results = _stream(model, ep, init, rep, live=True)
    last = results[-1]
    if view is not None:
        _view_adaptation(view, model, ep, results, rep)
    if output is not None:
        write_trajectory(output, results)
        rep.info(f"PB trajectory written to {output}")
    if save:
        model.p = last.p
        save_model(model, model_path)
        rep.info(f"current PB saved into {model_path}")
    rep.info(f"final PB {np.array2string(last.p, precision=3)}: {last.cls} (distance {last.distance:.3f})")
    if as_json:
        _emit(_recognition(results))


def _view_adaptation(view: str, model, episode, results, rep: Reporter) -> None:
    """The online adaptation of `adapt`, step by step, in Rerun (predictions and scores with the final PB)."""
    viewer, detector = _open_view(view, model)
    pred = model.one_step(episode.x, results[-1].p)
    slices = model.output_slices()
    states = [n for n in model.outputs if model.config.signal(n).kind == "state"]
    scores_at: dict[int, dict[str, float]] = {}
    limits: dict[str, float] = {}
    if detector is not None:
        det = detector.detect(episode.x, results[-1].p)
        limits = {"_all": det.threshold, **det.thresholds}
        for i, row in enumerate(det.steps):
            scores_at[int(row)] = {"_all": det.distances[i], **{k: v[i] for k, v in det.per_signal.items()}}
    from dpmpb.view import decoded_frames

    frames = {name: f.read() for name, f in episode.frames.items()}
    predicted = decoded_frames(model, {n: pred[:, slices[n]] for n in model.outputs})  # row t - 1 predicts step t
    for r in results:
        t = r.step
        prediction = {n: pred[t - 1, slices[n]] for n in states} if t > 0 else {}
        viewer.step(
            t,
            t * 1.0,
            r.p,
            r.cls,
            r.distance,
            episode.x[t, : model.config.s_dim],
            prediction,
            scores_at.get(t),
            limits,
            {n: f[t] for n, f in frames.items()},
            {n: f[t - 1] for n, f in predicted.items()} if t > 0 else {},
        )
    _close_view(viewer, rep)


def _recognition(results) -> dict[str, Any]:
    last = results[-1]
    return {
        "class": last.cls,
        "distance": last.distance,
        "pb": _floats(last.p),
        "steps": len(results),
        "trajectory_classes": [r.cls for r in results],
    }


@app.command()
def recognize(
    model_path: ModelArg,
    episode: StreamArg,
    init: InitOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Recognise the condition of an episode: the nearest trained class of the online-updated PB."""
    from dpmpb.data import load_episode
    from dpmpb.modelfile import load_model
    from dpmpb.online import steps_to_recognize

    model = load_model(model_path)
    ep = load_episode(episode, model.config, encoders=model.autoencoders)
    results = _stream(model, ep, init, _reporter(as_json), live=False)
    out = _recognition(results)
    if as_json:
        _emit(out)
        return
    settled = steps_to_recognize(out["trajectory_classes"], out["class"])
    Reporter.terminal().info(
        f"{ep.name}: [bold]{out['class']}[/bold] (distance {out['distance']:.3f}, recognised since step {settled})"
    )


@app.command("fit-pb")
def fit_pb_cmd(
    model_path: ModelArg,
    episodes: Annotated[list[Path], typer.Argument(help="Episode files or folders of one new condition.")],
    add_class: Annotated[
        str | None, typer.Option("--add-class", help="Add the fitted p to the model's table as this class.")
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Gradient steps (default: online.fit_epochs).", min=1)] = None,
    as_json: JsonOpt = False,
) -> None:
    """Fit one PB to episodes of a (new) condition with W frozen; optionally add it to the model as a class."""
    from dpmpb.config import CLASS_NAME
    from dpmpb.data import Dataset
    from dpmpb.modelfile import load_model, save_model
    from dpmpb.online import fit_pb

    model = load_model(model_path)
    if add_class is not None and not CLASS_NAME.match(add_class):
        raise DpmpbError(f"--add-class {add_class!r}: a class name must match {CLASS_NAME.pattern}")
    eps = _episodes(episodes, model)
    p, losses = fit_pb(model, Dataset(eps), epochs=epochs)
    near, dist = model.recognize(p)
    rep = _reporter(as_json)
    rep.info(
        f"fitted PB {np.array2string(p, precision=3)} on {len(eps)} episode(s), loss {losses[0]:.4f} -> "
        f"{losses[-1]:.4f}; nearest trained class {near} (distance {dist:.3f})"
    )
    if add_class is not None:
        model.pb = np.vstack([model.pb, p[None]])
        model.episodes = [*model.episodes, f"{add_class}/fit-pb"]
        model.episode_classes = [*model.episode_classes, add_class]
        save_model(model, model_path)
        rep.info(f"added class {add_class!r} to {model_path}")
    if as_json:
        _emit({"pb": _floats(p), "nearest": near, "distance": dist, "loss": float(losses[-1])})


@app.command()
def detect(
    model_path: Annotated[Path, typer.Argument(metavar="MODEL", help="Model file (with anomaly calibration).")],
    episode: Annotated[Path, typer.Argument(help="Episode file to score.")],
    pb: Annotated[str | None, typer.Option(help="PB to hold: a class name, 'mean' or 'current' (default).")] = None,
    csv: Annotated[Path | None, typer.Option(help="Write the scores per step to this CSV.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Plot d over time with the threshold to this PNG.")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Score an episode with the Anomaly Detector: Mahalanobis distance of the one-step prediction error."""
    from dpmpb.anomaly import AnomalyDetector
    from dpmpb.data import load_episode, write_table
    from dpmpb.modelfile import load_model
    from dpmpb.plots import plot_series

    model = load_model(model_path)
    detector = AnomalyDetector.from_model(model)
    ep = load_episode(episode, model.config, min_rows=model.config.train.n_burn + 2, encoders=model.autoencoders)
    p = None if pb in (None, "current") else model.initial_pb(pb)
    det = detector.detect(ep.x, p)
    if csv is not None:
        cols = {"step": det.steps, "d": det.distances, "anomaly": (det.distances > det.threshold).astype(np.int8)}
        cols.update({f"d_{k}": v for k, v in det.per_signal.items()})
        write_table(csv, cols)
    if plot is not None:
        panels = [("d (all)", [("d", det.distances)])]
        panels += [(f"d ({k})", [("d", v)]) for k, v in det.per_signal.items()]
        hlines = [(0, det.threshold, "threshold")]
        hlines += [(i + 1, det.thresholds[k], "threshold") for i, k in enumerate(det.per_signal)]
        plot_series(det.steps, panels, plot, title=f"anomaly score of {ep.name}", hlines=hlines)
    out = {
        "threshold": det.threshold,
        "steps": det.steps.tolist(),
        "distances": _floats(det.distances),
        "per_signal": {k: _floats(v) for k, v in det.per_signal.items()},
        "thresholds": det.thresholds,
        "anomalies": det.anomalies,
        "first_anomaly": det.first_anomaly,
        "calibration": det.calibration,
    }
    if as_json:
        _emit(out)
        return
    rep = Reporter.terminal()
    rate = 100 * det.rate()
    rep.info(
        f"{ep.name}: {len(det.anomalies)} anomalous steps of {len(det.steps)} ({rate:.1f}%), first at "
        f"{det.first_anomaly}; threshold {det.threshold:.2f}"
    )
    for k in det.per_signal:
        rep.info(f"  {k}: {len(det.signal_anomalies(k))} steps above its threshold {det.thresholds[k]:.2f}")


@app.command()
def calibrate(
    model_path: ModelArg,
    episodes: Annotated[list[Path], typer.Argument(help="Normal episodes (files or folders).")],
    sigma: Annotated[float | None, typer.Option(help="Threshold = mean + sigma std of d.", min=0.0)] = None,
) -> None:
    """Recalibrate the Anomaly Detector on given normal episodes (each with a p fitted to it)."""
    from dpmpb.anomaly import AnomalyDetector
    from dpmpb.modelfile import load_model, save_model
    from dpmpb.online import fit_episode_pbs

    model = load_model(model_path)
    cfg = model.config.anomaly.model_copy(update={} if sigma is None else {"sigma": sigma})
    eps = _episodes(episodes, model)
    pbs = list(fit_episode_pbs(model, eps))
    detector = AnomalyDetector.calibrate(model, eps, pbs, cfg)
    detector.store()
    model.report["anomaly_calibration"] = f"{len(eps)} given episodes, each with a fitted p"
    save_model(model, model_path)
    Reporter.terminal().info(
        f"anomaly threshold {detector.threshold:.3f} from {len(eps)} episodes; saved into {model_path}"
    )


def _entry(env: str) -> str:
    """A built-in robot's short name (hand, wheeled, balance) -> its entry point; anything else as given."""
    from dpmpb.tasks import TASKS

    return f"dpmpb.tasks.{env}:make" if env in TASKS else env


def _builtin_config(entry: str):
    """The ready config of a built-in robot's entry point or Gymnasium id, else None."""
    from dpmpb import synthetic as syn
    from dpmpb.tasks import GYM_IDS, task_config

    entry = GYM_IDS.get(entry, entry)
    if entry == "dpmpb.synthetic:make":
        return syn.config()
    if entry.startswith("dpmpb.tasks.") and entry.endswith(":make"):
        return task_config(entry.removeprefix("dpmpb.tasks.").removesuffix(":make"))
    return None


def _with_env_section(config, path: Path):
    """`config` with its env section replaced by the one in the YAML file `path` (validated against the signals)."""
    import yaml

    from dpmpb.config import config_from_dict

    raw = yaml.safe_load(path.read_text()) if path.is_file() else None
    if not isinstance(raw, dict):
        raise DpmpbError(
            f"{path}: not found or not a YAML mapping; expected observation: and action: (or env: {{...}})"
        )
    return config_from_dict(config.model_dump(mode="json") | {"env": raw.get("env", raw)}, str(path))


EnvArgOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--env-arg",
        help="KEY=VALUE argument for making the environment (repeatable; VALUE is YAML), e.g. xml_file=heavy.xml: "
        "added to the config's env.kwargs.",
    ),
]


@app.command()
def collect(
    env: Annotated[str, typer.Option("--env", help="Robot: hand|wheeled|balance, a Gymnasium id or pkg.mod:fn.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Dataset folder; writes DATA/<condition>/ep*.")],
    condition: Annotated[
        str | None,
        typer.Option(help="Condition name: the class folder, and passed to an environment that takes it."),
    ] = None,
    env_arg: EnvArgOpt = None,
    episodes: Annotated[int, typer.Option(help="Episodes to record.", min=1)] = 1,
    steps: Annotated[int, typer.Option(help="Steps per episode.", min=2)] = 300,
    config: Annotated[
        Path | None, typer.Option(help="Config (signals, env mapping); built-in robots have one.")
    ] = None,
    motion: Annotated[
        str,
        typer.Option(
            help="Random motion: 'uniform' draws, 'hold' (draws held for random durations), a bounded random 'walk' "
            "or 'return' (uniform draws pulled back to where their sum started: for commands that change a target)."
        ),
    ] = "uniform",
    step: Annotated[
        float,
        typer.Option(
            help="walk, keyboard, gamepad: step as a fraction of each range; hold: probability of a new draw per step; "
            "return: the pull back per step (1 / its time constant in steps)."
        ),
    ] = 0.1,
    teach: Annotated[
        str | None,
        typer.Option(
            help="Teaching instead of random motion: 'keyboard', 'gamepad' (dpmpb[gamepad]) or pkg.module:policy."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the environment and the random motion.")] = 0,
    realtime: Annotated[bool, typer.Option(help="Run at the control period in wall-clock time.")] = False,
    reset: Annotated[
        list[str] | None,
        typer.Option(
            "--reset",
            help="KEY=VALUE option for every episode's env.reset (repeatable; VALUE is YAML), e.g. push_every=25.",
        ),
    ] = None,
    fmt: Annotated[
        str | None,
        typer.Option(
            "--format",
            help="Episode file: parquet (default), csv or npz (default with an image signal; parquet/csv write PNGs).",
        ),
    ] = None,
) -> None:
    """Record episodes by random motion or teaching into DATA/<condition>/<episode>.parquet (.npz with images)."""
    from dpmpb.collect import Gamepad, GamepadTeacher, KeyboardTeacher, load_policy, random_motion
    from dpmpb.collect import collect as run_collect
    from dpmpb.config import CLASS_NAME

    if condition is not None and not CLASS_NAME.match(condition):
        raise DpmpbError(f"--condition {condition!r}: a condition name must match {CLASS_NAME.pattern}")
    from dpmpb.config import load_config

    entry = _entry(env)
    cfg = load_config(config) if config is not None else _builtin_config(entry)
    if cfg is None:
        raise DpmpbError(f"--env {env!r} is not a built-in robot: give its --config (signals and env section)")
    cfg = _with_env_args(cfg, env_arg)
    options = _parse_reset(reset)
    if fmt is not None and fmt.lstrip(".") not in ("parquet", "csv", "npz"):
        raise DpmpbError(f"--format must be parquet, csv or npz, got {fmt!r}")
    suffix = None if fmt is None else "." + fmt.lstrip(".")
    rep = Reporter.terminal()
    if teach == "keyboard":
        with KeyboardTeacher(cfg, step=step) as teacher:
            rep.info(f"teaching with the keyboard: {teacher.help()}; Ctrl-C ends the episode")
            results = run_collect(
                entry, cfg, condition, episodes, steps, output, lambda i: teacher, seed, True, rep, options, suffix
            )
    elif teach == "gamepad":
        pad = Gamepad()
        try:
            teacher = GamepadTeacher(cfg, pad, step=step)
            rep.info(f"teaching with the gamepad {pad.name!r}: {teacher.help()}; Ctrl-C ends the episode")
            results = run_collect(
                entry, cfg, condition, episodes, steps, output, lambda i: teacher, seed, True, rep, options
            )
        finally:
            pad.close()
    else:
        if teach is not None:
            policy = load_policy(teach, cfg)
            factory = lambda i: policy
        else:
            factory = lambda i: random_motion(cfg, motion, step, seed + 1000 + i)
        results = run_collect(
            entry, cfg, condition, episodes, steps, output, factory, seed, realtime, rep, options, suffix
        )
    for path, report in results:
        ended = " (the robot ended the episode: terminated or truncated)" if report.ended_by_robot else ""
        rep.info(f"{path}: {report.steps} steps" + (" (interrupted)" if report.interrupted else "") + ended)


def _parse_reset(items: list[str] | None) -> dict | None:
    """`--reset KEY=VALUE` (VALUE as YAML) -> the env.reset options, or None."""
    return _key_values("--reset", items, "push_every=25") or None


def _key_values(option: str, items: list[str] | None, example: str) -> dict[str, Any]:
    """`OPTION KEY=VALUE` items (VALUE as YAML) -> {key: value}."""
    import yaml

    options = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DpmpbError(f"{option} {item!r}: write KEY=VALUE (e.g. {option} {example})")
        try:
            options[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise DpmpbError(f"{option} {item!r}: VALUE is not valid YAML ({err})") from None
    return options


def _with_env_args(config, items: list[str] | None):
    """`config` with `--env-arg KEY=VALUE` items added to its `env.kwargs` (the environment's constructor's)."""
    from dpmpb.config import EnvConfig

    extra = _key_values("--env-arg", items, "frame_skip=4")
    if not extra:
        return config
    env = config.env or EnvConfig()
    return config.model_copy(update={"env": env.model_copy(update={"kwargs": env.kwargs | extra})})


def _parse_refs(items: list[str] | None, config, autoencoders=None) -> dict[str, np.ndarray]:
    """`--ref SIGNAL=v1,v2,...` -> {signal: values}; `--ref z=goal.png` for an image signal: the picture's latent."""
    refs = {}
    for item in items or []:
        name, sep, values = item.partition("=")
        if not sep:
            raise DpmpbError(f"--ref {item!r}: write SIGNAL=v1,v2,... (e.g. --ref w=-0.2,0)")
        sig = config.signal(name.strip())
        if sig.is_image and Path(values).suffix:
            from dpmpb.images import image_reference

            refs[sig.name] = image_reference(values, sig, (autoencoders or {})[sig.name], f"--ref {item!r}")
            continue
        try:
            vals = np.asarray([float(v) for v in values.split(",")])
        except ValueError:
            raise DpmpbError(f"--ref {item!r}: the values must be numbers separated by commas") from None
        if len(vals) not in (1, sig.dim):
            raise DpmpbError(f"--ref {item!r}: signal {sig.name!r} has {sig.dim} dimensions, got {len(vals)} values")
        refs[sig.name] = np.broadcast_to(vals, (sig.dim,)).copy()
    return refs


def _objective_terms(path: Path, config) -> list:
    """Objective terms from a YAML file: a list of terms, or a mapping with `objective:` (or `control.objective`)."""
    import yaml
    from pydantic import TypeAdapter, ValidationError

    from dpmpb.config import ObjectiveTerm, format_validation_error

    if not path.is_file():
        raise DpmpbError(f"{path}: objective file not found")
    raw = yaml.safe_load(path.read_text())
    if isinstance(raw, dict):
        raw = raw.get("control", raw).get("objective", raw.get("objective"))
    if not isinstance(raw, list):
        raise DpmpbError(f"{path}: expected a list of objective terms (or objective: [...])")
    try:
        terms = TypeAdapter(list[ObjectiveTerm]).validate_python(raw)
    except ValidationError as err:
        raise DpmpbError(format_validation_error(err, raw, str(path))) from None
    names = {s.name for s in config.signals}
    for i, t in enumerate(terms):
        if t.signal not in names:
            raise DpmpbError(f"{path}: objective[{i}]: unknown signal {t.signal!r}; signals are {', '.join(names)}")
    return terms


@app.command()
def control(
    model_path: ModelArg,
    env: Annotated[str, typer.Option("--env", help="Robot: hand|wheeled|balance, a Gymnasium id or pkg.mod:fn.")],
    condition: Annotated[str | None, typer.Option(help="Condition passed to an environment that takes it.")] = None,
    env_arg: EnvArgOpt = None,
    pb: Annotated[str | None, typer.Option(help="Hold this PB: a class name, 'mean' or 'current'.")] = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="Run the Online PB Updater beside the controller.")] = False,
    steps: Annotated[int, typer.Option(help="Control steps.", min=1)] = 100,
    seed: Annotated[int, typer.Option(help="Seed of the environment (and of --baseline random).")] = 0,
    log: Annotated[Path | None, typer.Option(help="Log every step to this episode file (.csv/.parquet).")] = None,
    env_config: Annotated[
        Path | None, typer.Option("--env-config", help="YAML with the env section (observation/action mapping).")
    ] = None,
    objective: Annotated[Path | None, typer.Option(help="YAML objective replacing the config's.")] = None,
    ref: Annotated[
        list[str] | None,
        typer.Option(help="Reference of a target term: SIGNAL=v1,v2,... or SIGNAL=goal.png (default: first frame)."),
    ] = None,
    baseline: Annotated[str | None, typer.Option(help="Instead of the controller: 'zero' or 'random' input.")] = None,
    realtime: Annotated[bool, typer.Option(help="Run at the control period in wall-clock time.")] = False,
    view: ViewOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Closed-loop control of a Gymnasium robot with the model (STM: learned MPC, CTM: forward propagation)."""
    from dpmpb.collect import control_bounds
    from dpmpb.control import Controller
    from dpmpb.modelfile import load_model
    from dpmpb.online import OnlinePBUpdater
    from dpmpb.runtime import EpisodeLog, GymRobot, Runner, initial_refs, resolve_robot_env, summary
    from dpmpb.view import runner_step

    if pb is not None and adapt:
        raise DpmpbError("--pb and --adapt exclude each other: hold a PB, or adapt it online")
    if baseline not in (None, "zero", "random"):
        raise DpmpbError(f"--baseline must be 'zero' or 'random', got {baseline!r}")
    model = load_model(model_path)
    if env_config is not None:
        model.config = _with_env_section(model.config, env_config)
    model.config = _with_env_args(model.config, env_arg)
    entry = _entry(env)
    terms = _objective_terms(objective, model.config) if objective is not None else model.config.control.objective
    control_cfg = model.config.control.model_copy(update={"objective": terms})
    robot = GymRobot(resolve_robot_env(entry, condition, model.config), model.config)
    first = robot.reset(seed=seed)
    s_first = first.s
    if model.config.images:
        from dpmpb.images import sensed_state

        s_first = sensed_state(model.config, first.s, first.frames, model.autoencoders)[0]
    refs = initial_refs(model.config, terms, s_first, _parse_refs(ref, model.config, model.autoencoders))
    controller = policy = None
    if baseline is None:
        controller = Controller(model, control_cfg)
        controller.step(None, s_first, refs=refs or None)  # compile now, not inside the first control period
        controller.reset()
    else:
        lo, hi = control_bounds(model.config)
        rng = np.random.default_rng(seed)
        zero = np.clip(np.zeros_like(lo), lo, hi)
        policy = (lambda s, k: zero) if baseline == "zero" else (lambda s, k: rng.uniform(lo, hi))
    p = None if pb in (None, "current") or adapt else model.initial_pb(pb)
    rep = _reporter(as_json)
    viewer, detector = _open_view(view, model)

    def on_step(k: int, extra: dict) -> None:
        advance()
        if viewer is not None:
            runner_step(viewer, runner, k, extra, detector)

    with rep.steps(f"controlling {entry} ({condition or 'default'})", steps) as advance:
        runner = Runner(
            robot,
            model.config,
            model=model,
            controller=controller,
            policy=policy,
            updater=OnlinePBUpdater(model) if adapt else None,
            p=p,
            refs=(lambda k, obs: refs) if refs else None,
            log=EpisodeLog(log, model.config) if log else EpisodeLog(None, model.config),
            realtime=realtime,
            on_step=on_step,
        )
        report = runner.run(steps)
    robot.close()
    _close_view(viewer, rep)
    for err in report.errors[:5]:
        rep.warn(err)
    out = summary(model, terms, runner, report, refs)
    if as_json:
        _emit(out)
    else:
        rep.info("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in out.items()))


def _run_experiment(task: str, output: Path, quick: bool, seed: int, as_json: bool, config: Path | None = None) -> dict:
    from rich.table import Table

    from dpmpb.experiments import run_experiment

    rep = _reporter(as_json)
    results, problems = run_experiment(task, output, quick=quick, seed=seed, reporter=rep, config=config)
    t = Table(title=f"{task} experiment, seed {seed} ({results['seconds']:.0f} s): {output / 'report.md'}")
    t.add_column("figure")
    t.add_column("this run", justify="right")
    t.add_column("the paper")
    for row in results["headline"]:
        t.add_row(row["figure"], row["value"], row["paper"])  # the last row counts the orderings that hold
    rep.table(t)
    for problem in problems:
        rep.warn(f"ordering did not hold: {problem}")
    rep.info(f"report: {output / 'report.md'}, figures: {output / 'results.json'}")
    if as_json:
        _emit({k: v for k, v in results.items() if not isinstance(v, list | dict)} | {"orderings_failed": problems})
    return results


def _run_seeds(task: str, output: Path, quick: bool, seeds: list[int], as_json: bool, config: Path | None) -> None:
    from rich.table import Table

    from dpmpb.experiments import run_seeds

    rep = _reporter(as_json)
    summary = run_seeds(task, output, seeds, quick=quick, reporter=rep, config=config)
    t = Table(title=f"{task}: {len(seeds)} experiment seeds, {output / 'summary.md'}")
    for col in ("claimed ordering", *(f"seed {s}" for s in seeds), "held"):
        t.add_column(col)
    for name, o in summary["orderings"].items():
        t.add_row(name, *("yes" if h else "[red]no[/red]" for h in o["holds"]), o["held"])
    for name, o in summary["pooled"].items():
        t.add_row(f"{name} (all seeds, p = {o['p_value']:.3g})", *("" for _ in seeds), "yes" if o["holds"] else "no")
    rep.table(t)
    rep.info(f"summary: {output / 'summary.md'}, {output / 'summary.json'}; each run in {output}/seed-<S>/")
    if as_json:
        _emit({"summary": str(output / "summary.json"), "orderings": summary["orderings"], "pooled": summary["pooled"]})


@app.command()
def experiment(
    task: Annotated[str, typer.Argument(help="hand, wheeled, balance, arm, cloth or imitation.")],
    output: Annotated[Path | None, typer.Option("-o", "--output", help="Folder (default: runs/<task>).")] = None,
    quick: Annotated[bool, typer.Option(help="The small version (what CI runs).")] = False,
    seed: Annotated[int, typer.Option(help="Experiment seed: every seed of the run derives from it.")] = 0,
    seeds: Annotated[
        list[int] | None,
        typer.Option(
            "--seeds",
            help="Run at each of these experiment seeds into DIR/seed-<S>/ and summarise (repeat: --seeds 0 --seeds 1,"
            " or --seeds 0 1 2).",
        ),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            help="YAML replacing the task's config (start from DIR/config.yaml of a run; keep signals and env).",
        ),
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Run one of the paper's experiments end to end on its simulated robot: report.md, PNGs, results.json."""
    output = output or Path("runs") / task
    if seeds:
        _run_seeds(task, output, quick, seeds, as_json, config)
    else:
        _run_experiment(task, output, quick, seed, as_json, config)


@app.command()
def demo(
    output: Annotated[Path, typer.Option("-o", "--output", help="Folder for the report.")] = Path("runs/demo"),
    quick: Annotated[bool, typer.Option(help="The small version.")] = False,
    seed: Annotated[int, typer.Option(help="Seed of every random choice.")] = 0,
) -> None:
    """The whole method on the simulated flexible hand (= `dpmpb experiment hand`), with a summary at the end."""
    _run_experiment("hand", output, quick, seed, False)


@app.command()
def synthetic(
    output: Annotated[Path, typer.Argument(help="Dataset folder to write.")],
    config_out: Annotated[Path | None, typer.Option("--config", help="Also write its config YAML here.")] = None,
    policy: Annotated[
        str,
        typer.Option(
            help="'random' inputs or a random 'walk' (STM data), a smooth 'feedback' or a 'saturated' one (CTM data)."
        ),
    ] = "random",
    episodes: Annotated[int, typer.Option(help="Episodes per mass.", min=1)] = 4,
    steps: Annotated[int, typer.Option(help="Steps per episode.", min=2)] = 200,
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    images: Annotated[
        bool, typer.Option("--images", help="The camera plant instead: three drags, seen only as 64 x 64 frames.")
    ] = False,
) -> None:
    """Write a small synthetic dataset (a point mass on a spring, four masses) to try dpmpb on."""
    from dpmpb import synthetic as syn
    from dpmpb.config import save_config

    if policy not in syn.POLICIES:
        raise DpmpbError(f"--policy must be one of {', '.join(syn.POLICIES)}, got {policy!r}")
    if images:
        syn.make_image_dataset(output, episodes=episodes, steps=steps, seed=seed)
    else:
        syn.make_dataset(output, episodes=episodes, steps=steps, policy=policy, seed=seed)
    if config_out is not None:
        save_config(syn.image_config() if images else syn.config(), config_out)
    n = len(syn.DRAGS if images else syn.MASSES) * episodes
    Reporter.terminal().info(f"wrote {n} episodes to {output}")


# -- ROS, bags, datasets ------------------------------------------------------------------------------------
ros_app = typer.Typer(
    help="The run time as a ROS 1 node: control, collect, monitor a robot behind topics (and a simulated one).",
    no_args_is_help=True,
)
import_app = typer.Typer(help="Import robot logs and datasets as episodes: rosbag1/rosbag2/MCAP, LeRobot.")
export_app = typer.Typer(help="Export episodes and the model's view of them: bags, LeRobot.")
app.add_typer(ros_app, name="ros")
app.add_typer(import_app, name="import")
app.add_typer(export_app, name="export")

RosConfigOpt = Annotated[
    Path | None,
    typer.Option("--ros-config", help="YAML with the ros section (topic map), replacing the config's."),
]
StepsOpt = Annotated[int, typer.Option(help="Control periods to run (default: until Ctrl-C).", min=1)]
LogOpt = Annotated[
    Path | None,
    typer.Option(help="Episode file the run is recorded into (default: ./dpmpb-ros-<mode>-<time>.parquet)."),
]
UNTIL_STOPPED = 10**9


def _with_ros_section(config, path: Path | None, builtin: str | None = None):
    """`config` with its ros section from `path` (the section itself or a file with `ros:`), or a built-in robot's."""
    import yaml

    from dpmpb.config import config_from_dict
    from dpmpb.ros import builtin_ros_section

    if path is None:
        if config.ros is not None or builtin is None:
            return config
        section, source = builtin_ros_section(builtin), f"dpmpb/tasks/configs/{builtin}.ros.yaml"
        if section is None:
            return config
    else:
        raw = yaml.safe_load(path.read_text()) if path.is_file() else None
        if not isinstance(raw, dict):
            raise DpmpbError(f"{path}: not found or not a YAML mapping; expected ros: {{period: ..., state: [...]}}")
        section, source = raw.get("ros", raw), str(path)
    return config_from_dict(config.model_dump(mode="json") | {"ros": section}, source)


def _builtin_task(config) -> str | None:
    """The built-in robot a config belongs to (by its env entry), for its shipped topic map."""
    entry = config.env.entry if config.env is not None else None
    if entry and entry.startswith("dpmpb.tasks.") and entry.endswith(":make"):
        return entry.removeprefix("dpmpb.tasks.").removesuffix(":make")
    return None


def _ros_report(rep: Reporter, out: dict, lost_at: float | None, report, as_json: bool) -> None:
    if lost_at is not None:
        rep.warn("the ROS master went away during the run; the node went on over its open connections")
        out["master_lost"] = True
    for err in report.errors[:5]:
        rep.warn(err)
    if as_json:
        _emit(out)
    else:
        rep.info("  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in out.items()))


def _ros_model(model_path: Path, ros_config: Path | None):
    from dpmpb.modelfile import load_model

    model = load_model(model_path)
    model.config = _with_ros_section(model.config, ros_config, _builtin_task(model.config))
    return model


def _ros_step_hook(rep_advance, viewer, detector):
    from dpmpb.view import runner_step

    def hook(k: int, extra: dict, runner) -> None:
        rep_advance(stale=extra.get("stale", 0), pb_class=extra.get("pb_class", ""))
        if viewer is not None:
            runner_step(viewer, runner, k, extra, detector)

    return hook


@ros_app.command("control")
def ros_control(
    model_path: ModelArg,
    ros_config: RosConfigOpt = None,
    pb: Annotated[str | None, typer.Option(help="Hold this PB: a class name, 'mean' or 'current'.")] = None,
    adapt: Annotated[bool, typer.Option("--adapt", help="Run the Online PB Updater beside the controller.")] = False,
    steps: StepsOpt = UNTIL_STOPPED,
    log: LogOpt = None,
    objective: Annotated[Path | None, typer.Option(help="YAML objective replacing the config's.")] = None,
    ref: Annotated[
        list[str] | None,
        typer.Option(help="Reference of a target term: SIGNAL=v1,v2,... (default: first observation)."),
    ] = None,
    view: ViewOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Control a ROS robot with the model: observe the state topics, publish the command every period."""
    from dpmpb.control import Controller
    from dpmpb.online import OnlinePBUpdater
    from dpmpb.ros import default_log, run
    from dpmpb.runtime import initial_refs, summary

    if pb is not None and adapt:
        raise DpmpbError("--pb and --adapt exclude each other: hold a PB, or adapt it online")
    model = _ros_model(model_path, ros_config)
    terms = _objective_terms(objective, model.config) if objective is not None else model.config.control.objective
    controller = Controller(model, model.config.control.model_copy(update={"objective": terms}))
    given = _parse_refs(ref, model.config)
    refs: dict = {}

    def warm_up(s_first) -> None:  # compile now, not inside the first control period
        refs.update(initial_refs(model.config, terms, s_first, given))
        controller.step(None, s_first, refs=refs or None)
        controller.reset()

    p = None if pb in (None, "current") or adapt else model.initial_pb(pb)
    log = log or default_log("control")
    rep = _reporter(as_json)
    viewer, detector = _open_view(view, model)
    total = None if steps == UNTIL_STOPPED else steps
    with rep.steps("controlling over ROS (Ctrl-C ends)", total) as advance:
        runner, report, lost = run(
            model.config,
            steps,
            log,
            model=model,
            controller=controller,
            updater=OnlinePBUpdater(model) if adapt else None,
            p=p,
            refs=refs,
            on_step=_ros_step_hook(advance, viewer, detector),
            warm_up=warm_up,
        )
    _close_view(viewer, rep)
    rep.info(f"episode recorded in {log} ({report.steps} steps)")
    _ros_report(rep, summary(model, terms, runner, report, refs) | {"log": str(log)}, lost, report, as_json)


@ros_app.command("monitor")
def ros_monitor(
    model_path: ModelArg,
    ros_config: RosConfigOpt = None,
    steps: StepsOpt = UNTIL_STOPPED,
    log: LogOpt = None,
    init: InitOpt = None,
    view: ViewOpt = None,
    as_json: JsonOpt = False,
) -> None:
    """Watch a ROS robot someone else commands: Online PB Updater, recognition and anomaly detector, no command."""
    from dpmpb.online import OnlinePBUpdater, steps_to_recognize
    from dpmpb.ros import default_log, run

    model = _ros_model(model_path, ros_config)
    log = log or default_log("monitor")
    rep = _reporter(as_json)
    viewer, detector = _open_view(view, model)
    updater = OnlinePBUpdater(model, p0=None if init is None else model.initial_pb(init))
    classes: list[str] = []

    def on_step(k: int, extra: dict, runner) -> None:
        if "pb_class" in extra:
            classes.append(extra["pb_class"])
        hook(k, extra, runner)

    total = None if steps == UNTIL_STOPPED else steps
    with rep.steps("monitoring over ROS (Ctrl-C ends)", total) as advance:
        hook = _ros_step_hook(advance, viewer, detector)
        runner, report, lost = run(model.config, steps, log, model=model, updater=updater, listen=True, on_step=on_step)
    _close_view(viewer, rep)
    out = {
        "steps": report.steps,
        "stale": report.stale,
        "overruns": report.overruns,
        "anomalies": len(report.anomalies),
        "errors": len(report.errors),
        "interrupted": report.interrupted,
        "class": runner.background.cls,
        "distance": runner.background.distance,
        "pb": _floats(runner.background.p),
        "recognised_since": steps_to_recognize(classes, runner.background.cls) if classes else None,
        "pb_updates": runner.background.updates,
        "log": str(log),
    }
    rep.info(f"episode recorded in {log} ({report.steps} steps)")
    _ros_report(rep, out, lost, report, as_json)


@ros_app.command("collect")
def ros_collect(
    config: Annotated[Path, typer.Option(help="Config with the signals and the ros section (topic map).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Dataset folder; writes DATA/<condition>/ep*.")],
    condition: Annotated[str, typer.Option(help="Condition (class) of the recording.")],
    ros_config: RosConfigOpt = None,
    steps: StepsOpt = UNTIL_STOPPED,
    motion: Annotated[str, typer.Option(help="Random motion: 'uniform', 'hold', 'walk' or 'return'.")] = "uniform",
    step: Annotated[
        float,
        typer.Option(help="walk: step as a fraction of each range; hold: new-draw probability; return: pull back."),
    ] = 0.1,
    teach: Annotated[
        str | None,
        typer.Option(help="Teaching: 'topic' (record the command someone else publishes), 'keyboard' or pkg.mod:fn."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the random motion.")] = 0,
    as_json: JsonOpt = False,
) -> None:
    """Record an episode of a ROS robot by random motion or teaching into DATA/<condition>/ep*.parquet."""
    from dpmpb.collect import KeyboardTeacher, load_policy, next_episode_paths, random_motion
    from dpmpb.config import CLASS_NAME, load_config
    from dpmpb.ros import run

    if not CLASS_NAME.match(condition):
        raise DpmpbError(f"--condition {condition!r}: a condition name must match {CLASS_NAME.pattern}")
    cfg = load_config(config)
    cfg = _with_ros_section(cfg, ros_config, _builtin_task(cfg))
    path = next_episode_paths(output, condition, 1)[0]
    rep = _reporter(as_json)
    listen = teach == "topic"
    total = None if steps == UNTIL_STOPPED else steps

    def go(policy):
        with rep.steps(f"recording {condition} over ROS (Ctrl-C ends)", total) as advance:
            return run(cfg, steps, path, policy=policy, listen=listen, on_step=lambda k, e, r: advance())

    if teach == "keyboard":
        with KeyboardTeacher(cfg, step=step) as teacher:
            rep.info(f"teaching with the keyboard: {teacher.help()}; Ctrl-C ends the episode")
            _, report, lost = go(teacher)
    else:
        policy = None if listen else load_policy(teach, cfg) if teach else random_motion(cfg, motion, step, seed)
        _, report, lost = go(policy)
    out = {"episode": str(path), "steps": report.steps, "stale": report.stale, "overruns": report.overruns}
    _ros_report(rep, out | {"interrupted": report.interrupted}, lost, report, as_json)


@ros_app.command("sim")
def ros_sim(
    env: Annotated[str, typer.Option("--env", help="Simulated robot: hand|wheeled|balance, a Gymnasium id or pkg:fn.")],
    condition: Annotated[str | None, typer.Option(help="Condition of the simulated robot.")] = None,
    env_arg: EnvArgOpt = None,
    config: Annotated[Path | None, typer.Option(help="Config (signals, env and ros sections).")] = None,
    ros_config: RosConfigOpt = None,
    motion: Annotated[
        str | None,
        typer.Option(
            help="Drive itself by random motion ('uniform', 'hold', 'walk', 'return') instead of following /cmd."
        ),
    ] = None,
    step: Annotated[float, typer.Option(help="walk / hold / return parameter of the random motion.")] = 0.3,
    seed: Annotated[int, typer.Option(help="Seed of the environment and the random motion.")] = 0,
    steps: Annotated[int | None, typer.Option(help="Stop after this many steps (default: run until Ctrl-C).")] = None,
) -> None:
    """A simulated robot as a ROS node to try `dpmpb ros` on: publishes the state topics, follows the command."""
    from dpmpb.config import load_config
    from dpmpb.ros import simulate

    entry = _entry(env)
    cfg = load_config(config) if config is not None else _builtin_config(entry)
    if cfg is None:
        raise DpmpbError(f"--env {env!r} is not a built-in robot: give its --config (signals, env and ros sections)")
    cfg = _with_env_args(cfg, env_arg)
    cfg = _with_ros_section(cfg, ros_config, env if env in ("hand", "wheeled", "balance") else _builtin_task(cfg))
    if cfg.ros is None:
        raise DpmpbError(f"--env {env!r}: no topic map; give --ros-config FILE with a ros section (docs/ros.md)")
    n = simulate(entry, cfg, condition, motion, step, seed, steps)
    Reporter.terminal().info(f"simulated {n} steps")


@import_app.command("bag")
def import_bag_cmd(
    bags: Annotated[list[Path], typer.Argument(help="rosbag1 files (.bag) or rosbag2 folders (sqlite3 or MCAP).")],
    config: Annotated[Path, typer.Option(help="Config with the signals and the ros section (topic map).")],
    condition: Annotated[str, typer.Option(help="Condition (class) of these recordings.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Dataset folder: writes DATA/<condition>/<bag>.*")],
    ros_config: RosConfigOpt = None,
    fmt: Annotated[str, typer.Option("--format", help="Episode format: parquet, csv or npz.")] = "parquet",
    as_json: JsonOpt = False,
) -> None:
    """Import bags as episodes: every mapped topic resampled onto ros.period (newest message held, not interpolated)."""
    from dpmpb.bags import import_bag
    from dpmpb.config import CLASS_NAME, load_config

    if not CLASS_NAME.match(condition):
        raise DpmpbError(f"--condition {condition!r}: a condition name must match {CLASS_NAME.pattern}")
    cfg = _with_ros_section(load_config(config), ros_config)
    rep = _reporter(as_json)
    done = []
    for bag in bags:
        r = import_bag(bag, cfg, condition, output, f".{fmt}")
        stale = ", ".join(f"{t} {n}" for t, n in r.stale.items() if n) or "none"
        rep.info(f"{bag} -> {r.path}: {r.steps} steps; steps without a fresh message: {stale}")
        done.append({"bag": str(bag), "episode": str(r.path), "steps": r.steps, "stale": r.stale, "skipped": r.skipped})
    if as_json:
        _emit({"episodes": done})


@export_app.command("bag")
def export_bag_cmd(
    model_path: ModelArg,
    episode: Annotated[Path, typer.Argument(help="Episode file (recorded by dpmpb ros or imported from a bag).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Bag to write: FILE.bag or a rosbag2 folder.")],
    storage: Annotated[str, typer.Option(help="bag (rosbag1), sqlite3 or mcap (rosbag2).")] = "bag",
    ros_config: RosConfigOpt = None,
    pb: Annotated[str | None, typer.Option(help="PB to use: a class name, 'mean' or 'current' (default).")] = None,
    as_json: JsonOpt = False,
) -> None:
    """Write an episode's commands, the model's one-step predictions, PB and anomaly scores as a bag."""
    from dpmpb.bags import export_bag

    model = _ros_model(model_path, ros_config)
    p = None if pb in (None, "current") else model.initial_pb(pb)
    counts = export_bag(model, episode, output, storage, p)
    rep = _reporter(as_json)
    rep.info(f"wrote {sum(counts.values())} messages on {len(counts)} topics to {output}")
    if as_json:
        _emit({"bag": str(output), "topics": counts})


@import_app.command("lerobot")
def import_lerobot_cmd(
    root: Annotated[Path, typer.Argument(help="LeRobot v3 dataset folder (holding meta/info.json and data/).")],
    config: Annotated[Path, typer.Option(help="Config with the signals (and a lerobot section mapping features).")],
    condition_from: Annotated[
        str, typer.Option("--condition-from", help="'task', or a column constant over each episode.")
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Dataset folder: writes DATA/<condition>/<name>.*")],
    fmt: Annotated[str, typer.Option("--format", help="Episode format: parquet, csv or npz.")] = "parquet",
    as_json: JsonOpt = False,
) -> None:
    """Import a LeRobot v3 dataset: each episode, its signals read from the mapped features, under its condition."""
    from dpmpb.config import load_config
    from dpmpb.lerobot import import_lerobot

    done = import_lerobot(root, load_config(config), condition_from, output, f".{fmt}")
    rep = _reporter(as_json)
    counts: dict[str, int] = {}
    for d in done:
        counts[d.condition] = counts.get(d.condition, 0) + 1
    listed = ", ".join(f"{c} {n}" for c, n in counts.items())
    rep.info(f"{root} -> {output}: {len(done)} episodes, {sum(d.steps for d in done)} steps; per condition: {listed}")
    if as_json:
        rows = [
            {"index": d.episode_index, "episode": str(d.path), "condition": d.condition, "steps": d.steps} for d in done
        ]
        _emit({"episodes": rows, "conditions": counts})


@export_app.command("lerobot")
def export_lerobot_cmd(
    data: Annotated[Path, typer.Argument(help="Dataset folder DATA/<class>/<episode>.")],
    config: Annotated[Path, typer.Option(help="Config with the signals (and a lerobot section mapping features).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="LeRobot dataset folder to create.")],
    fps: Annotated[
        float | None, typer.Option(help="Frames per second (default: 1 / ros.period or env.period).", min=0)
    ] = None,
    as_json: JsonOpt = False,
) -> None:
    """Export a dataset folder as a LeRobot v3 dataset: the classes as tasks, the signals as float64 features."""
    from dpmpb.config import load_config
    from dpmpb.lerobot import export_lerobot

    out = export_lerobot(data, load_config(config), output, fps)
    rep = _reporter(as_json)
    rep.info(f"{data} -> {output}: {out['episodes']} episodes, {out['frames']} frames, tasks {', '.join(out['tasks'])}")
    if as_json:
        _emit(out)


def _compile_cache() -> None:
    """Keep compiled programs between runs (~/.cache/dpmpb/jax), so that a command does not recompile.

    JAX_COMPILATION_CACHE_DIR chooses another folder, DPMPB_NO_COMPILE_CACHE=1 turns it off.
    """
    import os

    if os.environ.get("DPMPB_NO_COMPILE_CACHE") == "1":
        return
    from dpmpb.fileio import cache_dir

    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(cache_dir("jax")))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")


def _expand_seeds(argv: list[str]) -> list[str]:
    """`--seeds 0 1 2` and `--seeds 0,1,2` as click's repeated `--seeds 0 --seeds 1 --seeds 2`."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] != "--seeds":
            out.append(argv[i])
            i += 1
            continue
        i += 1
        values = []
        while i < len(argv) and all(part.strip().lstrip("-").isdigit() for part in argv[i].split(",") if part):
            values += [part for part in argv[i].split(",") if part]
            i += 1
        out += [item for v in values for item in ("--seeds", v)] or ["--seeds"]
    return out


def main() -> None:
    """Entry point: run the app, turning user errors into one clean message and exit status 2."""
    _compile_cache()
    try:
        app(args=_expand_seeds(sys.argv[1:]))
    except DpmpbError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
