"""The quick wheeled experiment end to end: its report, its recorded orderings, and tests that they can fail."""

import json

import numpy as np
import pytest

from dpmpb.experiments import failed, run_experiment, summarize, wheeled
from dpmpb.experiments.common import Seeds
from dpmpb.modelfile import load_model


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheeled")
    results, problems = run_experiment("wheeled", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures(quick):
    out, results, problems = quick
    saved = json.loads((out / "results.json").read_text())
    assert saved["backing"] == results["backing"] and saved["orderings"] == results["orderings"]
    report = (out / "report.md").read_text()
    for png in ("pb.png", "backing.png", "backing_trials.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| backing success, w1=0 Correct |" in report and "10-11/12" in report
    # Every recorded ordering is in the report with its verdict, and the failed ones are listed as such.
    for name, o in results["orderings"].items():
        assert f"- {name}: {'holds' if o['holds'] else '**does not hold**'}" in report
    assert problems == failed(results) == results["orderings_failed"]
    # The config written is the config that ran: the quick sizes are in it.
    config = (out / "config.yaml").read_text()
    assert f"epochs: {wheeled.QUICK.epochs}" in config and f"select_epochs: {wheeled.QUICK.select_epochs}" in config


def test_trials_run_at_evaluation_seeds(quick):
    _, r, _ = quick
    used = r["seeds"]["backing trials and variance probe"]
    assert used["role"] == "evaluation"
    assert used["seeds"] == [t["seed"] for t in r["backing_trials"]["plain_command"]]
    assert {Seeds.role(s) for s in used["seeds"]} == {"evaluation"}


def test_orderings_are_recorded_with_both_numbers(quick):
    _, r, _ = quick
    names = set(r["orderings"])
    assert names == {
        "structure_stm",
        "pb_separates_floors",
        "online_recognition",
        "unseen_hall_between",
        "variance_depends_on_floor",
        *wheeled.BACKING_ORDERINGS,
    }
    for name, o in r["orderings"].items():
        assert set(o) == {"claim", "holds", "ours", "baseline", "test", "p_value"}, name
    n = r["backing_n_trials"]
    for name, (rival, _) in wheeled.BACKING_ORDERINGS.items():
        o, paired = r["orderings"][name], r["backing_paired"][name]
        assert o["ours"] == r["backing"]["w1_0.3_correct"]["successes"] / n
        assert o["baseline"] == r["backing"][rival]["successes"] / n
        assert (
            paired["wins"] - paired["losses"]
            == r["backing"]["w1_0.3_correct"]["successes"] - r["backing"][rival]["successes"]
        )
        assert o["holds"] == (o["p_value"] < wheeled.ALPHA)
    t = r["unseen_hall"]["t"]
    assert r["orderings"]["unseen_hall_between"]["holds"] == (0 < t < 1)


def test_structure_selection_removes_u_from_the_output(quick):
    _, r, _ = quick
    assert r["structure"] == "STM" and r["outputs"] == ["w"]
    assert r["losses"]["w_ref"] > 0.3 > r["losses"]["w"]  # the paper: L_2 = 0.949 > L_thre = 0.3 > L_1 = 0.112
    assert r["orderings"]["structure_stm"]["holds"]


def test_pb_separates_the_floors(quick):
    _, r, _ = quick
    assert r["pb_consistency"]["silhouette"] > 0.5 and r["pb_consistency"]["loo_accuracy"] == 1.0
    assert r["online_accuracy"] == 1.0
    assert r["orderings"]["pb_separates_floors"]["holds"] and r["orderings"]["online_recognition"]["holds"]


def test_the_physics_gives_the_controllers_work(quick):
    _, r, _ = quick
    b, n = r["backing"], r["backing_n_trials"]
    # Straight back gets stuck in some trials and not others (the same seeds for every method).
    assert 0 < b["plain_command"]["successes"] < n and r["backing_plain_stuck"] == n - b["plain_command"]["successes"]
    assert {len(t) for t in r["backing_trials"].values()} == {n}


def test_predicted_variance_depends_on_the_floor(quick):
    _, r, _ = quick
    vp = r["variance_probe"]
    # Backing after a rotation is uncertain in the room and not in the corridor, and the model knows it.
    assert r["orderings"]["variance_depends_on_floor"]["holds"]
    assert vp["room_p"]["back_sd"] > 1.3 * vp["corridor_p"]["back_sd"]


def test_the_variance_ordering_fails_when_both_arms_have_w1_0(quick):
    # The ordering must be able to fail: the quick run's model and trials, with the w1 = 0.3 arm's variance term
    # removed (its own settings kept), cannot beat the w1 = 0 arm.
    out, r, _ = quick
    model = load_model(out / "model.safetensors")
    p = {k: np.asarray(v, np.float32) for k, v in r["online_p"].items()}
    control = wheeled.with_variance(model.config.control, 0.0)
    seeds = r["seeds"]["backing trials and variance probe"]["seeds"]
    arms = {
        "w1_0.3_correct": (wheeled.without_variance(control, {}), p["room"]),
        "w1_0_correct": (wheeled.without_variance(control), p["room"]),
    }
    runs = wheeled.run_trials(model, seeds, arms)
    runs |= {k: [dict(t) for t in r["backing_trials"][k]] for k in ("w1_0.3_wrong", "plain_command")}
    o = wheeled.backing_orderings(runs)["variance_term"]
    assert not o["holds"] and o["p_value"] >= wheeled.ALPHA


def test_pooled_orderings_over_seeds(quick):
    _, r, _ = quick
    pooled = wheeled.pooled([r])
    for name in wheeled.BACKING_ORDERINGS:
        assert pooled[name]["p_value"] == r["orderings"][name]["p_value"]
    with pytest.raises(ValueError, match="share trial seeds"):
        wheeled.pooled([r, r])
    summary = summarize("wheeled", [0], [r], wheeled)
    assert summary["figures"]["backing success, plain command"]["per_seed"] == [
        r["backing"]["plain_command"]["successes"] / r["backing_n_trials"]
    ]
    assert set(summary["pooled"]) == set(wheeled.BACKING_ORDERINGS)
