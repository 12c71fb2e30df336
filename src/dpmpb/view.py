"""A live view in Rerun (`--view rerun` shows it in the Rerun viewer, `--view rerun:FILE.rrd` saves it).

Per step, on the timeline `step` (and `time`, robot seconds):

- `pb/map`: the trained `p_k` (one colour per class; PCA to 2-D when `pb_dim > 2`, as `plot-pb` draws it) and the
  current `p` with its trajectory so far;
- `condition`: the recognised class and its distance, as a text log entry whenever it changes;
- `signals/<signal>/<i>/observed` and `.../predicted`: every dimension of every state signal against the model's
  one-step prediction of it;
- `anomaly/all` and `anomaly/<signal>`: the anomaly scores, with their thresholds under `anomaly/threshold/...`;
- `camera/<signal>/observed` and `camera/<signal>/predicted`: an image signal's frame and the model's one-step
  prediction of it, its predicted latent decoded by the signal's autoencoder.

Rerun's usage analytics are switched off (`rerun analytics disable`) before a viewer is started; a saved recording
starts none. `rerun-sdk` is an optional extra: `pip install 'dpmpb[view]'`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np

from dpmpb import pbspace
from dpmpb.errors import ConfigError

_COLOURS = np.array(
    [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75], [227, 119, 194]],
    np.uint8,
)


def parse(spec: str | None) -> tuple[str, Path | None] | None:
    """`--view` value -> (kind, file or None): `rerun` (a viewer) or `rerun:FILE.rrd` (saved); None: no view."""
    if spec is None:
        return None
    kind, _, path = spec.partition(":")
    if kind != "rerun":
        raise ConfigError(f"--view {spec!r}: use rerun (a live viewer) or rerun:FILE.rrd (save a recording)")
    if path and not path.endswith(".rrd"):
        raise ConfigError(f"--view {spec!r}: a Rerun recording is a .rrd file")
    return kind, Path(path) if path else None


def _rerun():
    try:
        import rerun
    except ImportError:
        raise ConfigError(
            "--view rerun needs the Rerun SDK: pip install 'dpmpb[view]' (or pip install rerun-sdk)"
        ) from None
    return rerun


def disable_analytics() -> None:
    """`rerun analytics disable`: the viewer then sends no usage data (the setting persists for this user)."""
    import sys

    cli = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    subprocess.run([cli, "analytics", "disable"], capture_output=True, check=False, timeout=30)


class RerunView:
    """Logs a run to Rerun (see the module docstring); `step` once per step, `close` at the end."""

    def __init__(self, spec: str, model, application: str = "dpmpb"):
        _, path = parse(spec)
        rr = _rerun()
        self.rr, self.model, self.path = rr, model, path
        self.rec = rr.RecordingStream(application)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(path))
        else:
            disable_analytics()
            self.rec.spawn()
        self._origin, self._axes = pbspace.pca(model.pb, 2)
        classes = model.classes
        colours = [_COLOURS[classes.index(c) % len(_COLOURS)] for c in model.episode_classes]
        self.rec.log(
            "pb/map/trained",
            rr.Points2D(self._project(model.pb), colors=np.stack(colours), labels=model.episode_classes, radii=0.02),
            static=True,
        )
        self._trajectory: list[np.ndarray] = []
        self._condition: str | None = None
        self._states = [s for s in model.config.states]

    def _project(self, p: np.ndarray) -> np.ndarray:
        return (np.atleast_2d(p) - self._origin) @ self._axes.T

    def step(
        self,
        k: int,
        t: float,
        p: np.ndarray | None = None,
        condition: str | None = None,
        distance: float | None = None,
        observed: np.ndarray | None = None,
        prediction: dict[str, np.ndarray] | None = None,
        scores: dict[str, float] | None = None,
        thresholds: dict[str, float] | None = None,
        frames: dict[str, np.ndarray] | None = None,
        predicted_frames: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Log one step: `observed` is `s` `(S,)`, `prediction` signal -> values, `scores` `_all`/signal -> d.

        `frames` / `predicted_frames`: image signal -> its observed / predicted frame `(H, W, C)` uint8.
        """
        rr, rec = self.rr, self.rec
        for kind, given in (("observed", frames), ("predicted", predicted_frames)):
            for name, frame in (given or {}).items():
                frame = np.asarray(frame, np.uint8)
                rec.log(f"camera/{name}/{kind}", rr.Image(frame[..., 0] if frame.shape[-1] == 1 else frame))
        rec.set_time("step", sequence=k)
        rec.set_time("time", duration=float(t))
        if p is not None:
            xy = self._project(np.asarray(p, np.float64))[0]
            self._trajectory.append(xy)
            rec.log("pb/map/current", rr.Points2D([xy], radii=0.04, labels=["p"]))
            if len(self._trajectory) > 1:
                rec.log("pb/map/trajectory", rr.LineStrips2D([np.stack(self._trajectory)]))
        if condition is not None and condition != self._condition:
            text = condition if distance is None else f"{condition} (distance {distance:.3f})"
            rec.log("condition", rr.TextLog(text))
            self._condition = condition
        if observed is not None:
            i = 0
            for sig in self._states:
                for d in range(sig.dim):
                    rec.log(f"signals/{sig.name}/{d}/observed", rr.Scalars(float(observed[i + d])))
                i += sig.dim
        for name, values in (prediction or {}).items():
            for d, v in enumerate(np.asarray(values).ravel()):
                rec.log(f"signals/{name}/{d}/predicted", rr.Scalars(float(v)))
        for name, d in (scores or {}).items():
            label = "all" if name == "_all" else name
            rec.log(f"anomaly/{label}", rr.Scalars(float(d)))
            if thresholds and name in thresholds:
                rec.log(f"anomaly/threshold/{label}", rr.Scalars(float(thresholds[name])))

    def close(self) -> None:
        """Flush the recording (and finish the file)."""
        self.rec.flush()
        if self.path is not None:
            self.rec.disconnect()


def runner_step(view: RerunView, runner, k: int, extra: dict, detector=None) -> None:
    """Log the step a `Runner` just ran (its `on_step` hook): observation, prediction, PB, class, scores."""
    from dpmpb.runtime import step_outputs

    model = view.model
    scores, prediction = step_outputs(model, runner, extra)
    p = runner.p
    limits = {}
    if detector is not None and scores:
        limits = {g: c.threshold for g, c in detector.calibration_for(p)[1].items()}
    condition, distance = (None, None) if p is None else model.recognize(p)
    observed = np.asarray(runner.log.rows[-1][: model.config.s_dim])
    frames = {name: f[-1] for name, f in runner.log.frames.items() if f}
    predicted = {}
    if runner.prediction is not None:
        row = np.asarray(runner.prediction)
        latents = {n: row[sl] for n, sl in model.output_slices().items()}
        predicted = {n: f[0] for n, f in decoded_frames(model, latents).items()}
    view.step(k, extra.get("time", k), p, condition, distance, observed, prediction, scores, limits, frames, predicted)


def decoded_frames(model, latents: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Image signal -> frames `(N, H, W, C)` uint8 decoded from its latents `(N, latent)` (or `(latent,)`).

    `latents` may hold any signals: those that are not image signals with an autoencoder are left out.
    """
    out = {}
    for name, z in latents.items():
        if name in model.autoencoders:
            out[name] = model.autoencoders[name].decode(np.atleast_2d(np.asarray(z, np.float32)))
    return out
