"""The wheeled-robot experiment (the paper's "Stable Control of Wheeled Robot Considering Floor Change", Fetch).

1. Random commands on the room and corridor floors (the paper: 9 episodes of about 600 steps); train the
   mean-variance network of `configs/wheeled.yaml` with structure selection (the paper: L_1 = 0.112 for w,
   L_2 = 0.949 for w_ref > L_thre = 0.3, so u leaves the output: STM).
2. The PB map: do the p_k separate the two floors (silhouette, leave-one-out accuracy)? The unseen hall floor
   (friction between the two) fitted with W frozen: where does it land? Online recognition of a new episode of each
   floor from the mean PB (accuracy, steps to recognise; the paper: about 150 steps).
3. Stable backing after a rotation, on the room floor: from `reset(options={"scenario": "after_rotation"})` (the
   casters stand sideways) the target is straight back, `w_ref_orig` = (-0.2, 0), given as the reference at every
   step; the controller minimises the paper's h = ||w_ref_orig - w_pred|| + w1 ||v_pred||. The same seeded trials
   for w1 = 0.3 and w1 = 0 with the room's PB (Correct, p after the online update on the room floor), w1 = 0.3 with
   the corridor's (Wrong), the plain command `w_ref_orig` sent as it is (the physics' base rate), and straight back
   while turning against the rotation (the escape the controllers find). A trial succeeds when the base backs more
   than `SUCCESS_BACK` m within `BACK_STEPS` steps (from `info["pose"]`). What the model predicts there (the sd of
   w_trans for straight back and for one step forward first) is probed on the same seeds.

`check`: the full run asserts the paper's orderings on success counts (w1 = 0.3 > w1 = 0, Correct > Wrong); the quick
run's 8 trials are too few for rates, so there it asserts "not fewer" and lets Correct vs Wrong rest on the backing
distance (asserted in both sizes), with the controller clearly above the plain command and the floor-dependent
predicted variance.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb import network
from dpmpb.config import ObjectiveTerm
from dpmpb.control import Controller
from dpmpb.experiments.common import (
    Experiment,
    between_neighbours,
    fmt,
    learn,
    network_text,
)
from dpmpb.model import Model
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


FULL = Sizes(5, 500, 100, 30, 300, 2, 64)
QUICK = Sizes(3, 300, 40, 15, 200, 1, 8)

W_REF_ORIG = np.array([-0.2, 0.0])
"""The caller's target: straight back at 0.2 m/s (m/s, rad/s)."""
W1 = 0.3
"""The paper's variance weight."""
BACK_STEPS = 20
"""Steps of a backing trial (4 s at 5 Hz)."""
SUCCESS_BACK = 0.15
"""Metres the base must back (along its heading at the start of the trial) for a trial to succeed: a stuck base
moves about 0.01 m, a free one 0.4 m or more in 3 s."""
FORWARD_FIRST = 0.01
"""Metres forward (before backing) that count as the paper's "moving forward once" before going back."""
REDRAW = 0.3
"""Probability per step that the random motion draws a new command (held for 1/REDRAW = 3.3 steps on average)."""
TURN_AGAINST = -0.25
"""Rotation (rad/s) of the `plain_turning_against` reference command, straight back while turning against the
scenario's counter-clockwise turn: the escape that the controllers find (measured: about -0.25 rad/s)."""
TRIAL_SEED = 5000


# -- data ----------------------------------------------------------------------------------------------------
def random_moves(seed: int, redraw: float = REDRAW):
    """Random commands held for a random number of steps: uniform in the command box, or one axis only.

    Holding a command lets the base answer it (a 0.2 s step is short for a 56 kg base), and a pure rotation or a
    pure translation a third of the time each puts into the data the situations the experiment is about: the base
    turning in place, then backing with sideways casters. Commands still change unpredictably (the next one is a
    fresh draw 30 % of the time), so structure selection drops w_ref from the output as in the paper.
    """
    rng = np.random.default_rng(seed)
    held = np.zeros(2)

    def policy(s, k):
        nonlocal held
        if k == 0 or rng.random() < redraw:
            held = rng.uniform(wheeled.W_REF_LOW, wheeled.W_REF_HIGH)
            kind = rng.integers(3)
            if kind == 1:
                held[0] = 0.0  # turn in place
            elif kind == 2:
                held[1] = 0.0  # straight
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

        @jax.jit
        def advance(state, x, p):
            return network.step(params, layout, (x - mean) / std, p, state)[1]

        @jax.jit
        def plan_sd(state, s_t, p, u_plan):
            # The open-loop expansion of a fixed plan: row 0 holds the observed s_t, later rows the predictions.
            xs = jnp.concatenate([jnp.tile(s_t, (u_plan.shape[0], 1)), u_plan], axis=1)
            (_, var), _ = network.expand(params, layout, (xs - mean) / std, p, 0, state)
            return jnp.sqrt(var[:, 0]) * std[0]

        self._advance = advance
        self._plan_sd = plan_sd

    def plan_sd(self, state, s_t: np.ndarray, p: np.ndarray, u_plan: np.ndarray) -> np.ndarray:
        """Predicted sd of w_trans (m/s) at each step of the open-loop plan `u_plan` `(N, 2)` from `state`."""
        args = (jnp.asarray(s_t, jnp.float32), jnp.asarray(p, jnp.float32), jnp.asarray(u_plan, jnp.float32))
        return np.asarray(self._plan_sd(state, *args))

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
    disp, u_log, w_log, var0, pred_sd = [], [], [], None, []
    for k in range(BACK_STEPS):
        if controller is None:
            u = np.asarray(command, float).copy()
        else:
            cs = controller.step(state, obs, p, refs={"w": W_REF_ORIG}, x_prev=x_prev)
            u, state = cs.u, cs.state
            x_prev = np.concatenate([obs, u]).astype(np.float32)
            pred_sd.append(float(np.sqrt(cs.var_seq[0, 0])))
            if k == 0:
                var0 = cs.var_seq[:, 0]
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
        "predicted_sd_first_plan": None if var0 is None else np.sqrt(var0).tolist(),
        "displacement": disp,
        "w_ref": np.array(u_log),
        "w": np.array(w_log),
        "predicted_sd": np.array(pred_sd),
    }


def variance_probe(model: Model, warmup: Warmup, p: np.ndarray, seeds) -> dict:
    """What the model predicts after the rotation: the sd of w_trans (m/s) over the horizon, two fixed plans.

    Straight back, and one step forward first (the paper's escape), from the state after each seed's rotation.
    """
    n = model.config.control.horizon
    back = np.tile(W_REF_ORIG, (n, 1))
    forward_first = back.copy()
    forward_first[0] = (0.1, 0.0)
    sds = {"back": [], "forward_first": []}
    for seed in seeds:
        obs, info = wheeled.make("room").reset(seed=seed, options={"scenario": "after_rotation"})
        state = warmup(prelude_rows(info), p)
        sds["back"].append(warmup.plan_sd(state, obs, p, back))
        sds["forward_first"].append(warmup.plan_sd(state, obs, p, forward_first))
    # The plans' backing steps only (forward_first's step 0 is the forward step itself).
    return {
        "back_sd": float(np.mean([s[1:] for s in sds["back"]])),
        "forward_first_sd": float(np.mean([s[1:] for s in sds["forward_first"]])),
        "back_sd_per_step": np.mean(sds["back"], 0).tolist(),
        "forward_first_sd_per_step": np.mean(sds["forward_first"], 0).tolist(),
    }


def controller_with(model: Model, w1: float) -> Controller:
    """The configured controller with the variance weight `w1` (0: the target term alone)."""
    cc = model.config.control
    terms = [t for t in cc.objective if t.term != "variance"]
    if w1 > 0:
        terms.append(ObjectiveTerm(term="variance", signal="w", weight=w1))
    return Controller(model, cc.model_copy(update={"objective": terms}))


def stable_backing(exp: Experiment, model: Model, size: Sizes, p_room: np.ndarray, p_corridor: np.ndarray) -> None:
    """The same seeded trials for every method; records rates, displacements, per-trial outcomes; draws traces."""
    warmup = Warmup(model)
    methods = {
        "w1_0.3_correct": (controller_with(model, W1), p_room),
        "w1_0_correct": (controller_with(model, 0.0), p_room),
        "w1_0.3_wrong": (controller_with(model, W1), p_corridor),
        "plain_command": (None, None),
        "plain_turning_against": (None, None),
    }
    commands = {"plain_turning_against": np.array([W_REF_ORIG[0], TURN_AGAINST])}
    seeds = [TRIAL_SEED + exp.seed * 1000 + i for i in range(size.trials)]
    runs = {
        name: [backing_trial(c, warmup, p, s, commands.get(name, W_REF_ORIG)) for s in seeds]
        for name, (c, p) in methods.items()
    }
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
        }
        if methods[name][0] is not None:
            summary[name]["mean_predicted_sd_first_step"] = float(np.mean([r["predicted_sd"][0] for r in rs]))
    # Per seed: how the base does when the plain command gets stuck (the trials where control has work to do).
    stuck = [i for i, r in enumerate(runs["plain_command"]) if not r["success"]]
    for name, rs in runs.items():
        summary[name]["success_when_plain_stuck"] = float(np.mean([rs[i]["success"] for i in stuck])) if stuck else None
    probe = {
        "room_p": variance_probe(model, warmup, p_room, seeds),
        "corridor_p": variance_probe(model, warmup, p_corridor, seeds),
    }
    exp.record(variance_probe=probe)
    # Paired by seed (the same rotation and casters): where one method backs and the other does not.
    ours = [r["success"] for r in runs["w1_0.3_correct"]]
    paired = {}
    for rival in ("w1_0_correct", "w1_0.3_wrong", "plain_command"):
        theirs = [r["success"] for r in runs[rival]]
        paired[rival] = {
            "wins": int(sum(a and not b for a, b in zip(ours, theirs, strict=True))),
            "losses": int(sum(b and not a for a, b in zip(ours, theirs, strict=True))),
        }
    exp.record(backing_paired=paired)
    keep = ("seed", "success", "back_m", "forward_first", "first_w_ref", "max_forward_command")
    exp.record(
        backing_turning_against_command=commands["plain_turning_against"].tolist(),
        backing=summary,
        backing_trials={name: [{k: r[k] for k in keep} for r in rs] for name, rs in runs.items()},
        backing_n_trials=size.trials,
        backing_plain_stuck=len(stuck),
    )

    # Traces of one trial where the plain command gets stuck (or the first one), and the displacement of all.
    shown = stuck[0] if stuck else 0
    t = np.arange(1, BACK_STEPS + 1)  # control steps of 0.2 s
    labels = {"w1_0.3_correct": "w1=0.3 Correct", "w1_0_correct": "w1=0 Correct", "w1_0.3_wrong": "w1=0.3 Wrong"}
    path = plot_series(
        t,
        [
            (
                "w_ref trans (m/s)",
                [(lab, runs[m][shown]["w_ref"][:, 0]) for m, lab in labels.items()]
                + [("w_ref_orig", np.full(BACK_STEPS, W_REF_ORIG[0]))],
            ),
            ("w_ref rot (rad/s)", [(lab, runs[m][shown]["w_ref"][:, 1]) for m, lab in labels.items()]),
            (
                "w trans (m/s)",
                [(lab, runs[m][shown]["w"][:, 0]) for m, lab in labels.items()]
                + [("plain command", runs["plain_command"][shown]["w"][:, 0])],
            ),
            (
                "displacement (m), mean",
                [(lab, np.mean([r["displacement"] for r in runs[m]], 0)) for m, lab in labels.items()]
                + [("plain command", np.mean([r["displacement"] for r in runs["plain_command"]], 0))],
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
            (f"{lab} (m)", [(str(r["seed"]), r["displacement"]) for r in runs[m]])
            for m, lab in [*labels.items(), ("plain_command", "plain command")]
        ],
        exp.out / "backing_trials.png",
        title=f"wheeled: displacement along the starting heading, {size.trials} trials each",
    )
    exp.figure(
        path, "backing after a rotation (steps of 0.2 s): every trial's displacement (the paper's figure (d), lower)"
    )


def backing_explanation(r: dict) -> str:
    """What the measured backing trials say about how the controllers free the base (report text)."""
    b, n, trials = r["backing"], r["backing_n_trials"], r["backing_trials"]
    c, z, wr, against = b["w1_0.3_correct"], b["w1_0_correct"], b["w1_0.3_wrong"], b["plain_turning_against"]
    forward = {
        m: float(np.mean([t["max_forward_command"] for t in trials[m]])) for m in ("w1_0.3_correct", "w1_0_correct")
    }
    text = (
        f"How the controllers free the base: forward first in {c['forward_first']}/{n} trials with w1=0.3 Correct, "
        f"{z['forward_first']}/{n} with w1=0, {wr['forward_first']}/{n} with Wrong (largest forward command per "
        f"trial, mean: {fmt(forward['w1_0.3_correct'])} and {fmt(forward['w1_0_correct'])} m/s). Mean rotation "
        f"command over the first 2 s (the scenario turned counter-clockwise; negative turns against it): w1=0.3 "
        f"Correct {fmt(c['mean_w_ref_rot_first_2s'])}, w1=0 Correct {fmt(z['mean_w_ref_rot_first_2s'])}, w1=0.3 "
        f"Wrong {fmt(wr['mean_w_ref_rot_first_2s'])} rad/s, although the target asks for no rotation. Straight back "
        f"while turning against the rotation as a fixed command, {tuple(r['backing_turning_against_command'])}, "
        f"backs in {against['successes']}/{n} trials."
    )
    if z["successes"] >= c["successes"]:
        text += (
            " With w1 = 0 the controller backs as often as with w1 = 0.3: the model's mean prediction alone says "
            "that backing gets faster when the base turns against the previous rotation, so the target term finds "
            "that escape and the variance term has no failures left to remove."
        )
    return text


# -- the experiment --------------------------------------------------------------------------------------------
def run(exp: Experiment) -> None:
    """The whole experiment; figures into `exp.results`, the report into `exp.out`."""
    size = QUICK if exp.quick else FULL
    exp.record(quick=exp.quick)  # check() reads it (the report's list of orderings is written before the end)
    config = exp.config()
    config.train.epochs, config.train.select_epochs = size.epochs, size.select_epochs
    floors = wheeled.CONDITIONS

    learned = learn(
        exp,
        ENTRY,
        config,
        floors,
        wheeled.UNSEEN,
        size.episodes,
        size.steps,
        size.unseen_episodes,
        size.online_steps,
        policy=random_moves,
        what="floor",
    )
    model, p_hall = learned.model, learned.p_unseen["hall"]
    exp.record(unseen_hall=between_neighbours(model, p_hall, "room", "corridor"))
    online_p = learned.online_p

    exp.step(f"stable backing after a rotation: {size.trials} trials per method")
    stable_backing(exp, model, size, online_p["room"], online_p["corridor"])

    r = exp.results
    b = r["backing"]
    exp.text(network_text(r, "L_1 = 0.112, L_2 = 0.949, STM with L_thre = 0.3", "-0.040, a negative log-likelihood"))
    hall = r["unseen_hall"]
    exp.text(
        f"Unseen hall floor (friction {wheeled.FLOORS['hall']}, between the room's {wheeled.FLOORS['room']} and the "
        f"corridor's {wheeled.FLOORS['corridor']}): its PB, fitted with W frozen, lies at t = {fmt(hall['t'], 2)} "
        f"between room (0) and corridor (1), nearest to {hall['nearest']}."
    )
    rows = "\n".join(
        f"| {name} | {s['successes']}/{r['backing_n_trials']} | {fmt(s['mean_back_m'])} | {s['forward_first']} | "
        f"{fmt(s['mean_first_w_ref_trans'])} | {fmt(s['mean_w_ref_rot_first_2s'])} | "
        f"{fmt(s.get('mean_predicted_sd_first_step'))} | "
        f"{fmt(s['success_when_plain_stuck'], 2)} |"
        for name, s in b.items()
    )
    exp.text(
        f"Backing after a full rotation on the room floor towards w_ref_orig = {tuple(W_REF_ORIG.tolist())} for "
        f"{BACK_STEPS} steps ({BACK_STEPS * wheeled.CONTROL_PERIOD:g} s); success: backed more than {SUCCESS_BACK} m. "
        f"The same {r['backing_n_trials']} seeded trials for every method; the plain command got stuck in "
        f"{r['backing_plain_stuck']} of them.\n\n"
        "| method | successes | mean backing (m) | forward first | first w_ref trans (m/s) | mean w_ref rot, first 2 s "
        "(rad/s) | predicted sd of w_trans at the first step (m/s) | success where the plain command got stuck |\n"
        "|---|---|---|---|---|---|---|---|\n" + rows
    )
    vp = r["variance_probe"]
    exp.text(
        "What the model predicts after the rotation (mean over the trials' seeds, fixed plans over the control "
        f"horizon): the sd of w_trans while backing straight is {fmt(vp['room_p']['back_sd'])} m/s with the room's "
        f"PB and {fmt(vp['corridor_p']['back_sd'])} m/s with the corridor's; with one step forward first (0.1 m/s) "
        f"then back, {fmt(vp['room_p']['forward_first_sd'])} m/s (room's PB) and "
        f"{fmt(vp['corridor_p']['forward_first_sd'])} m/s (corridor's). The variance term can only favour a forward "
        "step first if that second figure is clearly below the first."
    )
    c, z, wr, pl = b["w1_0.3_correct"], b["w1_0_correct"], b["w1_0.3_wrong"], b["plain_command"]
    n = r["backing_n_trials"]
    exp.text(backing_explanation(r))
    problems = check(exp.results)
    exp.text(
        "Orderings checked (`check`): "
        + ("all hold." if not problems else "these do not hold: " + "; ".join(problems) + ".")
    )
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
            ("backing success, w1=0.3 Correct", f"{c['successes']}/{n}", "10-11/12"),
            ("backing success, w1=0 Correct", f"{z['successes']}/{n}", "under 6/12"),
            ("backing success, w1=0.3 Wrong", f"{wr['successes']}/{n}", "moves (figure)"),
            ("backing success, plain command", f"{pl['successes']}/{n}", ""),
            (
                "w1=0.3 Correct vs w1=0 / vs Wrong, same seeds: trials won-lost",
                f"{r['backing_paired']['w1_0_correct']['wins']}-{r['backing_paired']['w1_0_correct']['losses']} / "
                f"{r['backing_paired']['w1_0.3_wrong']['wins']}-{r['backing_paired']['w1_0.3_wrong']['losses']}",
                "",
            ),
            (
                "forward first, w1=0.3 Correct / Wrong",
                f"{c['forward_first']}/{n} / {wr['forward_first']}/{n}",
                "9/12 / 4/12",
            ),
        ],
    )


def check(results: dict) -> list[str]:
    """The orderings the experiment claims; empty when they all hold."""
    r, bad = results, []
    if r["structure"] != "STM" or "w_ref" in r["outputs"]:
        bad.append(f"structure selection chose {r['structure']} (outputs {r['outputs']}), not the paper's STM")
    pc = r["pb_consistency"]
    if pc["silhouette"] is None or pc["silhouette"] < 0.25 or pc["loo_accuracy"] < 0.8:
        bad.append(f"PB does not separate the floors (silhouette {pc['silhouette']}, LOO {pc['loo_accuracy']})")
    if r["online_accuracy"] < 0.5:
        bad.append(f"online recognition accuracy {r['online_accuracy']:.2f}")
    b, n = r["backing"], r["backing_n_trials"]
    c, z, wr, plain = b["w1_0.3_correct"], b["w1_0_correct"], b["w1_0.3_wrong"], b["plain_command"]
    # The paper's two claims, on success counts: a controller that ignored the variance term (or PB) would tie. The
    # quick run's 8 trials are too few to separate rates reliably: there only "not fewer" is asserted (it fails if
    # w1 = 0.3 or the Correct PB does worse), and Correct vs Wrong is carried by the backing distance below.
    strict = not r.get("quick", False)
    word = "more" if strict else "at least as many"
    for rival, other, label in ((z, "w1 = 0", "w1 = 0.3"), (wr, "Wrong", "Correct PB")):
        held = c["successes"] > rival["successes"] if strict else c["successes"] >= rival["successes"]
        if not held:
            bad.append(
                f"{label} backs in {c['successes']}/{n} trials, not {word} than {other}'s {rival['successes']}/{n}"
            )
    # The controller frees the base where the plain command leaves it stuck (sending 0 or w_ref_orig would not).
    if not c["successes"] >= plain["successes"] + max(2, n // 8):
        bad.append(
            f"the w1 = 0.3 controller backs in {c['successes']}/{n} trials, not clearly more than the plain "
            f"command's {plain['successes']}/{n}"
        )
    # Correct beats Wrong in how far the base backs (a controller ignoring PB would give the same distance).
    if not c["mean_back_m"] > wr["mean_back_m"] + 0.05:
        bad.append(
            f"Correct PB backs {c['mean_back_m']:.2f} m on average, not clearly more than Wrong's "
            f"{wr['mean_back_m']:.2f} m"
        )
    # The mean-variance model's variance depends on the floor: backing after a rotation is uncertain in the room.
    vp = r["variance_probe"]
    if not vp["room_p"]["back_sd"] > 1.3 * vp["corridor_p"]["back_sd"]:
        bad.append(
            f"the predicted sd of backing after a rotation is {vp['room_p']['back_sd']:.3f} m/s with the room's PB, "
            f"not clearly above the corridor's {vp['corridor_p']['back_sd']:.3f} m/s"
        )
    return bad
