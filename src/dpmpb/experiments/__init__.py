"""The paper's experiments on the simulated robots, end to end: `dpmpb experiment TASK [-o DIR] [--quick]`.

Each task module has `run(experiment)` (writes `DIR/report.md`, its PNGs and `DIR/results.json`) and
`check(results)` (the orderings the paper claims that did not hold; empty when all hold).
"""

from __future__ import annotations

import importlib
from pathlib import Path

from dpmpb.errors import ConfigError
from dpmpb.experiments.common import Experiment
from dpmpb.progress import Reporter

EXPERIMENTS = ("hand", "wheeled", "balance")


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
    if task not in EXPERIMENTS:
        raise ConfigError(f"unknown experiment {task!r}; experiments are {', '.join(EXPERIMENTS)}")
    module = importlib.import_module(f"dpmpb.experiments.{task}")
    exp = Experiment(
        task,
        Path(out),
        quick=quick,
        seed=seed,
        reporter=reporter or Reporter.quiet(),
        config_file=None if config is None else Path(config),
    )
    module.run(exp)
    problems = module.check(exp.results)
    exp.results["orderings_hold"] = not problems
    exp.results["orderings_failed"] = problems
    exp.write_results()
    return exp.results, problems
