"""What every experiment does: collect data under conditions, train, look at PB space, adapt online, write a report.

An `Experiment` holds the output folder, the figures (`results.json`), the PNGs and the text of `report.md`; the
helpers here are the steps the paper's experiments share, each built on the library's public parts (collect,
train, OnlinePBUpdater, AnomalyDetector, Controller, runtime).
"""

from __future__ import annotations

import importlib.metadata
import json
import math
import platform
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb import pbspace
from dpmpb.collect import collect, random_motion
from dpmpb.config import Config, config_from_dict, load_config, save_config
from dpmpb.data import Dataset, load_dataset
from dpmpb.errors import ConfigError
from dpmpb.fileio import atomic_write_text
from dpmpb.model import Model
from dpmpb.modelfile import save_model
from dpmpb.online import OnlinePBUpdater, fit_pb, steps_to_recognize
from dpmpb.plots import plot_pb
from dpmpb.progress import Reporter
from dpmpb.tasks import task_config
from dpmpb.trainer import train

SEED_STRIDE = 100_000
"""Seeds one experiment seed owns inside each role's range (an experiment seed must be below `MAX_EXPERIMENT_SEED`)."""
MAX_EXPERIMENT_SEED = 1000
ROLE_BASES = {"data": 0, "tuning": 1_000_000_000, "evaluation": 2_000_000_000}
"""Every seed a run uses lies in the range of its role: recording the data, tuning trials (where any setting of DPMPB or
a baseline is chosen by looking at a result) and evaluation trials (whose figures are reported and asserted). The
ranges are disjoint by construction, so no evaluation trial can reuse a tuning or a recording seed."""


SOFTWARE = ("dpmpb", "jax", "jaxlib", "mujoco", "numpy", "optax", "gymnasium")
"""The packages whose versions a run records: a simulated robot's motion depends on its physics engine's release
(pyproject.toml pins MuJoCo for that reason), a trained model's figures on the numerics'."""


def software_versions() -> dict[str, str]:
    """Python's version and each of `SOFTWARE`'s installed versions ("not installed" where it is not)."""
    out = {"python": platform.python_version()}
    for name in SOFTWARE:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass(frozen=True)
class Seeds:
    """The seeds of one experiment run, derived from its experiment seed: `data`, `tuning` and `evaluation`."""

    experiment: int

    def __post_init__(self) -> None:
        if not 0 <= self.experiment < MAX_EXPERIMENT_SEED:
            raise ConfigError(f"--seed {self.experiment}: an experiment seed must be in [0, {MAX_EXPERIMENT_SEED})")

    def _block(self, role: str, n: int, offset: int) -> list[int]:
        if not (0 <= offset and offset + n <= SEED_STRIDE):
            raise ValueError(f"{role} seeds {offset}..{offset + n - 1} leave the run's block of {SEED_STRIDE}")
        start = ROLE_BASES[role] + self.experiment * SEED_STRIDE + offset
        return list(range(start, start + n))

    def data(self, n: int, offset: int = 0) -> list[int]:
        """`n` seeds for recording episodes (`offset` picks a separate stream, e.g. per condition)."""
        return self._block("data", n, offset)

    def tuning(self, n: int, offset: int = 0) -> list[int]:
        """`n` seeds of tuning trials: settings are chosen on these, never reported as results."""
        return self._block("tuning", n, offset)

    def evaluation(self, n: int, offset: int = 0) -> list[int]:
        """`n` seeds of evaluation trials: the reported figures and the orderings come from these alone."""
        return self._block("evaluation", n, offset)

    @staticmethod
    def role(seed: int) -> str:
        """Which role's range `seed` lies in."""
        return next(r for r, base in sorted(ROLE_BASES.items(), key=lambda kv: -kv[1]) if seed >= base)


def sign_test(wins: int, losses: int) -> float:
    """One-sided sign test: P(at least `wins` of `wins + losses` discordant pairs | no difference); ties dropped."""
    n = wins + losses
    if n == 0:
        return 1.0
    return float(sum(math.comb(n, k) for k in range(wins, n + 1)) / 2**n)


def binomial_tail(hits: int, n: int, chance: float) -> float:
    """P(at least `hits` successes of `n` | success probability `chance`): a one-sided test against chance."""
    return float(sum(math.comb(n, k) * chance**k * (1 - chance) ** (n - k) for k in range(hits, n + 1)))


def paired_sign_test(ours: Sequence[float], theirs: Sequence[float], better: str = "lower") -> dict[str, Any]:
    """Sign test on paired trials (the same seed for both): wins, losses, ties and the one-sided p-value.

    `better`: "lower" (an error) or "higher" (a success, a distance) is the better value.
    """
    a, b = np.asarray(ours, float), np.asarray(theirs, float)
    if a.shape != b.shape:
        raise ValueError(f"paired trials differ in number: {a.shape} and {b.shape}")
    diff = (b - a) if better == "lower" else (a - b)
    wins, losses = int(np.sum(diff > 0)), int(np.sum(diff < 0))
    return {"wins": wins, "losses": losses, "ties": int(len(a) - wins - losses), "p_value": sign_test(wins, losses)}


def pooled_sign_test(
    claim: str, ours: Sequence[Sequence[float]], theirs: Sequence[Sequence[float]], better: str = "lower"
) -> dict[str, Any]:
    """An ordering decided on the paired trials of every seed together (lists per seed): one sign test over all."""
    a = [v for per in ours for v in per]
    b = [v for per in theirs for v in per]
    test = paired_sign_test(a, b, better)
    return {
        "claim": claim,
        "holds": test["p_value"] < 0.05,
        "ours": float(np.mean(a)),
        "baseline": float(np.mean(b)),
        "test": f"one-sided sign test on {len(a)} paired evaluation trials of {len(ours)} seeds "
        f"({test['wins']} won, {test['losses']} lost, {test['ties']} tied)",
        "p_value": test["p_value"],
    }


@dataclass
class Experiment:
    """One run of a task's experiment: where it writes and what it found."""

    task: str
    out: Path
    quick: bool = False
    seed: int = 0
    reporter: Reporter = field(default_factory=Reporter.quiet)
    results: dict[str, Any] = field(default_factory=dict)
    sections: list[str] = field(default_factory=list)
    started: float = field(default_factory=time.perf_counter)
    collected: set[Path] = field(default_factory=set)
    """Dataset folders this run has written to (`collect_conditions` empties each before its first use)."""
    config_file: Path | None = None
    """A user's config replacing the task's shipped one (`config()`); None: `dpmpb/tasks/configs/<task>.yaml`."""
    config_task: str | None = None
    """The robot whose shipped config the experiment runs, where it is not named as the experiment (imitation runs
    musclearm's); None: `task`."""

    def __post_init__(self) -> None:
        self.seeds = Seeds(self.seed)
        self.out = Path(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.results.setdefault("orderings", {})
        self.results.setdefault("software", software_versions())

    @property
    def data(self) -> Path:
        """The experiment's dataset folder."""
        return self.out / "data"

    def config(self, **sizes: dict[str, Any]) -> Config:
        """The task's config: the shipped one, or `config_file` (same signals and env mapping, other settings).

        `sizes`: the experiment's own settings per section (e.g. `train={"epochs": 40}`), which replace the config's
        (a run's size comes from the experiment, `--quick` or not). The config that runs, sizes included, is written
        to `out/config.yaml` and named in `results.json` ("config", "config_sizes").

        The networks' initialisation seed is the config's `train.seed` plus the experiment seed (`results.json`'s
        "train_seed"), so that several experiment seeds are several trainings, not several datasets fitted from one
        draw of the initial weights (a model's calibration depends on that draw: docs/results.md, wheeled). Seed 0
        trains with the config's own `train.seed`.
        """
        robot = self.config_task or self.task
        shipped = task_config(robot)
        if self.config_file is None:
            config, source = shipped, f"dpmpb/tasks/configs/{robot}.yaml"
        else:
            config, source = load_config(self.config_file), str(self.config_file)

            def signals(c: Config) -> list[tuple[str, str, int]]:
                return [(sig.name, sig.kind, sig.dim) for sig in c.signals]

            env, env_shipped = (c.env.model_dump() if c.env else {} for c in (config, shipped))
            differ = sorted(k for k in env.keys() | env_shipped.keys() if env.get(k) != env_shipped.get(k))
            for what, got, want in (
                ("signals (name, kind, dim)", signals(config), signals(shipped)),
                ("env section", {k: env.get(k) for k in differ}, {k: env_shipped.get(k) for k in differ}),
            ):
                if got != want:
                    raise ConfigError(
                        f"{source}: the {self.task} experiment's robot needs the {what} of "
                        f"dpmpb/tasks/configs/{robot}.yaml ({want}), got {got}; change the other sections "
                        "(model, train, online, control, signal ranges) only"
                    )
        raw = config.model_dump(mode="json")
        for section, values in sizes.items():
            raw[section] = raw[section] | values
        raw["train"]["seed"] = init = self.train_seed(raw["train"]["seed"])
        config = config_from_dict(raw, f"{source} with the experiment's sizes {sizes} and train.seed {init}")
        save_config(config, self.out / "config.yaml")
        self.record(config=source, config_sizes=sizes, train_seed=init)
        return config

    def train_seed(self, base: int) -> int:
        """The run's initialisation seed of its networks: `base` (the config's train.seed) + the experiment seed."""
        return base + self.seed

    def record(self, **figures: Any) -> None:
        """Add figures to `results.json`."""
        self.results.update(figures)

    def seeds_used(self, what: str, role: str, seeds: Sequence[int]) -> None:
        """Record in `results.json` which seeds of which role (`tuning`, `evaluation`) `what` used."""
        self.results.setdefault("seeds", {"experiment": self.seed})[what] = {"role": role, "seeds": list(seeds)}

    def ordering(
        self,
        name: str,
        claim: str,
        holds: bool,
        ours: float | None,
        baseline: float | None,
        test: str,
        p_value: float | None = None,
    ) -> bool:
        """Record one claimed ordering: whether it held, its two numbers and how it was decided; returns `holds`."""
        self.results["orderings"][name] = {
            "claim": claim,
            "holds": bool(holds),
            "ours": None if ours is None else float(ours),
            "baseline": None if baseline is None else float(baseline),
            "test": test,
            "p_value": None if p_value is None else float(p_value),
        }
        return bool(holds)

    def text(self, markdown: str) -> None:
        """Add a paragraph to `report.md`."""
        self.sections.append(markdown.strip())

    def figure(self, path: Path, caption: str) -> None:
        """Add a PNG (already written under `out`) to `report.md`."""
        self.sections.append(f"![{caption}]({path.relative_to(self.out).as_posix()})\n\n*{caption}*")

    def step(self, message: str) -> None:
        """Say what the experiment is doing now."""
        self.reporter.info(f"[bold]{self.task}[/bold] ({time.perf_counter() - self.started:5.0f} s): {message}")

    def write(self, title: str, headline: Sequence[tuple[str, str, str]]) -> None:
        """Write `report.md` and `results.json`.

        `headline`: (figure, value, the paper's) rows of the table at the top of the report; a last row counts the
        claimed orderings that hold.
        """
        ords = self.results.get("orderings", {})
        if ords:
            held = f"{sum(o['holds'] for o in ords.values())} of {len(ords)}"
            headline = [*headline, ("orderings the paper claims that hold", held, "")]
        self.results["seconds"] = round(time.perf_counter() - self.started, 1)
        self.results["quick"] = self.quick
        self.results["headline"] = [{"figure": a, "value": b, "paper": c} for a, b, c in headline]
        rows = "\n".join(f"| {a} | {b} | {c} |" for a, b, c in headline)
        text = (
            f"# {title}\n\n"
            f"{'Quick run (CI size). ' if self.quick else ''}Every figure is also in `results.json`; "
            f"the run took {self.results['seconds']:.0f} s, with "
            + ", ".join(f"{k} {v}" for k, v in self.results["software"].items())
            + ".\n\n"
            f"| figure | this run | the paper |\n|---|---|---|\n{rows}\n\n" + "\n\n".join(self.sections) + "\n"
        )
        atomic_write_text(self.out / "report.md", text)
        self.write_results()

    def write_results(self) -> None:
        """Write `results.json` (atomically)."""
        atomic_write_text(self.out / "results.json", json.dumps(self.results, indent=2, default=_jsonable) + "\n")


def tune(
    exp: Experiment,
    what: str,
    grid: dict[str, Any],
    score: Callable[[Any], float],
    seeds: Sequence[int],
) -> str:
    """Choose among the settings of `grid` (label -> setting) by `score(setting)` on tuning trials; the label.

    `score` must run only the tuning trials `seeds` (lower is better). The table, the seeds and the choice go into
    `results["tuning"][what]`, so the report can say what was tuned on what.
    """
    if not all(Seeds.role(s) == "tuning" for s in seeds):
        raise ValueError(f"{what}: tuning on seeds outside the tuning range: {list(seeds)}")
    exp.step(f"tuning {what} on {len(seeds)} tuning trials: {len(grid)} settings")
    table = {label: float(score(setting)) for label, setting in grid.items()}
    chosen = min(table, key=lambda k: table[k])
    exp.results.setdefault("tuning", {})[what] = {"seeds": list(seeds), "scores": table, "chosen": chosen}
    return chosen


def orderings_text(exp: Experiment) -> str:
    """The report's paragraph on every claimed ordering: what it claims, both numbers, how it was decided."""

    def row(name: str, o: dict[str, Any]) -> str:
        p = "" if o["p_value"] is None else f"{o['p_value']:.3g}"
        held = "yes" if o["holds"] else "**no**"
        return f"| {name} | {o['claim']} | {fmt(o['ours'])} | {fmt(o['baseline'])} | {o['test']} | {p} | {held} |"

    return (
        "Orderings the paper claims, as decided on this run's evaluation trials:\n\n"
        "| ordering | claim | ours | baseline | how decided | p | holds |\n|---|---|---|---|---|---|---|\n"
        + "\n".join(row(name, o) for name, o in exp.results["orderings"].items())
    )


def tuning_text(exp: Experiment) -> str:
    """The report's paragraph on what was tuned on which trials, and which trials were evaluated."""
    tuning = exp.results.get("tuning", {})
    parts = [
        f"{what}: chose {t['chosen']} among "
        + ", ".join(f"{k} ({v:.4g})" for k, v in t["scores"].items())
        + f" on the tuning seeds {t['seeds'][0]}..{t['seeds'][-1]}"
        for what, t in tuning.items()
    ]
    used = exp.results.get("seeds", {})
    evaluated = [
        f"{w} on seeds {u['seeds'][0]}..{u['seeds'][-1]}"
        for w, u in used.items()
        if isinstance(u, dict) and u["role"] == "evaluation"
    ]
    return (
        f"Experiment seed {exp.seed}"
        + (
            f" (networks initialised with train.seed {exp.results['train_seed']})"
            if "train_seed" in exp.results
            else ""
        )
        + ". Tuning (settings chosen by looking at a result, on tuning trials only): "
        + ("; ".join(parts) if parts else "none at run time")
        + ". Evaluation (every reported figure and ordering): "
        + ("; ".join(evaluated) if evaluated else "see the figures")
        + "; tuning and evaluation seeds lie in disjoint ranges (experiments.common.Seeds)."
    )


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(type(v).__name__)


def collect_conditions(
    exp: Experiment,
    entry: str,
    config: Config,
    conditions: Sequence[str],
    episodes: int,
    steps: int,
    root: Path | None = None,
    motion: str = "uniform",
    step: float = 0.1,
    seed_offset: int = 0,
    reset_options: dict | None = None,
    policy: Callable[[int], Callable] | None = None,
    encoders: Mapping[str, Any] | None = None,
) -> Dataset:
    """Random-motion episodes of every condition into `root` (default: the experiment's data folder).

    `policy(seed)` makes an episode's policy `(s, k) -> u` (an experiment's own motion); default the library's
    `random_motion` of kind `motion` and step `step`. `encoders`: a model's autoencoders, which fill the latents of
    image signals as the episodes are read (`load_dataset`); without them those columns stay NaN (training data).
    A folder inside the experiment's output is emptied before the run first writes to it, so a second run into the
    same output starts from the same data as the first.
    """
    root = Path(root or exp.data)
    if root not in exp.collected:
        # `collect` appends to a dataset; an earlier run into the same folder must not double this one's data.
        if root.resolve().is_relative_to(exp.out.resolve()):
            shutil.rmtree(root, ignore_errors=True)
        exp.collected.add(root)
    for j, cond in enumerate(conditions):
        base = exp.seeds.data(1, seed_offset + 1000 * j)[0]

        def factory(i: int, base: int = base) -> Callable:
            if policy is not None:
                return policy(base + i)
            return random_motion(config, motion, step, seed=base + i)

        collect(entry, config, cond, episodes, steps, root, factory, seed=base, reset_options=reset_options)
    return load_dataset(root, config, encoders)


SHUFFLES = 1000
"""Label permutations of the permutation tests (`pb_grouping`)."""


def affine(x_fit: np.ndarray, y_fit: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Predictions at `x` of the least-squares affine map from `x_fit` `(K, P)` to `y_fit` `(K, ...)`."""
    coef, *_ = np.linalg.lstsq(np.column_stack([x_fit, np.ones(len(x_fit))]), y_fit, rcond=None)
    return np.column_stack([x, np.ones(len(x))]) @ coef


def affine_r2(y: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """In-sample R^2 per column of `y` `(K, A)` of the affine map from `pb` `(K, P)` (PB laid out along an axis)."""
    return 1.0 - ((y - affine(pb, y, pb)) ** 2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)


def pb_along(exp: Experiment, axes: dict, axis: str, what: str, shuffles: int) -> bool:
    """The ordering "PB is organised along `what`" from `axes` (`in_sample`, `shuffled_p95`, `shuffled_p` per axis).

    Holds when the in-sample R^2 is above 0.5, above the 95th percentile of `shuffles` label permutations by 0.3, and
    its permutation p-value below 0.05.
    """
    got, chance, p = axes["in_sample"][axis], axes["shuffled_p95"][axis], axes["shuffled_p"][axis]
    return exp.ordering(
        f"pb_along_{axis}",
        f"PB is organised along {what}: an affine map from p_k recovers it",
        got > 0.5 and got > chance + 0.3 and p < 0.05,
        got,
        chance,
        f"in-sample R^2 > 0.5 and > the 95th percentile of {shuffles} shuffled labels + 0.3, permutation test",
        p,
    )


def pb_grouping(exp: Experiment, model: Model, what: str) -> bool:
    """The ordering "PB groups the p_k by condition": the silhouette against the same p_k with shuffled labels.

    Holds when the silhouette is positive (each p_k nearer its own class than the next, on average) and above what
    label permutations give (one-sided permutation test, p < 0.05): a PB that ignored the condition would score like
    shuffled labels. The absolute level `pbspace.LOW_SILHOUETTE` is the trainer's warning heuristic, not a test; the
    silhouette itself is reported beside it.
    """
    labels = np.asarray(model.episode_classes)
    observed = pbspace.silhouette(model.pb, list(labels))
    rng = np.random.default_rng([exp.seed, SHUFFLES])
    shuffled = np.asarray([pbspace.silhouette(model.pb, list(rng.permutation(labels))) for _ in range(SHUFFLES)])
    p = float((1 + np.sum(shuffled >= observed)) / (1 + SHUFFLES)) if observed is not None else 1.0
    exp.record(pb_silhouette_shuffled_p95=float(np.percentile(shuffled, 95)))
    return exp.ordering(
        "pb_groups_by_condition",
        f"PB groups the p_k by {what}: a positive silhouette, above that of shuffled labels",
        observed is not None and observed > 0 and p < 0.05,
        observed,
        float(np.percentile(shuffled, 95)),
        f"one-sided permutation test of the silhouette, {SHUFFLES} label shuffles (baseline: their 95th percentile)",
        p,
    )


def recognition(exp: Experiment, figures: dict[str, Any], n_classes: int, label: str = "online") -> bool:
    """The ordering "online recognition finds the condition": accuracy over held-out streams against chance."""
    per = figures[f"{label}_per_episode"]
    hits = sum(r["recognised"] == r["true"] for r in per)
    p = binomial_tail(hits, len(per), 1.0 / n_classes)
    return exp.ordering(
        "online_recognition",
        "the online-updated PB is nearest to the true condition's p_k, more often than chance",
        hits / len(per) >= 0.5 and p < 0.05,
        hits / len(per),
        1.0 / n_classes,
        f"binomial test against chance 1/{n_classes}, {len(per)} held-out streams",
        p,
    )


def train_and_map(exp: Experiment, dataset: Dataset, config: Config) -> Model:
    """Train on `dataset`, save `model.safetensors`, draw `pb.png`; records structure, L_n, losses, PB grouping."""
    model = train(dataset, config, exp.reporter)
    save_model(model, exp.out / "model.safetensors")
    r = model.report
    exp.record(
        structure=model.structure,
        l_thre=config.train.l_thre,
        losses=model.losses,
        outputs=model.outputs,
        final_loss=r["final_loss"],
        val_loss=r.get("val_loss"),
        no_change_loss=r.get("no_change_loss"),
        pb_consistency=r["pb_consistency"],
        train_episodes=len(model.episodes),
        train_steps=int(sum(len(e) for e in dataset.episodes if e.name in set(model.episodes))),
        recorded_steps=int(sum(len(e) for e in dataset.episodes)),
    )
    return model


@dataclass(frozen=True)
class Learned:
    """What the steps every experiment starts with (`learn`) give it."""

    model: Model
    recorded: Dataset
    """The recorded episodes the model was trained on (its validation split among them)."""
    held_out: Dataset
    """New episodes of every trained condition (streamed through the Online PB Updater)."""
    p_unseen: dict[str, np.ndarray]
    """The PB of each unseen condition, fitted with W frozen."""
    online_p: dict[str, np.ndarray]
    """The PB at the end of each held-out episode's stream, by its condition."""


def learn(
    exp: Experiment,
    entry: str,
    config: Config,
    conditions: Sequence[str],
    unseen: Sequence[str],
    episodes: int,
    steps: int,
    unseen_episodes: int,
    online_steps: int,
    policy: Callable[[int], Callable] | None = None,
    what: str = "condition",
    motion: str = "uniform",
    step: float = 0.1,
    reset_options: dict | None = None,
) -> Learned:
    """The paper's protocol up to control, shared by every experiment.

    1. `episodes` episodes of `steps` steps of each condition (`policy`, default the library's random motion of
       kind `motion` and step `step`, each episode reset with `reset_options`, as `collect_conditions`);
    2. structure selection and training, the training figures (`train_and_map`);
    3. the PB of each unseen condition from `unseen_episodes` episodes, W frozen;
    4. online recognition of one new `online_steps`-step episode of every condition, figures recorded;
    5. the PB map with the online trajectories and the unseen conditions' PB (`pb.png`).
    """
    exp.step(f"collecting {episodes} episodes of {steps} steps for each of {len(conditions)} {what}s")
    recording = {"motion": motion, "step": step, "policy": policy, "reset_options": reset_options}
    dataset = collect_conditions(exp, entry, config, conditions, episodes, steps, **recording)
    exp.step("training (structure selection, then the final network)")
    model = train_and_map(exp, dataset, config)

    exp.step(f"fitting the PB of the unseen {', '.join(unseen)} with W frozen")
    new = collect_conditions(
        exp,
        entry,
        config,
        unseen,
        unseen_episodes,
        steps,
        exp.out / "unseen",
        seed_offset=50_000,
        encoders=model.autoencoders,
        **recording,
    )
    p_unseen = {c: fit_pb(model, new.subset([i for i, e in enumerate(new.episodes) if e.cls == c]))[0] for c in unseen}

    exp.step(f"online recognition of a new episode of every {what}")
    held = collect_conditions(
        exp,
        entry,
        config,
        conditions,
        1,
        online_steps,
        exp.out / "held_out",
        seed_offset=70_000,
        encoders=model.autoencoders,
        **recording,
    )
    figures, trajectories = online_recognition(exp, model, held)
    exp.record(**figures)
    pb_map(
        exp,
        model,
        "pb",
        trajectories,
        [(f"{c} (unseen)", p) for c, p in p_unseen.items()],
        title=f"{exp.task}: PB of each episode, online trajectories (-traj), unseen {', '.join(unseen)}",
    )
    return Learned(model, dataset, held, p_unseen, {cls: traj[-1] for cls, traj in trajectories})


def stream(
    model: Model, x: np.ndarray, p0: np.ndarray | str | None = None, disturbed: np.ndarray | None = None
) -> list:
    """Push an episode (its rows marked `disturbed`, if any) through a fresh Online PB Updater; the step results."""
    return list(OnlinePBUpdater(model, p0=p0).stream(x, disturbed))


def online_recognition(
    exp: Experiment, model: Model, episodes: Dataset, label: str = "online"
) -> tuple[dict[str, Any], list[tuple[str, np.ndarray]]]:
    """Stream each held-out episode through the updater; (figures, PB trajectories for the map)."""
    per, trajectories = [], []
    for ep in episodes.episodes:
        results = stream(model, ep.x, disturbed=ep.disturbed)
        classes = [r.cls for r in results]
        per.append(
            {
                "episode": ep.name,
                "true": ep.cls,
                "recognised": classes[-1],
                "steps_to_recognise": steps_to_recognize(classes, ep.cls),
                "distance": results[-1].distance,
            }
        )
        trajectories.append((ep.cls, np.stack([r.p for r in results])))
    settled = [r["steps_to_recognise"] for r in per if r["steps_to_recognise"] is not None]
    figures = {
        f"{label}_accuracy": float(np.mean([r["recognised"] == r["true"] for r in per])),
        f"{label}_steps_to_recognise_mean": float(np.mean(settled)) if settled else None,
        f"{label}_per_episode": per,
    }
    return figures, trajectories


def pb_map(
    exp: Experiment,
    model: Model,
    name: str,
    trajectories: Sequence[tuple[str, np.ndarray]] = (),
    points: Sequence[tuple[str, np.ndarray]] = (),
    title: str = "",
) -> Path:
    """Draw the PB map (with online trajectories and extra points) to `<name>.png` and add it to the report."""
    path = plot_pb(
        model.pb,
        model.episode_classes,
        exp.out / f"{name}.png",
        model.episodes,
        trajectories,
        points,
        title=title or f"{exp.task}: parametric bias",
    )
    exp.figure(path, title or "PB map")
    return path


def between_neighbours(model: Model, p: np.ndarray, a: str, b: str) -> dict[str, Any]:
    """Where `p` lies between classes `a` (0) and `b` (1), and its nearest class."""
    t = pbspace.between(p, model.class_pb(a), model.class_pb(b))
    near, dist = model.recognize(p)
    return {"t": t, "nearest": near, "distance": dist, "pb": np.asarray(p).tolist()}


def network_text(r: dict[str, Any], paper_losses: str, paper_final_loss: str = "") -> str:
    """The report's paragraph on the trained network from `train_and_map`'s figures in `r`, beside the paper's.

    `paper_losses`: the paper's L_n and structure decision; `paper_final_loss`: its final loss, where it gives one.
    """
    losses = ", ".join(f"{k} {v:.3f}" for k, v in r["losses"].items())
    final = fmt(r["final_loss"]) + (f" (the paper: {paper_final_loss})" if paper_final_loss else "")
    return (
        f"Network: {r['structure']} (L_n: {losses}; the paper: {paper_losses}), trained on {r['train_episodes']} "
        f"episodes ({r['train_steps']} steps); final loss {final}, validation loss {fmt(r['val_loss'])} against "
        f"{fmt(r['no_change_loss'])} for predicting no change."
    )


def network_rows(r: dict[str, Any], structure: str, losses: str, final_loss: str) -> list[tuple[str, str, str]]:
    """The headline table's rows on the trained network (structure, L_n, final loss), beside the paper's figures."""
    return [
        ("structure", r["structure"], structure),
        ("L_n: " + ", ".join(r["losses"]), ", ".join(f"{v:.3f}" for v in r["losses"].values()), losses),
        ("final training loss", fmt(r["final_loss"]), final_loss),
    ]


def fmt(v: Any, digits: int = 3) -> str:
    """A figure for the report table."""
    if v is None:
        return "n/a"
    if isinstance(v, float | np.floating):
        return f"{v:.{digits}f}"
    return str(v)
