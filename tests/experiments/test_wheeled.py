"""The quick wheeled experiment end to end: its report, and the orderings of the paper it reproduces (or not)."""

import json

import pytest

from dpmpb.experiments import run_experiment, wheeled


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheeled")
    results, problems = run_experiment("wheeled", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures(quick):
    out, results, _ = quick
    assert json.loads((out / "results.json").read_text())["backing"] == results["backing"]
    report = (out / "report.md").read_text()
    for png in ("pb.png", "backing.png", "backing_trials.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| backing success, w1=0 Correct |" in report and "10-11/12" in report
    assert "Orderings checked (`check`): all hold." in report


def test_structure_selection_removes_u_from_the_output(quick):
    _, r, _ = quick
    assert r["structure"] == "STM" and r["outputs"] == ["w"]
    assert r["losses"]["w_ref"] > 0.3 > r["losses"]["w"]  # the paper: L_2 = 0.949 > L_thre = 0.3 > L_1 = 0.112


def test_pb_separates_the_floors(quick):
    _, r, _ = quick
    assert r["pb_consistency"]["silhouette"] > 0.5 and r["pb_consistency"]["loo_accuracy"] == 1.0
    assert r["online_accuracy"] == 1.0
    assert r["online_steps_to_recognise_mean"] is not None
    assert r["unseen_hall"]["nearest"] in ("room", "corridor")


def test_control_frees_the_base_after_a_rotation(quick):
    _, r, _ = quick
    b, n = r["backing"], r["backing_n_trials"]
    plain = b["plain_command"]
    # The physics: straight back gets stuck in some trials and not others (the same seeds for every method).
    assert 0 < plain["successes"] < n and r["backing_plain_stuck"] == n - plain["successes"]
    for method in ("w1_0.3_correct", "w1_0_correct"):
        assert b[method]["successes"] > plain["successes"] and b[method]["success_when_plain_stuck"] >= 0.5
        assert b[method]["mean_back_m"] > plain["mean_back_m"] + 0.1
    # With the corridor's PB the controller expects a slippery floor and backs less far.
    assert b["w1_0.3_correct"]["mean_back_m"] > b["w1_0.3_wrong"]["mean_back_m"] + 0.05
    # Every trial is recorded for every method.
    assert {len(t) for t in r["backing_trials"].values()} == {n}


def test_predicted_variance_depends_on_the_floor(quick):
    _, r, _ = quick
    vp = r["variance_probe"]
    # Backing after a rotation is uncertain in the room and not in the corridor, and the model knows it.
    assert vp["room_p"]["back_sd"] > 1.3 * vp["corridor_p"]["back_sd"]
    # The predicted sd grows along the horizon: the further ahead, the less sure whether the casters give way.
    per_step = vp["room_p"]["back_sd_per_step"]
    assert per_step[-1] > per_step[0]


def test_the_papers_orderings_hold(quick):
    _, r, problems = quick
    assert problems == wheeled.check(r) == []
    b = r["backing"]
    c, z, wrong = b["w1_0.3_correct"], b["w1_0_correct"], b["w1_0.3_wrong"]
    # Quick size (8 trials): the weaker "not fewer" on success counts; the full run asserts "more" (see check).
    assert c["successes"] >= z["successes"] and c["successes"] >= wrong["successes"]
    assert c["successes"] >= b["plain_command"]["successes"] + 2
