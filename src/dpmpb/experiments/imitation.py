"""Imitation with motion style (the paper's "Imitation Learning Considering Motion Style", MusashiLarm closing a box).

1. Demonstrations: the scripted teacher of `dpmpb.tasks.musclearm` (standing in for the paper's VR operator) closes
   the box's lid in four styles (slow or fast, elbow low or high), the box drawn anew for every demonstration,
   recorded through the run time as a person's teaching would be (`collect`); s = (z, f), u = l_ref.
2. Structure selection and training with 3-D PB (the paper's result: CTM, every L_n low). How PB is organised by
   style: R^2 of a linear map from each demonstration's p_k to the teacher's duration and elbow swivel, against the
   same fit with the episodes' figures shuffled.
3. The robot imitates by forward propagation of the CTM (`Controller`), PB held at the demonstrated slow style's
   centroid ("before"), three box poses and three trials each (the trials differ in the start posture and the
   sensors' noise). Steps until the lid is closed, whether it closed, the spread of the trials.
4. The style update (the paper's eq. style-loss): the Online PB Updater streams each before-trial's own data with
   `online.objective`'s smooth term on l_ref, `w1 < 0` (maximise the change of the predicted commands), from the
   slow style's PB; the same stream with `w1 = 0` (the prediction loss alone) is the baseline. Then the same trial
   (same seed) again with the updated PB ("after"), and with the plain update's PB.
5. Orderings: the lid closed sooner after the update, at every pose; success after >= before; the update moves p
   toward the fast demonstrations' p_k (further than the plain update); at different poses it moves the same way.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpmpb import pbspace
from dpmpb.config import Config, ObjectiveTerm
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    collect_conditions,
    fmt,
    network_rows,
    network_text,
    orderings_text,
    paired_sign_test,
    pb_map,
    pooled_sign_test,
    train_and_map,
    tune,
    tuning_text,
)
from dpmpb.model import Model
from dpmpb.online import OnlinePBUpdater
from dpmpb.plots import plot_series
from dpmpb.runtime import EpisodeLog, GymRobot, Runner
from dpmpb.tasks import musclearm

ENTRY = "dpmpb.tasks.musclearm:make"
CONFIG_TASK = "musclearm"
"""The robot whose shipped config (`dpmpb/tasks/configs/musclearm.yaml`) the experiment runs."""
BEFORE, FAST = "slow_low", "fast_low"
"""The demonstrated style the robot imitates before the update, and the faster style of the same elbow."""


@dataclass(frozen=True)
class Sizes:
    """How much of everything a run does."""

    episodes: int
    """Demonstrations per style (four styles)."""
    epochs: int
    select_epochs: int
    ae_epochs: int
    poses: int
    """Evaluation box poses (the paper: three)."""
    trials: int
    """Evaluation trials per pose (the paper: three), paired before / after by seed."""
    tuning_poses: int
    """Tuning box poses (one trial each) on which the style weight w1 is chosen."""
    steps: int = 100
    """Steps of a trial (the paper's update used about 100 steps of data)."""


# Developed at tuning experiment seeds 100-102 (`tune_imitation.py`). FULL: 40 demonstrations (the paper: 30) and what
# a run of three seeds on the shared 2-core machine could train in the time there was (an autoencoder of 40 epochs
# predicted better: validation loss 0.10 against 0.14 with 10, at seed 101). QUICK: at seed 100 (an earlier version
# whose demonstrations each drew their own box) it closed no lid before the update and 6 of 9 after it, 0 of 9 after
# the update with w1 = 0.
FULL = Sizes(10, 100, 30, 10, 3, 3, 2)
QUICK = Sizes(6, 60, 20, 5, 3, 3, 2)

TRAIN = {"lr": 0.002, "burn_loss": True, "inferable": "threshold", "keep": ["z", "f"]}
"""Training settings of the experiment, chosen at tuning experiment seeds (`tune_imitation.py`). `burn_loss`: the
style update's own rollout starts from a window's first row with a zero LSTM state, so the network is trained to
predict from there too (without it, from every style's PB, the first commands from a zero state jumped by 21 mm and
knocked the lid shut). `inferable: threshold` is the paper's rule (L_n < l_thre): the teacher's commands change
smoothly, so their persistence loss is tiny (0.004 against an L_n of 0.08 at seed 100) and the persistence rule would
drop them, and the imitation with them; both losses are reported. `keep`: the style update's loss is the prediction
error of s = (z, f) plus the style term, so both stay outputs (decided before training, as the paper's L_n of both
were low; at experiment seed 6 a 30-epoch selection run measured 0.33 and 0.35 and would have kept neither)."""

W1_GRID = {f"w1 {w:g}": w for w in (-0.03, -0.1, -0.3)}
"""Weights of the style term tried on the tuning poses (the paper gives only w1 < 0); the shipped -0.1 among them."""

SHUFFLES = 1000
"""Permutations of the R^2 test."""


# -- demonstrations ------------------------------------------------------------------------------------------
def demonstrate(exp: Experiment, config: Config, size: Sizes) -> tuple[Any, dict[str, dict[str, Any]]]:
    """Record the teacher's demonstrations; (dataset, the plan of each episode by name: duration, swivel, style, box).

    Demonstration i of every style has its own box (`box_pose` of a data seed), each style's i-th at the same box:
    the styles differ in the motion alone.
    """
    teachers: dict[int, musclearm.Teacher] = {}

    def policy(seed: int) -> musclearm.Teacher:
        teachers[seed] = musclearm.Teacher(seed=seed)
        return teachers[seed]

    boxes = [box_pose(s) for s in exp.seeds.data(size.episodes, offset=90_000)]
    for i, box in enumerate(boxes):
        dataset = collect_conditions(
            exp,
            ENTRY,
            config,
            musclearm.CONDITIONS,
            1,
            size.steps,
            policy=policy,
            seed_offset=i,
            reset_options={"box": box},
        )
    plans = {}
    for j, cond in enumerate(musclearm.CONDITIONS):
        for i, box in enumerate(boxes):
            plan = teachers[exp.seeds.data(1, i + 1000 * j)[0]].plan  # collect_conditions' seed of the episode
            plans[f"{cond}/ep{i:03d}"] = {
                "duration": plan.duration,
                "swivel": plan.swivel,
                "style": cond,
                "box": list(box),
            }
    return dataset, plans


def r_squared(pb: np.ndarray, y: np.ndarray) -> float:
    """R^2 of the least-squares linear map (with intercept) from PB `(K, P)` to a figure `(K,)`."""
    a = np.column_stack([pb, np.ones(len(pb))])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    resid = y - a @ coef
    return float(1.0 - resid @ resid / np.sum((y - y.mean()) ** 2))


def style_organisation(exp: Experiment, model: Model, plans: dict[str, dict[str, float]]) -> dict[str, Any]:
    """R^2 of a linear map from each trained episode's p_k to its duration and its elbow swivel, vs shuffled."""
    y = {k: np.array([plans[name][k] for name in model.episodes]) for k in ("duration", "swivel")}
    for i, k in enumerate(("box_x", "box_y", "box_yaw")):  # what else PB may carry: where the box was
        y[k] = np.array([plans[name]["box"][i] for name in model.episodes])
    rng = np.random.default_rng([exp.seed, SHUFFLES])
    out = {}
    for k, v in y.items():
        observed = r_squared(model.pb, v)
        shuffled = np.array([r_squared(model.pb, rng.permutation(v)) for _ in range(SHUFFLES)])
        out[k] = {
            "r2": observed,
            "shuffled_p95": float(np.percentile(shuffled, 95)),
            "p_value": float((1 + np.sum(shuffled >= observed)) / (1 + SHUFFLES)),
        }
    return out


# -- trials ----------------------------------------------------------------------------------------------------
BOX_SPREAD = 1.0
"""Fraction of each of BOX_RANGE's sides, about its centre, that the boxes of the demonstrations and the trials
are drawn in."""


def box_pose(seed: int) -> tuple[float, float, float]:
    """A box pose (x, y, yaw) drawn uniformly from `seed` in the middle `BOX_SPREAD` of BOX_RANGE."""
    rng = np.random.default_rng(seed)
    out = []
    for k in ("x", "y", "yaw"):
        lo, hi = musclearm.BOX_RANGE[k]
        mid, half = 0.5 * (lo + hi), 0.5 * BOX_SPREAD * (hi - lo)
        out.append(float(rng.uniform(mid - half, mid + half)))
    return tuple(out)


class HoldFirst:
    """A CTM controller that holds the arm's standing targets `u0` `(U,)` for the first `steps` steps.

    The network is trained with `n_burn` steps of burn-in before its predictions count, so its first predictions
    from a zero LSTM state are untrained (measured: a 21 mm jump of the targets at the first step, the lid knocked
    shut at any PB). Holding while the LSTM state follows the standing arm is what the teacher does too (it waits
    0.6-1.4 s before it moves).
    """

    def __init__(self, controller: Controller, u0: np.ndarray, steps: int):
        self.controller, self.u0, self.steps, self.k = controller, np.asarray(u0, np.float64), steps, 0
        controller.reset(self.u0)

    def step(self, state, s_t, p=None, refs=None, x_prev=None):
        """The controller's step (the state advanced by `x_prev`), its command replaced by `u0` while holding."""
        out = self.controller.step(state, s_t, p, refs=refs, x_prev=x_prev)
        self.k += 1
        return dataclasses.replace(out, u=self.u0.copy()) if self.k <= self.steps else out


def trial(model: Model, config: Config, p: np.ndarray, seed: int, box: tuple, steps: int) -> dict[str, Any]:
    """The robot imitating with PB `p` for `steps` steps from `reset(seed, box)`: forward propagation of the CTM.

    Returns `closed_step` (None if the lid never closed), `closed`, `steps_to_close` (`steps + 1` when it did not:
    a censored count), the observed log `x` `(steps, S + U)`, `lid_angle` `(steps,)` and `muscle_length`
    `(steps + 1, 10)` (row 0 at reset).
    """
    robot = GymRobot(musclearm.make(BEFORE), config)
    robot.reset(seed=seed, options={"box": box})
    lengths, lids = [robot.last_info["muscle_length"]], []

    def on_step(k: int, extra: dict) -> None:
        lengths.append(robot.last_info["muscle_length"])
        lids.append(robot.last_info["lid_angle"])

    controller = HoldFirst(Controller(model), robot.last_info["l_ref"], model.config.train.n_burn)
    log = EpisodeLog(None, config)
    Runner(robot, config, model=model, controller=controller, p=p, log=log, on_step=on_step).run(steps)
    info = robot.last_info
    robot.close()
    closed_step = info["closed_step"]
    return {
        "closed_step": closed_step,
        "closed": bool(info["closed"]),
        "steps_to_close": steps + 1 if closed_step is None else int(closed_step),
        "x": np.stack(log.rows),
        "lid_angle": np.array(lids),
        "muscle_length": np.array(lengths),
    }


def with_style_weight(model: Model, w1: float) -> Model:
    """The model whose `online.objective` style term (the smooth term on l_ref) has weight `w1`."""
    online = model.config.online
    terms = [t for t in online.objective if not (t.term == "smooth" and t.signal == "l_ref")]
    terms.append(ObjectiveTerm(term="smooth", signal="l_ref", weight=w1, start=1))
    online = online.model_copy(update={"objective": terms})
    return dataclasses.replace(model, config=model.config.model_copy(update={"online": online}))


def update(model: Model, x: np.ndarray, p0: np.ndarray, w1: float) -> np.ndarray:
    """Stream `x` `(T, S + U)` through the Online PB Updater from `p0` with the style weight `w1`; p after each step."""
    updater = OnlinePBUpdater(with_style_weight(model, w1), p0=p0)
    return np.stack([r.p for r in updater.stream(x)])


# -- the experiment --------------------------------------------------------------------------------------------
def style_update(exp: Experiment, model: Model, config: Config, size: Sizes) -> dict[str, Any]:
    """Tune w1 on tuning poses, then before / after (and the plain update) at the evaluation poses."""
    p_before, p_fast = model.class_pb(BEFORE), model.class_pb(FAST)
    tuning_seeds = exp.seeds.tuning(size.tuning_poses)
    exp.seeds_used("w1 tuning trials", "tuning", tuning_seeds)
    befores = {s: trial(model, config, p_before, s, box_pose(s), size.steps) for s in tuning_seeds}

    def score(w1: float) -> float:
        steps = []
        for s, before in befores.items():
            p = update(model, before["x"], p_before, w1)[-1]
            steps.append(trial(model, config, p, s, box_pose(s), size.steps)["steps_to_close"])
        return float(np.mean(steps))

    chosen = tune(exp, "style weight w1", W1_GRID, score, tuning_seeds)
    w1 = W1_GRID[chosen]

    pose_seeds = exp.seeds.evaluation(size.poses)
    trial_seeds = exp.seeds.evaluation(size.poses * size.trials, offset=1000)
    exp.seeds_used("box poses", "evaluation", pose_seeds)
    exp.seeds_used("before / after trials", "evaluation", trial_seeds)
    trials, trajectories = [], []
    for i, ps in enumerate(pose_seeds):
        box = box_pose(ps)
        for j in range(size.trials):
            seed = trial_seeds[i * size.trials + j]
            exp.step(f"pose {i + 1}, trial {j + 1}: before, the update, after")
            before = trial(model, config, p_before, seed, box, size.steps)
            traj = update(model, before["x"], p_before, w1)
            plain = update(model, before["x"], p_before, 0.0)
            after = trial(model, config, traj[-1], seed, box, size.steps)
            after_plain = trial(model, config, plain[-1], seed, box, size.steps)
            if j == 0:
                trajectories.append((f"pose {i + 1}", traj))
            trials.append(
                {
                    "pose": i,
                    "box": list(box),
                    "seed": seed,
                    "before": before["steps_to_close"],
                    "after": after["steps_to_close"],
                    "after_plain": after_plain["steps_to_close"],
                    "closed_before": before["closed"],
                    "closed_after": after["closed"],
                    "closed_after_plain": after_plain["closed"],
                    "t_after": pbspace.between(traj[-1], p_before, p_fast),
                    "t_plain": pbspace.between(plain[-1], p_before, p_fast),
                    "d_fast_after": float(np.linalg.norm(traj[-1] - p_fast)),
                    "d_fast_plain": float(np.linalg.norm(plain[-1] - p_fast)),
                    "d_fast_before": float(np.linalg.norm(p_before - p_fast)),
                    "move": (traj[-1] - p_before).tolist(),
                    "p_after": traj[-1].tolist(),
                    "_lengths": (before["muscle_length"], after["muscle_length"]),
                }
            )
    return {"w1": w1, "trials": trials, "trajectories": trajectories}


def pose_table(trials: list[dict], n_poses: int) -> list[dict[str, Any]]:
    """Per pose: mean and spread (sd) of the steps until closed, before and after, and the successes."""
    out = []
    for i in range(n_poses):
        ts = [t for t in trials if t["pose"] == i]
        row: dict[str, Any] = {"pose": i, "box": ts[0]["box"]}
        for k in ("before", "after", "after_plain"):
            v = np.array([t[k] for t in ts], float)
            row[f"{k}_mean"], row[f"{k}_sd"] = float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
            row[f"{k}_closed"] = int(sum(t[f"closed_{k}"] for t in ts))
        out.append(row)
    return out


def direction_agreement(trials: list[dict], n_poses: int) -> float:
    """The least cosine between the mean PB moves of two different poses (1: the same direction)."""
    moves = [np.mean([t["move"] for t in trials if t["pose"] == i], axis=0) for i in range(n_poses)]
    cos = [
        float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-12))
        for i, a in enumerate(moves)
        for b in moves[i + 1 :]
    ]
    return min(cos) if cos else math.nan


def run(exp: Experiment, size: Sizes | None = None) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out` (`size`: default QUICK/FULL)."""
    size = size or (QUICK if exp.quick else FULL)
    exp.config_task = CONFIG_TASK
    config = exp.config(
        train={"epochs": size.epochs, "select_epochs": size.select_epochs, **TRAIN},
        autoencoder={"epochs": size.ae_epochs},
    )
    exp.step(f"the teacher demonstrates {size.episodes} times in each of {len(musclearm.CONDITIONS)} styles")
    dataset, plans = demonstrate(exp, config, size)
    exp.step("training (structure selection, then the final network)")
    model = train_and_map(exp, dataset, config)
    exp.record(persistence=model.report.get("persistence"))
    organised = style_organisation(exp, model, plans)
    demo_steps = {c: [p["duration"] for n, p in plans.items() if p["style"] == c] for c in musclearm.CONDITIONS}
    exp.record(pb_style_r2=organised, demo_duration_s={c: float(np.mean(v)) for c, v in demo_steps.items()})

    exp.step("imitation before and after the style update")
    got = style_update(exp, model, config, size)
    trials, w1 = got["trials"], got["w1"]
    poses = pose_table(trials, size.poses)
    exp.record(
        style_w1=w1,
        style_trials=[{k: v for k, v in t.items() if not k.startswith("_")} for t in trials],
        style_poses=poses,
        steps_before_mean=float(np.mean([t["before"] for t in trials])),
        steps_after_mean=float(np.mean([t["after"] for t in trials])),
        steps_after_plain_mean=float(np.mean([t["after_plain"] for t in trials])),
        closed_before=int(sum(t["closed_before"] for t in trials)),
        closed_after=int(sum(t["closed_after"] for t in trials)),
        closed_after_plain=int(sum(t["closed_after_plain"] for t in trials)),
        n_trials=len(trials),
        t_toward_fast_after=float(np.mean([t["t_after"] for t in trials])),
        t_toward_fast_plain=float(np.mean([t["t_plain"] for t in trials])),
        direction_cosine_min=direction_agreement(trials, size.poses),
    )
    r = exp.results
    r["seconds_faster"] = (r["steps_before_mean"] - r["steps_after_mean"]) * musclearm.CONTROL_PERIOD

    pb_map(
        exp,
        model,
        "pb",
        got["trajectories"][:2],
        [(f"{BEFORE} (before)", model.class_pb(BEFORE))],
        title=f"imitation: PB of each demonstration, the style update's trajectory at two box poses (w1 = {w1:g})",
    )
    first = [t for t in trials if t["pose"] == 0]
    lines = []
    for j, t in enumerate(first):
        for label, lengths in zip(("before", "after"), t["_lengths"], strict=True):
            lines.append((f"{label}-{j + 1}", np.linalg.norm(lengths - lengths[0], axis=1)))
    path = plot_series(
        np.arange(size.steps + 1),
        [("||l - l_init||_2 (m)", lines)],
        exp.out / "muscle_length.png",
        title="pose 1: the muscle lengths' change from the start, three trials before and after the update",
    )
    exp.figure(path, "||l - l_init||_2 over the trials at pose 1, before and after the style update (paper's (d))")

    decide(exp, model, trials, poses)
    exp.text(
        f"Demonstrations: {size.episodes} per style, {len(musclearm.CONDITIONS)} styles, {size.steps} steps each; the "
        "teacher's mean duration per style: "
        + ", ".join(f"{c} {v:.1f} s" for c, v in r["demo_duration_s"].items())
        + ". PB against the teacher's figures and the box's pose (R^2 of a linear map from p_k; shuffled episodes' "
        "95th percentile): "
        + "; ".join(f"{k} {v['r2']:.3f} ({v['shuffled_p95']:.3f})" for k, v in organised.items())
        + "."
    )
    exp.text(
        f"Imitation by forward propagation with the PB of {BEFORE}, then the style update (w1 = {w1:g}, tuned on "
        f"tuning poses) on each before-trial's own {size.steps} steps, then the same trial again. Steps until the "
        f"lid is closed ({size.steps + 1} when it did not close), per pose, mean (sd) before / after / after the "
        "plain update (w1 = 0): "
        + "; ".join(
            f"pose {p['pose'] + 1} {p['before_mean']:.1f} ({p['before_sd']:.1f}) / {p['after_mean']:.1f} "
            f"({p['after_sd']:.1f}) / {p['after_plain_mean']:.1f} ({p['after_plain_sd']:.1f})"
            for p in poses
        )
        + f". Closed: {r['closed_before']}/{len(trials)} before, {r['closed_after']}/{len(trials)} after, "
        f"{r['closed_after_plain']}/{len(trials)} after the plain update. On average the lid closed "
        f"{r['seconds_faster']:.1f} s {'sooner' if r['seconds_faster'] > 0 else 'later'} after the update (the "
        "paper: more than 5 s sooner). Where the updated PB lies from the slow style's (0) to the fast style's "
        f"centroid (1): {r['t_toward_fast_after']:.2f} with the style term, {r['t_toward_fast_plain']:.2f} without; "
        f"the least cosine between two poses' PB moves {r['direction_cosine_min']:.2f}."
    )
    exp.text(
        network_text(r, "L_1..3 = 0.067, 0.050, 0.013, CTM", "0.017")
        + " Persistence losses (predicting no change, the rule `inferable: persistence` compares with): "
        + ", ".join(f"{k} {v:.3f}" for k, v in (r["persistence"] or {}).items())
        + "; the paper's rule L_n < l_thre decided."
    )
    exp.text(tuning_text(exp))
    exp.text(orderings_text(exp))
    exp.write(
        "Imitation with motion style: the musculoskeletal arm closing a box, PB moved toward a faster style",
        [
            *network_rows(r, "CTM", "0.067, 0.050, 0.013", "0.017"),
            (
                "training data",
                f"{size.episodes * len(musclearm.CONDITIONS)} demonstrations ({r['train_episodes']} trained), "
                f"{r['recorded_steps']} steps, {len(model.pb[0])}-D PB",
                "30 demonstrations, about 3000 steps, 3-D PB",
            ),
            *(
                (
                    f"PB -> {k}: R^2 (shuffled 95th pct.)",
                    f"{fmt(v['r2'])} ({fmt(v['shuffled_p95'])})",
                    "by style" if k in ("duration", "swivel") else "",
                )
                for k, v in organised.items()
            ),
            (
                "steps until closed: before / after",
                f"{r['steps_before_mean']:.1f} / {r['steps_after_mean']:.1f}",
                "after more than 5 s (25 steps) sooner",
            ),
            ("seconds sooner after the update", f"{r['seconds_faster']:.1f}", "more than 5"),
            (
                "closed: before / after",
                f"{r['closed_before']}/{len(trials)} / {r['closed_after']}/{len(trials)}",
                "closed",
            ),
            (
                "PB toward the fast style (0 slow, 1 fast): w1 / w1 = 0",
                f"{r['t_toward_fast_after']:.2f} / {r['t_toward_fast_plain']:.2f}",
                "moves toward faster motion",
            ),
            ("least cosine of two poses' PB moves", fmt(r["direction_cosine_min"]), "the same direction"),
        ],
    )


def decide(exp: Experiment, model: Model, trials: list[dict], poses: list[dict]) -> None:
    """Record every ordering the experiment claims (`Experiment.ordering`)."""
    r = exp.results
    ln = r["losses"].get("l_ref")
    exp.ordering(
        "structure_is_ctm",
        "structure selection keeps the commands l_ref in the output: a CTM",
        r["structure"] == "CTM",
        ln,
        r["l_thre"],
        "structure selection (train.inferable's rule) on the demonstrations; ours: L_n of l_ref, baseline: l_thre",
    )
    for k, what in (("duration", "the demonstration's duration"), ("swivel", "the elbow's swivel")):
        o = r["pb_style_r2"][k]
        exp.ordering(
            f"pb_encodes_{k}",
            f"PB is organised by style: a linear map from p_k predicts {what} (R^2) better than with shuffled episodes",
            o["p_value"] < 0.05,
            o["r2"],
            o["shuffled_p95"],
            f"one-sided permutation test of R^2, {SHUFFLES} shuffles (baseline: their 95th percentile)",
            o["p_value"],
        )
    test = paired_sign_test([t["after"] for t in trials], [t["before"] for t in trials], "lower")
    every = all(p["after_mean"] < p["before_mean"] for p in poses)
    exp.ordering(
        "closed_sooner_after_update",
        "the lid is closed sooner after the style update, at every box pose",
        every and test["p_value"] < 0.05,
        r["steps_after_mean"],
        r["steps_before_mean"],
        f"every pose's mean steps lower, and a one-sided sign test on {len(trials)} paired evaluation trials "
        f"({test['wins']} won, {test['losses']} lost, {test['ties']} tied)",
        test["p_value"],
    )
    exp.ordering(
        "success_not_lower",
        "the lid is closed at least as often after the update as before",
        r["closed_after"] >= r["closed_before"],
        r["closed_after"],
        r["closed_before"],
        f"count of closed lids over the {len(trials)} paired evaluation trials",
    )
    test = paired_sign_test([t["t_after"] for t in trials], [t["t_plain"] for t in trials], "higher")
    exp.ordering(
        "update_moves_toward_fast",
        "the style update moves p toward the fast demonstrations' p_k, further than the update without the style term",
        test["p_value"] < 0.05 and r["t_toward_fast_after"] > 0,
        r["t_toward_fast_after"],
        r["t_toward_fast_plain"],
        f"position from the slow (0) to the fast style's centroid (1); one-sided sign test on {len(trials)} updates "
        f"paired with w1 = 0 on the same stream ({test['wins']} won, {test['losses']} lost)",
        test["p_value"],
    )
    exp.ordering(
        "same_direction_at_every_pose",
        "at different box poses the update moves p the same way",
        r["direction_cosine_min"] > 0.5,
        r["direction_cosine_min"],
        0.5,
        "least cosine between the mean PB moves of two poses > 0.5",
    )


def pooled(per_seed: list[dict]) -> dict[str, dict]:
    """Orderings decided on the evaluation trials of every seed together."""
    return {
        "closed_sooner_after_update": pooled_sign_test(
            "the lid is closed sooner after the style update",
            [[t["after"] for t in r["style_trials"]] for r in per_seed],
            [[t["before"] for t in r["style_trials"]] for r in per_seed],
        ),
        "update_moves_toward_fast": pooled_sign_test(
            "the style update moves p toward the fast style's p_k further than w1 = 0",
            [[t["t_after"] for t in r["style_trials"]] for r in per_seed],
            [[t["t_plain"] for t in r["style_trials"]] for r in per_seed],
            "higher",
        ),
    }


def summary_figures(results: dict) -> dict[str, float | None]:
    """The headline figures of one run, as numbers (the multi-seed table)."""
    r = results
    return {
        "L_n l_ref": r["losses"].get("l_ref"),
        "PB -> duration R^2": r["pb_style_r2"]["duration"]["r2"],
        "PB -> swivel R^2": r["pb_style_r2"]["swivel"]["r2"],
        "steps until closed, before": r["steps_before_mean"],
        "steps until closed, after": r["steps_after_mean"],
        "steps until closed, after w1 = 0": r["steps_after_plain_mean"],
        "seconds sooner": r["seconds_faster"],
        "closed before (of trials)": r["closed_before"],
        "closed after (of trials)": r["closed_after"],
        "PB toward fast, w1": r["t_toward_fast_after"],
        "PB toward fast, w1 = 0": r["t_toward_fast_plain"],
        "least cosine of pose moves": r["direction_cosine_min"],
    }
