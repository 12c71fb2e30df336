"""Moving only p: the Online PB Updater, recognition of the current condition, and offline PB fitting.

All three take the trainer's window loss and differentiate it with respect to `p` alone, the weights W frozen:

- `OnlinePBUpdater`: a FIFO buffer of the newest `n_max` steps; once it holds `n_thre`, every new step runs `epochs`
  steps of MomentumSGD on `p` over `batch` windows drawn from the buffer. The buffer is a fixed-size array whose
  valid part is given by a count, so the compiled update never recompiles inside a loop.
- recognition: the class of the nearest trained `p_k` centroid, and its distance, after every step.
- `fit_pb`: the same loss over all windows of whole episodes, Adam, many steps (a new condition, offline).

The update loss can take extra terms on the model's own rollout: the paper's motion-style update,
`L = |s_data - s_pred| + w1 |u_pred[3:T] - u_pred[2:T-1]|` with `w1 < 0`, maximises the predicted control velocity
while still predicting the data. They come from `online.objective` (the control objective's terms, `objectives.py`)
or from a Python callable (`extra`). The own rollout of a buffer window `x[0 .. W-1]` starts from its first row,
observed, with a zero LSTM state; every later row is the model's prediction (its states fed back, and its controls
too for a CTM). Terms see it as an objectives `Rollout` whose row `k` is the window's row `k`:

- `s` `(W, S)`: row 0 the observed `s[0]`, rows `1 .. W-1` the predicted `s[1] .. s[W-1]` (a state the model does
  not predict is held at `s[0]`, as in control);
- `u` `(W, U)`: row 0 the observed `u[0]`, rows `1 .. W-1` the predicted `u[1] .. u[W-1]` (a CTM);
- `var`: the predicted variances (mean-variance models), `t = 0`: periodic masks count from the window's first row.

So the horizon of a term is `W - 1 = n_burn + n_step` rows (`online.n_burn`, `online.n_step`), a `smooth` term on a
control with `start: 1` is the paper's `u_pred[k+1] - u_pred[k]` over the predicted controls only, and a `target`
needs its `ref` in the config (no caller passes one). A term on a signal the model does not predict cannot depend on
`p` and is refused (for a control: an STM, whose rollout takes the recorded controls).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpmpb.config import OnlineConfig
from dpmpb.data import Dataset, Episode, read_table, write_table
from dpmpb.errors import ConfigError, DataError
from dpmpb.losses import batch_loss
from dpmpb.model import Model
from dpmpb.network import Layout, Params, expand
from dpmpb.objectives import Refs, Rollout, TermsObjective, objective_from_terms
from dpmpb.windows import dataset_windows, gather, window_index

FIT_BATCH = 512
EPISODE_FIT_BATCH = 64
"""Windows per step when each episode gets its own p (`fit_episode_pbs`: the anomaly calibration's p per validation
episode). A 64-window batch fits what the full batch fits (tests/test_online.py) at a quarter of the work or less."""

RolloutTerm = Callable[[jax.Array, jax.Array | None], jax.Array]
"""An extra update-loss term: f(predicted outputs `(T, N_out)`, variances or None) -> scalar, where the prediction is
the model's own rollout over a buffer window from its first row (controls fed back for a CTM)."""


# -- offline fitting ---------------------------------------------------------------------------------------
def _fit_core(params, layout, x, index, rows, p0, lr, n_burn, width, burn_loss):
    opt = optax.adam(lr)

    def loss(p, r):
        windows = gather(x, index[r], width)
        return batch_loss(params, layout, windows, jnp.broadcast_to(p, (len(r), p.shape[0])), n_burn, burn_loss)[0]

    def one(carry, r):
        p, opt_state = carry
        value, g = jax.value_and_grad(loss)(p, r)
        updates, opt_state = opt.update(g, opt_state, p)
        return (optax.apply_updates(p, updates), opt_state), value

    (p, _), values = jax.lax.scan(one, (p0, opt.init(p0)), rows)
    return p, values


_fit_loop = jax.jit(_fit_core, static_argnames=("layout", "n_burn", "width", "burn_loss"))


@functools.partial(jax.jit, static_argnames=("layout", "n_burn", "width", "burn_loss"))
def _fit_each(params, layout, x, index, rows, p0, lr, n_burn, width, burn_loss):
    """`_fit_core` for several p at once: `rows` `(K, epochs, B)` and `p0` `(K, P)`, one fit per leading row."""
    return jax.vmap(lambda r, p: _fit_core(params, layout, x, index, r, p, lr, n_burn, width, burn_loss))(rows, p0)


def _initial_pb(model: Model, init: str | np.ndarray | None) -> np.ndarray:
    init = model.config.online.init if init is None else init
    return model.initial_pb(init) if isinstance(init, str) else np.asarray(init)


def _fit_call(fit, model: Model, x, index, rows, p0, lr: float):
    """`_fit_loop` or `_fit_each` on the model's weights and training window."""
    t = model.config.train
    args = (jnp.asarray(x), jnp.asarray(index), jnp.asarray(rows), jnp.asarray(p0, jnp.float32), jnp.float32(lr))
    return fit(model.params, model.layout, *args, t.n_burn, t.n_burn + t.n_step + 1, t.burn_loss)


def fit_pb(
    model: Model,
    dataset: Dataset,
    epochs: int | None = None,
    lr: float = 0.01,
    init: str | np.ndarray | None = None,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Fit one p to all windows of `dataset`'s episodes with W frozen (Adam, `epochs` steps).

    Returns (p `(P,)`, loss per step). `init`: 'mean', 'zeros', a class name or a vector (default: online.init).
    """
    cfg = model.config
    epochs = epochs or cfg.online.fit_epochs
    x, index = dataset_windows(dataset, model.normalizer, cfg)
    rng = np.random.default_rng(seed)
    batch = min(len(index), FIT_BATCH)
    rows = np.stack([rng.permutation(len(index))[:batch] for _ in range(epochs)]).astype(np.int32)
    p, values = _fit_call(_fit_loop, model, x, index, rows, _initial_pb(model, init), lr)
    return np.asarray(p), np.asarray(values)


def fit_episode_pbs(
    model: Model,
    episodes: list[Episode],
    epochs: int | None = None,
    lr: float = 0.01,
    batch: int = EPISODE_FIT_BATCH,
    seed: int = 0,
) -> np.ndarray:
    """One p per episode, each fitted to its own episode's windows with W frozen: `(len(episodes), P)`.

    What `fit_pb` does for a dataset of one episode, for all of them in one compiled call (Adam from online.init,
    `epochs` steps), with `batch` windows of the episode per step (all of them when it has fewer).
    """
    cfg = model.config
    epochs = epochs or cfg.online.fit_epochs
    width = cfg.train.n_burn + cfg.train.n_step + 1
    x, index = dataset_windows(Dataset(list(episodes)), model.normalizer, cfg)
    own = [np.flatnonzero(index[:, 0] == k) for k in range(len(episodes))]
    for e, rows in zip(episodes, own, strict=True):
        if not len(rows):
            raise DataError(
                f"episode {e.name!r} ({len(e)} steps) has no window of {width} rows (n_burn + n_step + 1) free of "
                "disturbed rows: it cannot have a p of its own; leave it out or record it longer"
            )
    b = min(batch, min(len(rows) for rows in own))
    rng = np.random.default_rng(seed)
    rows = np.stack([np.stack([rng.permutation(r)[:b] for _ in range(epochs)]) for r in own]).astype(np.int32)
    p0 = _initial_pb(model, None)
    p0 = np.broadcast_to(p0, (len(episodes), len(p0)))
    return np.asarray(_fit_call(_fit_each, model, x, index, rows, p0, lr)[0])


@functools.partial(jax.jit, static_argnames=("layout", "n_burn", "width"))
def _windows_loss(params, layout, x, index, p, n_burn, width):
    windows = gather(x, index, width)
    return batch_loss(params, layout, windows, jnp.broadcast_to(p, (index.shape[0], p.shape[0])), n_burn)[0]


def prediction_loss(model: Model, episodes: Dataset | Episode, p: np.ndarray) -> float:
    """Mean window loss of `p` over every window of the episodes (the trainer's loss, normalised units)."""
    dataset = episodes if isinstance(episodes, Dataset) else Dataset([episodes])
    cfg = model.config.train
    width = cfg.n_burn + cfg.n_step + 1
    x, index = dataset_windows(dataset, model.normalizer, model.config)
    loss = _windows_loss(
        model.params, model.layout, jnp.asarray(x), jnp.asarray(index), jnp.asarray(p, jnp.float32), cfg.n_burn, width
    )
    return float(loss)


# -- the online updater ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _UpdateSpec:
    """The static part of the compiled update."""

    layout: Layout
    n_max: int
    n_burn: int
    width: int
    batch: int
    epochs: int
    lr: float
    momentum: float
    rollout_weight: float
    extra: RolloutTerm | None
    objective: TermsObjective | None
    """`online.objective` resolved (its references are passed to `_update`, not held here)."""

    def optimizer(self) -> optax.GradientTransformation:
        """MomentumSGD, as in the paper."""
        return optax.sgd(self.lr, momentum=self.momentum or None)


def own_rollout(layout: Layout, window: jax.Array, mean: jax.Array, var: jax.Array | None) -> Rollout:
    """The `Rollout` of the model's own rollout over `window` `(W, S + U)`: row `k` is the window's row `k`.

    `mean`, `var` `(W - 1, N_out)`: `network.expand`'s outputs over `window[:-1]` (row `t` predicts row `t + 1`).
    Row 0 is observed; later rows hold the predictions, a state the model does not predict held at row 0 and a
    control it does not predict (an STM) taken from the window.
    """
    s_dim = layout.s_dim
    out = np.asarray(layout.out_idx)
    states, controls = np.flatnonzero(out < s_dim), np.flatnonzero(out >= s_dim)
    s = jnp.tile(window[0, :s_dim], (window.shape[0], 1)).at[1:, out[states]].set(mean[:, states])
    u = window[:, s_dim:].at[1:, out[controls] - s_dim].set(mean[:, controls])
    v = None if var is None else jnp.zeros_like(s).at[1:, out[states]].set(var[:, states])
    return Rollout(s, u, v, jnp.int32(0))


def _update_loss(spec: _UpdateSpec, params: Params, windows: jax.Array, p: jax.Array, refs: Refs) -> jax.Array:
    pbs = jnp.broadcast_to(p, (windows.shape[0], p.shape[0]))
    loss = spec.rollout_weight * batch_loss(params, spec.layout, windows, pbs, spec.n_burn)[0]
    if spec.extra is not None or spec.objective is not None:
        feed_u = any(j >= spec.layout.s_dim for j in spec.layout.out_idx)

        def terms(window):
            (mean, var), _ = expand(params, spec.layout, window[:-1], p, 0, feed_controls=feed_u)
            value = 0.0 if spec.extra is None else spec.extra(mean, var)
            if spec.objective is not None:
                value = value + spec.objective(own_rollout(spec.layout, window, mean, var), refs)
            return value

        loss = loss + jax.vmap(terms)(windows).mean()
    return loss


@functools.partial(jax.jit, static_argnames="spec")
def _update(spec: _UpdateSpec, params, buffer, pool, n_pool, p, opt_state, key, refs):
    """`epochs` MomentumSGD steps on p over `batch` windows drawn from the buffer, starting at `pool[:n_pool]`."""
    opt = spec.optimizer()

    def one(carry, k):
        p, opt_state = carry
        starts = pool[jax.random.randint(k, (spec.batch,), 0, n_pool)]
        windows = jax.vmap(lambda s: jax.lax.dynamic_slice_in_dim(buffer, s, spec.width, axis=0))(starts)
        value, g = jax.value_and_grad(lambda q: _update_loss(spec, params, windows, q, refs))(p)
        updates, opt_state = opt.update(g, opt_state, p)
        return (optax.apply_updates(p, updates), opt_state), value

    (p, opt_state), values = jax.lax.scan(one, (p, opt_state), jax.random.split(key, spec.epochs))
    return p, opt_state, values.mean()


@dataclass
class UpdateResult:
    """What one new step did: the PB after it, the loss of the update (None before `n_thre`), the recognition."""

    step: int
    p: np.ndarray
    loss: float | None
    cls: str
    distance: float


@dataclass
class OnlinePBUpdater:
    """Adapt p to the newest data, step by step; W is never touched.

    updater = OnlinePBUpdater(model)
    for row in stream:               # row: one step of x = (s, u), data units
        result = updater.push(row)   # result.p, result.cls, result.distance, result.loss
    """

    model: Model
    config: OnlineConfig | None = None
    p0: np.ndarray | None = None
    extra: RolloutTerm | None = None
    """A Python term on the own rollout, added to `config.objective`'s terms."""
    seed: int = 0
    history: list[UpdateResult] = field(default_factory=list)

    def __post_init__(self) -> None:
        cfg = self.config or self.model.config.online
        self.config = cfg
        train = self.model.config.train
        n_burn = train.n_burn if cfg.n_burn is None else cfg.n_burn
        n_step = train.n_step if cfg.n_step is None else cfg.n_step
        width = n_burn + n_step + 1
        if cfg.n_max < width:
            raise ConfigError(
                f"online.n_max ({cfg.n_max}) is shorter than one window (n_burn + n_step + 1 = {width}); raise "
                "online.n_max or set online.n_step / online.n_burn"
            )
        objective = self._objective(cfg, width - 1)
        self._refs = {} if objective is None else {k: jnp.asarray(v) for k, v in objective.refs().items()}
        self._spec = _UpdateSpec(
            self.model.layout,
            cfg.n_max,
            n_burn,
            width,
            cfg.batch,
            cfg.epochs,
            cfg.lr,
            cfg.momentum,
            cfg.rollout_weight,
            self.extra,
            objective,
        )
        self._start = max(cfg.n_thre, width)
        self._classes, self._centroids = self.model.centroids()
        self.reset(self.p0)

    def _objective(self, cfg: OnlineConfig, horizon: int) -> TermsObjective | None:
        """`cfg.objective` resolved against the model, or None; refuses terms that cannot depend on p."""
        if not cfg.objective:
            return None
        model = self.model
        for i, t in enumerate(cfg.objective):
            label = f"online.objective[{i}] ({t.term} {t.signal})"
            sig = model.config.signal(t.signal)
            if sig.kind == "control" and t.signal not in model.outputs:
                raise ConfigError(
                    f"{label}: the model does not predict control signal {t.signal!r} (an {model.structure}), so its "
                    "own rollout takes the recorded controls and the term cannot move p; remove the term, or train "
                    "a CTM (train.structure: CTM)"
                )
            if t.term == "target" and t.ref is None:
                raise ConfigError(f"{label}: give the target's ref in the config; no caller passes one online")
        return objective_from_terms(
            cfg.objective, model.config, model.outputs, model.normalizer, horizon, "online.objective"
        )

    def reset(self, p0: np.ndarray | str | None = None) -> None:
        """Empty the buffer and start again from `p0` (a vector, 'mean', 'zeros' or a class; default online.init)."""
        if p0 is None or isinstance(p0, str):
            p0 = self.model.initial_pb(p0 or self.config.init)
        self.p = jnp.asarray(p0, jnp.float32)
        self._opt_state = self._spec.optimizer().init(self.p)
        self._buffer = np.zeros((self._spec.n_max, self.model.layout.x_dim), np.float32)
        self._marks = np.zeros(self._spec.n_max, bool)
        self.count = 0
        self._key = jax.random.PRNGKey(self.seed)
        self.history = []

    @property
    def ready(self) -> bool:
        """True once the buffer holds enough steps to update."""
        return self.count >= self._start

    def push(self, row: np.ndarray, update: bool = True, disturbed: bool = False) -> UpdateResult:
        """Add one step `x = (s, u)` (data units, `(S + U,)`) and, once `ready` (and if `update`), update p.

        `disturbed`: the row's observation was moved by something the model cannot see (`data.DISTURBED`); windows
        that would predict it are not drawn, as in training. While every window would, p waits (loss None).
        """
        z = self.model.normalizer.encode(np.asarray(row, np.float64)[None])[0]
        self._buffer[:-1] = self._buffer[1:]
        self._buffer[-1] = z
        self._marks[:-1] = self._marks[1:]
        self._marks[-1] = bool(disturbed)
        self.count = min(self.count + 1, self._spec.n_max)
        loss = None
        pool = self.window_starts() if self.ready and update else np.zeros(0, np.int32)
        if len(pool):
            self._key, k = jax.random.split(self._key)
            padded = np.full(self._spec.n_max - self._spec.width + 1, pool[-1], np.int32)
            padded[: len(pool)] = pool
            self.p, self._opt_state, value = _update(
                self._spec,
                self.model.params,
                jnp.asarray(self._buffer),
                padded,
                np.int32(len(pool)),
                self.p,
                self._opt_state,
                k,
                self._refs,
            )
            loss = float(value)
        p = np.asarray(self.p)
        cls, dist = self.model.recognize(p)
        result = UpdateResult(len(self.history), p, loss, cls, dist)
        self.history.append(result)
        return result

    def stream(self, x: np.ndarray, disturbed: np.ndarray | None = None) -> Iterator[UpdateResult]:
        """Push every row of `x` `(T, S + U)` in turn (with its `disturbed` mark, `Episode.disturbed`)."""
        for t, row in enumerate(x):
            yield self.push(row, disturbed=disturbed is not None and bool(disturbed[t]))

    def window_starts(self) -> np.ndarray:
        """Buffer rows where an update may start a window.

        Inside the valid (newest `count`) rows, and not predicting a row marked disturbed (`windows.window_index`).
        """
        low = self._spec.n_max - self.count
        rows = window_index(np.array([self.count]), self._spec.width, 1, [self._marks[low:]], self._spec.n_burn)
        return (low + rows[:, 1]).astype(np.int32)

    def trajectory(self) -> np.ndarray:
        """PB after every pushed step, `(T, P)`."""
        return np.stack([r.p for r in self.history]) if self.history else np.zeros((0, self.p.shape[0]))


def steps_to_recognize(classes: list[str], target: str, since: int = 0) -> int | None:
    """Steps after `since` until the recognised class becomes `target` and stays so; None if it never settles."""
    settled = None
    for t in range(len(classes) - 1, since - 1, -1):
        if classes[t] != target:
            break
        settled = t
    return None if settled is None else settled - since


# -- trajectories on disk ----------------------------------------------------------------------------------
def write_trajectory(path, results: list[UpdateResult]) -> None:
    """The PB trajectory as CSV: step, pb_0 .. pb_{P-1}, class, distance, loss (empty before updates start)."""
    pb = np.stack([r.p for r in results])
    columns: dict[str, np.ndarray] = {"step": np.asarray([r.step for r in results])}
    columns.update({f"pb_{i}": pb[:, i] for i in range(pb.shape[1])})
    columns["class"] = np.asarray([r.cls for r in results])
    columns["distance"] = np.asarray([r.distance for r in results])
    columns["loss"] = np.asarray([np.nan if r.loss is None else r.loss for r in results])
    write_table(path, columns)


def read_trajectory(path, pb_dim: int) -> np.ndarray:
    """The PB columns `(T, P)` of a trajectory CSV written by `write_trajectory` (e.g. `dpmpb adapt -o`)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: trajectory file not found")
    table = read_table(path)
    names = [f"pb_{i}" for i in range(pb_dim)]
    missing = [n for n in names if n not in table]
    if missing:
        raise DataError(
            f"{path}: not a PB trajectory of this model: missing column(s) {', '.join(missing)} (the model has "
            f"pb_dim {pb_dim}); write one with `dpmpb adapt MODEL EPISODE -o traj.csv`"
        )
    return np.stack([np.asarray(table[n], np.float64) for n in names], axis=1)
