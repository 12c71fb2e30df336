"""The model file: one safetensors file (no pickle) holding everything a trained DPMPB needs.

Tensors: `params/<layer>/...` (weights W), `pb/table` `(K, P)`, `pb/current` `(P,)`, `norm/mean`, `norm/std`,
`anomaly/...` once calibrated, and `ae/<image signal>/...` (the autoencoder of each image signal, SPEC section 11).
Metadata (strings): the format name and version, the config (JSON), structure, output signals, episode names and
classes, per-signal losses L_n, the training report, and each autoencoder's layout and figures (`autoencoders`).
Version 2 added the autoencoders; a version-1 file (none) still loads.
Writes are atomic (temporary file, then rename). Loading checks the format, version, keys and shapes, and says what
is wrong with a truncated, foreign or mismatched file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from dpmpb import __version__, network
from dpmpb import autoencoder as ae_net
from dpmpb.autoencoder import AELayout, Autoencoder
from dpmpb.config import config_from_dict
from dpmpb.data import Normalizer
from dpmpb.errors import ConfigError, ModelFileError
from dpmpb.fileio import atomic_write
from dpmpb.model import Model, make_layout

FORMAT = "dpmpb-model"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
"""Versions this dpmpb reads: 1 (no autoencoders) and 2."""


def flatten_params(params: Any, prefix: str = "params") -> dict[str, np.ndarray]:
    """Pytree of dicts and lists -> `{"params/enc/0/w": leaf, ...}` (leaves as they are)."""
    out: dict[str, np.ndarray] = {}
    if isinstance(params, dict):
        for k, v in params.items():
            out.update(flatten_params(v, f"{prefix}/{k}"))
    elif isinstance(params, list | tuple):
        for i, v in enumerate(params):
            out.update(flatten_params(v, f"{prefix}/{i}"))
    else:
        out[prefix] = params
    return out


def unflatten_like(template: Any, tensors: dict[str, np.ndarray], prefix: str = "params") -> Any:
    """Rebuild a pytree shaped like `template` from flat tensors (keys and shapes already checked)."""
    if isinstance(template, dict):
        return {k: unflatten_like(v, tensors, f"{prefix}/{k}") for k, v in template.items()}
    if isinstance(template, list | tuple):
        return [unflatten_like(v, tensors, f"{prefix}/{i}") for i, v in enumerate(template)]
    return tensors[prefix]


def _expected_params(model_layout) -> dict[str, tuple[int, ...]]:
    shapes = jax.eval_shape(lambda: network.init_params(jax.random.PRNGKey(0), model_layout))
    return {k: tuple(v.shape) for k, v in flatten_params(shapes).items()}


def _ae_template(layout: AELayout) -> Any:
    return jax.eval_shape(lambda: ae_net.init_params(jax.random.PRNGKey(0), layout))


def save_model(model: Model, path: str | Path) -> None:
    """Write `model` to `path` (atomically: a crash leaves the old file or the new one)."""
    from safetensors.numpy import save_file

    path = Path(path)
    tensors = {k: np.asarray(v, np.float32) for k, v in flatten_params(model.params).items()}
    tensors["pb/table"] = np.asarray(model.pb, np.float32)
    tensors["pb/current"] = np.asarray(model.p, np.float32)
    tensors["norm/mean"] = np.asarray(model.normalizer.mean, np.float32)
    tensors["norm/std"] = np.asarray(model.normalizer.std, np.float32)
    for k, v in model.anomaly.items():
        tensors[f"anomaly/{k}"] = np.asarray(v, np.float32)
    for name, ae in model.autoencoders.items():
        tensors.update({k: np.asarray(v, np.float32) for k, v in flatten_params(ae.params, f"ae/{name}").items()})
    meta = {
        "format": FORMAT,
        "format_version": str(FORMAT_VERSION),
        "dpmpb_version": __version__,
        "config": json.dumps(model.config.model_dump(mode="json")),
        "structure": model.structure,
        "outputs": json.dumps(model.outputs),
        "episodes": json.dumps(model.episodes),
        "episode_classes": json.dumps(model.episode_classes),
        "losses": json.dumps(model.losses),
        "report": json.dumps(model.report),
        "autoencoders": json.dumps(
            {name: {"layout": ae.layout.as_dict(), "report": ae.report} for name, ae in model.autoencoders.items()}
        ),
    }
    tensors = {k: np.ascontiguousarray(v) for k, v in tensors.items()}
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=meta))


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as err:  # safetensors raises SafetensorError, OSError or ValueError for bad files
        size = path.stat().st_size
        raise ModelFileError(
            f"{path}: not a readable dpmpb model file ({size} bytes; {type(err).__name__}: {err}). It may be "
            "truncated (an interrupted copy) or another kind of file; retrain or restore it."
        ) from None
    return tensors, meta


def load_model(path: str | Path) -> Model:
    """Read a model file, checking format, version, keys and shapes."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: model file not found")
    tensors, meta = _read(path)
    if meta.get("format") != FORMAT:
        raise ModelFileError(
            f"{path}: a safetensors file, but not a dpmpb model (format {meta.get('format')!r}); "
            "give a file written by `dpmpb train`"
        )
    try:
        version = int(meta.get("format_version", ""))
    except ValueError:
        raise ModelFileError(f"{path}: unreadable format_version {meta.get('format_version')!r}") from None
    if version not in READABLE_VERSIONS:
        raise ModelFileError(
            f"{path}: model format version {version}, but this dpmpb (v{__version__}) reads versions "
            f"{', '.join(map(str, READABLE_VERSIONS))}; retrain the model or use the dpmpb version that wrote it "
            f"({meta.get('dpmpb_version', 'unknown')})"
        )
    try:
        fields = {k: json.loads(meta[k]) for k in ("config", "outputs", "episodes", "episode_classes", "losses")}
        report = json.loads(meta.get("report", "{}"))
        structure = meta["structure"]
    except (KeyError, json.JSONDecodeError) as err:
        raise ModelFileError(f"{path}: metadata entry {err} is missing or corrupt") from None
    try:
        config = config_from_dict(fields["config"], f"{path} (embedded config)")
    except ConfigError as err:
        raise ModelFileError(str(err)) from None
    unknown = [s for s in fields["outputs"] if s not in {x.name for x in config.signals}]
    if unknown:
        raise ModelFileError(f"{path}: output signal(s) {unknown} are not in the embedded config")
    layout = make_layout(config, fields["outputs"])
    n_ep = len(fields["episodes"])
    expected = _expected_params(layout)
    expected.update(
        {
            "pb/table": (n_ep, layout.pb_dim),
            "pb/current": (layout.pb_dim,),
            "norm/mean": (layout.x_dim,),
            "norm/std": (layout.x_dim,),
        }
    )
    missing = [k for k in expected if k not in tensors]
    if missing:
        raise ModelFileError(f"{path}: missing tensor(s) {', '.join(missing[:5])}; the file is incomplete or foreign")
    for k, shape in expected.items():
        if tuple(tensors[k].shape) != shape:
            raise ModelFileError(
                f"{path}: tensor {k!r} has shape {tuple(tensors[k].shape)} but the embedded config needs {shape}"
            )
    layouts, ae_reports = _ae_layouts(path, meta, config)
    ae_expected = {}
    for name, lay in layouts.items():
        ae_expected.update({k: tuple(v.shape) for k, v in flatten_params(_ae_template(lay), f"ae/{name}").items()})
        absent = [k for k in ae_expected if k.startswith(f"ae/{name}/") and k not in tensors]
        if absent:
            raise ModelFileError(
                f"{path}: the autoencoder of image signal {name!r} is incomplete: missing tensor(s) "
                f"{', '.join(absent[:4])}{' ...' if len(absent) > 4 else ''}; the file was cut short or rewritten by "
                "something else: retrain, or restore it"
            )
    for k, shape in ae_expected.items():
        if tuple(tensors[k].shape) != shape:
            raise ModelFileError(
                f"{path}: tensor {k!r} has shape {tuple(tensors[k].shape)} but its autoencoder's layout needs {shape}"
            )
    extra = [k for k in tensors if k not in expected and k not in ae_expected and not k.startswith("anomaly/")]
    if extra:
        raise ModelFileError(f"{path}: unexpected tensor(s) {', '.join(extra[:5])}")
    if len(fields["episode_classes"]) != n_ep:
        raise ModelFileError(f"{path}: {n_ep} episodes but {len(fields['episode_classes'])} episode classes")
    template = jax.eval_shape(lambda: network.init_params(jax.random.PRNGKey(0), layout))
    params = jax.tree.map(np.asarray, unflatten_like(template, tensors))
    return Model(
        config=config,
        params=params,
        normalizer=Normalizer(tensors["norm/mean"], tensors["norm/std"]),
        pb=tensors["pb/table"],
        episodes=fields["episodes"],
        episode_classes=fields["episode_classes"],
        p=tensors["pb/current"],
        structure=structure,
        outputs=fields["outputs"],
        losses=fields["losses"],
        report=report,
        anomaly={k.removeprefix("anomaly/"): v for k, v in tensors.items() if k.startswith("anomaly/")},
        autoencoders={name: _autoencoder(lay, tensors, name, ae_reports[name]) for name, lay in layouts.items()},
    )


def _autoencoder(layout: AELayout, tensors: dict[str, np.ndarray], name: str, report: dict) -> Autoencoder:
    params = unflatten_like(_ae_template(layout), tensors, f"ae/{name}")
    return Autoencoder(layout, jax.tree.map(np.asarray, params), report)


def _ae_layouts(path: Path, meta: dict[str, str], config) -> tuple[dict[str, AELayout], dict[str, Any]]:
    """(image signal -> its autoencoder's layout, -> its report), from the metadata, checked against the config."""
    try:
        entries = json.loads(meta.get("autoencoders", "{}"))
        layouts = {name: AELayout.from_dict(entry["layout"]) for name, entry in entries.items()}
        reports = {name: dict(entry.get("report", {})) for name, entry in entries.items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
        raise ModelFileError(f"{path}: metadata entry 'autoencoders' is corrupt ({err}); retrain the model") from None
    images = {s.name: s for s in config.images}
    unknown = sorted(set(layouts) - set(images))
    if unknown:
        raise ModelFileError(f"{path}: autoencoder(s) for {', '.join(unknown)}, not an image signal of the config")
    for name, sig in images.items():
        if name not in layouts:
            raise ModelFileError(
                f"{path}: image signal {name!r} has no autoencoder in the file (no ae/{name}/ part); the file is "
                "incomplete or foreign: retrain the model"
            )
        why = layouts[name].mismatch(sig)
        if why:
            raise ModelFileError(f"{path}: the autoencoder of {name!r} does not fit the embedded config: {why}")
    return layouts, reports
