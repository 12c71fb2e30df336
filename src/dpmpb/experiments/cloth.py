"""The cloth experiment (the paper's "Dynamic Cloth Manipulation Considering Material Change").

1. Record the cloth under the four training materials (soft-1, soft-2, hard-1, hard-3) with the env's own
   `cloth.data_policy` (random commands and the GUI operator's swings in alternating segments), train with structure
   selection (the paper: u is unpredictable, L_4 = 0.233 and L_5 = 0.288 > L_thre = 0.2, so STM).
2. The PB map: grouped by material, laid out by hardness and thickness (affine maps from p_k to hardness and to
   thickness against shuffled labels), the unseen hard-2 between hard-1 and hard-3, online recognition of a new
   episode of every material.
3. Control toward the spread-out target frame (`cloth.target`) with the paper's eq. (loss-detailed): a target on
   z masked by m_t (1 every N_periodic = 6 steps, shifted each step) plus w1 ||f||, for hard-1 and soft-1, with
   the material's own PB (Correct), the other one's (Wrong), and random commands (Random). Per trial: the minimum
   of ||z_ref - z|| and the rate of steps below a threshold; claimed Correct < Wrong < Random in the minimum and
   the reverse in the rate.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpmpb.config import Config
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    affine_r2,
    between_neighbours,
    fmt,
    learn,
    network_text,
    orderings_text,
    paired_sign_test,
    pb_grouping,
    pooled_sign_test,
    recognition,
    tune,
    tuning_text,
)
from dpmpb.model import Model
from dpmpb.objectives import time_mask
from dpmpb.plots import plot_series
from dpmpb.runtime import GymRobot, Runner, resolve_robot_env
from dpmpb.tasks import cloth

ENTRY = "dpmpb.tasks.cloth:make"


@dataclass(frozen=True)
class Sizes:
    """How much of everything a run does."""

    episodes: int
    """Recorded episodes per training material."""
    steps: int
    epochs: int
    select_epochs: int
    ae_epochs: int
    online_steps: int
    trials: int
    """Evaluation trials per controlled material and method (the same reset seeds for every method)."""
    trial_steps: int
    tuning_trials: int
    """Tuning trials per controlled material, on which the controller's settings are chosen."""


FULL = Sizes(4, 400, 200, 100, 20, 200, 5, 125, 1)
"""The paper's data (16 episodes of about 400 steps) and trials (5 of 25 s per material and method). 200 epochs
(100 for structure selection): at tuning seed 100 with 200 + 200 the final loss was 0.005 and the validation loss
0.035 against 1.60 for no change, and training took 14 minutes on the shared 2 cores."""
QUICK = Sizes(2, 200, 150, 80, 8, 120, 3, 60, 1)

CONTROLLED = ("hard-1", "soft-1")
"""The materials the paper controls; each one's Wrong PB is the other's."""
CONTROL_GRID = {f"gamma_max {g:g}, w1 {w:g}": (g, w) for g in (0.5, 2.0) for w in (0.003, 0.03)}
"""Controller settings tried on the tuning trials: the largest normalised step and the weight w1 of ||f||."""
SHUFFLES = 500
"""Label permutations for the chance level of the PB-to-material maps."""


# -- PB layout by hardness and thickness ---------------------------------------------------------------------
def material_axes(pb: np.ndarray, labels: list[str], seed: int = 0) -> dict[str, Any]:
    """R^2 of affine maps from the p_k `(K, P)` to hardness (soft 0, hard 1) and to thickness (sheets, 1 to 3).

    Thickness is the paper's: the number of stacked sheets (at tuning seed 100, quick size, the log of the total
    thickness in mm was tried first: it mixes the foams, a soft sheet being 8 mm and a hard one 5 mm).

    `shuffled_p95` and `shuffled_p`: the same R^2 with permuted material labels (a PB that ignored the material),
    its 95th percentile and the one-sided permutation p-value, per axis.
    """
    mats = [cloth.MATERIALS[c] for c in labels]
    y = np.column_stack([[m.foam == "hard" for m in mats], [m.sheets for m in mats]]).astype(float)
    rng = np.random.default_rng(seed)
    observed = affine_r2(y, pb)
    shuffled = np.stack([affine_r2(y[rng.permutation(len(y))], pb) for _ in range(SHUFFLES)])
    names = ("hardness", "thickness")
    return {
        "r2": dict(zip(names, observed.tolist(), strict=True)),
        "shuffled_p95": dict(zip(names, np.percentile(shuffled, 95, axis=0).tolist(), strict=True)),
        "shuffled_p": dict(zip(names, ((1 + (shuffled >= observed).sum(0)) / (1 + SHUFFLES)).tolist(), strict=True)),
    }


# -- control toward the target frame -------------------------------------------------------------------------
class Recorder:
    """The controller as the run time calls it, keeping what each step planned (the mask check)."""

    def __init__(self, controller: Controller, z_cols: slice, z_ref: np.ndarray, scale: np.ndarray):
        self.controller, self.z_cols, self.z_ref, self.scale = controller, z_cols, z_ref, scale
        self.term = next(t for t in controller.config.objective if t.term == "target")
        self.rows: list[dict[str, Any]] = []

    def reset(self) -> None:
        """A new trial: the controller's warm start and step count, and the record."""
        self.controller.reset()
        self.rows = []

    def step(self, state, s_t, p=None, refs=None, x_prev=None):
        """`Controller.step`, recording the planned z error per horizon row and the objective before and after."""
        cs = self.controller.step(state, s_t, p, refs=refs, x_prev=x_prev)
        t = len(self.rows)
        z = cs.y_seq[:, self.z_cols]
        self.rows.append(
            {
                "t": t,
                "mask": np.asarray(time_mask(self.controller.config.horizon, self.term.period, t)),
                "z_error": latent_distance(z, self.z_ref, self.scale),
                "loss_before": float(cs.losses[0]),
                "loss_after": float(cs.losses[-1]),
            }
        )
        return cs


def latent_distance(z: np.ndarray, z_ref: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """||z_ref - z|| in the model's normalised units, as an RMS over the latent's dimensions: `(..., L)` -> `(...)`.

    1 is the spread of the recorded latents (their standard deviation per dimension).
    """
    return np.sqrt(np.mean(((np.asarray(z) - z_ref) / scale) ** 2, axis=-1))


@dataclass
class Setup:
    """What every control trial of one run shares."""

    model: Model
    config: Config
    z_cols: slice
    scale: np.ndarray
    z_ref: dict[str, np.ndarray]
    target_frame: dict[str, np.ndarray]
    threshold: dict[str, float]


def trial_setup(model: Model, config: Config, thresholds: dict[str, dict] | None = None) -> Setup:
    """The trials' shared parts: each controlled material's target frame and its latent z_ref.

    `thresholds`: a run's `target_threshold` figures (None: to be measured).
    """
    sl = config.slices()["z"]
    frames = {c: cloth.target(c).frame for c in CONTROLLED}
    z_ref = {c: np.asarray(model.autoencoders["z"].encode(frames[c][None])[0], float) for c in CONTROLLED}
    threshold = {c: t["threshold"] for c, t in (thresholds or {}).items()}
    return Setup(model, config, sl, np.asarray(model.normalizer.std[sl]), z_ref, frames, threshold)


def trial(setup: Setup, cond: str, seed: int, steps: int, controller=None, p=None, policy=None) -> dict[str, Any]:
    """One trial in material `cond` from `reset(seed)`: the controller (PB `p`) or `policy` for `steps` steps.

    Returns the latent distance to the target per step, its minimum, the rate below the threshold, and the same in
    pixels (`cloth.frame_distance`).
    """
    robot = GymRobot(resolve_robot_env(ENTRY, cond, setup.config), setup.config)
    try:
        robot.reset(seed=seed)
        if controller is not None:
            controller.reset()
        z_ref = setup.z_ref[cond]
        runner = Runner(
            robot,
            setup.config,
            model=setup.model,
            controller=controller,
            policy=policy,
            p=p,
            refs=None if controller is None else (lambda k, obs: {"z": z_ref}),
        )
        report = runner.run(steps)
    finally:
        robot.close()
    if report.errors:
        raise RuntimeError(f"cloth trial in {cond} at seed {seed}: {report.errors[:3]}")
    x = np.stack(runner.log.rows)
    d = latent_distance(x[:, setup.z_cols], z_ref, setup.scale)
    pixels = np.asarray(cloth.frame_distance(np.stack(runner.log.frames["z"]), setup.target_frame[cond]))
    return {
        "seed": seed,
        "distance": d,
        "min": float(d.min()),
        "rate": float(np.mean(d < setup.threshold.get(cond, np.nan))),
        "pixel_min": float(pixels.min()),
        "pixel": pixels,
    }


def target_threshold(setup: Setup, cond: str, seed: int) -> dict[str, float]:
    """The threshold of "close to the target" from the swing that made it (run from `reset(seed)`, a tuning seed).

    Over two periods of TARGET_SWING after it has settled, the target's own phase comes within `at_phase` of z_ref
    and the steps next to it (the nearest frames of the swing that are not the target) within `next_phase`; the
    threshold is their midpoint.
    """
    swing = cloth.TARGET_SWING
    warm, n = cloth.TARGET_PERIODS * swing.period, swing.period
    run = trial(setup, cond, seed, warm + 2 * n + 1, policy=swing)
    d = run["distance"][warm + 1 :]  # row k is the frame after step k - 1
    phase = np.arange(warm, warm + 2 * n) % n
    offset = (phase - cloth.target(cond).phase) % n
    at, near = float(d[offset == 0].max()), float(d[(offset == 1) | (offset == n - 1)].min())
    return {"at_phase": at, "next_phase": near, "threshold": 0.5 * (at + near)}


def controller_for(model: Model, gamma_max: float, w1: float, target_weight: float | None = None) -> Controller:
    """The configured cloth controller with another step size and weight w1 of the ||f|| term.

    `target_weight`: another weight of the masked target term (0 removes it: the mechanism test).
    """
    cc = model.config.control
    weights = {"minimize": w1} | ({} if target_weight is None else {"target": target_weight})
    terms = [t.model_copy(update={"weight": weights[t.term]}) if t.term in weights else t for t in cc.objective]
    return Controller(model, cc.model_copy(update={"gamma_max": gamma_max, "objective": terms}))


def mask_figures(rows: list[dict[str, Any]], period: int) -> dict[str, Any]:
    """What the controller's plans show of the periodic mask m_t, over the steps of its trials.

    `shifts`: at every step m_t is the previous step's shifted left by one with the new last entry 1 exactly where
    the step it stands for is a multiple of N_periodic; `masked_error` / `free_error`: the mean planned z error at
    the masked and at the unmasked rows of the horizon; `objective_fell`: the share of steps whose optimisation
    lowered the objective, `objective_ratio` the mean of after / before.
    """
    shifts = True
    for a, b in itertools.pairwise(rows):
        if b["t"] != a["t"] + 1:
            continue
        horizon = len(b["mask"])
        shifts &= bool(np.array_equal(b["mask"][:-1], a["mask"][1:]))
        shifts &= bool(b["mask"][-1] == float((b["t"] + horizon) % period == 0))
    masked = [r["z_error"][r["mask"] > 0].mean() for r in rows if r["mask"].any()]
    free = [r["z_error"][r["mask"] == 0].mean() for r in rows]
    return {
        "shifts": shifts,
        "ones_per_period": float(np.mean([r["mask"].sum() for r in rows]) / (len(rows[0]["mask"]) / period)),
        "masked_error": float(np.mean(masked)),
        "free_error": float(np.mean(free)),
        "objective_fell": float(np.mean([r["loss_after"] < r["loss_before"] for r in rows])),
        "objective_ratio": float(np.mean([r["loss_after"] / r["loss_before"] for r in rows if r["loss_before"] > 0])),
        "steps": len(rows),
    }


def control(exp: Experiment, model: Model, config: Config, size: Sizes) -> dict[str, Any]:
    """Tune the controller on tuning trials; Correct / Wrong PB and Random on the same evaluation trials."""
    setup = trial_setup(model, config)
    sl, scale = setup.z_cols, setup.scale
    threshold_seed = exp.seeds.tuning(1, offset=9000)[0]
    thresholds = {c: target_threshold(setup, c, threshold_seed) for c in CONTROLLED}
    setup.threshold.update({c: t["threshold"] for c, t in thresholds.items()})
    other = {"hard-1": "soft-1", "soft-1": "hard-1"}
    period = next(t.period for t in config.control.objective if t.term == "target")

    tuning = exp.seeds.tuning(size.tuning_trials)

    def score(setting) -> float:
        ctrl = Recorder(controller_for(model, *setting), sl, np.zeros(sl.stop - sl.start), scale)
        runs = [
            trial(setup, c, s, size.trial_steps, ctrl, model.class_pb(c))["min"] for c in CONTROLLED for s in tuning
        ]
        return float(np.mean(runs))

    chosen = tune(exp, "controller (gamma_max, w1)", CONTROL_GRID, score, tuning)
    evaluation = exp.seeds.evaluation(size.trials)
    exp.seeds_used("control trials", "evaluation", evaluation)
    controller = controller_for(model, *CONTROL_GRID[chosen])
    per: dict[str, dict[str, list]] = {m: {"min": [], "rate": [], "pixel_min": []} for m in METHODS}
    rows, traces = [], {}
    for cond in CONTROLLED:
        rec = Recorder(controller, sl, setup.z_ref[cond], scale)
        runs: dict[str, list[dict]] = {m: [] for m in METHODS}
        for seed in evaluation:
            exp.step(f"control in {cond}, trial seed {seed}")
            runs["correct"].append(trial(setup, cond, seed, size.trial_steps, rec, model.class_pb(cond)))
            rows += rec.rows
            runs["wrong"].append(trial(setup, cond, seed, size.trial_steps, rec, model.class_pb(other[cond])))
            runs["random"].append(trial(setup, cond, seed, size.trial_steps, policy=cloth.random_commands(seed)))
        for m, rs in runs.items():
            for k in per[m]:
                per[m][k] += [r[k] for r in rs]
        traces[cond] = {m: rs[0]["distance"] for m, rs in runs.items()}
        exp.record(
            **{
                f"control_{cond}": {
                    m: {
                        "min": float(np.mean([r["min"] for r in rs])),
                        "rate": float(np.mean([r["rate"] for r in rs])),
                        "pixel_min": float(np.mean([r["pixel_min"] for r in rs])),
                    }
                    for m, rs in runs.items()
                }
            }
        )
    exp.record(
        control_per_trial=per,
        control_means={m: {k: float(np.mean(v)) for k, v in d.items()} for m, d in per.items()},
        thresholds=thresholds,
        mask=mask_figures(rows, period),
        n_periodic=period,
        wrong_pb_of=other,
    )
    steps = np.arange(size.trial_steps)
    path = plot_series(
        steps,
        [(f"||z_ref - z|| ({c}, seed {evaluation[0]})", [(m, traces[c][m]) for m in METHODS]) for c in CONTROLLED],
        exp.out / "control.png",
        title="cloth: latent distance to the spread-out target frame",
        hlines=[(i, setup.threshold[c], "threshold") for i, c in enumerate(CONTROLLED)],
    )
    exp.figure(path, "||z_ref - z|| per step with the Correct PB, the Wrong PB and random commands")
    return per


METHODS = ("correct", "wrong", "random")
PAIRS = (
    ("correct", "wrong", "the Correct PB's", "the Wrong PB's"),
    ("wrong", "random", "the Wrong PB's", "random commands'"),
)


def run(exp: Experiment, size: Sizes | None = None) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out`."""
    size = size or (QUICK if exp.quick else FULL)
    # z and f, the controller's target and penalty, are outputs whatever their L_n (cloth.yaml's train.keep; at
    # tuning seed 100, full size, z's L_n was 0.208, at l_thre 0.2), a decision made before training.
    config = exp.config(
        train={"epochs": size.epochs, "select_epochs": size.select_epochs},
        autoencoder={"epochs": size.ae_epochs},
    )
    learned = learn(
        exp,
        ENTRY,
        config,
        cloth.CONDITIONS,
        cloth.UNSEEN,
        size.episodes,
        size.steps,
        2,
        size.online_steps,
        policy=cloth.data_policy,
        what="material",
    )
    model = learned.model
    exp.record(
        pb_axes=material_axes(model.pb, model.episode_classes, exp.seed),
        unseen_hard_2=between_neighbours(model, learned.p_unseen["hard-2"], "hard-1", "hard-3"),
        autoencoder={k: v for k, v in model.autoencoders["z"].report.items() if isinstance(v, int | float | str)},
    )
    exp.step("control toward the target frame: Correct PB, Wrong PB, random commands")
    control(exp, model, config, size)

    r = exp.results
    axes, mask, means = r["pb_axes"], r["mask"], r["control_means"]
    exp.text(
        network_text(r, "L_1..5 = 0.122, 0.193, 0.037, 0.233, 0.288; u dropped with L_thre = 0.2, STM", "0.082")
        + " Data: the env's `data_policy` (random commands and the operator's periodic swings in alternating "
        "segments), as the paper's random inputs and GUI operation."
    )
    u2 = r["unseen_hard_2"]
    exp.text(
        f"PB by material: silhouette {fmt(r['pb_consistency']['silhouette'])}; R^2 of an affine map from p_k to "
        f"hardness {fmt(axes['r2']['hardness'])} (shuffled labels, 95th percentile "
        f"{fmt(axes['shuffled_p95']['hardness'])}), to thickness (sheets) {fmt(axes['r2']['thickness'])} "
        f"({fmt(axes['shuffled_p95']['thickness'])}). The unseen hard-2 (PB fitted with W frozen) at t = "
        f"{fmt(u2['t'], 2)} between hard-1 (0) and hard-3 (1), nearest to {u2['nearest']}. Online recognition: "
        f"{fmt(r['online_accuracy'])} of the held-out streams end nearest to their own material, after "
        f"{fmt(r['online_steps_to_recognise_mean'], 0)} steps on average."
    )
    th = r["thresholds"]
    exp.text(
        "Control: the paper's eq. (loss-detailed), a target on z masked by m_t (1 every N_periodic = "
        f"{r['n_periodic']} steps, shifted each step) plus w1 ||f||, toward the latent of `cloth.target` (the cloth "
        "spread out at the height of the target swing) of the material controlled. ||z_ref - z|| is the RMS of the "
        "latent's difference in the model's normalised units; the threshold of 'close' per material is the midpoint "
        "between what the target swing itself reaches at the target's phase and at the phases next to it ("
        + "; ".join(
            f"{c}: {fmt(t['at_phase'])} and {fmt(t['next_phase'])}, threshold {fmt(t['threshold'])}"
            for c, t in th.items()
        )
        + f"). Over {mask['steps']} controlled steps m_t shifted as the paper says: {mask['shifts']}; the planned z "
        f"error at masked rows {fmt(mask['masked_error'])} against {fmt(mask['free_error'])} at the free rows, the "
        f"objective lowered at {fmt(mask['objective_fell'])} of the steps (after / before "
        f"{fmt(mask['objective_ratio'])})."
    )
    rows = "\n".join(
        f"| {c} | "
        + " | ".join(f"{fmt(r[f'control_{c}'][m]['min'])} / {fmt(r[f'control_{c}'][m]['rate'])}" for m in METHODS)
        + " |"
        for c in CONTROLLED
    )
    exp.text(
        f"Minimum ||z_ref - z|| / rate of steps below the threshold, mean of {size.trials} evaluation trials of "
        f"{size.trial_steps} steps per material and method (the same reset seeds for every method):\n\n"
        "| material | Correct | Wrong | Random |\n|---|---|---|---|\n" + rows
    )
    decide(exp, model)
    exp.text(tuning_text(exp))
    exp.text(orderings_text(exp))
    exp.write(
        "Dynamic cloth manipulation considering material change",
        [
            (
                "structure (L_n of theta_ref, k_ref)",
                f"{r['structure']} ({fmt(r['losses'].get('theta_ref'))}, {fmt(r['losses'].get('k_ref'))})",
                "STM (0.233, 0.288)",
            ),
            ("L_n of z, f, l", ", ".join(fmt(r["losses"].get(n)) for n in ("z", "f", "l")), "0.122, 0.193, 0.037"),
            ("final loss", fmt(r["final_loss"]), "0.082"),
            ("PB silhouette by material", fmt(r["pb_consistency"]["silhouette"]), "organised (figure)"),
            (
                "PB -> hardness, thickness R^2 (shuffled, 95th pct.)",
                f"{fmt(axes['r2']['hardness'])}, {fmt(axes['r2']['thickness'])} "
                f"({fmt(axes['shuffled_p95']['hardness'])}, {fmt(axes['shuffled_p95']['thickness'])})",
                "by hardness and thickness",
            ),
            ("hard-2 between hard-1 (0) and hard-3 (1)", fmt(u2["t"], 2), "about the middle"),
            ("online recognition accuracy", fmt(r["online_accuracy"]), "p approaches the material's"),
            ("steps to recognise (mean)", fmt(r["online_steps_to_recognise_mean"], 0), "120"),
            (
                "min distance to z_ref: Correct / Wrong / Random",
                " / ".join(fmt(means[m]["min"]) for m in METHODS),
                "Correct < Wrong < Random",
            ),
            (
                "rate below threshold: Correct / Wrong / Random",
                " / ".join(fmt(means[m]["rate"]) for m in METHODS),
                "Correct > Wrong > Random",
            ),
            (
                "min pixel distance: Correct / Wrong / Random",
                " / ".join(fmt(means[m]["pixel_min"]) for m in METHODS),
                "",
            ),
        ],
    )


def decide(exp: Experiment, model: Model) -> None:
    """Record every ordering the experiment claims (`Experiment.ordering`)."""
    r = exp.results
    controls = [n for n in ("theta_ref", "k_ref") if n in r["losses"]]
    exp.ordering(
        "structure_stm",
        f"structure selection drops u = (theta_ref, k_ref) from the output: an STM (L_thre {r['l_thre']:g})",
        r["structure"] == "STM",
        min((r["losses"][n] for n in controls), default=None),
        r["l_thre"],
        "the paper's rule with the library's persistence check (train.inferable); ours: the smaller L_n of u",
    )
    pb_grouping(exp, model, "material")
    axes = r["pb_axes"]
    for axis in ("hardness", "thickness"):
        got, chance, p = axes["r2"][axis], axes["shuffled_p95"][axis], axes["shuffled_p"][axis]
        exp.ordering(
            f"pb_by_{axis}",
            f"PB is laid out by {axis}: an affine map from p_k recovers it",
            got > 0.5 and got > chance and p < 0.05,
            got,
            chance,
            f"in-sample R^2 > 0.5 and above the 95th percentile of {SHUFFLES} shuffled labels, permutation test",
            p,
        )
    t = r["unseen_hard_2"]["t"]
    exp.ordering(
        "unseen_between_neighbours",
        "the unseen hard-2's PB lies between hard-1's and hard-3's",
        0.0 < t < 1.0,
        t,
        None,
        "projection onto the segment from hard-1's centroid (0) to hard-3's (1) lies in (0, 1)",
    )
    recognition(exp, r, len(model.classes))
    per = r["control_per_trial"]
    for ours, rival, a, b in PAIRS:
        for figure, better, what in (
            ("min", "lower", "minimum distance to z_ref"),
            ("rate", "higher", "rate below the threshold"),
        ):
            test = paired_sign_test(per[ours][figure], per[rival][figure], better)
            mean_a, mean_b = float(np.mean(per[ours][figure])), float(np.mean(per[rival][figure]))
            better_mean = mean_a < mean_b if better == "lower" else mean_a > mean_b
            exp.ordering(
                f"{ours}_{figure}_vs_{rival}",
                f"{a} {what} is {'below' if better == 'lower' else 'above'} {b}",
                test["p_value"] < 0.05 and better_mean,
                mean_a,
                mean_b,
                f"one-sided sign test on {len(per[ours][figure])} paired evaluation trials ({test['wins']} won, "
                f"{test['losses']} lost, {test['ties']} tied) and a {'lower' if better == 'lower' else 'higher'} mean",
                test["p_value"],
            )


def pooled(per_seed: list[dict]) -> dict[str, dict]:
    """The control orderings decided on the evaluation trials of every seed together."""
    out = {}
    for ours, rival, a, b in PAIRS:
        for figure, better in (("min", "lower"), ("rate", "higher")):
            out[f"{ours}_{figure}_vs_{rival}"] = pooled_sign_test(
                f"{a} {figure} is {'below' if better == 'lower' else 'above'} {b}",
                [r["control_per_trial"][ours][figure] for r in per_seed],
                [r["control_per_trial"][rival][figure] for r in per_seed],
                better,
            )
    return out


def summary_figures(results: dict) -> dict[str, float | None]:
    """The headline figures of one run, as numbers (the multi-seed table)."""
    r = results
    out: dict[str, float | None] = {
        "L_n theta_ref": r["losses"].get("theta_ref"),
        "L_n k_ref": r["losses"].get("k_ref"),
        "PB silhouette": r["pb_consistency"]["silhouette"],
        "R^2 hardness": r["pb_axes"]["r2"]["hardness"],
        "R^2 thickness": r["pb_axes"]["r2"]["thickness"],
        "hard-2 t": r["unseen_hard_2"]["t"],
        "online recognition accuracy": r["online_accuracy"],
    }
    for m in METHODS:
        out[f"min distance {m}"] = r["control_means"][m]["min"]
        out[f"rate {m}"] = r["control_means"][m]["rate"]
    return out
