"""The flexible hand experiment (the paper's "Grasping Object Recognition and Contact Control of Flexible Hand").

1. Random motion of the eight muscles around the grasp (`grasp_motion`) while the hand holds each of six objects
   (`none` included); structure selection and training (the paper's result: STM).
2. The PB map: does it group the p_k by object (silhouette, leave-one-out accuracy)?
3. The unseen `cylinder_l` (the cylinder's shape, the gripper's radius): its PB, fitted with W frozen, should land
   between those of the cylinder and the gripper.
4. Online recognition: stream a new episode of every object through the Online PB Updater from the mean PB.
5. Contact as an anomaly: with p held at `none`, grasping any object makes the prediction errors anomalous.
6. Grasp keeping: push the grasped object; the controller minimises the paper's hand loss (touch, wrist angle and
   muscle lengths held at their values just before the push, touch weighted asymmetrically) against doing nothing,
   same seed, for each pushed object; scored while the push acts, the steps after its end reported beside.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from dpmpb.anomaly import AnomalyDetector
from dpmpb.collect import random_motion
from dpmpb.config import Config
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    between_neighbours,
    fmt,
    learn,
    network_rows,
    network_text,
    orderings_text,
    paired_sign_test,
    pb_grouping,
    pooled_sign_test,
    recognition,
    tune,
    tuning_text,
)
from dpmpb.plots import plot_series
from dpmpb.runtime import EpisodeLog, GymRobot, Runner, observed_costs
from dpmpb.tasks import hand

ENTRY = "dpmpb.tasks.hand:make"


@dataclass(frozen=True)
class Sizes:
    """How much of everything a run does."""

    episodes: int
    steps: int
    epochs: int
    select_epochs: int
    online_steps: int
    unseen_episodes: int
    push_conditions: tuple[str, ...]
    trials: int
    """Evaluation pushes per pushed object (paired: the same push with and without control)."""
    tuning_trials: int
    """Tuning pushes per pushed object, on which the controller's settings are chosen."""


# FULL was set while developing at experiment seed 0 (episode length: silhouette 0.11 at 120 steps, 0.52 at 250),
# so seed 0 does not count among the seeds that check it (docs/results.md). QUICK's streams of 250 steps: at tuning
# experiment seeds 100-102, 150-step streams recognised 3/6 objects at seed 100 (250 steps: 4/6, 6/6, 5/6 with four
# episodes per object, which did not group PB better than three: silhouette 0.28, 0.15, 0.43 against 0.35, 0.59).
FULL = Sizes(6, 400, 40, 15, 300, 2, ("hammer", "cylinder", "gripper"), 4, 2)
QUICK = Sizes(3, 250, 35, 12, 250, 2, ("hammer", "cylinder"), 3, 1)

CONTROL_GRID = {f"gamma_max {g:g}, F weight {w:g}": (g, w) for g in (0.1, 0.3, 1.0) for w in (0.3, 1.0)}
"""Controller settings tried on the tuning pushes: the largest normalised step and the touch term's weight (the
paper gives neither); the configured setting (0.3, 0.3) is among them."""

RETURN_STEPS = 20.0
"""Time constant (steps) of the pull of the random motion back to the grasp it started from (see `grasp_motion`)."""


def grasp_motion(config: Config, seed: int, tau: float = RETURN_STEPS):
    """Random motion around the grasp: uniform draws of dl_ref, each less `1/tau` of the drift from the start.

    `dl_ref` changes the muscle targets, so plain uniform draws make the targets a random walk: every episode
    drifts into its own corner of target space (and onto the target limits), and a held-out episode visits postures
    no training episode did (measured: validation loss 0.22 against 0.13 for predicting no change). The pull keeps
    the targets near the grasp (stationary spread about 4 mm on the wrist, 0.35 rad), where the online
    recognition, contact detection and grasp keeping take place, so every episode samples the same dynamics and PB
    is left to carry what differs between them: the object.
    """
    return random_motion(config, "return", 1.0 / tau, seed)


WARMUP = 8
"""Steps of holding still before the push (the LSTM state settles, the references are taken)."""
PUSH_STEPS = round(hand.PUSH_DURATION / hand.CONTROL_PERIOD)
"""Steps of the push (20): the grasp is to be kept while the load acts, the claim scored."""
RELEASE_STEPS = 10
"""Steps after the push ends, also run and reported: a controller that leant against the push must let go again."""


def grasp_trial(model, config, condition: str, p: np.ndarray, controller: Controller | None, seed: int) -> np.ndarray:
    """One push on the grasped object; the observed log `(WARMUP + PUSH_STEPS + RELEASE_STEPS, S + U)`."""
    robot = GymRobot(hand.make(condition), config)
    robot.reset(seed=seed)
    log = EpisodeLog(None, config)
    sl = config.slices()
    refs: dict[str, np.ndarray] = {}

    def reference(k, obs):
        # Until the push, hold whatever the hand does now; from the step before the push on, hold that grasp (the
        # contacts keep settling for a few steps after reset, so the state at reset is not the grasp to keep).
        if k <= WARMUP - 1:
            refs.update({n: obs.s[sl[n]] for n in GRASP_SIGNALS})
        return refs

    def on_step(k, extra):
        if k == WARMUP - 1:
            robot.env.unwrapped.push(hand.PUSH_FORCE, hand.PUSH_DURATION)

    zero = np.zeros(config.u_dim)
    runner = Runner(
        robot,
        config,
        model=model,
        controller=controller,
        policy=None if controller is not None else (lambda s, k: zero),
        p=p,
        refs=reference,
        log=log,
        on_step=on_step,
    )
    if controller is not None:
        controller.reset(zero)
    runner.run(WARMUP + PUSH_STEPS + RELEASE_STEPS)
    robot.close()
    return np.stack(log.rows)


GRASP_SIGNALS = ("F", "theta", "l")


def hand_loss(model, config, x: np.ndarray) -> np.ndarray:
    """The paper's hand loss on the observed steps from the push on, against the grasp just before it."""
    sl = config.slices()
    refs = {n: x[WARMUP - 1, sl[n]] for n in GRASP_SIGNALS}
    # Entry t - 2 scores row t: the first row after the push started is WARMUP.
    return observed_costs(model, config.control.objective, x, refs)[WARMUP - 2 :]


def controller_for(model, gamma_max: float, f_weight: float) -> Controller:
    """The configured grasp-keeping controller with another step size and touch weight."""
    cc = model.config.control
    terms = [t.model_copy(update={"weight": f_weight}) if t.signal == "F" else t for t in cc.objective]
    return Controller(model, cc.model_copy(update={"gamma_max": gamma_max, "objective": terms}))


def push_losses(model, config, cond: str, controller: Controller | None, seed: int) -> np.ndarray:
    """The hand loss of one push trial from the push on (`hand_loss`), with `controller` or without any."""
    return hand_loss(model, config, grasp_trial(model, config, cond, model.class_pb(cond), controller, seed))


def grasp_keeping(exp: Experiment, model, config, size: Sizes) -> list[dict]:
    """Tune the controller on tuning pushes, then push trials with and without it on evaluation pushes.

    Each evaluation trial runs the same seed (same grasp, same push) with the tuned controller and without control
    (the no-control baseline has no settings to tune).
    """
    tuning = exp.seeds.tuning(size.tuning_trials)

    def score(setting) -> float:
        ctrl = controller_for(model, *setting)
        return float(
            np.mean(
                [
                    push_losses(model, config, c, ctrl, s)[:PUSH_STEPS].mean()
                    for c in size.push_conditions
                    for s in tuning
                ]
            )
        )

    chosen = tune(exp, "grasp-keeping controller", CONTROL_GRID, score, tuning)
    controller = controller_for(model, *CONTROL_GRID[chosen])
    seeds = exp.seeds.evaluation(size.trials)
    exp.seeds_used("grasp keeping pushes", "evaluation", seeds)
    trials = []
    for cond in size.push_conditions:
        for seed in seeds:
            l_free = push_losses(model, config, cond, None, seed)
            l_ctrl = push_losses(model, config, cond, controller, seed)
            trials.append(
                {
                    "condition": cond,
                    "seed": seed,
                    "loss_without": float(l_free[:PUSH_STEPS].mean()),
                    "loss_with": float(l_ctrl[:PUSH_STEPS].mean()),
                    "after_release_without": float(l_free[PUSH_STEPS:].mean()),
                    "after_release_with": float(l_ctrl[PUSH_STEPS:].mean()),
                    "trace_without": l_free,
                    "trace_with": l_ctrl,
                }
            )
    return trials


def contact_detection(exp: Experiment, model, recorded, held) -> AnomalyDetector:
    """Contact as an anomaly with p held at 'none', calibrated on the empty hand's own normal data.

    The paper's protocol: mu and Sigma of the prediction error on the data "collected in the normal state", here
    every recorded episode of the empty hand (training and validation: Sigma has 27 x 27 entries, one episode's few
    hundred errors would make it too tight for new data), predicted with p held at none as the detection then runs.
    """
    p_none = model.class_pb("none")
    normal = [e for e in recorded.episodes if e.cls == "none"]
    detector = AnomalyDetector.calibrate(model, normal, [p_none] * len(normal))
    contact = {}
    for ep in held.episodes:
        det = detector.detect(ep.x, p_none)
        contact.setdefault(ep.cls, []).append(
            {
                "anomaly_rate": det.rate(),
                "mean_d": float(np.mean(det.distances)),
                "first_anomaly": det.first_anomaly,
            }
        )
    summary = {
        c: {
            "anomaly_rate": float(np.mean([r["anomaly_rate"] for r in rs])),
            "mean_d": float(np.mean([r["mean_d"] for r in rs])),
            "pb_distance_from_none": float(np.linalg.norm(model.class_pb(c) - p_none)),
            "episodes": rs,
        }
        for c, rs in contact.items()
    }
    objects = [c for c in summary if c != "none"]
    exp.record(
        contact=summary,
        contact_calibration=f"{len(normal)} recorded episodes of the empty hand, p held at none",
        contact_rate_objects=float(np.mean([summary[c]["anomaly_rate"] for c in objects])),
        contact_rate_none=summary["none"]["anomaly_rate"],
    )
    return detector


def run(exp: Experiment, size: Sizes | None = None) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out` (`size`: default QUICK/FULL)."""
    size = size or (QUICK if exp.quick else FULL)
    config = exp.config(train={"epochs": size.epochs, "select_epochs": size.select_epochs})
    conditions = hand.CONDITIONS

    learned = learn(
        exp,
        ENTRY,
        config,
        conditions,
        hand.UNSEEN,
        size.episodes,
        size.steps,
        size.unseen_episodes,
        size.online_steps,
        policy=functools.partial(grasp_motion, config),
        what="object",
    )
    model, held, p_unseen = learned.model, learned.held_out, learned.p_unseen["cylinder_l"]
    exp.record(unseen_cylinder_l=between_neighbours(model, p_unseen, "cylinder", "gripper"))

    exp.step("contact detection: p held at 'none'")
    detector = contact_detection(exp, model, learned.recorded, held)
    p_none = model.class_pb("none")
    objects = [c for c in conditions if c != "none"]
    by_cls = {e.cls: e for e in held.episodes}  # the first held-out episode of each object
    d_obj = detector.detect(by_cls[objects[0]].x, p_none)
    d_none = detector.detect(by_cls["none"].x, p_none)
    path = plot_series(
        d_none.steps,
        [("d, empty hand", [("d", d_none.distances)]), (f"d, {objects[0]}", [("d", d_obj.distances)])],
        exp.out / "contact_d.png",
        title="anomaly distance with p held at 'none'",
        hlines=[(0, d_none.threshold, "threshold"), (1, d_obj.threshold, "threshold")],
    )
    exp.figure(path, f"contact detection: d with p held at 'none', empty hand vs {objects[0]}")

    exp.step("grasp keeping against a push: controller vs doing nothing")
    trials = grasp_keeping(exp, model, config, size)
    per_object = {
        c: {
            k: float(np.mean([t[k] for t in trials if t["condition"] == c]))
            for k in ("loss_without", "loss_with", "after_release_without", "after_release_with")
        }
        for c in size.push_conditions
    }
    exp.record(
        grasp_loss_without_control=float(np.mean([t["loss_without"] for t in trials])),
        grasp_loss_with_control=float(np.mean([t["loss_with"] for t in trials])),
        grasp_per_object=per_object,
        grasp_trials=[{k: v for k, v in t.items() if not k.startswith("trace")} for t in trials],
    )
    first = trials[0]
    steps = np.arange(len(first["trace_with"]))
    path = plot_series(
        steps,
        [("hand loss L", [("without control", first["trace_without"]), ("with control", first["trace_with"])])],
        exp.out / "grasp_loss.png",
        title=f"grasp keeping against a push ({first['condition']}); the push ends at step {PUSH_STEPS}",
    )
    exp.figure(path, "the hand loss L from the push on, with and without grasp-keeping control")
    after = {c: v["after_release_with"] - v["after_release_without"] for c, v in per_object.items()}
    exp.text(
        "Grasp keeping against a push: the baseline is no control (the muscle targets held where they are), which has "
        "no setting to tune; the controller's step size and touch weight were tuned on tuning pushes (below), and "
        f"both ran the same {len(trials)} evaluation pushes. Mean hand loss while the push acts (with / without "
        "control): "
        + "; ".join(f"{c} {v['loss_with']:.3f} / {v['loss_without']:.3f}" for c, v in per_object.items())
        + f". In the {RELEASE_STEPS} steps after it ends: "
        + "; ".join(
            f"{c} {v['after_release_with']:.3f} / {v['after_release_without']:.3f}" for c, v in per_object.items()
        )
        + ". After the release the loss with control is "
        + "; ".join(f"{'higher' if d > 0 else 'lower'} than without for {c}" for c, d in after.items())
        + (
            " (a controller that leant against the push has to let go; the free hand springs back)."
            if all(d > 0 for d in after.values())
            else "."
        )
    )
    decide(exp, model, trials)

    r = exp.results
    exp.text(network_text(r, "L_1..5 = 0.093, 0.184, 0.212, 0.036, 0.468, STM"))
    exp.text(tuning_text(exp))
    exp.text(orderings_text(exp))
    exp.write(
        "Flexible hand: grasped-object recognition, contact detection, grasp keeping",
        [
            *network_rows(r, "STM", "0.093, 0.184, 0.212, 0.036, 0.468", "0.014"),
            (
                "training data",
                f"{size.episodes * len(conditions)} episodes ({r['train_episodes']} trained, the rest for "
                f"validation), {r['recorded_steps']} steps, {len(model.pb[0])}-D PB",
                "36 episodes, about 18000 steps, 8-D PB",
            ),
            (
                "PB silhouette by object (shuffled labels, 95th pct.)",
                f"{fmt(r['pb_consistency']['silhouette'])} ({fmt(r['pb_silhouette_shuffled_p95'])})",
                "clusters by object (figure)",
            ),
            ("PB leave-one-out accuracy", fmt(r["pb_consistency"]["loo_accuracy"]), ""),
            (
                "unseen cylinder_l between cylinder (0) and gripper (1)",
                fmt(r["unseen_cylinder_l"]["t"]),
                "about halfway",
            ),
            ("online recognition accuracy", fmt(r["online_accuracy"]), "recognised"),
            ("steps to recognise (mean)", fmt(r["online_steps_to_recognise_mean"], 0), "about 500 (100 s)"),
            (
                "anomaly rate with p at none: objects / empty",
                f"{fmt(r['contact_rate_objects'])} / {fmt(r['contact_rate_none'])}",
                "contact detected",
            ),
            (
                "hand loss during a push: with / without control",
                f"{fmt(r['grasp_loss_with_control'])} / {fmt(r['grasp_loss_without_control'])}",
                "kept small / grows",
            ),
            *(
                (f"  {c}: with / without", f"{fmt(v['loss_with'])} / {fmt(v['loss_without'])}", "")
                for c, v in r["grasp_per_object"].items()
            ),
        ],
    )


def decide(exp: Experiment, model, trials: list[dict]) -> None:
    """Record every ordering the experiment claims (`Experiment.ordering`)."""
    r = exp.results
    pb_grouping(exp, model, "object")
    t = r["unseen_cylinder_l"]["t"]
    exp.ordering(
        "unseen_between_neighbours",
        "the unseen cylinder_l's PB lies between the cylinder's and the gripper's",
        0.0 < t < 1.0,
        t,
        None,
        "projection onto the segment from the cylinder's centroid (0) to the gripper's (1) lies in (0, 1)",
    )
    recognition(exp, r, len(model.classes))
    contact = r["contact"]
    objects = [c for c in contact if c != "none"]
    rates = [contact[c]["anomaly_rate"] for c in objects]
    exp.ordering(
        "contact_detected",
        "with p held at none, grasping an object makes the prediction errors anomalous (rate clearly above the "
        "empty hand's)",
        r["contact_rate_objects"] > 2 * r["contact_rate_none"] + 0.05 and min(rates) > r["contact_rate_none"],
        r["contact_rate_objects"],
        r["contact_rate_none"],
        "mean anomaly rate over the objects' held-out streams > 2 x the empty hand's + 0.05, and every object's above "
        "the empty hand's",
    )
    test = paired_sign_test([t["loss_with"] for t in trials], [t["loss_without"] for t in trials], "lower")
    ratio = r["grasp_loss_with_control"] / r["grasp_loss_without_control"]
    exp.ordering(
        "control_keeps_the_grasp",
        "the controller keeps the hand loss lower than doing nothing during the push",
        test["p_value"] < 0.05 and ratio < 0.95,
        r["grasp_loss_with_control"],
        r["grasp_loss_without_control"],
        f"one-sided sign test on {len(trials)} paired evaluation pushes ({test['wins']} won, {test['losses']} lost), "
        "and the mean loss at least 5% lower",
        test["p_value"],
    )


def pooled(per_seed: list[dict]) -> dict[str, dict]:
    """Orderings decided on the evaluation pushes of every seed together."""
    return {
        "control_keeps_the_grasp": pooled_sign_test(
            "the controller keeps the hand loss lower than doing nothing during the push",
            [[t["loss_with"] for t in r["grasp_trials"]] for r in per_seed],
            [[t["loss_without"] for t in r["grasp_trials"]] for r in per_seed],
        )
    }


def summary_figures(results: dict) -> dict[str, float | None]:
    """The headline figures of one run, as numbers (the multi-seed table)."""
    r = results
    return {
        "L_n dl_ref": r["losses"].get("dl_ref"),
        "PB silhouette": r["pb_consistency"]["silhouette"],
        "PB leave-one-out accuracy": r["pb_consistency"]["loo_accuracy"],
        "cylinder_l t (cylinder 0, gripper 1)": r["unseen_cylinder_l"]["t"],
        "online recognition accuracy": r["online_accuracy"],
        "anomaly rate, objects": r["contact_rate_objects"],
        "anomaly rate, empty hand": r["contact_rate_none"],
        "hand loss with control": r["grasp_loss_with_control"],
        "hand loss without control": r["grasp_loss_without_control"],
    }
