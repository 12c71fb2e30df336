"""The command line with a config whose only state signal is an image: the robot is seen only through its camera.

Real subprocesses on small frames (16 x 16: this is about the plumbing; tests/test_images.py is about learning).
"""

import shutil

import numpy as np
import pytest
from PIL import Image

from dpmpb import synthetic
from dpmpb.config import save_config
from dpmpb.data import load_episode, write_table
from dpmpb.modelfile import load_model
from test_cli import last_json, run

STEPS = 60


@pytest.fixture(scope="module")
def imgdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_img")
    synthetic.make_image_dataset(d / "data", episodes=3, steps=STEPS, size=16, latent=3, seed=4)
    cfg = synthetic.image_config(
        size=16,
        latent=3,
        train={"epochs": 6, "n_step": 5, "n_burn": 3, "structure": "STM"},
        autoencoder={"epochs": 20, "widths": [8, 16]},
        online={"n_thre": 12, "n_max": 40},
        control={"objective": [{"term": "target", "signal": "z", "ref_image": "goal.png"}], "gamma_max": 0.5},
    )
    save_config(cfg, d / "config.yaml")
    Image.fromarray(synthetic.render_frame([0.4, -0.3], 64)).save(d / "goal.png")  # resized to 16 x 16
    return d


@pytest.fixture(scope="module")
def trained(imgdir):
    return last_json(run("train", "config.yaml", "data", "-o", "model.safetensors", "--json", cwd=imgdir))


def test_train_trains_the_autoencoder_first_and_writes_ae_png(trained, imgdir):
    ae = trained["autoencoders"]["z"]
    assert ae["layout"] == {"size": [16, 16], "channels": 3, "latent": 3, "widths": [8, 16]}
    assert ae["frames"] == 6 * STEPS and ae["val_frames"] == 3 * STEPS and ae["epochs"] == 20
    assert ae["val_mse"] < ae["mean_frame_mse"]
    assert trained["kept"] == ["z"] and set(trained["losses"]) == {"z"}
    with Image.open(imgdir / "model.ae.png") as png:  # the default beside the model: frames over reconstructions
        assert png.format == "PNG" and png.height > 150
    info = last_json(run("inspect", "model.safetensors", "--json", cwd=imgdir))
    assert info["signals"][0]["kind"] == "image" and info["autoencoders"]["z"]["val_mse"] == ae["val_mse"]


def test_recognize_adapt_detect_and_fit_pb_see_the_frames(trained, imgdir):
    model = load_model(imgdir / "model.safetensors")
    episode = "data/c2/ep01.npz"
    rec = last_json(run("recognize", "model.safetensors", episode, "--json", cwd=imgdir))
    assert rec["steps"] == STEPS and model.recognize(np.asarray(rec["pb"]))[0] == rec["class"]
    shutil.copy(imgdir / "model.safetensors", imgdir / "adapted.safetensors")
    out = last_json(run("adapt", "adapted.safetensors", episode, "-o", "traj.csv", "--save", "--json", cwd=imgdir))
    assert out["pb"] == pytest.approx(rec["pb"], abs=1e-5)  # the same stream, the same updates
    assert load_model(imgdir / "adapted.safetensors").p == pytest.approx(out["pb"], abs=1e-5)
    det = last_json(run("detect", "model.safetensors", episode, "--json", cwd=imgdir))
    n_burn = model.config.train.n_burn
    assert list(det["per_signal"]) == ["z"] and len(det["distances"]) == STEPS - n_burn - 1
    fit = last_json(run("fit-pb", "model.safetensors", "data/c2", "--epochs", "30", "--json", cwd=imgdir))
    assert model.recognize(np.asarray(fit["pb"]))[0] == fit["nearest"]


def test_simulate_writes_the_predicted_frames_beside_the_real_ones(trained, imgdir):
    out = last_json(run("simulate", "model.safetensors", "data/c1/ep00.npz", "-o", "sim.csv", "--json", cwd=imgdir))
    assert out["frames_png"] == "sim.frames.png" and set(out["rms_error"]) == {"z"}
    header = (imgdir / "sim.csv").read_text().splitlines()[0]
    assert '"z_0"' in header and '"pred_z_2"' in header
    with Image.open(imgdir / "sim.frames.png") as png:
        assert png.format == "PNG" and png.width > 3 * png.height / 2  # a strip: steps across, 3 rows down
    model = load_model(imgdir / "model.safetensors")
    ep = load_episode(imgdir / "data/c1/ep00.npz", model.config, encoders=model.autoencoders)
    csv = np.genfromtxt(imgdir / "sim.csv", delimiter=",", names=True)
    np.testing.assert_allclose(csv["z_0"], ep.x[:, 0], rtol=1e-5, atol=1e-6)  # the data columns are the latents


@pytest.mark.parametrize("fmt", ["npz", "parquet"])
def test_collect_writes_frames_and_train_reads_them_back(trained, imgdir, fmt):
    out = f"coll_{fmt}"
    for cond in ("c0.5", "c2"):
        args = ["collect", "--env", "dpmpb.synthetic:make_camera", "--config", "config.yaml", "--condition", cond]
        run(*args, "--episodes", "3", "--steps", "30", "-o", out, "--format", fmt, cwd=imgdir)
    ep = imgdir / out / "c2" / f"ep001.{fmt}"
    if fmt == "npz":
        with np.load(ep) as z:
            assert z["z"].shape == (30, 16, 16, 3)  # 64 x 64 camera frames resized to the signal's size
    else:
        assert len(list((imgdir / out / "c2" / "ep001.z").glob("*.png"))) == 30
    again = last_json(
        run("train", "config.yaml", out, "-o", f"{out}.safetensors", "--autoencoder", "model.safetensors", "--json",
            "--epochs", "2", cwd=imgdir)
    )  # fmt: skip
    ae = again["autoencoders"]["z"]
    assert again["classes"] == ["c0.5", "c2"] and ae["reused_from"] == "model.safetensors"
    assert ae["val_frames"] == 2 * 30 and ae["validation"] == "2 validation episodes"  # measured on these frames
    reused, source = load_model(imgdir / f"{out}.safetensors"), load_model(imgdir / "model.safetensors")
    frame = synthetic.render_frame([0.1, 0.2], 16)[None]
    assert np.array_equal(reused.autoencoders["z"].encode(frame), source.autoencoders["z"].encode(frame))


def test_control_through_the_camera_toward_a_goal_picture(trained, imgdir):
    out = last_json(
        run("control", "model.safetensors", "--env", "dpmpb.synthetic:make_camera", "--condition", "c1",
            "--steps", "30", "--log", "ctl.npz", "--json", cwd=imgdir)
    )  # fmt: skip
    assert out["steps"] == 30 and out["errors"] == 0 and out["stale"] == 0
    with np.load(imgdir / "ctl.npz") as z:
        assert z["z"].shape == (30, 16, 16, 3) and len(z["tau_0"]) == 30


def test_bad_image_input_gives_one_clear_line(trained, imgdir):
    tau = np.random.default_rng(0).uniform(-1, 1, STEPS)
    write_table(imgdir / "bad" / "c1" / "ep000.parquet", {"tau_0": tau, "tau_1": tau})  # its frames are missing
    cases = [
        (["train", "config.yaml", "bad", "-o", "x.safetensors"], "no frames of image signal 'z'"),
        (["simulate", "model.safetensors", "bad/c1/ep000.parquet"], "ep000.z/ with PNG files"),
        (["train", "config.yaml", "data", "-o", "x.safetensors", "--autoencoder", "config.yaml"], "config.yaml: not"),
        (["control", "model.safetensors", "--env", "dpmpb.synthetic:make_camera", "--ref", "z=none.png"], "none.png"),
    ]
    for args, expected in cases:
        proc = run(*args, cwd=imgdir, check=False)
        assert proc.returncode == 2 and expected in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
