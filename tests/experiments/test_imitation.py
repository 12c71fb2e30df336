"""The quick imitation experiment end to end: the musculoskeletal arm's style update, and the orderings it claims."""

import dataclasses
import json

import numpy as np
import pytest

from dpmpb.config import load_config
from dpmpb.experiments import imitation, run_experiment
from dpmpb.experiments.common import Seeds
from dpmpb.modelfile import load_model
from dpmpb.online import OnlinePBUpdater


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation")
    results, problems = run_experiment("imitation", out, quick=True)
    return out, results, problems


def test_the_report_has_the_figures_and_the_config_that_ran(quick):
    out, results, _ = quick
    saved = json.loads((out / "results.json").read_text())
    assert saved["steps_after_mean"] == pytest.approx(results["steps_after_mean"])
    report = (out / "report.md").read_text()
    for png in ("pb.png", "muscle_length.png"):
        assert (out / png).stat().st_size > 10_000 and png in report
    assert "| seconds sooner after the update |" in report and "more than 5" in report
    ran = load_config(out / "config.yaml")
    assert ran.train.epochs == imitation.QUICK.epochs and ran.autoencoder.epochs == imitation.QUICK.ae_epochs
    assert [s.name for s in ran.signals] == ["z", "f", "l_ref"]  # musclearm's config, its camera included


def test_every_claimed_ordering_is_recorded_with_both_numbers(quick):
    _, r, problems = quick
    assert set(r["orderings"]) == {
        "structure_is_ctm",
        "pb_encodes_duration",
        "pb_encodes_swivel",
        "closed_sooner_after_update",
        "success_not_lower",
        "update_moves_toward_fast",
        "same_direction_at_every_pose",
    }
    for o in r["orderings"].values():
        assert isinstance(o["holds"], bool) and o["test"] and o["ours"] is not None
    sooner = r["orderings"]["closed_sooner_after_update"]
    assert (sooner["ours"], sooner["baseline"]) == pytest.approx((r["steps_after_mean"], r["steps_before_mean"]))
    assert len(problems) == sum(not o["holds"] for o in r["orderings"].values())


def test_structure_selection_gives_the_papers_ctm(quick):
    """The one claimed ordering that held at every seed looked at (0, 5, 6, 7, 100): l_ref stays in the output.

    The others (PB organised by style, the box closed sooner at every pose, success not lower, the PB move toward the
    fast style and in the same direction at every pose) are recorded with both numbers but held at some seeds only
    (docs/results.md); at seed 0 (this run) duration and swivel held, the four about the update did not."""
    _, r, _ = quick
    assert r["orderings"]["structure_is_ctm"]["holds"] and r["structure"] == "CTM" and "l_ref" in r["outputs"]
    assert r["losses"]["l_ref"] < r["l_thre"] and r["persistence"]["l_ref"] < r["losses"]["l_ref"]


def test_tuning_and_evaluation_use_other_trials(quick):
    _, r, _ = quick
    tuned = r["tuning"]["style weight w1"]
    assert set(tuned["scores"]) == set(imitation.W1_GRID) and tuned["chosen"] in imitation.W1_GRID
    assert {Seeds.role(s) for s in tuned["seeds"]} == {"tuning"}
    evaluated = {t["seed"] for t in r["style_trials"]}
    assert {Seeds.role(s) for s in evaluated} == {"evaluation"} and not evaluated & set(tuned["seeds"])
    assert len(r["style_trials"]) == imitation.QUICK.poses * imitation.QUICK.trials
    assert len({tuple(t["box"]) for t in r["style_trials"]}) == imitation.QUICK.poses


def test_without_the_style_term_p_does_not_move_toward_the_fast_style(quick):
    """The mechanism: the same streams updated with w1 = 0 (the prediction loss alone) do not make the robot close
    the box sooner; with the tuned w1 < 0 it does (if online.objective were ignored, both would be the same)."""
    _, r, _ = quick
    assert r["style_w1"] < 0
    assert r["steps_after_mean"] < r["steps_after_plain_mean"]
    assert r["closed_after"] >= r["closed_after_plain"]
    # paired by trial (same seed, same box): the style term's PB closes sooner in more trials than it closes later
    sooner = sum(t["after"] < t["after_plain"] for t in r["style_trials"])
    later = sum(t["after"] > t["after_plain"] for t in r["style_trials"])
    assert sooner > later


def test_the_style_term_with_w1_zero_is_the_prediction_loss_alone(quick):
    """`update` with w1 = 0 moves p exactly as the updater without any online objective; with w1 < 0 elsewhere."""
    out, _, _ = quick
    model = load_model(out / "model.safetensors")
    rng = np.random.default_rng(0)
    x = model.normalizer.mean + model.normalizer.std * rng.normal(size=(40, model.layout.x_dim)) * 0.3
    p0 = model.class_pb(imitation.BEFORE)
    bare = dataclasses.replace(
        model,
        config=model.config.model_copy(update={"online": model.config.online.model_copy(update={"objective": []})}),
    )
    updater = OnlinePBUpdater(bare, p0=p0)
    for row in x:
        updater.push(row)
    np.testing.assert_allclose(imitation.update(model, x, p0, 0.0)[-1], np.asarray(updater.p), atol=1e-5)
    assert np.abs(imitation.update(model, x, p0, -0.3)[-1] - np.asarray(updater.p)).max() > 1e-3
