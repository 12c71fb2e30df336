"""The wheeled-robot experiment (the paper's "Stable Control of Wheeled Robot Considering Floor Change", Fetch).

1. Random commands on the room and corridor floors, recorded as a base navigates (`random_moves`: turns in place,
   stops, drives); train the mean-variance network of `configs/wheeled.yaml` with structure selection (the paper:
   L_1 = 0.112 for w, L_2 = 0.949 for w_ref > L_thre = 0.3, so u leaves the output: STM).
2. The PB map: do the p_k separate the two floors (silhouette, leave-one-out accuracy)? The unseen hall floor
   (friction between the two) fitted with W frozen: does it land between them? Online recognition of a new episode
   of each floor from the mean PB (accuracy, steps to recognise; the paper: about 150 steps).
3. Stable backing after a rotation, on the room floor: from `reset(options={"scenario": "after_rotation"})` (the
   casters stand sideways) the target is straight back, `w_ref_orig` = (-0.2, 0), given as the reference at every
   step; the controller minimises the paper's h = ||w_ref_orig - w_pred|| + w1 ||v_pred||. The same seeded trials
   for w1 = 0.3 and w1 = 0 with the room's PB (Correct, p after the online update on the room floor), w1 = 0.3 with
   the corridor's (Wrong), and two fixed commands without any parameter: the plain command `w_ref_orig` sent as it
   is (the physics' base rate) and straight back while turning against the rotation (`TURN_AGAINST`). A trial
   succeeds when the base backs more than `SUCCESS_BACK` m within `BACK_STEPS` steps (from `info["pose"]`). What
   the model predicts there (the sd of w_trans for straight back and for a short drive forward first) is probed on
   the same seeds.

Seeds (`Experiment.seeds`): the episodes are recorded at data seeds, the backing trials and the probe run at evaluation
seeds; the controllers' settings were chosen on tuning trials at experiment seeds 100-103 (networks initialised with
train.seed 100-103) by `dpmpb.experiments.tune_wheeled` (the config's `control` section for the w1 = 0.3 arm,
`NO_VARIANCE_CONTROL` for the w1 = 0 arm). The data design (`MotionDesign`, `FULL`'s episode count) was developed at
experiment seed 100 by what the recorded data and the trained model's predictions showed (how many turns are followed by
a stuck or a free backing; the predicted sd of backing after the rotation), not by backing success. Every claimed
ordering is recorded with `Experiment.ordering`; the backing orderings are one-sided sign tests on the per-trial
success, paired by trial seed, at one experiment seed and (`pooled`) over the trials of several.

Why the variance term does not change the backing here (`python -m dpmpb.experiments.tune_wheeled --plans`, the
models of experiment seeds 100-102, 24 tuning trials each): the one plan that frees the base on the robot, 0.4 s
forward at 0.15 m/s then back (24/24 at each seed, straight back 17, 12 and 13), costs 1.0 to 2.5 more in h than
straight back at w1 = 0 (4.8-4.9 against 2.4-3.7), and the variance term at w1 = 0.3 gives back only 0.1-0.3 of
it (the predicted sd of w_trans on the horizon's last step 0.018-0.027 m/s against 0.031-0.075): it has the lowest
h in 0 of the 72 trials at w1 = 0.3 and at w1 = 1, and in 24 (all at seed 102) at w1 = 3. The model also holds
that 0.2 s forward is almost as good (mean w_trans -0.17 to -0.20 m/s at the end, against -0.19 to -0.20 after
0.4 s), where the robot backs in 19, 16 and 14 of 24 (its data have no drive shorter than 2 steps), and at seed
101 it predicts straight back as reliable (mean -0.192 m/s, sd 0.031) where the robot sticks in 12 of 24. The
gradient search starts at a standstill and stays in the backing basin (forward first in at most 2 of 24 tuning
trials at any grid setting). Restarting it at every step from three constant plans (standstill, straight back,
0.15 m/s forward; 10 epochs) and keeping the lowest h (a scratch test, not in this module) did not help: the
winning plans back fast while turning hard, against or with the rotation, where the model is outside its data;
at w1 = 3 that backed in 24, 12 and 16 of 24, at w1 = 0 in 22, 12 and 21.

Once stuck, the model knows it: at the sixth step of the w1 = 0.3 controller in the stuck tuning trials of seed 101,
it predicts straight back ending at -0.06 to -0.09 m/s (against -0.19 at the first step) and ranks 0.2 s forward
then back lowest at every weight (h 3.6-3.75 against 4.0-4.3 for straight back at w1 = 0; 3.9-4.05 against 4.4-4.7
at w1 = 0.3), but the gradient search from its warm start keeps backing while turning. `control.restarts` (random
starts besides the warm one) lets the search reach such plans: in `tune_wheeled --restarts 8` both arms chose 8
restarts (w1 = 0.3: 58/72, w1 = 0: 55/72, against 49 without). Evaluated as decided beforehand at the fresh
experiment seeds 15-17 (`docs/results.md`), those controllers did no better than the plain command (133 and 146
against 132 of 192; the variance term 0 won, 13 lost): the wider search backs at full speed turning with the
rotation, which the model overrates at those seeds. The shipped controllers keep the warm start alone. Tuning the
variance weight too (`tune_wheeled --weights 1 3`, seeds 100-103): w1 = 0.3, 1 and 0 free 60 of 96 tuning trials
each at their best settings, w1 = 3 56, the plain command 52; at two of the four models every controller frees as
many as the plain command. The weight is no lever here; the model is: `tune_wheeled --calibration` shows the
models of development seeds 101-103 expecting straight back after a turn to go 1.4-2.2 times as fast as the robot
does on average (-0.12 to -0.16 m/s against -0.07 to -0.09), with too small a spread, after a full rotation and after
a turn as short as the data's alike; only seed 100's is about right (docs/results.md). Another initialisation
fixes it at about half the draws; with the initialisation drawn per experiment seed, retuned at 100-103 (w1 = 0.3
58/96, w1 = 0 57) and evaluated at the fresh seeds 18-20, the variance term won 1 and lost 4 of 192 paired trials.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb import network
from dpmpb.config import Config, ControlConfig, ObjectiveTerm
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    Learned,
    between_neighbours,
    fmt,
    learn,
    network_text,
    paired_sign_test,
)
from dpmpb.model import Model
from dpmpb.objectives import Rollout
from dpmpb.plots import plot_series
from dpmpb.tasks import wheeled

ENTRY = "dpmpb.tasks.wheeled:make"


@dataclass(frozen=True)
class Sizes:
    """How much of everything a run does."""

    episodes: int
    """Random-motion episodes per floor."""
    steps: int
    epochs: int
    select_epochs: int
    online_steps: int
    unseen_episodes: int
    trials: int
    """Seeded backing trials per method."""


@dataclass(frozen=True)
class MotionDesign:
    """The random motion of the recorded episodes (`random_moves`): turns in place and drives, as a base navigates."""

    turn_hold: tuple[int, int] = (4, 12)
    """Steps a turn is held (uniform, inclusive): 0.8 to 2.4 s, a quarter to two turns at 0.3 to 1 rad/s."""
    turn_min: float = 0.3
    """Slowest turn (rad/s); the speed and the direction are drawn per turn."""
    stop: float = 0.5
    """Probability of a stop (zero command) after a turn, before the drive."""
    stop_hold: tuple[int, int] = (1, 3)
    """Steps a stop is held."""
    drive_hold: tuple[int, int] = (2, 6)
    """Steps a drive segment is held: straight (forward or back) or, with probability `mixed`, anywhere in the box.
    Long enough to show whether a backing after a turn gets going (a free one takes about 1 s to reach speed), short
    enough that the next command stays unpredictable (holds of 3 to 8 steps brought L_n of w_ref down to 0.30)."""
    mixed: float = 0.2
    """Probability that a drive segment draws its command anywhere in the command box instead of straight."""
    more: float = 0.6
    """Probability that a drive segment is followed by another one (else by a turn)."""


FULL = Sizes(12, 500, 100, 30, 300, 2, 64)
QUICK = Sizes(3, 300, 40, 15, 200, 1, 8)

W_REF_ORIG = np.array([-0.2, 0.0])
"""The caller's target: straight back at 0.2 m/s (m/s, rad/s)."""
BACK_STEPS = 20
"""Steps of a backing trial (4 s at 5 Hz)."""
SUCCESS_BACK = 0.15
"""Metres the base must back (along its heading at the start of the trial) for a trial to succeed: a stuck base
moves about 0.01 m, a free one 0.4 m or more in 3 s."""
FORWARD_FIRST = 0.01
"""Metres forward (before backing) that count as the paper's "moving forward once" before going back."""
TURN_AGAINST = -0.25
"""Rotation (rad/s) of the `plain_turning_against` reference command, straight back while turning against the
scenario's counter-clockwise turn (a fixed command, no parameter chosen on results)."""
ALPHA = 0.05
"""One-sided significance level of the backing orderings' sign tests."""

NO_VARIANCE_CONTROL: dict[str, Any] = {"horizon": 8, "gamma_max": 2.0, "n_epoch": 3}
"""The w1 = 0 arm's own controller settings over the config's `control` section (the w1 = 0.3 arm's): each arm got
the best of the same grid on the same 96 tuning trials at experiment seeds 100-103, networks initialised with
train.seed 100-103 (`python -m dpmpb.experiments.tune_wheeled --weights 1 3 --seeds 100 101 102 103`, seventh
session: w1 = 0.3 58/96, w1 = 1 and 3 58, w1 = 0 57, both arms' best at horizon 8, gamma_max 2.0, 3 epochs). Before
the initialisation followed the experiment seed, w1 = 0's best was gamma_max 1.0 (49/72 at seeds 100-102)."""

METHODS = ("w1_0.3_correct", "w1_0_correct", "w1_0.3_wrong", "plain_command", "plain_turning_against")
LABELS = {
    "w1_0.3_correct": "w1=0.3 Correct",
    "w1_0_correct": "w1=0 Correct",
    "w1_0.3_wrong": "w1=0.3 Wrong",
    "plain_command": "plain command",
    "plain_turning_against": "back turning against",
}
BACKING_ORDERINGS = {
    "variance_term": ("w1_0_correct", "w1 = 0.3 Correct backs after a rotation where w1 = 0 Correct stays stuck"),
    "correct_beats_wrong": (
        "w1_0.3_wrong",
        "w1 = 0.3 with the room's PB (Correct) backs where the corridor's (Wrong) stays stuck",
    ),
    "controller_beats_plain": ("plain_command", "w1 = 0.3 Correct backs where the plain command stays stuck"),
}
"""The paper's backing claims, each w1 = 0.3 Correct against a rival: (rival, claim)."""


# -- data ----------------------------------------------------------------------------------------------------
def random_moves(seed: int, design: MotionDesign | None = None):
    """Random commands as a base navigates: a turn in place, sometimes a stop, one or more drives, the next turn.

    Every segment is held for a random number of steps (`MotionDesign`). The turns are long enough to swing every
    caster round (turns of 0.2 to 0.6 s leave the casters part way, and backing after them mostly works),
    and the drive after a turn goes back as often as forward: the recorded episodes hold the scenario's situation
    (a turn, a stop, a straight drive back) many times over, with its escapes (a drive forward, then back). A fresh
    draw at the end of each segment keeps the next command unpredictable, so structure selection drops w_ref from
    the output as in the paper.
    """
    d = design or MotionDesign()
    rng = np.random.default_rng(seed)
    held, left, phase = np.zeros(2), 0, "drive"
    lo, hi = wheeled.W_REF_LOW, wheeled.W_REF_HIGH

    def policy(s, k):
        nonlocal held, left, phase
        if left <= 0:
            if phase == "turn":
                phase = "stop" if rng.random() < d.stop else "drive"
            elif phase == "stop":
                phase = "drive"
            else:
                phase = "drive" if k > 0 and rng.random() < d.more else "turn"
            if phase == "turn":
                held, hold = np.array([0.0, rng.choice((-1.0, 1.0)) * rng.uniform(d.turn_min, hi[1])]), d.turn_hold
            elif phase == "stop":
                held, hold = np.zeros(2), d.stop_hold
            else:
                held = rng.uniform(lo, hi) if rng.random() < d.mixed else np.array([rng.uniform(lo[0], hi[0]), 0.0])
                hold = d.drive_hold
            left = int(rng.integers(hold[0], hold[1] + 1))
        left -= 1
        return held.copy()

    return policy


# -- backing after a rotation ----------------------------------------------------------------------------------
class Warmup:
    """Advances the LSTM state over observed rows (the rotation before a trial), without optimising anything."""

    def __init__(self, model: Model):
        layout, params = model.layout, model.params
        mean = jnp.asarray(model.normalizer.mean, jnp.float32)
        std = jnp.asarray(model.normalizer.std, jnp.float32)
        self.zero = network.zero_state(layout)
        n_s = layout.s_dim

        @jax.jit
        def advance(state, x, p):
            return network.step(params, layout, (x - mean) / std, p, state)[1]

        @jax.jit
        def plan_rollout(state, s_t, p, u_plan):
            # The open-loop expansion of a fixed plan: row 0 holds the observed s_t, later rows the predictions.
            xs = jnp.concatenate([jnp.tile(s_t, (u_plan.shape[0], 1)), u_plan], axis=1)
            (m, var), _ = network.expand(params, layout, (xs - mean) / std, p, 0, state)
            # Row 0 of u: the base stood still before the plan (a zero command, normalised).
            u_n = (jnp.concatenate([jnp.zeros((1, n_s)), u_plan]) - mean[n_s:]) / std[n_s:]
            s_n = (s_t - mean[:n_s]) / std[:n_s]
            return Rollout(jnp.concatenate([s_n[None], m]), u_n, jnp.concatenate([jnp.zeros((1, n_s)), var]), 0)

        self._advance = advance
        self._plan_rollout = plan_rollout
        self._std = std

    def plan_rollout(self, state, s_t: np.ndarray, p: np.ndarray, u_plan: np.ndarray) -> Rollout:
        """The model's `Rollout` (normalised units) of the open-loop plan `u_plan` `(N, 2)` from `state`, `s_t`."""
        args = (jnp.asarray(s_t, jnp.float32), jnp.asarray(p, jnp.float32), jnp.asarray(u_plan, jnp.float32))
        return self._plan_rollout(state, *args)

    def plan_sd(self, state, s_t: np.ndarray, p: np.ndarray, u_plan: np.ndarray) -> np.ndarray:
        """Predicted sd of w_trans (m/s) at each step of the open-loop plan `u_plan` `(N, 2)` from `state`."""
        var = self.plan_rollout(state, s_t, p, u_plan).var[1:, 0]
        return np.asarray(jnp.sqrt(var) * self._std[0])

    def __call__(self, rows: np.ndarray, p: np.ndarray):
        """The state after the rows `(T, S + U)` (data units) from a zero state, with the PB `p`."""
        state, p = self.zero, jnp.asarray(p, jnp.float32)
        for row in rows:
            state = self._advance(state, jnp.asarray(row, jnp.float32), p)
        return state


def prelude_rows(info: dict) -> np.ndarray:
    """The rotation as rows `(s[t], u[t])`: the robot stood at rest (w = 0) before its first command."""
    w, w_ref = info["prelude_w"], info["prelude_w_ref"]
    s_before = np.vstack([np.zeros((1, 2), np.float32), w[:-1]])
    return np.hstack([s_before, w_ref]).astype(np.float32)


def backing_trial(
    controller: Controller | None,
    warmup: Warmup | None,
    p: np.ndarray | None,
    seed: int,
    command: np.ndarray = W_REF_ORIG,
) -> dict:
    """One trial: a full rotation, then `BACK_STEPS` steps towards `W_REF_ORIG` (controller None: send `command`)."""
    env = wheeled.make("room")
    obs, info = env.reset(seed=seed, options={"scenario": "after_rotation"})
    x0, y0, yaw0 = info["pose"]
    heading = np.array([np.cos(yaw0), np.sin(yaw0)])
    state = x_prev = None
    if controller is not None:
        rows = prelude_rows(info)
        # The state after all but the last row; the controller's first step advances it by the last one.
        state, x_prev = warmup(rows[:-1], p), rows[-1]
        controller.reset(np.zeros(2))  # the base stands still after the rotation
    disp, u_log, w_log, pred_sd = [], [], [], []
    for _ in range(BACK_STEPS):
        if controller is None:
            u = np.asarray(command, float).copy()
        else:
            cs = controller.step(state, obs, p, refs={"w": W_REF_ORIG}, x_prev=x_prev)
            u, state = cs.u, cs.state
            x_prev = np.concatenate([obs, u]).astype(np.float32)
            pred_sd.append(float(np.sqrt(cs.var_seq[0, 0])))
        obs, _, _, _, info = env.step(u)
        disp.append(float(heading @ (info["pose"][:2] - (x0, y0))))
        u_log.append(np.asarray(u, float))
        w_log.append(np.asarray(obs, float))
    env.close()
    disp = np.array(disp)
    backing = np.flatnonzero(disp < -0.05)
    before = disp[: backing[0]] if len(backing) else disp
    return {
        "seed": seed,
        "success": bool(disp.min() < -SUCCESS_BACK),
        "back_m": float(-disp[-1]),
        "forward_first": bool(len(backing) > 0 and before.max() > FORWARD_FIRST),
        "first_w_ref": u_log[0].tolist(),
        "max_forward_command": float(np.max([u[0] for u in u_log])),
        "turned_deg": float(np.degrees(wheeled._wrap(info["pose"][2] - yaw0))),
        "displacement": disp,
        "w_ref": np.array(u_log),
        "w": np.array(w_log),
        "predicted_sd": np.array(pred_sd),
    }


FORWARD_PLAN = np.array([[0.15, 0.0], [0.15, 0.0]])
"""The probe's drive forward before backing: 0.4 s at 0.15 m/s, about 4 cm (the env's escape: it frees every trial
that straight back leaves stuck, `tests/tasks/test_wheeled.py`)."""


def variance_probe(model: Model, warmup: Warmup, p: np.ndarray, seeds: Sequence[int]) -> dict:
    """What the model predicts after the rotation: the sd of w_trans (m/s) over the horizon, two fixed plans.

    Straight back, and `FORWARD_PLAN` first (the escape), from the state after each seed's rotation.
    """
    n = model.config.control.horizon
    back = np.tile(W_REF_ORIG, (n, 1))
    forward_first = back.copy()
    forward_first[: len(FORWARD_PLAN)] = FORWARD_PLAN[:n]
    sds = {"back": [], "forward_first": []}
    for seed in seeds:
        obs, info = wheeled.make("room").reset(seed=seed, options={"scenario": "after_rotation"})
        state = warmup(prelude_rows(info), p)
        sds["back"].append(warmup.plan_sd(state, obs, p, back))
        sds["forward_first"].append(warmup.plan_sd(state, obs, p, forward_first))
    # Both plans' backing steps only (after the forward drive of the second).
    k = len(FORWARD_PLAN)
    return {
        "back_sd": float(np.mean([s[k:] for s in sds["back"]])),
        "forward_first_sd": float(np.mean([s[k:] for s in sds["forward_first"]])),
        "back_sd_per_step": np.mean(sds["back"], 0).tolist(),
        "forward_first_sd_per_step": np.mean(sds["forward_first"], 0).tolist(),
    }


def variance_weight(control: ControlConfig) -> float:
    """The weight of the variance term of `control`'s objective (0 without one)."""
    return float(sum(t.weight for t in control.objective if t.term == "variance"))


def without_variance(control: ControlConfig, settings: dict[str, Any] | None = None) -> ControlConfig:
    """`control` without its variance term (the w1 = 0 arm), with `settings` (default `NO_VARIANCE_CONTROL`)."""
    terms = [t for t in control.objective if t.term != "variance"]
    extra = NO_VARIANCE_CONTROL if settings is None else settings
    return control.model_copy(update={**extra, "objective": terms})


def with_variance(control: ControlConfig, w1: float) -> ControlConfig:
    """`control` with its variance term on `w` set to weight `w1`."""
    terms = [t for t in control.objective if t.term != "variance"]
    terms.append(ObjectiveTerm(term="variance", signal="w", weight=w1))
    return control.model_copy(update={"objective": terms})


def run_trials(model: Model, seeds: Sequence[int], arms: dict[str, tuple[ControlConfig | None, Any]]) -> dict:
    """Backing trials at `seeds` for every arm: name -> (control config or None, PB or the fixed command)."""
    warmup = Warmup(model)
    runs = {}
    for name, (control, arg) in arms.items():
        if control is None:
            runs[name] = [backing_trial(None, None, None, s, np.asarray(arg, float)) for s in seeds]
        else:
            ctrl = Controller(model, control)
            runs[name] = [backing_trial(ctrl, warmup, arg, s) for s in seeds]
    return runs


def backing_orderings(runs: dict[str, list[dict]]) -> dict[str, dict[str, Any]]:
    """The backing claims (`BACKING_ORDERINGS`) decided on the trials of `runs`, paired by seed.

    Each is a one-sided sign test on the per-trial success of w1 = 0.3 Correct against the rival, ties dropped; it
    holds when p < `ALPHA`. Entries are shaped like `Experiment.ordering`'s, with the wins and losses.
    """
    ours = runs["w1_0.3_correct"]
    out = {}
    for name, (rival, claim) in BACKING_ORDERINGS.items():
        theirs = runs[rival]
        if [r["seed"] for r in ours] != [r["seed"] for r in theirs]:
            raise ValueError(f"backing ordering {name}: the trials of the two methods are not paired by seed")
        a, b = [float(r["success"]) for r in ours], [float(r["success"]) for r in theirs]
        test = paired_sign_test(a, b, better="higher")
        out[name] = {
            "claim": claim,
            "holds": test["p_value"] < ALPHA,
            "ours": float(np.mean(a)),
            "baseline": float(np.mean(b)),
            "test": (
                f"one-sided sign test on {len(a)} trials paired by seed, success rates; {test['wins']} won, "
                f"{test['losses']} lost, {test['ties']} tied; holds at p < {ALPHA}"
            ),
            "p_value": test["p_value"],
            "wins": test["wins"],
            "losses": test["losses"],
        }
    return out


def stable_backing(
    exp: Experiment,
    model: Model,
    size: Sizes,
    p_room: np.ndarray,
    p_corridor: np.ndarray,
    control: ControlConfig,
    no_variance: ControlConfig,
) -> dict[str, list[dict]]:
    """The same evaluation trials for every method; records rates, per-trial outcomes, the orderings; draws traces.

    `control`: the w1 = 0.3 arm's controller (Correct and Wrong); `no_variance`: the w1 = 0 arm's.
    """
    seeds = exp.seeds.evaluation(size.trials)
    exp.seeds_used("backing trials and variance probe", "evaluation", seeds)
    arms = {
        "w1_0.3_correct": (control, p_room),
        "w1_0_correct": (no_variance, p_room),
        "w1_0.3_wrong": (control, p_corridor),
        "plain_command": (None, W_REF_ORIG),
        "plain_turning_against": (None, (W_REF_ORIG[0], TURN_AGAINST)),
    }
    runs = run_trials(model, seeds, arms)
    summary = {}
    for name, rs in runs.items():
        summary[name] = {
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "successes": int(sum(r["success"] for r in rs)),
            "mean_back_m": float(np.mean([r["back_m"] for r in rs])),
            "forward_first": int(sum(r["forward_first"] for r in rs)),
            "mean_first_w_ref_trans": float(np.mean([r["first_w_ref"][0] for r in rs])),
            # The scenario turned counter-clockwise: a negative rotation command turns against it.
            "mean_w_ref_rot_first_2s": float(np.mean([r["w_ref"][:10, 1].mean() for r in rs])),
            "mean_turned_deg": float(np.mean([r["turned_deg"] for r in rs])),
        }
        if arms[name][0] is not None:
            summary[name]["mean_predicted_sd_first_step"] = float(np.mean([r["predicted_sd"][0] for r in rs]))
    # Per seed: how the base does when the plain command gets stuck (the trials where control has work to do).
    stuck = [i for i, r in enumerate(runs["plain_command"]) if not r["success"]]
    for name, rs in runs.items():
        summary[name]["success_when_plain_stuck"] = float(np.mean([rs[i]["success"] for i in stuck])) if stuck else None
    probe = {
        "room_p": variance_probe(model, Warmup(model), p_room, seeds),
        "corridor_p": variance_probe(model, Warmup(model), p_corridor, seeds),
    }
    keep = ("seed", "success", "back_m", "forward_first", "first_w_ref", "max_forward_command", "turned_deg")
    exp.record(
        variance_probe=probe,
        backing_turning_against_command=[float(W_REF_ORIG[0]), TURN_AGAINST],
        backing=summary,
        backing_trials={name: [{k: r[k] for k in keep} for r in rs] for name, rs in runs.items()},
        backing_n_trials=size.trials,
        backing_plain_stuck=len(stuck),
        controllers={
            "w1_0.3": control.model_dump(mode="json"),
            "w1_0": no_variance.model_dump(mode="json"),
        },
    )
    for name, o in backing_orderings(runs).items():
        exp.ordering(name, o["claim"], o["holds"], o["ours"], o["baseline"], o["test"], o["p_value"])
    exp.record(backing_paired={n: {k: o[k] for k in ("wins", "losses")} for n, o in backing_orderings(runs).items()})
    backing_figures(exp, runs, seeds, stuck, size.trials)
    return runs


def backing_figures(exp: Experiment, runs: dict, seeds: Sequence[int], stuck: list[int], n: int) -> None:
    """One trial's traces (one where the plain command got stuck, or the first) and every trial's displacement."""
    shown = stuck[0] if stuck else 0
    t = np.arange(1, BACK_STEPS + 1)  # control steps of 0.2 s
    arms = ("w1_0.3_correct", "w1_0_correct", "w1_0.3_wrong")
    path = plot_series(
        t,
        [
            (
                "w_ref trans (m/s)",
                [(LABELS[m], runs[m][shown]["w_ref"][:, 0]) for m in arms]
                + [("w_ref_orig", np.full(BACK_STEPS, W_REF_ORIG[0]))],
            ),
            ("w_ref rot (rad/s)", [(LABELS[m], runs[m][shown]["w_ref"][:, 1]) for m in arms]),
            (
                "w trans (m/s)",
                [(LABELS[m], runs[m][shown]["w"][:, 0]) for m in (*arms, "plain_command")],
            ),
            (
                "displacement (m), mean",
                [(LABELS[m], np.mean([r["displacement"] for r in runs[m]], 0)) for m in (*arms, "plain_command")],
            ),
        ],
        exp.out / "backing.png",
        title=f"wheeled: backing after a rotation (room), trial seed {seeds[shown]}",
        hlines=[(3, -SUCCESS_BACK, "success")],
    )
    exp.figure(
        path,
        "backing after a rotation (steps of 0.2 s): one trial's commands and velocity, all trials' mean displacement",
    )
    path = plot_series(
        t,
        [
            (f"{LABELS[m]} (m)", [(str(r["seed"]), r["displacement"]) for r in runs[m]])
            for m in (*arms, "plain_command")
        ],
        exp.out / "backing_trials.png",
        title=f"wheeled: displacement along the starting heading, {n} trials each",
    )
    exp.figure(
        path, "backing after a rotation (steps of 0.2 s): every trial's displacement (the paper's figure (d), lower)"
    )


def backing_explanation(r: dict) -> str:
    """How the controllers freed the base, from the run's trials alone (report text)."""
    b, n, trials = r["backing"], r["backing_n_trials"], r["backing_trials"]
    plain = [t["success"] for t in trials["plain_command"]]
    parts = []
    for m in ("w1_0.3_correct", "w1_0_correct", "w1_0.3_wrong"):
        ts = trials[m]
        freed = [t for t, ok in zip(ts, plain, strict=True) if t["success"] and not ok]
        parts.append(
            f"{LABELS[m]}: forward first in {b[m]['forward_first']}/{n} trials, largest forward command "
            f"{fmt(float(np.mean([t['max_forward_command'] for t in ts])))} m/s (mean over trials), rotation command "
            f"{fmt(b[m]['mean_w_ref_rot_first_2s'])} rad/s over the first 2 s, turned "
            f"{fmt(b[m]['mean_turned_deg'], 0)} deg by the end; it backed in {len(freed)} of the "
            f"{n - sum(plain)} trials where the plain command stayed stuck, {sum(t['forward_first'] for t in freed)} "
            "of them after a drive forward"
        )
    against = b["plain_turning_against"]
    return (
        "How the controllers freed the base (the scenario turned counter-clockwise: a negative rotation turns "
        "against it; the target asks for no rotation). "
        + "; ".join(parts)
        + f". Straight back while turning against the rotation as a fixed command, "
        f"{tuple(r['backing_turning_against_command'])}, backs in {against['successes']}/{n} trials."
    )


# -- the claims ------------------------------------------------------------------------------------------------
def model_orderings(exp: Experiment, l_thre: float) -> None:
    """Record the claims about the network, the PB map and the predicted variance as orderings."""
    r = exp.results
    lw, lu = r["losses"].get("w"), r["losses"].get("w_ref")
    exp.ordering(
        "structure_stm",
        "structure selection drops w_ref (L_n above L_thre) and keeps w: an STM, as in the paper",
        r["structure"] == "STM" and "w_ref" not in r["outputs"] and lu is not None and lu > l_thre,
        lu,
        l_thre,
        f"L_n of w_ref against L_thre = {l_thre} (L_n of w {fmt(lw)}); structure {r['structure']}",
    )
    pc = r["pb_consistency"]
    exp.ordering(
        "pb_separates_floors",
        "the trained p_k group by floor",
        pc["silhouette"] is not None and pc["silhouette"] > 0.25 and pc["loo_accuracy"] >= 0.8,
        pc["silhouette"],
        0.25,
        f"silhouette above 0.25 and leave-one-episode-out accuracy {fmt(pc['loo_accuracy'])} at least 0.8",
    )
    exp.ordering(
        "online_recognition",
        "the online-updated p recognises the floor of a new episode of each",
        r["online_accuracy"] == 1.0,
        r["online_accuracy"],
        1.0,
        f"accuracy over {len(r['online_per_episode'])} held-out episodes (one per floor) must be 1",
    )
    t = r["unseen_hall"]["t"]
    exp.ordering(
        "unseen_hall_between",
        "the unseen hall floor (friction between the two) lies between room (t = 0) and corridor (t = 1)",
        0.0 < t < 1.0,
        t,
        None,
        "projection t of the hall's PB (W frozen) on the line from room's mean p_k to corridor's: 0 < t < 1",
    )
    vp = r["variance_probe"]
    exp.ordering(
        "variance_depends_on_floor",
        "backing after a rotation is uncertain in the room and not in the corridor, and the model knows it",
        vp["room_p"]["back_sd"] > 1.3 * vp["corridor_p"]["back_sd"],
        vp["room_p"]["back_sd"],
        vp["corridor_p"]["back_sd"],
        "predicted sd of w_trans straight back over the evaluation trials' rotations: room's PB above 1.3 x corridor's",
    )


def summary_figures(results: dict[str, Any]) -> dict[str, float]:
    """The headline figures of one run as numbers (the multi-seed table)."""
    r, b, n = results, results["backing"], results["backing_n_trials"]
    out = {
        "L_n w": r["losses"].get("w"),
        "L_n w_ref": r["losses"].get("w_ref"),
        "STM (1) or CTM (0)": float(r["structure"] == "STM"),
        "final loss (NLL)": r["final_loss"],
        "PB silhouette": r["pb_consistency"]["silhouette"],
        "PB leave-one-out accuracy": r["pb_consistency"]["loo_accuracy"],
        "unseen hall t": r["unseen_hall"]["t"],
        "online recognition accuracy": r["online_accuracy"],
        "steps to recognise": r["online_steps_to_recognise_mean"],
    }
    for m in METHODS:
        out[f"backing success, {LABELS[m]}"] = b[m]["successes"] / n
    for m in ("w1_0.3_correct", "w1_0_correct", "w1_0.3_wrong"):
        out[f"forward first, {LABELS[m]}"] = b[m]["forward_first"] / n
    for name in BACKING_ORDERINGS:
        o = r["orderings"][name]
        out[f"{name}: p"] = o["p_value"]
    vp = r["variance_probe"]
    out["predicted sd back, room PB"] = vp["room_p"]["back_sd"]
    out["predicted sd forward first, room PB"] = vp["room_p"]["forward_first_sd"]
    out["predicted sd back, corridor PB"] = vp["corridor_p"]["back_sd"]
    return {k: None if v is None else float(v) for k, v in out.items()}


def pooled(results_per_seed: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The backing orderings decided on the trials of every experiment seed together (paired by trial seed)."""
    runs = {m: [t for r in results_per_seed for t in r["backing_trials"][m]] for m in METHODS}
    seeds = [r["seed"] for r in runs["w1_0.3_correct"]]
    if len(set(seeds)) != len(seeds):
        raise ValueError("pooled wheeled orderings: two runs share trial seeds; give different experiment seeds")
    out = backing_orderings(runs)
    for o in out.values():
        o["test"] = f"over {len(results_per_seed)} experiment seeds: " + o["test"]
    return out


# -- the experiment --------------------------------------------------------------------------------------------
def learn_floors(exp: Experiment, size: Sizes) -> tuple[Config, Learned]:
    """The config that runs (`size`'s epochs) and `learn` on both floors' random motion.

    The experiment's model, PB map, unseen hall and online PBs; `tune_wheeled` trains the same at its tuning seeds.
    """
    config = exp.config(train={"epochs": size.epochs, "select_epochs": size.select_epochs})
    learned = learn(
        exp,
        ENTRY,
        config,
        wheeled.CONDITIONS,
        wheeled.UNSEEN,
        size.episodes,
        size.steps,
        size.unseen_episodes,
        size.online_steps,
        policy=random_moves,
        what="floor",
    )
    return config, learned


def run(exp: Experiment) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out`."""
    size = QUICK if exp.quick else FULL
    config, learned = learn_floors(exp, size)
    model, p_hall = learned.model, learned.p_unseen["hall"]
    online_p = learned.online_p
    exp.record(
        unseen_hall=between_neighbours(model, p_hall, "room", "corridor"),
        online_p={k: np.asarray(v).tolist() for k, v in online_p.items()},
    )

    exp.step(f"stable backing after a rotation: {size.trials} trials per method")
    control = config.control
    stable_backing(exp, model, size, online_p["room"], online_p["corridor"], control, without_variance(control))
    model_orderings(exp, config.train.l_thre)
    report(exp, variance_weight(control))


def _p(o: dict[str, Any]) -> str:
    return "" if o["p_value"] is None else f", p = {o['p_value']:.3g}"


def report(exp: Experiment, w1: float) -> None:
    """The report's text and headline table from the run's figures."""
    r = exp.results
    b, n = r["backing"], r["backing_n_trials"]
    exp.text(network_text(r, "L_1 = 0.112, L_2 = 0.949, STM with L_thre = 0.3", "-0.040, a negative log-likelihood"))
    hall = r["unseen_hall"]
    exp.text(
        f"Unseen hall floor (friction {wheeled.FLOORS['hall']}, between the room's {wheeled.FLOORS['room']} and the "
        f"corridor's {wheeled.FLOORS['corridor']}): its PB, fitted with W frozen, lies at t = {fmt(hall['t'], 2)} "
        f"on the line from room (0) to corridor (1), nearest to {hall['nearest']}."
    )
    seeds = r["seeds"]["backing trials and variance probe"]["seeds"]
    rows = "\n".join(
        f"| {LABELS[name]} | {s['successes']}/{n} | {fmt(s['mean_back_m'])} | {s['forward_first']} | "
        f"{fmt(s['mean_first_w_ref_trans'])} | {fmt(s['mean_w_ref_rot_first_2s'])} | {fmt(s['mean_turned_deg'], 0)} | "
        f"{fmt(s.get('mean_predicted_sd_first_step'))} | {fmt(s['success_when_plain_stuck'], 2)} |"
        for name, s in b.items()
    )
    exp.text(
        f"Backing after a full rotation on the room floor towards w_ref_orig = {tuple(W_REF_ORIG.tolist())} for "
        f"{BACK_STEPS} steps ({BACK_STEPS * wheeled.CONTROL_PERIOD:g} s); success: backed more than {SUCCESS_BACK} m. "
        f"The same {n} trials for every method, at evaluation seeds {seeds[0]} to {seeds[-1]} (no setting was chosen "
        f"on them); the plain command got stuck in {r['backing_plain_stuck']} of them. The variance weight is "
        f"w1 = {w1:g}; the plain command and straight back while turning against are fixed commands without any "
        "parameter.\n\n"
        "| method | successes | mean backing (m) | forward first | first w_ref trans (m/s) | mean w_ref rot, first 2 s "
        "(rad/s) | turned (deg) | predicted sd of w_trans at the first step (m/s) | success where the plain command "
        "got stuck |\n"
        "|---|---|---|---|---|---|---|---|---|\n" + rows
    )
    c0, c1 = r["controllers"]["w1_0.3"], r["controllers"]["w1_0"]
    keys = ("horizon", "n_batch", "n_epoch", "gamma_max", "normalize_grad", "restarts")
    exp.text(
        "Controller settings (chosen on tuning trials by `python -m dpmpb.experiments.tune_wheeled`, each arm the "
        "best of the same grid): w1 = 0.3 arm "
        + ", ".join(f"{k} {c0[k]}" for k in keys)
        + "; w1 = 0 arm "
        + ", ".join(f"{k} {c1[k]}" for k in keys)
        + "."
    )
    vp = r["variance_probe"]
    exp.text(
        "What the model predicts after the rotation (mean over the trials' rotations, fixed plans over the control "
        f"horizon, backing steps only): the sd of w_trans while backing straight is {fmt(vp['room_p']['back_sd'])} m/s "
        f"with the room's PB and {fmt(vp['corridor_p']['back_sd'])} m/s with the corridor's; after a drive forward "
        f"first ({len(FORWARD_PLAN)} steps at {FORWARD_PLAN[0, 0]} m/s), {fmt(vp['room_p']['forward_first_sd'])} m/s "
        f"(room's PB) and {fmt(vp['corridor_p']['forward_first_sd'])} m/s (corridor's)."
    )
    exp.text(backing_explanation(r))
    lines = [
        f"- {name}: {'holds' if o['holds'] else '**does not hold**'}: {o['claim']} ({fmt(o['ours'])} against "
        f"{fmt(o['baseline'])}; {o['test']}{_p(o)})"
        for name, o in r["orderings"].items()
    ]
    exp.text('Claimed orderings (`results.json` "orderings"):\n\n' + "\n".join(lines))
    po, paired = r["orderings"], r["backing_paired"]
    exp.write(
        "Wheeled base: floor recognition and variance-aware backing after a rotation",
        [
            (
                "structure (L_n of w, w_ref)",
                f"{r['structure']} ({fmt(r['losses'].get('w'))}, {fmt(r['losses'].get('w_ref'))})",
                "STM (0.112, 0.949)",
            ),
            ("final loss (NLL)", fmt(r["final_loss"]), "-0.040"),
            ("PB silhouette by floor", fmt(r["pb_consistency"]["silhouette"]), "divided into Room and Corridor"),
            ("PB leave-one-out accuracy", fmt(r["pb_consistency"]["loo_accuracy"]), ""),
            ("unseen hall between room (0) and corridor (1)", fmt(hall["t"], 2), ""),
            ("online recognition accuracy", fmt(r["online_accuracy"]), "recognised"),
            ("steps to recognise (mean)", fmt(r["online_steps_to_recognise_mean"], 0), "150 (30 s)"),
            ("backing success, w1=0.3 Correct", f"{b['w1_0.3_correct']['successes']}/{n}", "10-11/12"),
            ("backing success, w1=0 Correct", f"{b['w1_0_correct']['successes']}/{n}", "under 6/12"),
            ("backing success, w1=0.3 Wrong", f"{b['w1_0.3_wrong']['successes']}/{n}", "moves (figure)"),
            ("backing success, plain command", f"{b['plain_command']['successes']}/{n}", ""),
            *(
                (
                    f"w1=0.3 Correct vs {LABELS[rival]}: won-lost, p",
                    f"{paired[name]['wins']}-{paired[name]['losses']}, {po[name]['p_value']:.3g}",
                    "",
                )
                for name, (rival, _) in BACKING_ORDERINGS.items()
            ),
            (
                "forward first, w1=0.3 Correct / Wrong",
                f"{b['w1_0.3_correct']['forward_first']}/{n} / {b['w1_0.3_wrong']['forward_first']}/{n}",
                "9/12 / 4/12",
            ),
        ],
    )
