"""The paper's experiments on the simulated robots, end to end: `dpmpb experiment TASK [-o DIR] [--quick]`.

Each task module has `run(experiment)`, which writes `DIR/report.md`, its PNGs and `DIR/results.json`, and records
every ordering the paper claims with `Experiment.ordering` (its two numbers, whether it held and how that was
decided) under `results["orderings"]`; `summary_figures(results)`, the headline figures of a run as numbers; and
optionally `pooled(results_per_seed)`, orderings decided on the trials of several experiment seeds together.

`run_seeds` runs one experiment at several experiment seeds (`--seeds 0 1 2`) into `DIR/seed-<S>/` and writes
`DIR/summary.json` and `DIR/summary.md`: every headline figure per seed with its mean and spread, and for every
claimed ordering whether it held at each seed.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb.errors import ConfigError
from dpmpb.experiments.common import Experiment
from dpmpb.fileio import atomic_write_text
from dpmpb.progress import Reporter

EXPERIMENTS = ("hand", "wheeled", "balance", "arm", "cloth", "imitation")


def _module(task: str):
    if task not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {task!r}; experiments are {', '.join(EXPERIMENTS)}")
    return importlib.import_module(f"dpmpb.experiments.{task}")


def failed(results: dict[str, Any]) -> list[str]:
    """The claimed orderings that did not hold, one line each with both numbers and how it was decided."""
    out = []
    for name, o in results.get("orderings", {}).items():
        if not o["holds"]:
            p = "" if o["p_value"] is None else f", p = {o['p_value']:.3g}"
            out.append(f"{name}: {o['claim']} (ours {_num(o['ours'])}, baseline {_num(o['baseline'])}; {o['test']}{p})")
    return out


def _num(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def run_experiment(
    task: str,
    out: str | Path,
    quick: bool = False,
    seed: int = 0,
    reporter: Reporter | None = None,
    config: str | Path | None = None,
) -> tuple[dict, list[str]]:
    """Run `task`'s experiment into `out`; (results, orderings that failed).

    `config`: a YAML config replacing the task's shipped one (`Experiment.config`), e.g. another network or
    controller; the experiment's sizes (epochs, episodes) still come from the experiment.
    """
    module = _module(task)
    exp = Experiment(
        task,
        Path(out),
        quick=quick,
        seed=seed,
        reporter=reporter or Reporter.quiet(),
        config_file=None if config is None else Path(config),
    )
    module.run(exp)
    problems = failed(exp.results)
    exp.results["orderings_hold"] = not problems
    exp.results["orderings_failed"] = problems
    exp.write_results()
    return exp.results, problems


def run_seeds(
    task: str,
    out: str | Path,
    seeds: Sequence[int],
    quick: bool = False,
    reporter: Reporter | None = None,
    config: str | Path | None = None,
) -> dict[str, Any]:
    """Run `task` at every experiment seed of `seeds` into `out/seed-<S>/`; the summary (also written to `out`)."""
    if len(set(seeds)) != len(seeds) or not seeds:
        raise ConfigError(f"--seeds {list(seeds)}: give one or more different experiment seeds")
    module = _module(task)
    reporter = reporter or Reporter.quiet()
    per_seed = []
    for s in seeds:
        reporter.info(f"[bold]{task}[/bold]: experiment seed {s} ({len(per_seed) + 1} of {len(seeds)})")
        per_seed.append(run_experiment(task, Path(out) / f"seed-{s}", quick, s, reporter, config)[0])
    summary = summarize(task, list(seeds), per_seed, module)
    write_summary(Path(out), summary)
    return summary


def summarize(task: str, seeds: list[int], per_seed: list[dict[str, Any]], module=None) -> dict[str, Any]:
    """Headline figures per seed with mean and spread, and each ordering's outcome at every seed (and pooled)."""
    module = module or _module(task)
    figures: dict[str, dict[str, Any]] = {}
    for r in per_seed:
        for name, value in module.summary_figures(r).items():
            figures.setdefault(name, {"per_seed": []})["per_seed"].append(value)
    for f in figures.values():
        vals = np.asarray([np.nan if v is None else v for v in f["per_seed"]], float)
        finite = vals[np.isfinite(vals)]
        f["mean"] = float(finite.mean()) if len(finite) else None
        f["std"] = float(finite.std(ddof=1)) if len(finite) > 1 else None
        f["min"], f["max"] = (float(finite.min()), float(finite.max())) if len(finite) else (None, None)
    orderings: dict[str, dict[str, Any]] = {}
    for r in per_seed:
        for name, o in r["orderings"].items():
            row = orderings.setdefault(
                name, {"claim": o["claim"], "test": o["test"], "holds": [], "ours": [], "baseline": [], "p_value": []}
            )
            for k in ("holds", "ours", "baseline", "p_value"):
                row[k].append(o[k])
    for row in orderings.values():
        row["holds_at_every_seed"] = all(row["holds"])
        row["held"] = f"{sum(row['holds'])}/{len(row['holds'])}"
    pooled = module.pooled(per_seed) if hasattr(module, "pooled") else {}
    return {
        "task": task,
        "seeds": seeds,
        "quick": bool(per_seed[0].get("quick")),
        "figures": figures,
        "orderings": orderings,
        "pooled": pooled,
        "seconds": [r.get("seconds") for r in per_seed],
        "software": [r.get("software") for r in per_seed],
    }


def write_summary(out: Path, summary: dict[str, Any]) -> None:
    """`out/summary.json` and `out/summary.md` (the tables of `docs/results.md`)."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    seeds = summary["seeds"]
    head = "| figure | " + " | ".join(f"seed {s}" for s in seeds) + " | mean | sd |\n"
    head += "|---|" + "---|" * (len(seeds) + 2) + "\n"
    rows = "".join(
        f"| {name} | " + " | ".join(_num(v) for v in f["per_seed"]) + f" | {_num(f['mean'])} | {_num(f['std'])} |\n"
        for name, f in summary["figures"].items()
    )
    ords = "| claimed ordering | " + " | ".join(f"seed {s}" for s in seeds) + " | held |\n"
    ords += "|---|" + "---|" * (len(seeds) + 1) + "\n"
    for name, o in summary["orderings"].items():
        cells = [
            f"{'yes' if h else '**no**'} ({_num(a)} vs {_num(b)})"
            for h, a, b in zip(o["holds"], o["ours"], o["baseline"], strict=True)
        ]
        ords += f"| {name}: {o['claim']} | " + " | ".join(cells) + f" | {o['held']} |\n"
    pooled = ""
    if summary["pooled"]:
        pooled = "\n\nDecided on the trials of all seeds together:\n\n"
        pooled += "| ordering | ours | baseline | test | p | holds |\n|---|---|---|---|---|---|\n"
        for name, o in summary["pooled"].items():
            pooled += (
                f"| {name}: {o['claim']} | {_num(o['ours'])} | {_num(o['baseline'])} | {o['test']} | "
                f"{_num(o['p_value'])} | {'yes' if o['holds'] else '**no**'} |\n"
            )
    text = (
        f"# {summary['task']}: {len(seeds)} experiment seeds{' (quick runs)' if summary['quick'] else ''}\n\n"
        f"{head}{rows}\nEach cell of the orderings: whether it held, ours vs the baseline.\n\n{ords}{pooled}"
    )
    atomic_write_text(out / "summary.md", text)
