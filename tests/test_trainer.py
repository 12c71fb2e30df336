import numpy as np
import pytest

from dpmpb import pbspace, synthetic
from dpmpb.data import Dataset, load_dataset, write_episode
from dpmpb.online import fit_pb
from dpmpb.trainer import split_validation, train
from dpmpb.windows import window_index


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


def test_windows_that_would_predict_a_disturbed_row_are_left_out():
    flags = np.zeros(40, bool)
    flags[20] = True
    index = window_index(np.array([40, 30]), 16, 1, [flags, None], n_burn=5)
    # A window from s scores rows s + 6 .. s + 15 (after its 5 burn-in rows): row 20 for s = 5 .. 14.
    assert sorted(index[index[:, 0] == 0, 1]) == sorted(set(range(25)) - set(range(5, 15)))
    assert (index[:, 0] == 1).sum() == 15
    np.testing.assert_array_equal(window_index(np.array([40, 30]), 16), window_index(np.array([40, 30]), 16, 1, None))


def test_marking_disturbances_teaches_the_motion_after_them(tmp_path):
    """Kicks the model cannot see, marked or not. Unmarked, the trainer tries to predict them and blurs the rest;
    marked, windows that would predict a kick are left out: the model predicts better, after kicks and between them
    (if the marks were ignored, both models would be the same)."""
    cfg = synthetic.config(train={"epochs": 60, "structure": "STM", "seed": 0})
    rng = np.random.default_rng(3)
    for i in range(4):
        x, flags = synthetic.kicked_rollout(1.0, 240, rng)
        write_episode(tmp_path / "marked" / "m1" / f"ep{i}.parquet", x, cfg, extra={"disturbed": flags})
        write_episode(tmp_path / "unmarked" / "m1" / f"ep{i}.parquet", x, cfg)
    marked = load_dataset(tmp_path / "marked", cfg)
    assert all(e.disturbed is not None and e.disturbed.sum() == 12 for e in marked.episodes)
    models = {name: train(load_dataset(tmp_path / name, cfg), cfg) for name in ("marked", "unmarked")}
    n_burn, width = cfg.train.n_burn, cfg.train.n_burn + cfg.train.n_step + 1
    tests = [synthetic.kicked_rollout(1.0, 240, np.random.default_rng(100 + i)) for i in range(3)]
    err = {}
    for name, model in models.items():
        after, between = [], []  # burn-in ending on a kicked row / no kick in the window
        for x, flags in tests:
            for s in range(0, len(x) - width + 1, 3):
                w, f = x[s : s + width], flags[s : s + width]
                pred = model.simulate(w, model.class_pb("m1"), n_burn)
                e = float(np.mean((pred[n_burn:, :4] - w[n_burn + 1 :, :4]) ** 2))
                if f[n_burn] and not f[n_burn + 1 :].any():
                    after.append(e)
                elif not f.any():
                    between.append(e)
        err[name] = {"after": np.mean(after), "between": np.mean(between)}
    assert err["marked"]["between"] < 0.85 * err["unmarked"]["between"], err
    assert err["marked"]["after"] < 0.95 * err["unmarked"]["after"], err
