import contextlib

import numpy as np
import pytest

from dpmpb import pbspace, synthetic
from dpmpb.config import config_from_dict
from dpmpb.data import Dataset, load_dataset, write_episode
from dpmpb.errors import ConfigError, DpmpbError
from dpmpb.losses import persistence_mse
from dpmpb.online import fit_pb
from dpmpb.progress import Reporter
from dpmpb.trainer import inferable, split_validation, structure_selection, train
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
    # i.i.d. draws: persistence errs by twice the variance, 2 in normalised units; the states follow their dynamics.
    persistence = syn_model.report["persistence"]
    assert set(persistence) == {"q", "dq", "tau"}
    assert persistence["tau"] == pytest.approx(2.0, abs=0.15)
    assert syn_model.losses["tau"] > 0.5 * persistence["tau"]
    assert max(syn_model.losses["q"] / persistence["q"], syn_model.losses["dq"] / persistence["dq"]) < 0.3
    assert syn_model.report["inferable"] == {"rule": "persistence", "l_thre": 0.3, "persistence_ratio": 0.5}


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


def test_persistence_is_what_holding_the_latest_input_scores():
    # One window, n_burn 2: rows 0..5 of (s, u) = (t, 10 t); the scored rows predict rows 3..5 from rows 2..4.
    t = np.arange(6.0)
    window = np.stack([t, 10 * t], axis=1)[None]
    # A control keeps its latest value, u[t + 1] = u[t]: an error of 10 on every row. A state is held at the last
    # observed row (2) during the expansion: errors 1, 2, 3.
    np.testing.assert_allclose(persistence_mse(window, 1, n_burn=2), [(1 + 4 + 9) / 3, 100.0])
    # With the burn-in scored too, each burn-in row's state is observed: errors 1, 1, then 1, 2, 3.
    np.testing.assert_allclose(persistence_mse(window, 1, n_burn=2, burn_loss=True), [(1 + 1 + 1 + 4 + 9) / 5, 100.0])


@pytest.mark.parametrize(
    ("name", "loss", "persistence", "rule", "kept"),
    [
        ("tau", 0.07, 0.07, "persistence", False),  # a random walk: below l_thre, no better than persistence
        ("tau", 0.07, 0.07, "threshold", True),  # the paper's rule keeps it
        ("tau", 0.04, 0.1, "persistence", True),  # clearly better than persistence
        ("tau", 0.06, 0.1, "persistence", False),  # better, but not by half
        ("tau", 0.35, 2.0, "persistence", False),  # far better than persistence, but not below l_thre
        ("q", 0.07, 0.07, "persistence", True),  # a state: l_thre alone
        ("q", 0.35, 2.0, "persistence", False),
    ],
)
def test_the_inferable_rule(name, loss, persistence, rule, kept):
    cfg = synthetic.config(train={"inferable": rule, "persistence_ratio": 0.5, "l_thre": 0.3})
    assert inferable(name, {name: loss}, {name: persistence}, cfg) is kept


SELECTION = {"epochs": 30, "n_step": 5, "batch": 32}
"""Structure selection on 4 x 8 episodes of 150 steps: enough for the network to learn a feedback law."""


def split_controls_config(**train):
    """The synthetic robot with one control signal per force dimension (each can be driven by its own policy)."""
    raw = {k: v for k, v in synthetic.CONFIG.items() if k in ("model", "train")}
    raw["signals"] = [
        *synthetic.CONFIG["signals"][:2],
        {"name": "u_smooth", "kind": "control", "dim": 1, "min": -1.0, "max": 1.0, "columns": ["tau_0"]},
        {"name": "u_sat", "kind": "control", "dim": 1, "min": -1.0, "max": 1.0, "columns": ["tau_1"]},
    ]
    raw["train"] = {**raw["train"], **train}
    return config_from_dict(raw, "test")


def test_a_random_walk_of_commands_gives_an_stm_though_the_threshold_alone_says_ctm(tmp_path):
    """Exploration by a bounded random walk: the next command is the current one plus a little, so L_n is low, yet
    the network predicts it no better than persistence: no policy to learn, an STM. The paper's plain threshold
    would keep it (a CTM that can only replay the exploration)."""
    root = synthetic.make_dataset(tmp_path, episodes=8, steps=150, policy="walk", seed=3)
    cfg = synthetic.config(train=SELECTION)
    sel = structure_selection(load_dataset(root, cfg), cfg)
    print("walk:", sel)
    assert sel.structure == "STM" and sel.kept == ["q", "dq"]
    # The network learned the plant (its states better than persistence; measured 0.56 and 0.33 of it) but not the
    # command beyond persistence: no network can, the best prediction of a reflected walk errs by 0.97 of it.
    assert max(sel.losses[n] / sel.persistence[n] for n in ("q", "dq")) < 0.75, sel
    assert sel.losses["tau"] > 0.8 * sel.persistence["tau"], sel  # measured 1.6
    # The walk's steps are uniform in +-0.2 on a range of [-1, 1]: persistence is their variance, about 0.04 of u's.
    assert 0.02 < sel.persistence["tau"] < 0.07
    assert sel.losses["tau"] < cfg.train.l_thre  # so the paper's plain rule reads it as inferable: a CTM
    plain = synthetic.config(train={**SELECTION, "inferable": "threshold"})
    assert inferable("tau", sel.losses, sel.persistence, plain)


def test_feedback_policies_smooth_or_saturated_give_a_ctm(tmp_path):
    """u = pi(s) from a smooth law (force 0) and a saturated one (force 1, clipped a third of the time or more): the
    network predicts both far better than persistence, so both are kept and the model is a CTM."""
    root = synthetic.make_dataset(tmp_path, episodes=8, steps=150, policy=("feedback", "saturated"), seed=0)
    cfg = split_controls_config(**SELECTION)
    sel = structure_selection(load_dataset(root, cfg), cfg)
    print("feedback:", sel)
    assert sel.structure == "CTM" and sel.kept == ["q", "dq", "u_smooth", "u_sat"]
    for name in ("u_smooth", "u_sat"):
        assert sel.losses[name] < 0.4 * sel.persistence[name], (name, sel)  # measured 0.23-0.33 (seeds 0-2)


class Recorder(Reporter):
    """A quiet reporter that records warnings and the start of every training run, in order."""

    def __init__(self):
        super().__init__(None)
        self.events = []

    def warn(self, text):
        super().warn(text)
        self.events.append(("warn", text))

    @contextlib.contextmanager
    def epochs(self, label, total):
        self.events.append(("train", label))
        with super().epochs(label, total) as advance:
            yield advance


def noisy_sensor_data(root):
    """The synthetic robot with a third state signal `noise` that is i.i.d. noise: structure selection drops it."""
    raw = {**synthetic.CONFIG, "signals": [*synthetic.CONFIG["signals"], {"name": "noise", "kind": "state", "dim": 1}]}
    raw["train"] = {**raw["train"], "epochs": 8, "l_thre": 0.9}
    raw["control"] = {"objective": [{"term": "target", "signal": "noise", "ref": 0.0}]}
    raw["online"] = {"fit_epochs": 20}  # the anomaly calibration's PB fits, after training: not what is tested
    cfg = config_from_dict(raw, "test")
    rng = np.random.default_rng(0)
    for i in range(3):
        x = synthetic.rollout(1.0, 60, rng)
        write_episode(root / "m1" / f"ep{i}.csv", np.insert(x, 4, rng.normal(size=60), axis=1), cfg)
    return cfg, load_dataset(root, cfg)


def test_a_target_that_structure_selection_drops_is_reported_before_the_final_training(tmp_path):
    cfg, dataset = noisy_sensor_data(tmp_path)
    rep = Recorder()
    model = train(dataset, cfg, rep)
    assert "noise" not in model.outputs and model.losses["noise"] > cfg.train.l_thre
    (i, text), *_ = [(i, t) for i, (kind, t) in enumerate(rep.events) if kind == "warn" and "objective" in t]
    assert "control.objective[0] (target noise)" in text and f"L_n {model.losses['noise']:.3f} >= l_thre 0.9" in text
    assert "train.l_thre" in text and "list 'noise' in train.keep" in text  # what to do
    final = ("train", f"training ({model.structure})")
    assert [e for e in rep.events if e[0] == "train"] == [("train", "structure selection"), final]
    assert rep.events.index(final) > i  # said before the minutes of the final training


def test_require_targets_stops_before_the_final_training(tmp_path):
    cfg, dataset = noisy_sensor_data(tmp_path)
    cfg.train.require_targets = True
    rep = Recorder()
    with pytest.raises(DpmpbError, match=r"require_targets.*\n.*control.objective\[0\] \(target noise\).*l_thre"):
        train(dataset, cfg, rep)
    assert [e for e in rep.events if e[0] == "train"] == [("train", "structure selection")]


def test_train_keep_keeps_a_target_that_selection_would_drop(tmp_path):
    cfg, dataset = noisy_sensor_data(tmp_path)
    cfg.train.keep = ["noise"]
    cfg.train.require_targets = True  # would stop if the target were left out
    model = train(dataset, cfg, Recorder())
    assert "noise" in model.outputs and model.losses["noise"] > cfg.train.l_thre  # kept, and its L_n still reported


def test_train_keep_names_state_signals():
    with pytest.raises(ConfigError, match=r"train.keep: unknown signal 'zmp'"):
        synthetic.config(train={"keep": ["zmp"]})
    with pytest.raises(ConfigError, match=r"train.keep: 'tau' is a control signal"):
        synthetic.config(train={"keep": ["tau"]})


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
    other = train(syn_dataset, synthetic.config(train={"epochs": 2, "structure": "STM", "seed": 1}))
    assert not np.allclose(a.pb, other.pb)  # the seed is what draws the initialisation (experiments vary it)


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


@pytest.mark.parametrize("latent", [2, 8])
def test_episodes_read_with_another_config_are_refused_by_name(tmp_path, latent):
    """Episodes read for an image latent of 4 and trained with another latent: one error naming the episode and
    what to do, before anything trains (it was a shape error from deep inside the trainer)."""
    root = synthetic.make_image_dataset(tmp_path / "data", episodes=2, steps=40, seed=1)
    dataset = load_dataset(root, synthetic.image_config(latent=4))  # z 4 + tau 2 columns
    other = synthetic.image_config(latent=latent)
    expected = (
        rf"ep00\.npz: the episode has 6 columns, but the config's signals need {latent + 2} \(z {latent}, tau 2\)"
    )
    with pytest.raises(DpmpbError, match=expected + ".*load_dataset"):
        train(dataset, other)
    with pytest.raises(DpmpbError, match="read with another config"):
        structure_selection(dataset, other)


@pytest.fixture(scope="module")
def small_root(tmp_path_factory):
    return synthetic.make_dataset(tmp_path_factory.mktemp("small"), episodes=4, steps=120, seed=3)


def test_restore_best_keeps_the_epoch_with_the_lowest_validation_loss(small_root):
    import jax.numpy as jnp

    from dpmpb.trainer import _Hyper, _prepare, _val_loss

    cfg = synthetic.config(train={"epochs": 40, "structure": "STM", "restore_best": True, "lr": 0.003})
    model = train(load_dataset(small_root, cfg), cfg)
    val = [r["val_loss"] for r in model.report["history"]]
    best = int(np.argmin(val)) + 1
    assert best < len(val)  # seeded: the validation loss is lowest at epoch 39 of 40, not at the last
    assert model.report["epoch"] == best and model.report["val_loss"] == min(val)
    # The weights and PB returned are that epoch's: their validation loss, measured again, is the minimum.
    data = _prepare(load_dataset(small_root, cfg), cfg, Reporter.quiet())
    state = {"params": model.params, "pb": jnp.asarray(model.pb)}
    again = float(_val_loss(_Hyper.of(cfg, model.layout), state, *(jnp.asarray(a) for a in data.val))[0])
    assert again == pytest.approx(min(val), rel=1e-5) and again != pytest.approx(val[-1], rel=1e-5)


def test_restore_best_without_validation_episodes_is_refused_by_name(small_root):
    cfg = synthetic.config(train={"epochs": 2, "structure": "STM", "restore_best": True, "val_fraction": 0.0})
    with pytest.raises(DpmpbError, match=r"train.restore_best needs validation episodes.*val_fraction"):
        train(load_dataset(small_root, cfg), cfg)
