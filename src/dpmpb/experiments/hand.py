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
from dpmpb.collect import control_bounds
from dpmpb.config import Config
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    between_neighbours,
    fmt,
    learn,
    network_text,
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


# Episodes of 250 steps: PB groups by object once each p_k sees a few hundred windows (measured at 120 steps:
# silhouette 0.11, at 250: 0.52). The quick run trains on fewer windows per epoch, so it takes a few more epochs.
FULL = Sizes(6, 400, 40, 15, 300, 2, ("hammer", "cylinder", "gripper"), 3)
QUICK = Sizes(3, 250, 35, 12, 150, 2, ("hammer", "cylinder"), 1)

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
    lo, hi = control_bounds(config)
    rng = np.random.default_rng(seed)
    drift = np.zeros(len(lo))

    def policy(s: np.ndarray, k: int) -> np.ndarray:
        nonlocal drift
        u = np.clip(rng.uniform(lo, hi) - drift / tau, lo, hi)
        drift = drift + u
        return u

    return policy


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


def grasp_keeping(exp: Experiment, model, config, size: Sizes) -> list[dict]:
    """Push trials with and without the controller, same seed (same grasp, same push) for both."""
    trials = []
    controller = Controller(model)
    for cond in size.push_conditions:
        p = model.class_pb(cond)
        for i in range(size.trials):
            seed = 90_000 + 10 * i
            l_free = hand_loss(model, config, grasp_trial(model, config, cond, p, None, seed))
            l_ctrl = hand_loss(model, config, grasp_trial(model, config, cond, p, controller, seed))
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


def run(exp: Experiment) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out`."""
    size = QUICK if exp.quick else FULL
    config = exp.config()
    config.train.epochs, config.train.select_epochs = size.epochs, size.select_epochs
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
    detector = AnomalyDetector.from_model(model)
    p_none = model.class_pb("none")
    contact = {}
    for ep in held.episodes:
        det = detector.detect(ep.x, p_none)
        contact[ep.cls] = {
            "anomaly_rate": det.rate(),
            "mean_d": float(np.mean(det.distances)),
            "pb_distance_from_none": float(np.linalg.norm(model.class_pb(ep.cls) - p_none)),
            "first_anomaly": det.first_anomaly,
        }
    objects = [c for c in conditions if c != "none"]
    exp.record(
        contact=contact,
        contact_rate_objects=float(np.mean([contact[c]["anomaly_rate"] for c in objects])),
        contact_rate_none=contact["none"]["anomaly_rate"],
    )
    d_ball = detector.detect(held.episodes[[e.cls for e in held.episodes].index(objects[0])].x, p_none)
    d_none = detector.detect(held.episodes[[e.cls for e in held.episodes].index("none")].x, p_none)
    path = plot_series(
        d_none.steps,
        [("d, empty hand", [("d", d_none.distances)]), (f"d, {objects[0]}", [("d", d_ball.distances)])],
        exp.out / "contact_d.png",
        title="anomaly distance with p held at 'none'",
        hlines=[(0, d_none.threshold, "threshold"), (1, d_ball.threshold, "threshold")],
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
    exp.text(
        "Grasp keeping, mean hand loss while the push acts (with / without control): "
        + "; ".join(f"{c} {v['loss_with']:.3f} / {v['loss_without']:.3f}" for c, v in per_object.items())
        + f". In the {RELEASE_STEPS} steps after it ends: "
        + "; ".join(
            f"{c} {v['after_release_with']:.3f} / {v['after_release_without']:.3f}" for c, v in per_object.items()
        )
        + " (the controller leant against the push and takes a few steps to let go; the free hand springs back)."
    )

    r = exp.results
    exp.text(network_text(r, "L_1..5 = 0.093, 0.184, 0.212, 0.036, 0.468, STM"))
    exp.write(
        "Flexible hand: grasped-object recognition, contact detection, grasp keeping",
        [
            ("structure", r["structure"], "STM"),
            (
                "L_n: " + ", ".join(r["losses"]),
                ", ".join(f"{v:.3f}" for v in r["losses"].values()),
                "0.093, 0.184, 0.212, 0.036, 0.468",
            ),
            ("final training loss", fmt(r["final_loss"]), "0.014"),
            (
                "training data",
                f"{size.episodes * len(conditions)} episodes ({r['train_episodes']} trained, the rest for "
                f"validation), {r['recorded_steps']} steps, {len(model.pb[0])}-D PB",
                "36 episodes, about 18000 steps, 8-D PB",
            ),
            ("PB silhouette by object", fmt(r["pb_consistency"]["silhouette"]), "clusters by object (figure)"),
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


def check(results: dict) -> list[str]:
    """The orderings the experiment claims; empty when they all hold."""
    r, bad = results, []
    if r["pb_consistency"]["silhouette"] is None or r["pb_consistency"]["silhouette"] < 0.25:
        bad.append(f"PB does not group by object (silhouette {r['pb_consistency']['silhouette']})")
    if not 0.0 < r["unseen_cylinder_l"]["t"] < 1.0:
        bad.append(f"cylinder_l is not between cylinder and gripper (t = {r['unseen_cylinder_l']['t']:.2f})")
    if r["online_accuracy"] < 0.5:
        bad.append(f"online recognition accuracy {r['online_accuracy']:.2f}")
    if not r["contact_rate_objects"] > 2 * r["contact_rate_none"] + 0.05:
        bad.append("contact is not detected as an anomaly with p held at none")
    # Each pushed object, not only the mean: a controller that did nothing scores exactly the free hand's loss.
    for cond, v in r["grasp_per_object"].items():
        if not v["loss_with"] < 0.95 * v["loss_without"]:
            bad.append(
                f"grasp keeping control does not lower the hand loss for {cond} "
                f"({v['loss_with']:.3f} with, {v['loss_without']:.3f} without)"
            )
    return bad
