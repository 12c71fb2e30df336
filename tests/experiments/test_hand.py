"""The quick flexible-hand experiment end to end: its report, and the orderings of the paper it reproduces."""

import json

import pytest

from dpmpb.experiments import hand, run_experiment


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("hand")
    results, problems = run_experiment("hand", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures(quick):
    out, results, _ = quick
    saved = json.loads((out / "results.json").read_text())
    assert saved["grasp_loss_with_control"] == pytest.approx(results["grasp_loss_with_control"])
    assert set(saved["grasp_per_object"]) == set(results["grasp_per_object"])
    report = (out / "report.md").read_text()
    for png in ("pb.png", "contact_d.png", "grasp_loss.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| steps to recognise (mean) |" in report and "about 500 (100 s)" in report


def test_structure_selection_gives_the_papers_stm(quick):
    _, r, _ = quick
    assert r["structure"] == "STM" and r["outputs"] == ["l", "f", "theta", "F"]
    assert r["losses"]["dl_ref"] > 0.5  # random muscle commands are unpredictable (the paper: 0.468 > L_thre 0.3)
    # The network predicts, not just repeats the last state: around the grasp the random motion is learnable.
    assert r["val_loss"] < 0.6 * r["no_change_loss"]


def test_pb_groups_by_object_and_places_the_unseen_cylinder(quick):
    _, r, _ = quick
    cons = r["pb_consistency"]
    assert cons["silhouette"] > 0.25 and cons["loo_accuracy"] >= 0.6  # chance is 1/6
    assert 0.0 < r["unseen_cylinder_l"]["t"] < 1.0


def test_online_recognition_finds_every_object(quick):
    _, r, _ = quick
    assert r["online_accuracy"] >= 5 / 6
    per = r["online_per_episode"]
    assert all(e["steps_to_recognise"] is not None for e in per if e["recognised"] == e["true"])
    assert r["online_steps_to_recognise_mean"] < hand.QUICK.online_steps


def test_contact_is_an_anomaly_with_p_at_none(quick):
    _, r, _ = quick
    assert r["contact_rate_objects"] > 2 * r["contact_rate_none"] + 0.05
    c = r["contact"]
    objects = [k for k in c if k != "none"]
    # Prediction errors grow with the object: the mean distance of most objects lies above the empty hand's.
    assert sum(c[k]["mean_d"] > c["none"]["mean_d"] for k in objects) >= len(objects) - 1


def test_control_keeps_the_grasp_for_every_pushed_object(quick):
    _, r, _ = quick
    per = r["grasp_per_object"]
    assert set(per) == set(hand.QUICK.push_conditions)
    for v in per.values():
        assert v["loss_with"] < 0.95 * v["loss_without"]  # doing nothing would score the same as without
    assert per["hammer"]["loss_with"] < 0.6 * per["hammer"]["loss_without"]


def test_all_orderings_hold(quick):
    _, r, problems = quick
    assert problems == hand.check(r) == []
    assert r["orderings_hold"] is True
