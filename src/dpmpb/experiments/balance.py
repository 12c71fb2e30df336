"""The balance experiment (the paper's "Balance Control of a Musculoskeletal Humanoid Considering Change in Shoes").

1. Random motion of the eight ankle muscles in the nine postures (spine pitch x ankle offset, hard soles), uniform
   draws held for random durations (HOLD), with a push on the waist every PUSH_EVERY steps marked as a disturbance;
   train with structure selection (the paper: l_ref is unpredictable, L_4 = 0.296 > L_thre = 0.2, so STM).
2. The PB map: is it organised along the two posture axes? A linear map from p_k recovers spine pitch and ankle
   offset (R^2 per axis, in-sample and for a posture left out of the fit) against the same map with shuffled
   labels; silhouette and leave-one-out accuracy by posture.
3. Online recognition: a new episode of every posture streams through the Online PB Updater from the mean PB.
4. Push recovery: a 0.2 s forward push on the waist, then 30 steps (6 s) scored by the paper's
   E_z = sum_t |z_x[t] - z_x_ref|, for the same seeded pushes with no control, with the DPMPB controller (p after the
   online update in that posture, the paper's protocol; also the class centroid, and a wrong posture's p), and with
   the PD baseline: the paper's gains, the best gains of conventional sign (kp, kd >= 0) and the best gains of the
   robot's full grid `tune_pd` (both signs), each tuned per posture on other seeds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    affine,
    affine_r2,
    between_neighbours,
    fmt,
    learn,
    network_text,
    orderings_text,
    paired_sign_test,
    pb_along,
    pb_grouping,
    pooled_sign_test,
    recognition,
    tune,
    tuning_text,
)
from dpmpb.model import Model
from dpmpb.plots import plot_series
from dpmpb.tasks import balance

ENTRY = "dpmpb.tasks.balance:make"


@dataclass(frozen=True)
class Sizes:
    """How much of everything a run does."""

    episodes: int
    steps: int
    epochs: int
    select_epochs: int
    online_steps: int
    push_conditions: tuple[str, ...]
    trials: int
    """Evaluation pushes per posture and method (the same pushes for every method)."""
    tuning_trials: int
    """Tuning pushes per posture, on which the PD gains and the controller's settings are chosen."""


# The sizes, HOLD and PUSH_EVERY were chosen while developing at experiment seeds 0 and 1, on pushes that are tuning
# pushes in today's seed scheme (experiments.common.Seeds: no evaluation push of any seed was among them): 600 epochs
# because 300 left seed 1's model worse on those pushes (E_z 0.087 against 0.077). So seeds 0 and 1 do not count
# among the seeds that check these choices (docs/results.md); `tune_balance.py` re-runs the comparisons.
FULL = Sizes(4, 300, 600, 60, 300, ("sp0_ao0", "sp+5_ao-5", "sp-5_ao+5", "sp+5_ao+5"), 5, 3)
QUICK = Sizes(3, 160, 250, 80, 160, ("sp0_ao0",), 5, 3)

WARMUP = 10
"""Rows of standing at rest fed to the LSTM before the push (2 s; the trainer's burn-in is 5 steps)."""
PUSH_STEPS = 30
"""Steps scored from the start of the push (the paper's 6 s at 5 Hz)."""
PAPER_PD = (0.03, 0.1)
"""The paper's PD gains (kp, kd), also run as they are (the paper's baseline)."""
CONVENTIONAL_KP = (0.0, 0.03, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8)
CONVENTIONAL_KD = (0.0, 0.03, 0.1, 0.2, 0.4)
"""A PD of the usual signs: both gains move the ZMP towards its reference (the paper's (0.03, 0.1) among them)."""
FULL_KP = tuple(sorted({*CONVENTIONAL_KP, -0.2, -0.1}))
FULL_KD = tuple(sorted({*CONVENTIONAL_KD, -0.3, -0.2, -0.1}))
"""The full grid, both signs: it contains the conventional grid, so on the tuning pushes it is never worse."""
CONTROL_GRID = {f"gamma_max {g:g}, smoothness {w:g}": (g, w) for g in (2.0, 4.0, 8.0) for w in (0.1, 0.3)}
"""DPMPB controller settings tried on the same tuning pushes as the PD: the largest normalised step and the weight of
both smoothness terms (w1, w2 of the paper's balance loss, which gives no values); the shipped (8, 0.3) among them."""
HOLD = 0.3
"""Random motion: the probability of a new uniform draw of l_ref at each step (`random_motion`'s "hold"). Full runs,
E_z with DPMPB (online p), without pushes in the data: a new draw every step, as the paper's simulation, 0.094 and
0.090 (experiment seeds 0, 1); held draws 0.086 and 0.090 (0.082-0.086 at 0.2-0.5, and with 8 episodes per
posture); the PD tuned over kp, kd >= 0 0.086 throughout."""
PUSH_EVERY = 25
"""While recording, a push on the waist every 25 steps (5 s; forward or backward, 8-22 N, the env's reset option
`push_every`), each marked `disturbed` so the trainer never has to predict it but learns the sway that follows.
Without pushes the model had never seen the body sway freely after one: one step after the evaluation push it
predicted the ZMP back at 0 mm while it stayed 37 mm forward (its one-step error in its own data: 0.8 mm). Trained
with marked pushes (full runs, experiment seeds 0 and 1) it errs there by 1.3 and 1.8 mm, and E_z with DPMPB went
from 0.086 and 0.090 to 0.071 and 0.073, below the tuned PD's 0.086. Unmarked random pushes had made it worse
(0.106, 0.111): the trainer then tries to predict the unpredictable push and blurs everything else."""
SHUFFLES = 500
"""Label permutations for the chance level of the PB-to-posture map."""


# -- PB organisation along the posture axes ------------------------------------------------------------------
def posture_of(name: str) -> np.ndarray:
    """(spine pitch, ankle offset) in degrees of a condition name."""
    c = balance.Condition.parse(name)
    return np.array([c.spine_pitch, c.ankle_offset])


def posture_axes(pb: np.ndarray, labels: list[str], seed: int = 0) -> dict:
    """How well affine maps from the p_k recover spine pitch and ankle offset (R^2 per axis).

    `in_sample`: one map fitted on every p_k. `left_out`: each posture's p_k predicted by a map fitted on the
    other eight (organised *along axes*: the map carries over to a grid point it has not seen). `within_offset`:
    spine pitch from a map fitted separately at each ankle offset (does PB order the spine pitches there?).
    `standing_zmp`: the standing ZMP of each posture (the lean offset it amounts to). `shuffled_mean` /
    `shuffled_p95` (and `within_offset_shuffled_p95`, labels permuted within each ankle offset): the same R^2 with
    permuted posture labels, the chance level of a PB that ignored the posture; `shuffled_p`: the one-sided
    permutation p-value of the in-sample R^2 per axis.
    """
    y = np.stack([posture_of(c) for c in labels])
    lab = np.asarray(labels)
    names = ("spine_pitch", "ankle_offset")
    err = np.zeros_like(y)
    for c in dict.fromkeys(labels):
        held = lab == c
        err[held] = y[held] - affine(pb[~held], y[~held], pb[held])
    rng = np.random.default_rng(seed)
    shuffled = np.stack([affine_r2(y[rng.permutation(len(y))], pb) for _ in range(SHUFFLES)])
    observed = affine_r2(y, pb)
    rows = [np.flatnonzero(y[:, 1] == ao) for ao in np.unique(y[:, 1])]

    def within(sp: np.ndarray) -> float:
        res = sum(((sp[r] - affine(pb[r], sp[r], pb[r])) ** 2).sum() for r in rows)
        return float(1.0 - res / sum(((sp[r] - sp[r].mean()) ** 2).sum() for r in rows))

    def permuted_within() -> np.ndarray:
        sp = y[:, 0].copy()
        for r in rows:
            sp[r] = sp[rng.permutation(r)]
        return sp

    # The standing ZMP of the posture: the lean both postures amount to, the one-number summary PB would follow if
    # the body could not tell them apart (without the ankles' passive stiffness their standing z, f, l lie on one
    # line: sp+5 stands exactly like ao+0.8).
    z_stand = {c: float(balance.make(c).reset(seed=0)[1]["z_stand"][0]) for c in dict.fromkeys(labels)}
    zs = np.asarray([z_stand[c] for c in labels])[:, None]
    return {
        "in_sample": dict(zip(names, observed.tolist(), strict=True)),
        "shuffled_p": dict(zip(names, ((1 + (shuffled >= observed).sum(0)) / (1 + SHUFFLES)).tolist(), strict=True)),
        "standing_zmp": float(affine_r2(zs, pb)[0]),
        "left_out": dict(zip(names, (1.0 - (err**2).sum(0) / ((y - y.mean(0)) ** 2).sum(0)).tolist(), strict=True)),
        "shuffled_mean": dict(zip(names, shuffled.mean(0).tolist(), strict=True)),
        "shuffled_p95": dict(zip(names, np.percentile(shuffled, 95, axis=0).tolist(), strict=True)),
        "within_offset": within(y[:, 0]),
        "within_offset_shuffled_p95": float(np.percentile([within(permuted_within()) for _ in range(SHUFFLES)], 95)),
    }


# -- push recovery -------------------------------------------------------------------------------------------
class DPMPBPolicy:
    """The STM controller as a `push_trial` policy: `policy(obs) -> l_ref`, keeping the LSTM state and `p` fixed.

    The reference z_ref is the first observed ZMP after `reset()` (the standing ZMP, as E_z's). At that first call
    the env has just been reset at rest, so `WARMUP` copies of its row (standing state, L_STAND) are exactly what the
    LSTM would have seen had the robot stood still before the push; the push starts during the first step.
    """

    def __init__(self, controller: Controller, p: np.ndarray, warmup: int = WARMUP):
        self.controller, self.p, self.warmup = controller, np.asarray(p, np.float32), warmup
        self.hold = np.full(len(balance.MUSCLES), balance.L_STAND)
        self.step_ms: list[float] = []
        self.reset()

    def reset(self) -> None:
        """Forget the state and the reference (a new trial)."""
        self.state, self.x_prev, self.z_ref = None, None, None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Targets l_ref (8,) for the observation `obs` ([z, f, l])."""
        s = np.asarray(obs, np.float64)
        if self.z_ref is None:
            self.z_ref = {"z": s[:2].copy()}
            row = np.concatenate([s, self.hold])
            for _ in range(self.warmup):
                self.state = self.controller.step(self.state, s, self.p, self.z_ref, x_prev=row).state
            self.controller.reset(self.hold)  # standing: the last command and the warm start are L_STAND
            self.x_prev = row
        start = time.perf_counter()
        cs = self.controller.step(self.state, s, self.p, self.z_ref, x_prev=self.x_prev)
        self.step_ms.append(1e3 * (time.perf_counter() - start))
        self.state, self.x_prev = cs.state, np.concatenate([s, cs.u])
        return cs.u


def trials(env: balance.BalanceEnv, policy, seeds: list[int]) -> list[dict]:
    """Push trials at `seeds` (the same pushes for every policy: the seed draws the force)."""
    return [balance.push_trial(env, policy, n_steps=PUSH_STEPS, seed=s) for s in seeds]


def e_z_values(runs: list[dict]) -> np.ndarray:
    """E_z per trial; a fall counts as infinite."""
    return np.asarray([np.inf if r["fallen"] else r["e_z"] for r in runs])


def mean_e_z(runs: list[dict]) -> float:
    """Mean E_z over trials; a fall counts as infinite."""
    return float(np.mean(e_z_values(runs)))


def wrong_class(model: Model, cls: str) -> str:
    """The trained posture whose PB centroid is farthest from `cls`'s."""
    classes, cents = model.centroids()
    d = np.linalg.norm(cents - model.class_pb(cls), axis=1)
    return classes[int(np.argmax(d))]


def controller_for(model: Model, gamma_max: float, smooth: float) -> Controller:
    """The configured balance controller with another step size and smoothness weight (both smooth terms)."""
    cc = model.config.control
    terms = [t.model_copy(update={"weight": smooth}) if t.term == "smooth" else t for t in cc.objective]
    return Controller(model, cc.model_copy(update={"gamma_max": gamma_max, "objective": terms}))


def push_recovery(exp: Experiment, model: Model, size: Sizes, online_p: dict[str, np.ndarray]) -> None:
    """Tune DPMPB's controller and the PDs on tuning pushes; E_z per posture and method on evaluation pushes."""
    tuning, evaluation = exp.seeds.tuning(size.tuning_trials), exp.seeds.evaluation(size.trials)
    envs = {cond: balance.make(cond) for cond in size.push_conditions}

    def score(setting) -> float:
        ctrl = controller_for(model, *setting)
        return float(
            np.mean([mean_e_z(trials(env, DPMPBPolicy(ctrl, online_p[c]), tuning)) for c, env in envs.items()])
        )

    chosen = tune(exp, "DPMPB controller (gamma_max, smoothness)", CONTROL_GRID, score, tuning)
    exp.seeds_used("push recovery", "evaluation", evaluation)
    controller = controller_for(model, *CONTROL_GRID[chosen])
    per, traces, e_z_trials = [], {}, {}
    for cond, env in envs.items():
        z_ref = float(env.reset(seed=evaluation[0])[1]["z_stand"][0])
        conventional = balance.tune_pd(cond, CONVENTIONAL_KP, CONVENTIONAL_KD, tuning)
        full = balance.tune_pd(cond, FULL_KP, FULL_KD, tuning)
        wrong = wrong_class(model, cond)
        policies = {
            "none": None,
            "dpmpb": DPMPBPolicy(controller, online_p[cond]),
            "dpmpb_centroid": DPMPBPolicy(controller, model.class_pb(cond)),
            "dpmpb_wrong_p": DPMPBPolicy(controller, model.class_pb(wrong)),
            "pd_paper": balance.PDPolicy(*PAPER_PD),
            "pd_tuned": balance.PDPolicy(conventional["kp"], conventional["kd"]),
            "pd_full_grid": balance.PDPolicy(full["kp"], full["kd"]),
        }
        runs = {name: trials(env, policy, evaluation) for name, policy in policies.items()}
        for name, r in runs.items():
            e_z_trials.setdefault(name, []).extend(e_z_values(r).tolist())
        row = {"condition": cond, "wrong_p_of": wrong}
        row.update({f"e_z_{name}": mean_e_z(r) for name, r in runs.items()})
        row.update(
            pd_tuned_gains=[conventional["kp"], conventional["kd"]],
            pd_full_grid_gains=[full["kp"], full["kd"]],
            pd_tuning_e_z={"tuned": conventional["e_z"], "full_grid": full["e_z"]},
            falls={name: sum(t["fallen"] for t in r) for name, r in runs.items()},
            ms_per_step=float(np.median(policies["dpmpb"].step_ms)),
        )
        per.append(row)
        traces[cond] = {name: r[0]["z_x"] - z_ref for name, r in runs.items()}
        traces[cond]["mean_abs"] = {name: np.mean([np.abs(t["z_x"] - z_ref) for t in r], 0) for name, r in runs.items()}
    methods = [k[4:] for k in per[0] if k.startswith("e_z_")]
    e_z = {m: float(np.mean([r[f"e_z_{m}"] for r in per])) for m in methods}
    exp.record(
        push_trials=per,
        e_z=e_z,
        e_z_ratio={m: e_z[m] / e_z["none"] for m in methods},
        e_z_per_push=e_z_trials,
        push_conditions=list(size.push_conditions),
        push_trials_per_condition=size.trials,
    )
    cond = size.push_conditions[0]
    steps = np.arange(PUSH_STEPS) * balance.CONTROL_PERIOD
    shown = ("none", "dpmpb", "pd_tuned", "pd_full_grid", "pd_paper")
    path = plot_series(
        steps,
        [
            (f"z_x - z_ref (mm), push seed {evaluation[0]}", [(m, 1e3 * traces[cond][m]) for m in shown]),
            (f"mean |z_x - z_ref| (mm), {size.trials} pushes", [(m, 1e3 * traces[cond]["mean_abs"][m]) for m in shown]),
        ],
        exp.out / "zmp_after_push.png",
        title=f"balance: ZMP after a 0.2 s push on the waist ({cond})",
        xlabel="time from the start of the push (s)",
    )
    exp.figure(path, f"z_x after the push in {cond}: no control, DPMPB (online p), tuned PDs, the paper's PD gains")


def run(exp: Experiment, size: Sizes | None = None, hold: float = HOLD, push_every: int | None = PUSH_EVERY) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out`.

    `size`, `hold`, `push_every`: the sizes and the data design (default: `QUICK` or `FULL`, `HOLD`, `PUSH_EVERY`),
    as `tune_balance` varies them; `push_every` None records without pushes.
    """
    size = size or (QUICK if exp.quick else FULL)
    exp.record(data_design={"hold": hold, "push_every": push_every})
    config = exp.config(train={"epochs": size.epochs, "select_epochs": size.select_epochs})
    conditions = balance.CONDITIONS

    # Random motion as the paper's simulation, but each uniform draw held for a random number of steps (HOLD): l_ref
    # stays unpredictable, so it drops out of the output (STM), and the data shows the body swaying freely and
    # settling under a constant command, which is what the recovery from a push consists of. Marked pushes
    # (PUSH_EVERY) show it the sway after one.
    learned = learn(
        exp,
        ENTRY,
        config,
        conditions,
        balance.UNSEEN,
        size.episodes,
        size.steps,
        2,
        size.online_steps,
        what="posture",
        motion="hold",
        step=hold,
        reset_options=None if push_every is None else {"push_every": push_every},
    )
    model, p_unseen = learned.model, learned.p_unseen
    exp.record(pb_axes=posture_axes(model.pb, model.episode_classes, exp.seed))
    # sp+2.5 should land between its trained neighbours; the soft sole changes the sway, not the lean: where does
    # it go in a PB space trained on leans only?
    near, dist = model.recognize(p_unseen["sp0_ao0_soft"])
    spread = np.linalg.norm(model.class_pb("sp0_ao0") - model.class_pb("sp+5_ao0"))
    exp.record(
        unseen_sp_2_5=between_neighbours(model, p_unseen["sp+2.5_ao0"], "sp0_ao0", "sp+5_ao0"),
        unseen_soft={
            "nearest": near,
            "distance": dist,
            "sp0_to_sp5_distance": float(spread),
            "pb": p_unseen["sp0_ao0_soft"].tolist(),
        },
    )
    online_p = learned.online_p

    exp.step("push recovery: no control, DPMPB, PD (the paper's gains, tuned)")
    push_recovery(exp, model, size, online_p)

    r = exp.results
    axes = r["pb_axes"]
    e, ratio = r["e_z"], r["e_z_ratio"]
    exp.text(
        network_text(r, "L_1..4 = 0.045, 0.018, 0.047, 0.296, STM with L_thre = 0.2", "0.051")
        + f" Random motion: uniform draws of l_ref, each held until a new one (probability {hold:g} per step)"
        + (
            ", without pushes."
            if push_every is None
            else f", and a push on the waist every {push_every} steps, marked as a disturbance (the trainer does not "
            "predict it)."
        )
    )
    exp.text(
        "PB along the posture axes: R^2 of an affine map from p_k to (spine pitch, ankle offset) = "
        f"({fmt(axes['in_sample']['spine_pitch'])}, {fmt(axes['in_sample']['ankle_offset'])}); for a posture left "
        f"out of the fit ({fmt(axes['left_out']['spine_pitch'])}, {fmt(axes['left_out']['ankle_offset'])}); with "
        f"shuffled labels {fmt(axes['shuffled_mean']['spine_pitch'])}, {fmt(axes['shuffled_mean']['ankle_offset'])} "
        f"on average (95th percentile {fmt(axes['shuffled_p95']['spine_pitch'])}, "
        f"{fmt(axes['shuffled_p95']['ankle_offset'])}). Spine pitch from a map fitted at each ankle offset: R^2 "
        f"{fmt(axes['within_offset'])} (shuffled within each offset: 95th percentile "
        f"{fmt(axes['within_offset_shuffled_p95'])}); the posture's standing ZMP: R^2 {fmt(axes['standing_zmp'])}. "
        "Both postures lean the body, but differently: the muscles carry a spine pitch's lean (tensions change with "
        "the ZMP), the ankles' passive stiffness carries an ankle offset's (the ZMP moves, the tensions hardly do). "
        "That is what lets PB lay the nine postures out on two axes; without the passive stiffness their standing z, "
        "f and l lie on one line (sp+5 stands like ao+0.8)."
    )
    soft = r["unseen_soft"]
    exp.text(
        f"Unseen postures (PB fitted with W frozen): sp+2.5_ao0 at t = {fmt(r['unseen_sp_2_5']['t'], 2)} between "
        f"sp0_ao0 (0) and sp+5_ao0 (1); sp0_ao0 with soft soles nearest to {soft['nearest']} at "
        f"{fmt(soft['distance'])} (sp0_ao0 to sp+5_ao0: {fmt(soft['sp0_to_sp5_distance'])})."
    )
    rows = "\n".join(
        f"| {t['condition']} | {fmt(t['e_z_none'])} | {fmt(t['e_z_dpmpb'])} | {fmt(t['e_z_dpmpb_centroid'])} | "
        f"{fmt(t['e_z_dpmpb_wrong_p'])} ({t['wrong_p_of']}) | {fmt(t['e_z_pd_paper'])} | {fmt(t['e_z_pd_tuned'])} "
        f"{tuple(t['pd_tuned_gains'])} | {fmt(t['e_z_pd_full_grid'])} {tuple(t['pd_full_grid_gains'])} |"
        for t in r["push_trials"]
    )
    exp.text(
        f"E_z (m) after a {balance.PUSH_FORCE:g} N, 0.2 s push, mean of {r['push_trials_per_condition']} seeded "
        "evaluation pushes (the same pushes for every method; the PD gains and the controller's settings were tuned "
        "on separate tuning pushes):\n\n"
        "| posture | none | DPMPB (online p) | DPMPB (centroid p) | DPMPB (wrong p) | PD (0.03, 0.1) | "
        "PD tuned, kp, kd >= 0 | PD tuned, full grid |\n|---|---|---|---|---|---|---|---|\n" + rows
    )
    decide(exp, model)
    exp.text(tuning_text(exp))
    exp.text(orderings_text(exp))
    exp.write(
        "Balance of a standing musculoskeletal body under posture changes",
        [
            ("structure (L_n of l_ref)", f"{r['structure']} ({fmt(r['losses'].get('l_ref'))})", "STM (0.296)"),
            ("L_n of z (kept as the target by train.keep)", fmt(r["losses"].get("z")), "below L_thre"),
            (
                "PB -> (spine pitch, ankle offset) R^2 (shuffled labels, 95th pct.)",
                f"{fmt(axes['in_sample']['spine_pitch'])}, {fmt(axes['in_sample']['ankle_offset'])} "
                f"({fmt(axes['shuffled_p95']['spine_pitch'])}, {fmt(axes['shuffled_p95']['ankle_offset'])})",
                "organised along both axes (figure)",
            ),
            (
                "PB -> spine pitch R^2 within each ankle offset (shuffled)",
                f"{fmt(axes['within_offset'])} ({fmt(axes['within_offset_shuffled_p95'])})",
                "",
            ),
            ("PB silhouette by posture", fmt(r["pb_consistency"]["silhouette"]), ""),
            ("online recognition accuracy", fmt(r["online_accuracy"]), "p approaches the target"),
            ("steps to recognise (mean)", fmt(r["online_steps_to_recognise_mean"], 0), "280 (real robot)"),
            ("E_z without control", fmt(e["none"]), "0.816"),
            ("E_z with DPMPB control (ratio)", f"{fmt(e['dpmpb'])} ({fmt(ratio['dpmpb'], 2)})", "0.617 (0.76)"),
            ("E_z with PD (0.03, 0.1)", f"{fmt(e['pd_paper'])} ({fmt(ratio['pd_paper'], 2)})", "0.791 (0.97)"),
            ("E_z with tuned PD, kp, kd >= 0", f"{fmt(e['pd_tuned'])} ({fmt(ratio['pd_tuned'], 2)})", "about 0.8"),
            (
                "E_z with tuned PD, full grid (both signs)",
                f"{fmt(e['pd_full_grid'])} ({fmt(ratio['pd_full_grid'], 2)})",
                "",
            ),
            (
                "E_z with DPMPB, centroid p / wrong p",
                f"{fmt(e['dpmpb_centroid'])} / {fmt(e['dpmpb_wrong_p'])}",
                "",
            ),
        ],
    )


def decide(exp: Experiment, model: Model) -> None:
    """Record every ordering the experiment claims (`Experiment.ordering`)."""
    r = exp.results
    exp.ordering(
        "structure_stm",
        f"structure selection drops l_ref (unpredictable random motion): an STM (L_thre {r['l_thre']:g})",
        r["structure"] == "STM",
        r["losses"].get("l_ref"),
        r["l_thre"],
        "the paper's rule: a signal is an output when its L_n < L_thre (z, the controller's target, is kept by "
        f"train.keep whatever its L_n, here {fmt(r['losses'].get('z'))})",
    )
    pb_grouping(exp, model, "posture")
    for axis in ("spine_pitch", "ankle_offset"):
        pb_along(exp, r["pb_axes"], axis, axis.replace("_", " "), SHUFFLES)
    recognition(exp, r, len(model.classes))
    e, per_push = r["e_z"], r["e_z_per_push"]
    ours = per_push["dpmpb"]
    for rival, claim, margin in (
        ("none", "DPMPB control lowers E_z after a push (clearly, by 15%)", 0.85),
        ("pd_paper", "DPMPB control beats the PD with the paper's gains", 1.0),
        ("pd_tuned", "DPMPB control beats the PD tuned over kp, kd >= 0 on the same tuning pushes", 1.0),
        ("pd_full_grid", "DPMPB control beats the PD tuned over the full grid (both signs)", 1.0),
    ):
        test = paired_sign_test(ours, per_push[rival], "lower")
        exp.ordering(
            f"dpmpb_beats_{rival}",
            claim,
            test["p_value"] < 0.05 and e["dpmpb"] < margin * e[rival],
            e["dpmpb"],
            e[rival],
            f"one-sided sign test on {len(ours)} paired evaluation pushes ({test['wins']} won, {test['losses']} lost)"
            + (f" and mean E_z below {margin:g} x the baseline's" if margin != 1.0 else " and a lower mean E_z"),
            test["p_value"],
        )


def pooled(per_seed: list[dict]) -> dict[str, dict]:
    """Orderings decided on the evaluation pushes of every seed together."""
    return {
        f"dpmpb_beats_{rival}": pooled_sign_test(
            f"DPMPB control has a lower E_z than {label}",
            [r["e_z_per_push"]["dpmpb"] for r in per_seed],
            [r["e_z_per_push"][rival] for r in per_seed],
        )
        for rival, label in (
            ("none", "no control"),
            ("pd_paper", "the PD with the paper's gains"),
            ("pd_tuned", "the PD tuned over kp, kd >= 0"),
            ("pd_full_grid", "the PD tuned over the full grid"),
        )
    }


def summary_figures(results: dict) -> dict[str, float | None]:
    """The headline figures of one run, as numbers (the multi-seed table)."""
    r = results
    e = r["e_z"]
    return {
        "L_n z": r["losses"].get("z"),
        "L_n l_ref": r["losses"].get("l_ref"),
        "PB silhouette": r["pb_consistency"]["silhouette"],
        "R^2 spine pitch": r["pb_axes"]["in_sample"]["spine_pitch"],
        "R^2 ankle offset": r["pb_axes"]["in_sample"]["ankle_offset"],
        "online recognition accuracy": r["online_accuracy"],
        "E_z none": e["none"],
        "E_z DPMPB": e["dpmpb"],
        "E_z PD paper": e["pd_paper"],
        "E_z PD tuned": e["pd_tuned"],
        "E_z PD full grid": e["pd_full_grid"],
    }
