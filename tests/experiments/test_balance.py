"""The quick balance experiment end to end: its report, and the orderings of the paper it reproduces (or not)."""

import json

import pytest

from dpmpb.experiments import balance, run_experiment

KNOWN_FAILURE = "is not better than the PD tuned over the full grid"
"""The one ordering allowed to fail: the PD tuned over both signs of its gains (a negative kd, which no one would
choose by hand) damps the sway about as well as DPMPB. Quick run 0.076 against DPMPB's 0.075; full runs 0.075
against 0.071 and 0.073 (experiment seeds 0 and 1): it holds only narrowly."""


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("balance")
    results, problems = run_experiment("balance", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures(quick):
    out, results, _ = quick
    assert json.loads((out / "results.json").read_text())["e_z"] == pytest.approx(results["e_z"])
    report = (out / "report.md").read_text()
    for png in ("pb.png", "zmp_after_push.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| E_z without control |" in report and "0.816" in report


def test_structure_selection_gives_the_papers_stm(quick):
    _, r, _ = quick
    assert r["structure"] == "STM" and r["outputs"] == ["z", "f", "l"]
    # Held random draws stay unpredictable: the best one-step prediction errs by 0.3 * 1.7 = 0.51 of their variance
    # (the paper: 0.296 > L_thre 0.2).
    assert r["losses"]["l_ref"] > 0.4


def test_pb_is_organised_by_posture(quick):
    _, r, _ = quick
    axes = r["pb_axes"]
    assert r["pb_consistency"]["silhouette"] > 0.5 and r["pb_consistency"]["loo_accuracy"] > 0.9
    # Spine pitch and ankle offset are linear axes of PB, far above what shuffled labels give (measured 0.9998 and
    # 0.9994 against about 0.34), and the map carries over to a posture left out of the fit.
    for axis in ("spine_pitch", "ankle_offset"):
        assert axes["in_sample"][axis] > 0.9 > axes["shuffled_p95"][axis] + 0.3
        assert axes["left_out"][axis] > 0.8
    assert axes["within_offset"] > 0.9 > axes["within_offset_shuffled_p95"] + 0.2
    assert axes["standing_zmp"] > 0.8
    assert r["online_accuracy"] >= 0.5


def test_control_lowers_the_zmp_error_after_a_push(quick):
    _, r, _ = quick
    e = r["e_z"]
    assert e["dpmpb"] < 0.85 * e["none"]  # doing nothing scores 1.0
    assert e["dpmpb"] < e["pd_paper"]
    assert e["dpmpb"] < e["pd_tuned"]  # the PD of conventional signs, its gains tuned on other pushes
    assert e["pd_full_grid"] <= e["pd_tuned"] < e["pd_paper"] < e["none"]  # the full grid contains the other one
    assert e["dpmpb_wrong_p"] > 1.5 * e["dpmpb"]  # with another posture's PB the controller fights the lean
    assert not any(n for t in r["push_trials"] for n in t["falls"].values())


def test_only_the_known_ordering_may_fail(quick):
    _, r, problems = quick
    assert problems == balance.check(r)
    assert all(KNOWN_FAILURE in p for p in problems), problems
