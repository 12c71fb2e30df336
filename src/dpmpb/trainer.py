"""The Network Trainer and structure selection.

`train(dataset, config)` does what the paper's section "Data Collection and Training of DPMPB" describes:

1. hold out a validation split by episode (stratified by class);
2. structure selection: train with `y = (s, u)`, compute the loss `L_n` of every signal on the validation episodes
   (on the training episodes only when there is no validation split: there, an LSTM with a PB per episode can
   memorise even random inputs), keep the signals with `L_n < l_thre`; the model is CTM if a control signal is
   kept, else STM;
3. retrain with the adopted output: Adam on the weights W and on the table of p_k (all start at 0) jointly;
4. report the final loss, the validation loss against predicting "no change", and whether the p_k group by class.

One epoch is one compiled `lax.scan` over its minibatches; the data stay on the device as a padded array and each
minibatch gathers its windows inside the compiled step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpmpb import images, network, pbspace
from dpmpb.anomaly import AnomalyDetector
from dpmpb.autoencoder import Autoencoder
from dpmpb.config import Config
from dpmpb.data import Dataset, Normalizer, check_columns
from dpmpb.errors import DpmpbError
from dpmpb.losses import batch_loss, persistence_mse
from dpmpb.model import Model, make_layout
from dpmpb.network import Layout, Params
from dpmpb.online import fit_episode_pbs
from dpmpb.progress import Reporter
from dpmpb.windows import dataset_windows, gather, window_index

MAX_EVAL_WINDOWS = 2048
PB_LR_FACTOR = 10.0
"""Default PB learning rate relative to the weights' (measured in benchmarks/pb_selforg.py, docs/pb.md)."""


def split_validation(dataset: Dataset, fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """(training, validation) episode indices, stratified by class.

    `round(fraction * n)` episodes of each class are held out; at least one of each class stays in training.
    """
    rng = np.random.default_rng(seed)
    train_idx, val_idx = [], []
    for cls in dataset.classes:
        members = [i for i, e in enumerate(dataset.episodes) if e.cls == cls]
        n_val = min(round(fraction * len(members)), len(members) - 1)
        chosen = set(rng.choice(members, size=n_val, replace=False).tolist()) if n_val > 0 else set()
        train_idx += [i for i in members if i not in chosen]
        val_idx += sorted(chosen)
    return sorted(train_idx), sorted(val_idx)


@dataclass
class FitResult:
    """Weights and PB table after `fit`, with the loss history."""

    params: Params
    pb: np.ndarray
    history: list[dict[str, float]]
    epoch: int
    """The epoch whose weights these are (1-based): the last, or with `train.restore_best` the best on validation."""
    mse_dims: np.ndarray
    """Per-output-dimension MSE at the end (normalised units): over the validation windows (each with its class's
    centroid PB) when there are any, else over up to `MAX_EVAL_WINDOWS` training windows."""
    scored: np.ndarray
    """The windows `(V, W, S + U)` that `mse_dims` was measured on."""

    @property
    def final_loss(self) -> float:
        """Training loss of the epoch whose weights these are."""
        return self.history[self.epoch - 1]["loss"]


@dataclass(frozen=True)
class _Hyper:
    """The static part of a training run: what the compiled epoch depends on besides array shapes."""

    layout: Layout
    n_burn: int
    width: int
    burn_loss: bool
    dropout: float
    pb_l2: float
    lr: float
    pb_lr: float
    weight_decay: float
    grad_clip: float | None

    @classmethod
    def of(cls, config: Config, layout: Layout) -> _Hyper:
        t = config.train
        return cls(
            layout,
            t.n_burn,
            t.n_burn + t.n_step + 1,
            t.burn_loss,
            t.dropout,
            t.pb_l2,
            t.lr,
            t.pb_lr or PB_LR_FACTOR * t.lr,
            t.weight_decay,
            t.grad_clip,
        )

    def optimizer(self) -> optax.GradientTransformation:
        """Adam (AdamW with weight decay) on W, Adam with its own learning rate on the p_k table."""
        w_opt = optax.adamw(self.lr, weight_decay=self.weight_decay) if self.weight_decay else optax.adam(self.lr)
        opt = optax.multi_transform({"w": w_opt, "pb": optax.adam(self.pb_lr)}, {"params": "w", "pb": "pb"})
        return optax.chain(optax.clip_by_global_norm(self.grad_clip), opt) if self.grad_clip else opt


def _loss(hp: _Hyper, state, x, index, rows, key):
    windows = gather(x, index[rows], hp.width)
    pbs = state["pb"][index[rows, 0]]
    loss, mse = batch_loss(state["params"], hp.layout, windows, pbs, hp.n_burn, hp.burn_loss, key, hp.dropout)
    penalty = hp.pb_l2 * jnp.mean(jnp.sum(state["pb"] ** 2, -1)) if hp.pb_l2 else 0.0
    return loss + penalty, (loss, mse)


@functools.partial(jax.jit, static_argnames="hp")
def _run_epoch(hp: _Hyper, state, opt_state, x, index, perm, key):
    """One epoch: a scan of Adam steps over the minibatches `perm` `(steps, batch)` of window rows."""
    opt = hp.optimizer()
    grad_fn = jax.value_and_grad(functools.partial(_loss, hp), has_aux=True)

    def one(carry, inp):
        state, opt_state = carry
        rows, k = inp
        (_, (loss, _)), grads = grad_fn(state, x, index, rows, k if hp.dropout else None)
        updates, opt_state = opt.update(grads, opt_state, state)
        return (optax.apply_updates(state, updates), opt_state), loss

    keys = jax.random.split(key, perm.shape[0])
    (state, opt_state), losses = jax.lax.scan(one, (state, opt_state), (perm, keys))
    return state, opt_state, losses.mean()


@functools.partial(jax.jit, static_argnames="hp")
def _evaluate(hp: _Hyper, state, x, index, rows):
    """Per-output-dimension MSE over the windows at `rows`, without dropout."""
    return _loss(hp, state, x, index, rows, None)[1][1]


@functools.partial(jax.jit, static_argnames="hp")
def _val_loss(hp: _Hyper, state, windows, weights):
    """(loss, per-dimension MSE) of the validation windows, each with its class's centroid PB."""
    pbs = weights @ state["pb"]
    return batch_loss(state["params"], hp.layout, windows, pbs, hp.n_burn, hp.burn_loss)


def fit(
    x: np.ndarray,
    index: np.ndarray,
    config: Config,
    layout: Layout,
    epochs: int,
    reporter: Reporter,
    label: str,
    val: tuple[np.ndarray, np.ndarray] | None = None,
) -> FitResult:
    """Train W and the p_k of the packed episodes `x` `(K, T, D)` on the windows `index` (`window_index`).

    `val`: (validation windows `(V, W, D)`, weights `(V, K)` over the training p_k that give each window's PB, its
    class centroid), scored after every epoch.
    """
    cfg = config.train
    if cfg.restore_best and val is None:
        raise DpmpbError(
            f"{label}: train.restore_best needs validation episodes, and there are none; set train.val_fraction > 0 "
            "with 2+ episodes per class, or train.restore_best: false"
        )
    hp = _Hyper.of(config, layout)
    n_windows = len(index)
    steps = max(1, math.ceil(n_windows / cfg.batch))
    rng = np.random.default_rng(cfg.seed)
    key = jax.random.PRNGKey(cfg.seed)
    key, init_key = jax.random.split(key)
    state = {"params": network.init_params(init_key, layout), "pb": jnp.zeros((x.shape[0], layout.pb_dim))}
    opt_state = hp.optimizer().init(state)
    x_dev, index_dev = jnp.asarray(x), jnp.asarray(index)
    eval_rows = jnp.asarray(np.sort(rng.permutation(n_windows)[:MAX_EVAL_WINDOWS]))
    val_dev = None if val is None else tuple(jnp.asarray(a) for a in val)
    history = []
    best = (math.inf, 0, state)
    with reporter.epochs(label, epochs) as advance:
        for epoch in range(epochs):
            perm = rng.permutation(max(n_windows, steps * cfg.batch)) % n_windows
            perm = perm[: steps * cfg.batch].reshape(steps, cfg.batch)
            key, k = jax.random.split(key)
            state, opt_state, loss = _run_epoch(hp, state, opt_state, x_dev, index_dev, jnp.asarray(perm), k)
            row = {"epoch": epoch + 1, "loss": float(loss)}
            if val_dev is not None:
                row["val_loss"] = float(_val_loss(hp, state, *val_dev)[0])
            if not np.isfinite(row["loss"]):
                raise DpmpbError(
                    f"{label}: the training loss became {row['loss']} at epoch {epoch + 1}; lower train.lr or check "
                    "the data for extreme values"
                )
            history.append(row)
            if cfg.restore_best and row["val_loss"] < best[0]:
                best = (row["val_loss"], epoch + 1, state)
            advance(row)
    chosen = len(history)
    if cfg.restore_best:
        _, chosen, state = best
        reporter.info(f"{label}: restored the weights of epoch {chosen} of {epochs}, the lowest validation loss")
    # L_n on held-out episodes: on training windows an LSTM with a PB per episode can memorise even random inputs.
    if val_dev is None:
        mse = _evaluate(hp, state, x_dev, index_dev, eval_rows)
        scored = np.asarray(gather(x_dev, index_dev[eval_rows], hp.width))
    else:
        mse, scored = _val_loss(hp, state, *val_dev)[1], val[0]
    return FitResult(state["params"], np.asarray(state["pb"]), history, chosen, np.asarray(mse), scored)


def signal_losses(config: Config, layout: Layout, mse_dims: np.ndarray) -> dict[str, float]:
    """Per-signal loss L_n: mean of the per-dimension MSE over each output signal's dimensions."""
    sl = config.slices()
    pos = {j: i for i, j in enumerate(layout.out_idx)}
    out = {}
    for s in config.ordered:
        dims = [pos[j] for j in range(sl[s.name].start, sl[s.name].stop) if j in pos]
        if dims:
            out[s.name] = float(np.mean(mse_dims[dims]))
    return out


def _no_change_loss(windows: np.ndarray, layout: Layout, n_burn: int) -> float:
    """MSE of predicting that every output stays at its last observed value, over the expansion steps."""
    idx = np.asarray(layout.out_idx)
    last = windows[:, n_burn, idx]
    return float(np.mean((windows[:, n_burn + 1 :, idx] - last[:, None]) ** 2))


def _validation(
    dataset: Dataset, train_ds: Dataset, normalizer: Normalizer, config: Config, seed: int
) -> tuple[np.ndarray, np.ndarray] | None:
    """Validation windows and, per window, weights over the training p_k that form its class centroid."""
    if not dataset.episodes:
        return None
    cfg = config.train
    width = cfg.n_burn + cfg.n_step + 1
    x, index = dataset_windows(dataset, normalizer, config, cfg.stride)
    rng = np.random.default_rng(seed + 1)
    index = index[np.sort(rng.permutation(len(index))[:MAX_EVAL_WINDOWS])]
    windows = np.stack([x[k, s : s + width] for k, s in index])
    train_cls = np.asarray([e.cls for e in train_ds.episodes])
    weights = np.zeros((len(index), len(train_cls)), np.float32)
    for row, (k, _) in enumerate(index):
        members = train_cls == dataset.episodes[k].cls
        weights[row, members] = 1.0 / members.sum()
    return windows, weights


@dataclass(frozen=True)
class Selection:
    """What structure selection found and chose."""

    losses: dict[str, float]
    """L_n of every signal: the network's loss with `y = (s, u)` (normalised units, the scored expansion steps)."""
    persistence: dict[str, float]
    """The loss of persistence (`losses.persistence_mse`) of every signal, on the same windows and steps."""
    kept: list[str]
    """The signals adopted as outputs, in `Config.ordered` order."""
    structure: str
    """`CTM` if a control signal is kept, else `STM`."""


def inferable(name: str, losses: dict[str, float], persistence: dict[str, float], config: Config) -> bool:
    """Whether structure selection keeps signal `name` in the output (`train.l_thre`, `train.inferable`).

    A signal in `train.keep`: always. A state signal: `L_n < l_thre`. A control signal, under `inferable:
    persistence` (default): also `L_n < persistence_ratio * persistence`, since a command that persistence already
    predicts (exploration by a random walk, a command held for long) can be predicted by any network without it having
    learned a policy; under `threshold`, the paper's `L_n < l_thre` alone.
    """
    t = config.train
    if name in t.keep:
        return True
    loss = losses[name]
    if loss >= t.l_thre:
        return False
    if config.signal(name).kind != "control" or t.inferable == "threshold":
        return True
    return loss < t.persistence_ratio * persistence[name]


@dataclass(frozen=True)
class _Prepared:
    """A dataset split, normalised and cut into windows for training."""

    dataset: Dataset
    """All episodes, image signals replaced by their latents."""
    autoencoders: dict[str, Autoencoder]
    """The image signals' autoencoders by signal name (empty without image signals)."""
    train_ds: Dataset
    val_ds: Dataset
    normalizer: Normalizer
    x: np.ndarray
    index: np.ndarray
    val: tuple[np.ndarray, np.ndarray] | None


def _prepare(dataset: Dataset, config: Config, reporter: Reporter) -> _Prepared:
    cfg = config.train
    if not dataset.episodes:
        raise DpmpbError("no episodes to train on")
    check_columns(dataset, config)
    train_idx, val_idx = split_validation(dataset, cfg.val_fraction, cfg.seed)
    # Image signals (SPEC 11): their autoencoders first, on the same split, then every episode with its latents.
    autoencoders, dataset = images.prepare(dataset, config, train_idx, val_idx, reporter)
    train_ds, val_ds = dataset.subset(train_idx), dataset.subset(val_idx)
    normalizer = Normalizer.fit(train_ds, config)
    x, index = dataset_windows(train_ds, normalizer, config, cfg.stride)
    val = _validation(val_ds, train_ds, normalizer, config, cfg.seed)
    reporter.info(
        f"{len(train_ds.episodes)} training episodes ({train_ds.steps} steps), {len(val_ds.episodes)} validation, "
        f"classes: {', '.join(dataset.classes)}"
    )
    marked = sum(int(e.disturbed.sum()) for e in train_ds.episodes if e.disturbed is not None)
    if marked:
        every = window_index(np.asarray([len(e) for e in train_ds.episodes]), cfg.n_burn + cfg.n_step + 1, cfg.stride)
        reporter.info(
            f"{marked} rows marked disturbed: {len(every) - len(index)} of {len(every)} training windows, those that "
            "would predict them, left out"
        )
    return _Prepared(dataset, autoencoders, train_ds, val_ds, normalizer, x, index, val)


def _persistence(config: Config, scored: np.ndarray) -> dict[str, float]:
    """Persistence loss of every signal on the windows `scored` `(V, W, S + U)`."""
    t = config.train
    full = make_layout(config, [s.name for s in config.ordered])
    return signal_losses(config, full, persistence_mse(scored, config.s_dim, t.n_burn, t.burn_loss))


def _select(data: _Prepared, config: Config, reporter: Reporter) -> Selection:
    """Structure selection: train with `y = (s, u)`, measure L_n and persistence, keep the inferable signals."""
    cfg = config.train
    names = [s.name for s in config.ordered]
    full = make_layout(config, names)
    epochs = cfg.select_epochs or cfg.epochs
    sel = fit(data.x, data.index, config, full, epochs, reporter, "structure selection", data.val)
    losses = signal_losses(config, full, sel.mse_dims)
    persistence = _persistence(config, sel.scored)
    if data.val is None:
        reporter.warn(
            "no validation episodes: L_n is measured on the training episodes, which can hide that a "
            "control input is unpredictable; keep train.val_fraction > 0 and 2+ episodes per class"
        )
    kept = [n for n in names if inferable(n, losses, persistence, config)]
    for n in cfg.keep:
        if losses[n] >= cfg.l_thre:
            reporter.info(
                f"{n!r} kept in the output by train.keep although its L_n {losses[n]:.3f} >= l_thre {cfg.l_thre}"
            )
    if not any(config.signal(n).kind != "control" for n in kept):
        raise DpmpbError(
            f"structure selection kept no state signal (L_n: {_fmt(losses)}, l_thre {cfg.l_thre}); the data may "
            "be too noisy or too short, or train.l_thre too low"
        )
    structure = "CTM" if any(config.signal(n).kind == "control" for n in kept) else "STM"
    return Selection(losses, persistence, kept, structure)


def structure_selection(dataset: Dataset, config: Config, reporter: Reporter | None = None) -> Selection:
    """Structure selection alone, as `train` runs it first (the same split, windows and seed), without the rest."""
    reporter = reporter or Reporter.quiet()
    return _select(_prepare(dataset, config, reporter), config, reporter)


def unavailable_terms(config: Config, selection: Selection | None, kept: list[str]) -> list[str]:
    """One line for every objective term that a model predicting `kept` cannot serve: what, why and what to do.

    A `control.objective` term on a state signal needs the model to predict that signal (the Controller refuses it
    otherwise); an `online.objective` term needs its signal predicted whatever its kind (it scores the model's own
    rollout, in which a control that is not an output is data that p cannot move).
    """
    t = config.train
    lines = []
    for section, terms, user in (
        ("control", config.control.objective, "the Controller"),
        ("online", config.online.objective, "the Online PB Updater"),
    ):
        for i, term in enumerate(terms):
            sig = config.signal(term.signal)
            if term.signal in kept or (section == "control" and sig.kind == "control"):
                continue
            if selection is None:
                why, fix = f"train.structure: {t.structure}", "set train.structure: CTM (or auto)"
            else:
                loss, base = selection.losses[term.signal], selection.persistence[term.signal]
                if loss >= t.l_thre:
                    why = f"L_n {loss:.3f} >= l_thre {t.l_thre}"
                    fix = (
                        f"raise train.l_thre above {loss:.3f}, train longer or larger, record data from which "
                        f"{term.signal!r} follows, or fix the output with train.structure"
                    )
                    if sig.kind != "control":
                        fix = f"list {term.signal!r} in train.keep (always an output, whatever its L_n), " + fix
                else:
                    why = f"L_n {loss:.3f} is not below {t.persistence_ratio} x its persistence loss {base:.3f}"
                    fix = "set train.inferable: threshold or a larger train.persistence_ratio, or train.structure"
            lines.append(
                f"{section}.objective[{i}] ({term.term} {term.signal}): structure selection left {sig.kind} signal "
                f"{term.signal!r} out of the output ({why}), so the model will not predict it and {user} will "
                f"refuse this term; {fix}"
            )
    return lines


def train(dataset: Dataset, config: Config, reporter: Reporter | None = None) -> Model:
    """Structure selection (unless `train.structure` fixes it), then the final training; returns the model.

    After structure selection, an objective term the adopted output cannot serve (`unavailable_terms`) is a warning,
    or, with `train.require_targets`, a `DpmpbError` before the final training starts.
    """
    reporter = reporter or Reporter.quiet()
    cfg = config.train
    data = _prepare(dataset, config, reporter)
    states, controls = [s.name for s in config.states], [s.name for s in config.controls]
    selection = None
    if cfg.structure == "auto":
        selection = _select(data, config, reporter)
        kept, structure, losses = selection.kept, selection.structure, selection.losses
    else:
        kept = states + (controls if cfg.structure == "CTM" else [])
        structure, losses = cfg.structure, {}
    dropped = [n for n in states if n not in kept]
    reporter.structure(
        losses,
        kept,
        structure,
        cfg.l_thre,
        selection.persistence if selection else None,
        cfg.persistence_ratio if cfg.inferable == "persistence" else None,
    )
    for n in dropped:
        reporter.warn(f"state signal {n!r} is not predicted (L_n >= l_thre): it stays an input, cannot be a target")
    missing = unavailable_terms(config, selection, kept)
    if missing and cfg.require_targets:
        raise DpmpbError(
            "structure selection left out signals the objectives need (train.require_targets: true):\n  "
            + "\n  ".join(missing)
        )
    for line in missing:
        reporter.warn(line)

    layout = make_layout(config, kept)
    result = fit(data.x, data.index, config, layout, cfg.epochs, reporter, f"training ({structure})", data.val)
    if not losses:
        losses = signal_losses(config, layout, result.mse_dims)
    train_ds, val = data.train_ds, data.val
    labels = [e.cls for e in train_ds.episodes]
    cons = pbspace.consistency(result.pb, labels)
    report: dict[str, Any] = {
        "final_loss": result.final_loss,
        "pb_consistency": cons.as_dict(),
        "validation_episodes": [e.name for e in data.val_ds.episodes],
        "dropped_states": dropped,
        "persistence": selection.persistence if selection else _persistence(config, result.scored),
        "inferable": {"rule": cfg.inferable, "l_thre": cfg.l_thre, "persistence_ratio": cfg.persistence_ratio},
        "history": result.history,
        "epoch": result.epoch,
    }
    if val is not None:
        report["val_loss"] = result.history[result.epoch - 1]["val_loss"]
        report["no_change_loss"] = _no_change_loss(val[0], layout, cfg.n_burn)
    model = Model(
        config=config,
        params=result.params,
        normalizer=data.normalizer,
        pb=result.pb,
        episodes=[e.name for e in train_ds.episodes],
        episode_classes=labels,
        p=result.pb.mean(0),
        structure=structure,
        outputs=[s.name for s in config.ordered if s.name in kept],
        losses=losses,
        report=report,
        autoencoders=data.autoencoders,
    )
    detector, source = calibrate_anomaly(model, data.dataset)
    detector.store()
    report["anomaly_calibration"] = source
    reporter.summary(model)
    if cons.low:
        reporter.warn(
            "the p_k do not group well by class (leave-one-out accuracy "
            f"{_num(cons.loo_accuracy)}, silhouette {_num(cons.silhouette)}): PB may be coding episodes, not "
            "conditions. Try train.pb_l2 (e.g. 0.01), a larger train.pb_lr, train.weight_decay, train.dropout, "
            "a shorter train.n_step, a smaller network, or more episodes per condition (docs/pb.md)."
        )
    return model


def calibrate_anomaly(model: Model, dataset: Dataset) -> tuple[AnomalyDetector, str]:
    """The Anomaly Detector as training calibrates it; returns (detector, what it was calibrated on).

    On `dataset`'s validation episodes, each with a p fitted to it (W frozen): errors on training windows underestimate
    what the robot will see. Without validation episodes, on the training episodes with their own p_k.
    """
    val = set(model.report.get("validation_episodes", []))
    held_out = [e for e in dataset.episodes if e.name in val]
    if held_out:
        pbs = list(fit_episode_pbs(model, held_out))
        detector = AnomalyDetector.calibrate(model, held_out, pbs)
        return detector, f"{len(held_out)} validation episodes, each with a fitted p"
    by_name = dict(zip(model.episodes, model.pb, strict=True))
    train = [e for e in dataset.episodes if e.name in by_name]
    detector = AnomalyDetector.calibrate(model, train, [by_name[e.name] for e in train])
    return detector, f"{len(train)} training episodes with their own p_k (no validation split: optimistic)"


def _fmt(losses: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:.3f}" for k, v in losses.items())


def _num(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"
