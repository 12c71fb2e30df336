"""Image signals end to end on the camera plant, whose answer is known: three drags, seen only through 64 x 64 frames.

The acceptance of issue 15 (items 1-4): the autoencoder reconstructs validation frames far better than their mean
frame; a DPMPB on its latent keeps the latent by structure selection and its p_k group by drag (leave-one-episode-out
accuracy 1.0); new episodes are recognised; the model file holds the autoencoder (identical encodings and
predictions after loading, a damaged `ae/` part refused); an autoencoder is reused; a goal picture is a target.
"""

import json

import numpy as np
import pytest
from PIL import Image

from dpmpb import synthetic
from dpmpb.config import config_from_dict
from dpmpb.control import Controller
from dpmpb.data import Dataset, load_dataset, load_episode
from dpmpb.errors import ConfigError, DataError, ModelFileError
from dpmpb.modelfile import load_model, save_model
from dpmpb.objectives import objective_from_terms
from dpmpb.online import fit_pb
from dpmpb.runtime import EpisodeLog, GymRobot, Runner
from dpmpb.trainer import train
from test_modelfile import rewrite


@pytest.fixture(scope="module")
def img_saved(img_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("imgmodel") / "m.safetensors"
    save_model(img_model, path)
    return path


def test_autoencoder_reconstructs_validation_frames_far_better_than_their_mean_frame(img_model):
    r = img_model.autoencoders["z"].report
    assert r["validation"] == "3 validation episodes" and r["val_frames"] == 3 * 150 and r["frames"] == 12 * 150
    assert r["val_mse"] < 0.2 * r["mean_frame_mse"], r
    assert img_model.autoencoders["z"].sample.shape == (8, 64, 64, 3)


def test_the_latent_codes_where_the_frames_show_the_mass(img_model):
    rng = np.random.default_rng(11)
    q, _, frames = zip(*(synthetic.image_rollout(d, 150, rng) for d in synthetic.DRAGS.values()), strict=True)
    q, z = np.concatenate(q), img_model.autoencoders["z"].encode(np.concatenate(frames))
    fit, test = np.arange(len(q)) % 2 == 0, np.arange(len(q)) % 2 == 1
    features = np.c_[z, z**2, np.ones(len(z))]  # the latent is a smooth, not a linear, function of q
    coef = np.linalg.lstsq(features[fit], q[fit], rcond=None)[0]
    r2 = 1 - ((q[test] - features[test] @ coef) ** 2).mean(0) / q[test].var(0)
    assert (r2 > 0.9).all(), r2


def test_a_dpmpb_on_the_latent_groups_its_pb_by_drag(img_model):
    assert "z" in img_model.outputs and img_model.losses["z"] < img_model.config.train.l_thre
    assert img_model.report["pb_consistency"]["loo_accuracy"] == 1.0
    assert img_model.report["val_loss"] < 0.5 * img_model.report["no_change_loss"]


def test_new_episodes_are_recognised_from_their_frames(img_model, tmp_path):
    root = synthetic.make_image_dataset(tmp_path / "new", episodes=1, steps=150, seed=23)
    for ep in load_dataset(root, img_model.config, encoders=img_model.autoencoders).episodes:
        p, _ = fit_pb(img_model, Dataset([ep]))
        assert img_model.recognize(p)[0] == ep.cls


def test_save_and_load_give_identical_encodings_and_predictions(img_model, img_saved, img_root):
    loaded = load_model(img_saved)
    path = img_root / "c1" / "ep00.npz"
    a = load_episode(path, img_model.config, encoders=img_model.autoencoders)
    b = load_episode(path, loaded.config, encoders=loaded.autoencoders)
    assert np.isfinite(a.x).all()
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(loaded.simulate(b.x), img_model.simulate(a.x))
    np.testing.assert_array_equal(loaded.one_step(b.x), img_model.one_step(a.x))
    z = a.x[:5, :4]
    mine, theirs = img_model.autoencoders["z"], loaded.autoencoders["z"]
    np.testing.assert_array_equal(theirs.decode(z), mine.decode(z))
    assert theirs.layout == mine.layout and theirs.report["val_mse"] == mine.report["val_mse"]


def test_an_episode_not_encoded_is_refused_not_turned_into_nan(img_model, img_root):
    ep = load_episode(img_root / "c1" / "ep00.npz", img_model.config)
    with pytest.raises(DataError, match=r"encoders=model\.autoencoders"):
        img_model.simulate(ep.x)


def _set(d, k, v):
    d[k] = v


def _meta_ae(edit):
    def change(m):
        entries = json.loads(m["autoencoders"])
        edit(entries)
        m["autoencoders"] = json.dumps(entries)

    return change


BAD_AE = {
    "a tensor missing": (
        {"tensors": lambda t: t.pop("ae/z/dec/3/w")},
        "the autoencoder of image signal 'z' is incomplete: missing tensor(s) ae/z/dec/3/w",
    ),
    "the whole part missing": (
        {"tensors": lambda t: [t.pop(k) for k in [k for k in t if k.startswith("ae/")]]},
        "missing tensor(s) ae/z/",
    ),
    "no autoencoder in the metadata": (
        {"meta": lambda m: _set(m, "autoencoders", "{}")},
        "image signal 'z' has no autoencoder in the file",
    ),
    "a tensor of another shape": (
        {"tensors": lambda t: _set(t, "ae/z/enc/0/w", np.zeros((3, 3, 3, 2), np.float32))},
        "tensor 'ae/z/enc/0/w' has shape (3, 3, 3, 2)",
    ),
    "a layout that does not fit the config": (
        {"meta": _meta_ae(lambda e: _set(e["z"]["layout"], "latent", 5))},
        "does not fit the embedded config",
    ),
    "corrupt metadata": ({"meta": lambda m: _set(m, "autoencoders", "{not json")}, "'autoencoders' is corrupt"),
    "an extra autoencoder": (
        {"meta": _meta_ae(lambda e: _set(e, "w", e["z"]))},
        "autoencoder(s) for w, not an image signal of the config",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_AE))
def test_a_damaged_autoencoder_part_is_refused_clearly(img_saved, tmp_path, case):
    edits, expected = BAD_AE[case]
    path = rewrite(img_saved, tmp_path / "bad.safetensors", **edits)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert str(path) in str(info.value) and expected in str(info.value), str(info.value)


def test_a_model_file_of_version_1_without_autoencoders_still_loads(syn_model, tmp_path):
    save_model(syn_model, tmp_path / "v2.safetensors")

    def version_1(m):
        m["format_version"] = "1"
        del m["autoencoders"]

    loaded = load_model(rewrite(tmp_path / "v2.safetensors", tmp_path / "v1.safetensors", meta=version_1))
    assert loaded.autoencoders == {}
    np.testing.assert_array_equal(loaded.pb, syn_model.pb)


def test_an_autoencoder_is_reused_for_another_model(img_model, img_saved, img_root, tmp_path):
    raw = img_model.config.model_dump(mode="json")
    raw["autoencoder"]["reuse"] = str(img_saved)
    raw["train"].update(epochs=2, structure="STM")
    cfg = config_from_dict(raw)
    other = train(load_dataset(img_root, cfg), cfg)
    ae, source = other.autoencoders["z"], img_model.autoencoders["z"]
    assert ae.report["reused_from"] == str(img_saved)
    frames = load_episode(img_root / "c2" / "ep01.npz", cfg).frames["z"].read()[:10]
    np.testing.assert_array_equal(ae.encode(frames), source.encode(frames))
    assert ae.report["val_mse"] == pytest.approx(source.report["val_mse"], rel=1e-5)  # same split, same frames
    raw["signals"][0].update(latent=6, dim=6)
    with pytest.raises(ConfigError, match="cannot encode 'z': it encodes 64 x 64 x 3 frames into 4 latents"):
        train(load_dataset(img_root, config_from_dict(raw)), config_from_dict(raw))


GOAL = np.array([0.4, -0.3])


def goal_png(tmp_path):
    path = tmp_path / "goal.png"
    Image.fromarray(synthetic.render_frame(GOAL)).save(path)
    return path


def terms(**ref):
    return [{"term": "target", "signal": "z", **ref}, {"term": "smooth", "signal": "tau", "weight": 0.05}]


def test_a_goal_picture_is_encoded_into_the_target(img_model, tmp_path):
    raw = img_model.config.model_dump(mode="json")
    raw["control"]["objective"] = terms(ref_image=str(goal_png(tmp_path)))
    cfg = config_from_dict(raw)
    m = img_model
    obj = objective_from_terms(cfg.control.objective, cfg, m.outputs, m.normalizer, 8, autoencoders=m.autoencoders)
    expected = m.autoencoders["z"].encode(synthetic.render_frame(GOAL)[None])[0]
    np.testing.assert_allclose(obj.defaults["z"], np.broadcast_to(expected, (8, 4)), rtol=1e-6)
    raw["control"]["objective"] = terms(ref_image=str(tmp_path / "none.png"))
    cfg = config_from_dict(raw)
    with pytest.raises(ConfigError, match=r"objective\[0\] \(target z\).ref_image: ref_image .*none.png' not found"):
        objective_from_terms(cfg.control.objective, cfg, m.outputs, m.normalizer, 8, autoencoders=m.autoencoders)


def control_run(model, tmp_path, controller=None, steps=40):
    robot = GymRobot(synthetic.make_camera("c1"), model.config)
    robot.reset(seed=4, options={"q": [-0.3, 0.3]})
    zero = (lambda s, k: np.zeros(2)) if controller is None else None
    log = EpisodeLog(tmp_path / "run.npz", model.config)
    runner = Runner(robot, model.config, model=model, controller=controller, policy=zero, log=log)
    report = runner.run(steps)
    return report, robot.last_info["q"], runner


def test_control_through_the_camera_drives_the_mass_to_the_goal_picture(img_model, tmp_path):
    raw = img_model.config.model_dump(mode="json")
    raw["control"].update(objective=terms(ref_image=str(goal_png(tmp_path))), gamma_max=0.5)
    model = img_model
    model_cfg = config_from_dict(raw)
    controller = Controller(model, model_cfg.control)
    report, q, runner = control_run(model, tmp_path, controller)
    assert not report.errors and report.steps == 40
    _, q_zero, _ = control_run(model, tmp_path / "zero")
    assert np.linalg.norm(q - GOAL) < 0.5 * np.linalg.norm(q_zero - GOAL), (q, q_zero)
    logged = load_episode(tmp_path / "run.npz", model.config, encoders=model.autoencoders)
    np.testing.assert_allclose(logged.x, np.stack(runner.log.rows), atol=1e-5)  # the frames were what it encoded


MEMORY_CHILD = """
import resource, sys
from dpmpb import synthetic
from dpmpb.data import load_dataset
from dpmpb.trainer import train

cfg = synthetic.image_config(
    latent=2,
    model={"units": [8] * 8},
    train={"epochs": 1, "structure": "STM", "n_step": 3, "n_burn": 2, "batch": 256},
    autoencoder={"epochs": 1, "widths": [4, 8], "batch": 64},
    online={"n_thre": 10, "n_max": 20},
)
train(load_dataset(sys.argv[1], cfg), cfg)  # the same shapes, compiled: what is left to grow is the data
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
model = train(load_dataset(sys.argv[2], cfg), cfg)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(before * 1024, after * 1024, model.autoencoders["z"].report["frames"])
"""


@pytest.mark.slow
def test_twenty_thousand_frames_train_holding_at_most_one_copy_of_them(tmp_path):
    """20,000 frames of 64 x 64 (246 MB) train with a tiny autoencoder; the peak memory grows by one copy of them."""
    import shutil
    import subprocess
    import sys

    from dpmpb.data import write_episode

    cfg, rng = synthetic.image_config(latent=2), np.random.default_rng(0)
    for root, n in (("warm", 3), ("big", 10)):  # 2 x n episodes of 1000 frames
        for cls, drag in (("c0.5", 0.5), ("c2", 2.0)):
            for i in range(n):
                _, tau, frames = synthetic.image_rollout(drag, 1000, rng)
                x = np.c_[np.full((1000, 2), np.nan), tau]
                write_episode(tmp_path / root / cls / f"ep{i:02d}.npz", x, cfg, frames={"z": frames})
    proc = subprocess.run(
        [sys.executable, "-c", MEMORY_CHILD, str(tmp_path / "warm"), str(tmp_path / "big")],
        capture_output=True, text=True, timeout=900, check=True,
    )  # fmt: skip
    shutil.rmtree(tmp_path)
    before, after, trained_on = map(int, proc.stdout.split())
    assert trained_on == 16_000  # 2 of 10 episodes per class held out for validation
    one_copy = trained_on * 64 * 64 * 3  # 197 MB: the training frames, held once as uint8 while the autoencoder trains
    # Measured +223 to +250 MB: that copy, chunks, minibatches in flight, the validation sample, and the allocator.
    # A second copy of the frames adds 197 MB more, a float copy 786 MB.
    assert after - before < one_copy + 100e6, f"+{(after - before) / 1e6:.0f} MB"
