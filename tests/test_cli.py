"""The command line, run for real in subprocesses on a small generated dataset."""

import json
import subprocess
import sys

import pytest

from dpmpb import synthetic
from dpmpb.config import save_config


def run(*args, cwd, check=True):
    proc = subprocess.run(
        [sys.executable, "-m", "dpmpb", *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=600
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"dpmpb {' '.join(map(str, args))} failed ({proc.returncode}):\n{proc.stderr}")
    return proc


def last_json(proc):
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    synthetic.make_dataset(d / "data", episodes=3, steps=120, seed=2)
    save_config(synthetic.config(train={"epochs": 6}), d / "config.yaml")
    return d


@pytest.fixture(scope="module")
def trained(workdir):
    proc = run("train", "config.yaml", "data", "-o", "model.safetensors", "--json", "--plot", "pb.png", cwd=workdir)
    return last_json(proc)


def test_train_json(trained, workdir):
    assert trained["structure"] in ("STM", "CTM")
    assert set(trained["losses"]) == {"q", "dq", "tau"}
    assert trained["kept"][:2] == ["q", "dq"]
    assert trained["classes"] == ["m0.5", "m1", "m2", "m4"]
    assert set(trained["pb_consistency"]) == {"loo_accuracy", "silhouette"}
    assert isinstance(trained["final_loss"], float)
    assert (workdir / "model.safetensors").stat().st_size > 1000
    assert (workdir / "pb.png").read_bytes()[:4] == b"\x89PNG"


def test_inspect_json(trained, workdir):
    info = last_json(run("inspect", "model.safetensors", "--json", cwd=workdir))
    assert info["structure"] == trained["structure"]
    assert [s["name"] for s in info["signals"]] == ["q", "dq", "tau"]
    assert info["classes"] == trained["classes"]
    assert len(info["pb"]) == len(info["episodes"]) == len(info["episode_classes"])
    assert all(len(row) == 2 for row in info["pb"])
    assert info["episodes"][0].split("/")[0] == info["episode_classes"][0]
    assert info["losses"] == pytest.approx(trained["losses"])
    human = run("inspect", "model.safetensors", cwd=workdir).stdout
    assert "parametric bias" in human and "m0.5" in human


def test_simulate_writes_csv_and_png(trained, workdir):
    out = last_json(run("simulate", "model.safetensors", "data/m1/ep00.csv", "-o", "sim.csv", "--json", cwd=workdir))
    header = (workdir / "sim.csv").read_text().splitlines()[0]
    assert "pred_q_0" in header and "q_0" in header and "rollout" in header
    assert len((workdir / "sim.csv").read_text().splitlines()) == 121
    assert (workdir / "sim.png").exists() and out["steps"] == 120
    assert set(out["rms_error"]) == {"q", "dq"}


def test_plot_pb(trained, workdir):
    run("plot-pb", "model.safetensors", "-o", "map.png", cwd=workdir)
    assert (workdir / "map.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize(
    "args, expected",
    [
        (["train", "missing.yaml", "data", "-o", "x.safetensors"], "missing.yaml: config file not found"),
        (["train", "config.yaml", "nodata", "-o", "x.safetensors"], "nodata: dataset folder not found"),
        (["inspect", "config.yaml"], "config.yaml: not a readable dpmpb model file"),
        (["simulate", "model.safetensors", "data/m1/none.csv"], "none.csv: episode file not found"),
        (["simulate", "model.safetensors", "data/m1/ep00.csv", "--pb", "m9"], "unknown class 'm9'"),
        (["train", "config.yaml", "data", "-o", "x.safetensors", "--epochs", "0"], "--epochs"),
    ],
)
def test_bad_input_gives_one_clear_line(trained, workdir, args, expected):
    proc = run(*args, cwd=workdir, check=False)
    assert proc.returncode == 2
    assert expected in proc.stderr
    assert "Traceback" not in proc.stderr
