"""Choose the wheeled experiment's controller settings on tuning trials: `python -m dpmpb.experiments.tune_wheeled`.

For every development experiment seed (default 100, 101, 102: never reported, and disjoint from the evaluation
seeds below 100 of `docs/results.md`), this trains the experiment's model exactly as `dpmpb experiment wheeled` does
(same data design, sizes and config), then runs backing trials at that seed's *tuning* seeds
(`Experiment.seeds.tuning`, a range no evaluation trial can use) for both controller arms over the same grid:

- the w1 = 0.3 arm (the config's objective, the paper's variance term) and
- the w1 = 0 arm (the same objective without the variance term), the ablation, which gets the same care.

Every grid point is the config's `control` section with `horizon`, `gamma_max`, `n_epoch` and `restarts` replaced.
Each arm's setting is the one with the most successes over all tuning trials of all seeds (ties: the shorter
horizon, then fewer epochs, then fewer restarts, then the smaller `gamma_max`: the cheaper controller). The Wrong
arm is the w1 = 0.3 controller with the corridor's PB and is not tuned apart; the plain command and straight back
while turning against are fixed commands without parameters.

It prints a table of successes per setting and arm, the choice, and writes `DIR/tuning.json` (and each seed's model
under `DIR/seed-S/`, reused by a second run with the same sizes and train seed). `--weights 1 3` adds arms with other
variance weights over the same grid; `--physics 64` prints instead the fixed-command table after the rotation by which
the env's caster friction and spring were set (`physics_table`); `--plans` prints how the controller's objective
ranks fixed plans after the rotation at several variance weights beside what each plan does on the robot (`plan_table`,
into `DIR/plans.json`); `--calibration` prints the model's prediction of straight back after a turn beside what the
robot does (`calibration_table`, into `DIR/calibration.json`). Put the chosen settings into
`configs/wheeled.yaml` (`control`, the w1 = 0.3 arm) and `experiments/wheeled.py` (`NO_VARIANCE_CONTROL`).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np

from dpmpb.control import Controller
from dpmpb.experiments import wheeled as W
from dpmpb.experiments.common import Experiment
from dpmpb.fileio import atomic_write_text
from dpmpb.modelfile import load_model
from dpmpb.tasks import task_config, wheeled

FIXED_COMMANDS = {
    "straight back": lambda k: (-0.2, 0.0),
    "0.2 s forward at 0.1 m/s, then back": lambda k: (0.1, 0.0) if k < 1 else (-0.2, 0.0),
    "0.4 s forward at 0.1 m/s, then back": lambda k: (0.1, 0.0) if k < 2 else (-0.2, 0.0),
    "0.4 s forward at 0.15 m/s, then back": lambda k: (0.15, 0.0) if k < 2 else (-0.2, 0.0),
    "back turning against (-0.25 rad/s)": lambda k: (-0.2, -0.25),
    "back turning against (-0.5 rad/s)": lambda k: (-0.2, -0.5),
    "back turning the same way (0.25 rad/s)": lambda k: (-0.2, 0.25),
    "back, rotation alternating 0.3 rad/s": lambda k: (-0.2, 0.3 * (-1) ** k),
    "0.6 s turning against in place, then back": lambda k: (0.0, -0.5) if k < 3 else (-0.2, 0.0),
    "straight back at -0.3 m/s": lambda k: (-0.3, 0.0),
}
"""Fixed commands after the env's `after_rotation` scenario (counter-clockwise), for `physics_table`."""

PLANS = {
    "straight back": lambda k: (-0.2, 0.0),
    "0.2 s forward at 0.15 m/s, then back": lambda k: (0.15, 0.0) if k < 1 else (-0.2, 0.0),
    "0.2 s forward at 0.2 m/s, then back": lambda k: (0.2, 0.0) if k < 1 else (-0.2, 0.0),
    "0.4 s forward at 0.15 m/s, then back": lambda k: (0.15, 0.0) if k < 2 else (-0.2, 0.0),
    "back turning against (-0.25 rad/s)": lambda k: (-0.2, -0.25),
    "back turning against (-0.5 rad/s), full speed": lambda k: (-0.3, -0.5),
}
"""Open-loop plans after the rotation that `plan_table` scores with the model's objective and runs on the robot."""
PLAN_WEIGHTS = (0.0, 0.3, 1.0, 3.0)
"""Variance weights `plan_table` scores the plans with."""

FIRST_DEVELOPMENT_SEED = 100
"""Development (tuning) experiment seeds start here; every seed below is an evaluation seed of docs/results.md."""

GRID = {"horizon": (8, 16), "gamma_max": (1.0, 2.0), "n_epoch": (3, 10)}
"""The settings tried for both arms (the shipped config's horizon 8, gamma_max 1.0 and 3 epochs among them).
`--restarts 8` adds `ControlConfig.restarts` (0 or 8) as a further dimension: on these tuning trials that chose 8
restarts for both arms (58 and 55 of 72), but at the fresh evaluation seeds 15-17 those controllers did no better
than the plain command (docs/results.md), so the shipped config keeps the warm start alone. `--weights 1 3` at
seeds 100-103 (96 tuning trials): w1 = 0.3, 1 and 0 all 60/96 at their best settings, w1 = 3 56, the plain command
52: no weight beats w1 = 0, so the shipped config keeps the paper's 0.3."""


def physics_table(n: int, first: int = 1000, floors: tuple[str, ...] = ("room", "corridor", "hall")) -> None:
    """Print how often each of `FIXED_COMMANDS` backs more than `SUCCESS_BACK` m after the rotation.

    Over env seeds `first` .. `first + n - 1`, `BACK_STEPS` steps each: the figures of the env's docstring, by which
    its caster friction and spring were set (straight back stuck in about half of the room's trials, a short drive
    forward freeing them, turning not).
    """
    for floor in floors:
        for name, command in FIXED_COMMANDS.items():
            ok = sum(_fixed_trial(command, seed, floor) for seed in range(first, first + n))
            print(f"{floor:8s} {name:42s} {ok:3d}/{n}", flush=True)


def plan_table(out: Path, seeds: list[int], trials: int, quick: bool = False) -> dict[str, Any]:
    """What the controller's objective prefers after the rotation, and what works: `PLANS` on the tuning trials.

    For every development seed's model (trained as `trained` does) and each of its tuning trials: the objective
    `h` of each plan over the control horizon (the config's objective with the variance weight set to each of
    `PLAN_WEIGHTS`), the model's predicted mean and sd of w_trans on the plan's last step, and whether the plan, sent
    as a fixed command for `BACK_STEPS` steps, backs the base. Prints per plan: mean h per weight, the trials where
    it has the lowest h per weight, the predictions and its successes on the robot.
    """
    table: dict[str, Any] = {}
    for seed in seeds:
        model, p, exp = trained(out / f"seed-{seed}", seed, quick)
        tuning = exp.seeds.tuning(trials)
        base = model.config.control
        n = base.horizon
        warm = W.Warmup(model)
        objectives = {w: Controller(model, W.with_variance(base, w)) for w in PLAN_WEIGHTS}
        h = {name: {w: [] for w in PLAN_WEIGHTS} for name in PLANS}
        last = {name: [] for name in PLANS}
        for ts in tuning:
            env, obs, rotation = _after_turn(ts, None)
            env.close()
            state = warm(rotation, p["room"])
            for name, plan in PLANS.items():
                u = np.array([plan(k) for k in range(n)], np.float32)
                rollout = warm.plan_rollout(state, obs, p["room"], u)
                for w, c in objectives.items():
                    h[name][w].append(float(c.objective(rollout, c.refs({"w": W.W_REF_ORIG}))))
                std, mean = model.normalizer.std[0], model.normalizer.mean[0]
                last[name].append((float(rollout.s[-1, 0] * std + mean), float(np.sqrt(rollout.var[-1, 0]) * std)))
        print(f"seed {seed}: tuning trials {tuning[0]}..{tuning[-1]}, horizon {n}", flush=True)
        rows = {}
        for name, plan in PLANS.items():
            ok = sum(_fixed_trial(plan, ts) for ts in tuning)
            best = {
                w: sum(min(PLANS, key=lambda k, i=i, w=w: h[k][w][i]) == name for i in range(len(tuning)))
                for w in PLAN_WEIGHTS
            }
            m, sd = np.mean(last[name], 0)
            rows[name] = {
                "h": {w: float(np.mean(h[name][w])) for w in PLAN_WEIGHTS},
                "lowest_h": best,
                "last_mean": float(m),
                "last_sd": float(sd),
                "successes": ok,
            }
            print(
                f"  {name:46s} "
                + " ".join(f"w1={w:g}: h {np.mean(h[name][w]):.2f} best {best[w]:2d}" for w in PLAN_WEIGHTS)
                + f" | last step: mean {m:+.3f} sd {sd:.3f} m/s | on the robot {ok}/{len(tuning)}",
                flush=True,
            )
        table[seed] = rows
    return table


SHORT_TURN = 6
"""Steps of the short turn in place (1.2 s, a quarter to a third of a turn) that `calibration_table` sets beside the
scenario's full rotation: a turn as long as the recorded data's (`MotionDesign.turn_hold`)."""


def _after_turn(seed: int, steps: int | None) -> tuple[Any, np.ndarray, np.ndarray]:
    """The room env at `seed` after a turn: (env, the last observation, the turn's rows `(s[t], u[t])`).

    The scenario's full rotation (`steps` None), or `steps` of turning in place at a rate drawn from `seed`, then
    `STOP_STEPS` of standing; the rows warm a model up as the rotation's prelude does.
    """
    env = wheeled.make("room")
    if steps is None:
        obs, info = env.reset(seed=seed, options={"scenario": "after_rotation"})
        return env, obs, W.prelude_rows(info)
    obs, _ = env.reset(seed=seed)
    rate = float(np.random.default_rng(seed).uniform(*wheeled.ROTATION_SPEED))
    rows = []
    for u in [np.array([0.0, rate])] * steps + [np.zeros(2)] * wheeled.STOP_STEPS:
        rows.append(np.concatenate([obs, u]))
        obs = env.step(u)[0]
    return env, obs, np.array(rows, np.float32)


def calibration_table(out: Path, seeds: list[int], trials: int, quick: bool = False) -> dict[str, Any]:
    """Whether the model knows how often straight back sticks after a turn: its prediction against the robot.

    For every development seed's model (as `trained` trains it) and its tuning trials, after the scenario's full
    rotation and after a `SHORT_TURN`-step turn: the model's open-loop mean and sd of w_trans over steps 3 to N of
    straight back (the room's online PB, the control horizon N), and the robot's mean w_trans over the same steps
    when it is sent straight back, with the spread of that mean over the trials and the trials stuck (still above
    -0.07 m/s over the last 3 steps). A calibrated model's mean matches the robot's, and its sd the spread.
    """
    table: dict[str, Any] = {}
    for seed in seeds:
        model, p, exp = trained(out / f"seed-{seed}", seed, quick)
        warm, n = W.Warmup(model), model.config.control.horizon
        std, mean = model.normalizer.std[0], model.normalizer.mean[0]
        back = np.tile(W.W_REF_ORIG, (n, 1)).astype(np.float32)
        rows = {}
        for name, steps in (("after the full rotation", None), (f"after {SHORT_TURN} steps of turning", SHORT_TURN)):
            predicted, sd, robot = [], [], []
            for ts in exp.seeds.tuning(trials):
                env, obs, turn = _after_turn(ts, steps)
                rollout = warm.plan_rollout(warm(turn, p["room"]), obs, p["room"], back)
                predicted.append(np.asarray(rollout.s[3:, 0]) * std + mean)
                sd.append(np.sqrt(np.asarray(rollout.var[3:, 0])) * std)
                robot.append([env.step(W.W_REF_ORIG)[0][0] for _ in range(n)][2:])
                env.close()
            robot = np.array(robot)
            rows[name] = {
                "predicted_mean": float(np.mean(predicted)),
                "predicted_sd": float(np.mean(sd)),
                "robot_mean": float(robot.mean()),
                "robot_spread": float(robot.mean(1).std()),
                "stuck": int(np.sum(robot[:, -3:].mean(1) > -0.07)),
                "trials": len(robot),
            }
            r = rows[name]
            print(
                f"seed {seed} {name:28s}: w_trans of straight back, steps 3-{n}: model {r['predicted_mean']:+.3f} "
                f"(sd {r['predicted_sd']:.3f}), robot {r['robot_mean']:+.3f} (spread {r['robot_spread']:.3f}; "
                f"stuck {r['stuck']}/{r['trials']})",
                flush=True,
            )
        table[seed] = rows
    return table


def _fixed_trial(plan, seed: int, floor: str = "room") -> bool:
    """Whether the fixed command `plan(k)` backs the base more than `SUCCESS_BACK` m after the rotation at `seed`."""
    env = wheeled.make(floor)
    _, info = env.reset(seed=seed, options={"scenario": "after_rotation"})
    x0, y0, yaw0 = info["pose"]
    heading = np.array([np.cos(yaw0), np.sin(yaw0)])
    disp = [float(heading @ (env.step(plan(k))[4]["pose"][:2] - (x0, y0))) for k in range(W.BACK_STEPS)]
    return min(disp) < -W.SUCCESS_BACK


def trained(out: Path, seed: int, quick: bool) -> tuple[Any, dict[str, np.ndarray], Experiment]:
    """The model and online PBs of the experiment at `seed` (trained as `run` trains them, or reused from `out`)."""
    size = W.QUICK if quick else W.FULL
    exp = Experiment("wheeled", out, quick=quick, seed=seed)
    cache = out / "tuning_model.json"
    key = {"sizes": list(size.__dict__.values()), "train_seed": exp.train_seed(task_config("wheeled").train.seed)}
    if cache.exists() and (out / "model.safetensors").exists():
        saved = json.loads(cache.read_text())
        if all(saved.get(k) == v for k, v in key.items()):
            return load_model(out / "model.safetensors"), {k: np.asarray(v) for k, v in saved["p"].items()}, exp
    _, learned = W.learn_floors(exp, size)
    p = {k: np.asarray(v).tolist() for k, v in learned.online_p.items()}
    atomic_write_text(cache, json.dumps(key | {"p": p}) + "\n")
    return learned.model, learned.online_p, exp


def tune(
    out: Path,
    seeds: list[int],
    trials: int,
    quick: bool = False,
    weights: tuple[float, ...] = (),
    restarts: tuple[int, ...] = (),
) -> dict[str, Any]:
    """Run the grid for both arms at every seed; returns (and writes) the table and the choice.

    `weights`: other variance weights to try as arms of their own over the same grid (the paper's w1 = 0.3 is
    kept unless one of them does better on the tuning trials); `restarts`: numbers of restarts to try besides 0.
    """
    grid = GRID | ({"restarts": (0, *restarts)} if restarts else {})
    points = [dict(zip(grid, v, strict=True)) for v in itertools.product(*grid.values())]
    table: dict[str, dict[str, list[int]]] = {"w1_0.3": {}, "w1_0": {}} | {f"w1_{w:g}": {} for w in weights}
    probes = {}
    for seed in seeds:
        model, p, exp = trained(out / f"seed-{seed}", seed, quick)
        tuning = exp.seeds.tuning(trials)
        base = model.config.control
        probes[seed] = W.variance_probe(model, W.Warmup(model), p["room"], tuning)
        print(
            f"seed {seed}: tuning trials {tuning[0]}..{tuning[-1]}; predicted sd of w_trans after the rotation "
            f"(room's PB): straight back {probes[seed]['back_sd']:.3f}, forward first "
            f"{probes[seed]['forward_first_sd']:.3f} m/s",
            flush=True,
        )
        plain = W.run_trials(model, tuning, {"plain": (None, W.W_REF_ORIG)})["plain"]
        print(f"  plain command: {sum(r['success'] for r in plain)}/{trials}", flush=True)
        for point in points:
            arms = [("w1_0.3", base.model_copy(update=point)), ("w1_0", W.without_variance(base, point))]
            arms += [(f"w1_{w:g}", W.with_variance(base.model_copy(update=point), w)) for w in weights]
            for arm, control in arms:
                runs = W.run_trials(model, tuning, {arm: (control, p["room"])})[arm]
                ok = sum(r["success"] for r in runs)
                table[arm].setdefault(json.dumps(point), []).append(ok)
                ff = sum(r["forward_first"] for r in runs)
                print(f"  {arm:6s} {json.dumps(point)}: {ok}/{trials} (forward first {ff})", flush=True)
    choice = {}
    for arm, rows in table.items():

        def rank(k: str, rows: dict = rows) -> tuple:
            v = json.loads(k)
            return (sum(rows[k]), -v["horizon"], -v["n_epoch"], -v.get("restarts", 0), -v["gamma_max"])

        best = max(rows, key=rank)
        choice[arm] = {"settings": json.loads(best), "successes": sum(rows[best]), "of": trials * len(seeds)}
    result = {
        "seeds": seeds,
        "trials_per_seed": trials,
        "quick": quick,
        "grid": grid,
        "weights": list(weights),
        "successes": table,
        "choice": choice,
        "probe": probes,
    }
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "tuning.json", json.dumps(result, indent=2) + "\n")
    print("successes over all tuning trials (setting: per seed -> total):")
    for arm, rows in table.items():
        for k, v in rows.items():
            print(f"  {arm:6s} {k}: {v} -> {sum(v)}/{trials * len(seeds)}")
    for arm, c in choice.items():
        print(f"chosen for {arm}: {c['settings']} ({c['successes']}/{c['of']})")
    return result


def main(argv: list[str] | None = None) -> None:
    """Command line: `python -m dpmpb.experiments.tune_wheeled [-o DIR] [--seeds 100 101 102] [--trials 24]`."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("runs/tune_wheeled"), help="output folder (models reused)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102], help="development experiment seeds")
    ap.add_argument("--trials", type=int, default=24, help="tuning trials per seed and setting")
    ap.add_argument("--quick", action="store_true", help="the quick run's sizes (a smoke test of this script)")
    ap.add_argument("--train-only", action="store_true", help="train and keep the seeds' models, run no trials")
    ap.add_argument("--weights", type=float, nargs="*", default=[], help="other variance weights to try (arms)")
    ap.add_argument("--restarts", type=int, nargs="*", default=[], help="control.restarts to try besides 0")
    ap.add_argument("--physics", type=int, metavar="N", help="print the fixed-command table over N env seeds, only")
    ap.add_argument("--plans", action="store_true", help="print the objective's ranking of fixed plans (plan_table)")
    ap.add_argument("--calibration", action="store_true", help="print the model's backing against the robot's")
    a = ap.parse_args(argv)
    if any(r <= 0 for r in a.restarts):
        ap.error(f"--restarts {a.restarts}: give positive numbers of restarts (0, the warm start alone, is always in)")
    if a.physics:
        physics_table(a.physics)
        return
    reserved = sorted(s for s in a.seeds if s < FIRST_DEVELOPMENT_SEED)
    if reserved:
        ap.error(
            f"--seeds {reserved}: experiment seeds below {FIRST_DEVELOPMENT_SEED} are kept for evaluation "
            "(docs/results.md has used 5-20); develop at 100 or above"
        )
    if a.plans or a.calibration:
        table = (plan_table if a.plans else calibration_table)(a.out, a.seeds, a.trials, a.quick)
        a.out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(a.out / ("plans.json" if a.plans else "calibration.json"), json.dumps(table, indent=2) + "\n")
        return
    if a.train_only:
        for seed in a.seeds:
            trained(a.out / f"seed-{seed}", seed, a.quick)
        return
    tune(a.out, a.seeds, a.trials, a.quick, tuple(a.weights), tuple(a.restarts))


if __name__ == "__main__":
    main()
