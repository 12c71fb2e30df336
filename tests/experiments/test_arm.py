"""The quick arm experiment end to end: its report, and the orderings of the paper it reproduces (or not)."""

import json

import numpy as np
import pytest

from dpmpb.config import load_config
from dpmpb.experiments import arm, run_experiment
from dpmpb.experiments.common import Experiment, Seeds, paired_sign_test
from dpmpb.modelfile import load_model
from dpmpb.tasks import arm as arm_env


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("arm")
    results, problems = run_experiment("arm", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures_and_the_config_that_ran(quick):
    out, results, _ = quick
    saved = json.loads((out / "results.json").read_text())
    assert saved["grasping"]["counts"] == results["grasping"]["counts"]
    report = (out / "report.md").read_text()
    for png in ("pb.png", "ae.png"):
        assert (out / png).stat().st_size > 10_000
    assert "pb.png" in report and "| Correct PB: succeeded / rotated / failed |" in report and "0.013" in report
    ran = load_config(out / "config.yaml")
    assert (ran.train.epochs, ran.autoencoder.epochs) == (arm.QUICK.epochs, arm.QUICK.ae_epochs)


def test_every_claimed_ordering_is_recorded_with_both_numbers(quick):
    _, r, problems = quick
    expected = {
        "structure_ctm",
        "pb_groups_by_condition",
        "pb_along_camera",
        "pb_along_joints",
        "online_recognition",
        "correct_beats_wrong",
        "correct_beats_rigid",
        "correct_beats_wrong_succeeded",
        "correct_beats_rigid_succeeded",
    }
    assert set(r["orderings"]) == expected
    for o in r["orderings"].values():
        assert isinstance(o["holds"], bool) and o["test"] and o["ours"] is not None
    rigid = r["grasping"]["counts"]["rigid"]
    assert r["orderings"]["correct_beats_rigid"]["baseline"] == rigid["succeeded"] + rigid["rotated"]
    assert r["orderings"]["correct_beats_rigid_succeeded"]["baseline"] == rigid["succeeded"]
    assert len(problems) == sum(not o["holds"] for o in r["orderings"].values())


def test_the_grasping_trials_are_evaluation_trials_shared_by_every_method(quick):
    _, r, _ = quick
    used = r["seeds"]["grasping trials"]
    assert used["role"] == "evaluation" and {Seeds.role(s) for s in used["seeds"]} == {"evaluation"}
    trials = r["grasping"]["trials"]
    spots = [(t["object"], t["seed"]) for t in trials["correct"]]
    assert len(spots) == len(arm_env.OBJECTS) * arm.QUICK.positions == len(set(spots))
    for m in arm.METHODS:
        assert [(t["object"], t["seed"]) for t in trials[m]] == spots
        c = r["grasping"]["counts"][m]
        assert c["succeeded"] + c["rotated"] + c["failed"] == c["n"] == len(spots)


def test_structure_selection_gives_the_papers_ctm(quick):
    _, r, _ = quick
    assert r["structure"] == "CTM" and set(r["outputs"]) == {"z", "theta_ref"}
    assert r["losses"]["theta_ref"] < r["l_thre"]  # z, the only state, is kept whatever its L_n (arm.TRAIN)


NOT_REPRODUCED = {
    "pb_groups_by_condition",
    "pb_along_camera",
    "pb_along_joints",
    "online_recognition",
    "correct_beats_wrong",
    "correct_beats_wrong_succeeded",
    "correct_beats_rigid_succeeded",
}
"""Orderings of the paper that the full run did not reproduce at every experiment seed (docs/results.md: at seeds 5,
6 and 7 PB grouped by condition at one seed of three, the Correct PB grasped 10, 11, 10 of 20 against the Wrong PB's
9, 9, 6, pooled p = 0.105); they are recorded with both numbers, not asserted."""


def test_pb_figures_are_measured_against_shuffled_labels(quick):
    _, r, _ = quick
    axes = r["pb_axes"]
    for axis in arm.AXES:
        assert 0.0 <= axes["in_sample"][axis] <= 1.0 and 0.0 < axes["shuffled_p"][axis] <= 1.0
        # With 48 p_k in 2-D, a map fitted to shuffled labels explains little: the chance level the R^2 is held to.
        assert axes["shuffled_p95"][axis] < 0.3
    recognised = {e["true"]: e["recognised"] for e in r["online_per_episode"]}
    assert set(recognised) == set(arm_env.CONDITIONS) and set(recognised.values()) <= set(arm_env.CONDITIONS)


def test_visual_feedback_grasps_where_the_rigid_model_does_not(quick):
    _, r, _ = quick
    g = r["grasping"]["counts"]
    held = {m: g[m]["succeeded"] + g[m]["rotated"] for m in arm.METHODS}
    # The data's own commands grasp almost always; the rigid model of the arm and camera (almost) never.
    assert held["collection_commands"] >= 0.9 * g["rigid"]["n"]
    assert held["rigid"] <= 0.2 * g["rigid"]["n"]
    # The CTM, fed the camera's frames, grasps clearly more often than the rigid model.
    assert held["correct"] >= held["rigid"] + 5
    assert r["orderings"]["correct_beats_rigid"]["holds"]


def test_the_orderings_that_fail_are_the_known_ones(quick):
    _, r, problems = quick
    failed = {name for name, o in r["orderings"].items() if not o["holds"]}
    assert failed <= NOT_REPRODUCED
    assert len(problems) == len(failed) and r["orderings_hold"] is (not failed)


def test_without_pb_the_correct_and_wrong_pb_grasp_alike(quick, tmp_path):
    """The claimed mechanism removed: a network that does not see p gives the Correct and the Wrong PB the same
    commands, so the same outcomes on the same spots and no ordering between them."""
    out, _, _ = quick
    model = arm.without_pb(load_model(out / "model.safetensors"))
    exp = Experiment("arm", tmp_path, quick=True)
    spots = arm.grasp_positions(exp, arm.Sizes(*[1] * 7))[:: len(arm_env.OBJECTS) // 2][:2]
    p_correct, p_wrong = model.class_pb(arm.TRUE_CONDITION), model.class_pb(arm.WRONG_CONDITION)
    assert np.linalg.norm(p_correct - p_wrong) > 0.1
    correct = [arm.dpmpb_trial(model, p_correct, obj, seed) for obj, seed in spots]
    wrong = [arm.dpmpb_trial(model, p_wrong, obj, seed) for obj, seed in spots]
    for a, b in zip(correct, wrong, strict=True):
        np.testing.assert_array_equal(a.pop("frames"), b.pop("frames"))  # the same camera frames, step by step
    assert correct == wrong
    test = paired_sign_test(arm.successes(correct), arm.successes(wrong), "higher")
    assert test["wins"] == test["losses"] == 0 and test["p_value"] == 1.0
