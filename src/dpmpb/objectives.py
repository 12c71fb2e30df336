"""Control objectives `h_loss`: composable terms over named signals of a predicted sequence.

An objective is any JAX-traceable function `objective(rollout, refs) -> scalar` of a `Rollout`, in normalised units:

- `rollout.s` `(N + 1, S)`: row 0 is the observed state `s[t]`, rows `1 .. N` the predicted `s[t+1] .. s[t+N]`;
- `rollout.u` `(N + 1, U)`: row 0 is the control sent last, `u[t-1]`, rows `1 .. N` the candidate `u[t] .. u[t+N-1]`;
- `rollout.var` `(N + 1, S)` or None: predicted variances (mean-variance models; row 0 and unpredicted dims are 0);
- `rollout.t` `()` int32: the control step, which shifts periodic time masks.

`refs` is a pytree of fixed-shape arrays supplied at every call, so that changing a reference never recompiles.

`objective_from_terms` builds one from the configuration's terms (SPEC section 7); each term adds
`weight * ||w (x) e||` over its signal's rows `start .. N - 1` of the horizon, where `e` is

| term | `e[j]` (row `j` of the horizon, `j = 0 .. N - 1`) |
|---|---|
| `target` | `x[j + 1] - ref[j]` |
| `minimize` | `x[j + 1]` |
| `maximize` | `x[j + 1]`, and the term enters with the opposite sign |
| `smooth` | `x[j + 1] - x[j]` (row 0 is the change from the current value, so `start: 1` skips it) |
| `variance` | `var[j + 1]` |

and `w` the product of the per-dimension weights `dims`, the asymmetric weight (`above` where `e >= 0`, `below` where
`e < 0`; target terms) and the periodic time mask (`1` where `(t + j + 1) % period == 0`, the step whose state row
`j` predicts); rows before `start` do not count (a `start` beyond the horizon leaves the term at 0). The norm is
the paper's `||.||_2` over the whole term (`l2`, with a gradient of 0 at 0 instead of NaN) or the sum of squares
(`squared`). References are in the data's units, a value per dimension or a sequence `(N, dim)`; a target term
without `ref` takes the caller's reference under its signal's name. A target term on an image signal may give its
reference as a picture (`ref_image: goal.png`): it is encoded by the model's autoencoder (`autoencoders`) into the
latent the term aims at, once, when the objective is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb.autoencoder import Autoencoder
from dpmpb.config import Config, ObjectiveTerm
from dpmpb.data import Normalizer
from dpmpb.errors import ConfigError
from dpmpb.images import image_reference


class Rollout(NamedTuple):
    """The sequence an objective scores, in normalised units (see the module docstring for the rows)."""

    s: jax.Array
    """`(N + 1, S)`: observed `s[t]`, then the predicted `s[t+1] .. s[t+N]`."""
    u: jax.Array
    """`(N + 1, U)`: the last sent `u[t-1]`, then the candidate `u[t] .. u[t+N-1]`."""
    var: jax.Array | None
    """`(N + 1, S)` predicted variances (mean-variance models), else None."""
    t: jax.Array
    """`()` int32 control step (shifts periodic masks)."""


Refs = Any
"""A pytree of fixed-shape arrays passed to the objective at every call; `TermsObjective` uses `{signal: (N, dim)}`."""
Objective = Callable[[Rollout, Refs], jax.Array]
"""`objective(rollout, refs) -> ()`: any JAX-traceable function."""


@dataclass(frozen=True)
class Term:
    """One resolved objective term: which columns of which track it reads, and its weights."""

    term: str
    signal: str
    track: str
    """`s` (a state signal) or `u` (a control signal)."""
    cols: tuple[int, int]
    """`[start, stop)` of the signal's columns in its track."""
    weight: float
    dims: tuple[float, ...]
    above: float
    below: float
    norm: str
    period: int | None
    start: int
    mean: tuple[float, ...]
    """The signal's normalisation mean (data = z * std + mean)."""
    std: tuple[float, ...]
    normalized: bool
    ref: str | None
    """Key of the term's reference in `refs` (target terms)."""


def safe_l2(e: jax.Array) -> jax.Array:
    """`||e||_2` over all elements; its gradient is 0 (not NaN) where `e = 0`."""
    sq = jnp.sum(e * e)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def time_mask(horizon: int, period: int | None, t: jax.Array) -> jax.Array:
    """`(N,)`: 1 on the horizon rows `j` with `(t + j + 1) % period == 0` (all ones without a period)."""
    if period is None:
        return jnp.ones(horizon)
    return ((t + jnp.arange(horizon) + 1) % period == 0).astype(jnp.float32)


def term_value(term: Term, rollout: Rollout, ref: jax.Array | None) -> jax.Array:
    """The value of one term; `ref` `(N, dim)` in the data's units for target terms."""
    a, b = term.cols
    x = (rollout.s if term.track == "s" else rollout.u)[:, a:b]
    mean, std = jnp.asarray(term.mean), jnp.asarray(term.std)
    if not term.normalized:
        x = x * std + mean
    horizon = x.shape[0] - 1
    if term.term == "smooth":
        e = x[1:] - x[:-1]
    elif term.term == "variance":
        # Variances scale with std**2 between the two unit systems.
        e = rollout.var[1:, a:b] * (1.0 if term.normalized else std**2)
    elif term.term == "target":
        e = x[1:] - (ref if not term.normalized else (ref - mean) / std)
    else:
        e = x[1:]
    rows = (jnp.arange(horizon) >= term.start) * time_mask(horizon, term.period, rollout.t)
    w = rows[:, None] * jnp.asarray(term.dims)
    if term.term == "target":
        w = w * jnp.where(e >= 0, term.above, term.below)
    e = w * e
    value = safe_l2(e) if term.norm == "l2" else jnp.sum(e * e)
    return (-term.weight if term.term == "maximize" else term.weight) * value


@dataclass(frozen=True)
class TermsObjective:
    """A sum of `Term`s: `objective(rollout, refs)`; `refs` maps each reference key to `(N, dim)` in data units.

    Equal (and hashed) by its terms, so that controllers with the same objective share one compiled step.
    """

    terms: tuple[Term, ...]
    horizon: int
    defaults: Mapping[str, np.ndarray] = field(compare=False)
    """Reference key -> `(N, dim)` reference from the configuration (data units); a call's `refs` replace them."""

    def __call__(self, rollout: Rollout, refs: Refs) -> jax.Array:
        """The objective's value `()`."""
        return jnp.sum(self.values(rollout, refs))

    def values(self, rollout: Rollout, refs: Refs) -> jax.Array:
        """Each term's value `(n_terms,)`."""
        return jnp.stack([term_value(t, rollout, None if t.ref is None else refs[t.ref]) for t in self.terms])

    @property
    def ref_dims(self) -> dict[str, int]:
        """Reference key -> dimension of its signal."""
        return {t.ref: t.cols[1] - t.cols[0] for t in self.terms if t.ref is not None}

    def refs(self, given: Mapping[str, Any] | None = None) -> dict[str, np.ndarray]:
        """The references of one call: `given` (a value, one per dimension, or `(N, dim)`) over the defaults.

        Raises `ConfigError` for an unknown key, a wrong shape, or a reference that is neither configured nor given.
        """
        given = dict(given or {})
        dims = self.ref_dims
        unknown = sorted(set(given) - set(dims))
        if unknown:
            known = ", ".join(sorted(dims)) or "none (the objective has no target term)"
            raise ConfigError(f"refs: no target term reads {', '.join(map(repr, unknown))}; references: {known}")
        out = {}
        for key, dim in dims.items():
            if key in given:
                out[key] = broadcast_ref(given[key], self.horizon, dim, f"refs[{key!r}]")
            elif key in self.defaults:
                out[key] = self.defaults[key]
            else:
                raise ConfigError(
                    f"the target term on {key!r} has no ref in the configuration: pass refs={{{key!r}: ...}} "
                    f"({dim} values, or {self.horizon} x {dim}) at every step"
                )
        return out


def broadcast_ref(value: Any, horizon: int, dim: int, where: str) -> np.ndarray:
    """A reference (a value, `(dim,)` or `(horizon, dim)`) as a float32 `(horizon, dim)` array."""
    ref = np.asarray(value, np.float32)
    if ref.ndim == 0:
        ref = np.full(dim, ref, np.float32)
    if ref.ndim == 1 and ref.shape[0] == dim:
        ref = np.broadcast_to(ref, (horizon, dim))
    if ref.shape != (horizon, dim):
        raise ConfigError(
            f"{where}: a reference has shape {ref.shape}; expected one value, {dim} values or a sequence of "
            f"{horizon} rows (the control horizon) of {dim} values"
        )
    return np.ascontiguousarray(ref)


def objective_from_terms(
    terms: Sequence[ObjectiveTerm],
    config: Config,
    outputs: Sequence[str],
    normalizer: Normalizer,
    horizon: int,
    where: str = "control.objective",
    autoencoders: Mapping[str, Autoencoder] | None = None,
) -> TermsObjective:
    """Resolve configured terms against a model predicting `outputs`; `where` names them in errors.

    A term on a state signal that the model does not predict (structure selection dropped it) is refused: the
    prediction is only a copy of the current observation, so the controller could not move it. `autoencoders`
    (the model's) encode the `ref_image` of target terms on image signals.
    """
    if not terms:
        raise ConfigError(f"{where}: the objective has no terms; add at least one (e.g. a target on a state signal)")
    sl = config.slices()
    resolved, defaults = [], {}
    for i, t in enumerate(terms):
        label = f"{where}[{i}] ({t.term} {t.signal})"
        names = [s.name for s in config.signals]
        if t.signal not in names:
            raise ConfigError(f"{label}: unknown signal {t.signal!r}; signals are {', '.join(names)}")
        sig = config.signal(t.signal)
        if sig.kind != "control" and t.signal not in outputs:
            raise ConfigError(
                f"{label}: the model does not predict state signal {t.signal!r} (structure selection dropped it, "
                f"L_n >= l_thre), so it cannot be a {t.term} term; predicted: {', '.join(outputs)}"
            )
        if t.term == "variance" and not config.model.mean_variance:
            raise ConfigError(f"{label}: a 'variance' term needs a mean-variance model (model.mean_variance: true)")
        if t.dims is not None and len(t.dims) != sig.dim:
            raise ConfigError(f"{label}: dims has {len(t.dims)} weights but signal {sig.name!r} has dim {sig.dim}")
        x_cols = sl[t.signal]
        offset = 0 if sig.kind != "control" else config.s_dim
        ref_key = None
        if t.term == "target":
            ref_key = t.signal
            given = t.ref
            if t.ref_image is not None:
                if not sig.is_image or t.signal not in (autoencoders or {}):
                    raise ConfigError(f"{label}: ref_image needs an image signal and the model's autoencoder")
                given = image_reference(t.ref_image, sig, autoencoders[t.signal], f"{label}.ref_image")
            if given is not None:
                ref = broadcast_ref(given, horizon, sig.dim, f"{label}.ref")
                if ref_key in defaults and not np.array_equal(defaults[ref_key], ref):
                    raise ConfigError(f"{label}: another target term on {t.signal!r} has a different ref; use one")
                defaults[ref_key] = ref
        resolved.append(
            Term(
                term=t.term,
                signal=t.signal,
                track="s" if sig.kind != "control" else "u",
                cols=(x_cols.start - offset, x_cols.stop - offset),
                weight=float(t.weight),
                dims=tuple(float(d) for d in (t.dims or [1.0] * sig.dim)),
                above=float(t.above),
                below=float(t.below),
                norm=t.norm,
                period=t.period,
                start=t.start,
                mean=tuple(float(v) for v in normalizer.mean[x_cols]),
                std=tuple(float(v) for v in normalizer.std[x_cols]),
                normalized=t.normalized,
                ref=ref_key,
            )
        )
    return TermsObjective(tuple(resolved), horizon, defaults)
