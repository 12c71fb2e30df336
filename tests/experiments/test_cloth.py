"""The quick cloth experiment end to end: its report, and the orderings of the paper it reproduces (or not)."""

import json
import os

import numpy as np
import pytest

from dpmpb.config import load_config
from dpmpb.experiments import cloth as experiment
from dpmpb.experiments import run_experiment
from dpmpb.experiments.common import Seeds
from dpmpb.modelfile import load_model
from dpmpb.tasks import cloth

pytestmark = pytest.mark.skipif(
    os.environ.get("MUJOCO_GL") != "egl", reason="the cloth observes a camera: no EGL (scripts/test.sh installs it)"
)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("cloth")
    results, problems = run_experiment("cloth", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures_and_the_config_that_ran(quick):
    out, results, _ = quick
    saved = json.loads((out / "results.json").read_text())
    for method, figures in results["control_means"].items():
        assert saved["control_means"][method] == pytest.approx(figures)
    report = (out / "report.md").read_text()
    for png in ("pb.png", "control.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| min distance to z_ref: Correct / Wrong / Random |" in report and "0.082" in report
    ran = load_config(out / "config.yaml")
    assert (ran.train.epochs, ran.train.select_epochs) == (experiment.QUICK.epochs, experiment.QUICK.select_epochs)
    assert ran.autoencoder.epochs == experiment.QUICK.ae_epochs and ran.train.keep == ["z", "f"]


def test_every_claimed_ordering_is_recorded_with_both_numbers(quick):
    _, r, problems = quick
    control = {f"{a}_{f}_vs_{b}" for a, b, *_ in experiment.PAIRS for f in ("min", "rate")}
    expected = {
        "structure_stm",
        "pb_groups_by_condition",
        "pb_by_hardness",
        "pb_by_thickness",
        "unseen_between_neighbours",
        "online_recognition",
    } | control
    assert set(r["orderings"]) == expected
    for o in r["orderings"].values():
        assert isinstance(o["holds"], bool) and o["test"] and o["ours"] is not None
    o = r["orderings"]["correct_min_vs_wrong"]
    assert (o["ours"], o["baseline"]) == pytest.approx(
        (r["control_means"]["correct"]["min"], r["control_means"]["wrong"]["min"])
    )
    assert len(problems) == sum(not o["holds"] for o in r["orderings"].values())


def test_tuning_and_evaluation_trials_are_apart(quick):
    _, r, _ = quick
    tuned = r["tuning"]["controller (gamma_max, w1)"]
    assert set(tuned["scores"]) == set(experiment.CONTROL_GRID) and tuned["chosen"] in experiment.CONTROL_GRID
    assert {Seeds.role(s) for s in tuned["seeds"]} == {"tuning"}
    evaluated = r["seeds"]["control trials"]
    assert evaluated["role"] == "evaluation" and {Seeds.role(s) for s in evaluated["seeds"]} == {"evaluation"}
    assert not set(tuned["seeds"]) & set(evaluated["seeds"])
    n = experiment.QUICK.trials * len(experiment.CONTROLLED)
    assert all(len(r["control_per_trial"][m]["min"]) == n for m in experiment.METHODS)


def test_structure_selection_gives_the_papers_stm(quick):
    _, r, _ = quick
    assert r["structure"] == "STM" and r["outputs"] == ["z", "f", "l"]
    # Half of every episode is held random commands: u cannot be predicted from the past (the paper: L_4 0.233,
    # L_5 0.288 > L_thre 0.2).
    assert min(r["losses"]["theta_ref"], r["losses"]["k_ref"]) > r["l_thre"]


def test_the_target_swing_reaches_its_target_only_for_a_moment(quick):
    _, r, _ = quick
    for t in r["thresholds"].values():
        # the swing that made the target comes back to it at its phase, and is far from it one step before or after
        assert t["at_phase"] < 0.3 * t["next_phase"] and t["at_phase"] < t["threshold"] < t["next_phase"]


def test_the_periodic_mask_shifts_and_only_the_masked_rows_are_pulled_to_the_target(quick):
    _, r, _ = quick
    m = r["mask"]
    assert m["shifts"] and m["ones_per_period"] == pytest.approx(1.0, abs=0.1)
    assert m["objective_fell"] > 0.9 and m["objective_ratio"] < 1.0
    # the planned frames at the masked rows are nearer the target than the free rows, which the swing passes through
    assert m["masked_error"] < 0.7 * m["free_error"]


def test_control_brings_the_cloth_nearer_the_target_than_random_commands(quick):
    _, r, _ = quick
    means = r["control_means"]
    for pb in ("correct", "wrong"):
        assert means[pb]["min"] < means["random"]["min"]
        assert means[pb]["rate"] > means["random"]["rate"]
        assert means[pb]["pixel_min"] < means["random"]["pixel_min"]
    assert means["correct"]["min"] < 0.7 * means["random"]["min"]


def test_without_the_target_term_the_controller_does_not_reach_the_target(quick):
    """The mechanism: remove the masked target term (weight 0, only w1 ||f|| left) and Correct's lead is gone."""
    out, r, _ = quick
    model = load_model(out / "model.safetensors")
    setup = experiment.trial_setup(model, model.config, r["thresholds"])
    chosen = experiment.CONTROL_GRID[r["tuning"]["controller (gamma_max, w1)"]["chosen"]]
    blind = experiment.controller_for(model, *chosen, target_weight=0.0)
    seeds = r["seeds"]["control trials"]["seeds"][:2]
    mins = [
        experiment.trial(setup, c, s, experiment.QUICK.trial_steps, blind, model.class_pb(c))["min"]
        for c in experiment.CONTROLLED
        for s in seeds
    ]
    correct = r["control_per_trial"]["correct"]["min"]
    n = len(seeds)
    paired = correct[:n] + correct[experiment.QUICK.trials : experiment.QUICK.trials + n]
    assert np.mean(mins) > np.mean(paired) + 0.05, (mins, paired)


def test_pb_is_organised_by_material(quick):
    _, r, _ = quick
    assert r["pb_consistency"]["silhouette"] > 0.3
    assert 0.0 < r["unseen_hard_2"]["t"] < 1.0
    assert set(cloth.CONDITIONS) == {p["true"] for p in r["online_per_episode"]}


DECIDED_AT_QUICK_SIZE = {"structure_stm", "pb_groups_by_condition", "unseen_between_neighbours"}
"""The orderings the quick run decides (they held at tuning seed 100 and at seeds 5, 6, 7). The others are recorded
with both numbers, but the quick size cannot decide them or they do not hold: at seed 100 hardness's R^2 was 0.72 at
p = 0.054 (8 episodes); 2 of 4 online streams were recognised (4 of 4 are needed for p < 0.05); the sign tests of
control have 6 paired trials, so that one loss leaves p = 0.11 (Wrong PB against Random, minimum distance: 6 of 6 at
seed 100, 5 of 6 at seed 5, although the means were 0.30 against 0.71 and 0.22 against 0.47: the test above checks
the means); and Correct against Wrong PB did not hold (3 : 3 at seed 100; docs/results.md)."""


def test_the_orderings_the_quick_run_decides_hold(quick):
    _, r, problems = quick
    assert DECIDED_AT_QUICK_SIZE <= set(r["orderings"])
    assert [p for p in problems if p.split(":")[0] in DECIDED_AT_QUICK_SIZE] == []
