import numpy as np
import pytest

from dpmpb import pbspace, synthetic
from dpmpb.data import Dataset, load_dataset
from dpmpb.online import fit_pb
from dpmpb.trainer import split_validation, train


def test_training_beats_no_change_on_held_out_episodes(syn_model):
    r = syn_model.report
    assert len(r["validation_episodes"]) == 4  # round(0.2 * 6) = 1 of each class
    assert r["val_loss"] < 0.2 * r["no_change_loss"], r
    assert r["final_loss"] < r["history"][0]["loss"] / 5


def test_random_inputs_give_an_stm_with_per_signal_losses(syn_model):
    assert syn_model.structure == "STM"
    assert syn_model.outputs == ["q", "dq"]
    assert set(syn_model.losses) == {"q", "dq", "tau"}
    assert syn_model.losses["tau"] > 0.3 > max(syn_model.losses["q"], syn_model.losses["dq"])


def test_pb_clusters_by_mass(syn_model):
    cons = pbspace.consistency(syn_model.pb, syn_model.episode_classes)
    assert cons.loo_accuracy == 1.0
    assert cons.silhouette > 0.5
    # The masses are ordered in PB space: the centroids lie along a path m0.5 -> m1 -> m2 -> m4.
    cents = [syn_model.class_pb(c) for c in ("m0.5", "m1", "m2", "m4")]
    d = lambda a, b: np.linalg.norm(cents[a] - cents[b])
    assert d(0, 3) > max(d(0, 1), d(2, 3))


def test_unseen_intermediate_mass_lands_between_its_neighbours(syn_model, tmp_path):
    root = synthetic.make_dataset(tmp_path, masses=synthetic.UNSEEN, episodes=2, seed=11)
    unseen = load_dataset(root, syn_model.config)
    a, b = syn_model.class_pb("m1"), syn_model.class_pb("m2")
    for episode in unseen.episodes:
        p, losses = fit_pb(syn_model, Dataset([episode]))
        assert losses[-1] < losses[0]
        t = pbspace.between(p, a, b)
        assert 0.1 < t < 0.9, (episode.name, t)


def test_feedback_policy_gives_a_ctm(tmp_path):
    root = synthetic.make_dataset(tmp_path, episodes=3, steps=150, policy="feedback", seed=3)
    cfg = synthetic.config(train={"epochs": 25, "select_epochs": 25})
    model = train(load_dataset(root, cfg), cfg)
    assert model.structure == "CTM"
    assert model.losses["tau"] < cfg.train.l_thre
    assert "tau" in model.outputs


def test_validation_split_is_stratified_and_keeps_every_class(syn_dataset):
    tr, va = split_validation(syn_dataset, 0.5, seed=1)
    classes = [e.cls for e in syn_dataset.episodes]
    assert sorted(tr + va) == list(range(len(classes)))
    assert {classes[i] for i in tr} == set(classes)
    for cls in set(classes):
        assert sum(classes[i] == cls for i in va) == round(0.5 * classes.count(cls))
    assert split_validation(syn_dataset, 0.5, seed=1) == (tr, va)


def test_training_is_seeded(syn_dataset):
    cfg = synthetic.config(train={"epochs": 2, "structure": "STM"})
    a, b = train(syn_dataset, cfg), train(syn_dataset, cfg)
    np.testing.assert_array_equal(a.pb, b.pb)
    assert a.report["final_loss"] == b.report["final_loss"]


@pytest.mark.parametrize("option", [{"pb_l2": 0.1}, {"weight_decay": 0.01}, {"dropout": 0.2}, {"pb_lr": 0.003}])
def test_remedy_options_change_training(syn_dataset, option):
    base = train(syn_dataset, synthetic.config(train={"epochs": 3, "structure": "STM"}))
    other = train(syn_dataset, synthetic.config(train={"epochs": 3, "structure": "STM", **option}))
    assert not np.allclose(base.pb, other.pb)
    if "pb_l2" in option:
        assert np.linalg.norm(other.pb) < np.linalg.norm(base.pb)
