"""The command line, run for real in subprocesses: `train` on a small generated dataset, the commands that read a
model on that one and on the session's well-trained synthetic model (conftest), whose answers are known."""

import json
import shutil
import subprocess
import sys

import pytest

from dpmpb import synthetic
from dpmpb.config import save_config
from dpmpb.modelfile import save_model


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


@pytest.fixture(scope="module")
def good(syn_model, workdir):
    """The session's synthetic model (four masses, enough data for PB to code the mass) as a file, and one new
    episode of every mass to read with it."""
    save_model(syn_model, workdir / "good.safetensors")
    synthetic.make_dataset(workdir / "held", episodes=1, steps=200, seed=77)
    return "good.safetensors"


def test_train_json(trained, workdir):
    # Random inputs: the command is unpredictable, so an STM; the network beats predicting "no change".
    assert trained["structure"] == "STM" and trained["kept"] == ["q", "dq"]
    assert set(trained["losses"]) == set(trained["persistence"]) == {"q", "dq", "tau"}
    assert trained["losses"]["tau"] > 0.3 > max(trained["losses"]["q"], trained["losses"]["dq"])
    assert 1.5 < trained["persistence"]["tau"] < 2.6  # i.i.d. draws: twice the variance
    assert trained["inferable"] == {"rule": "persistence", "l_thre": 0.3, "persistence_ratio": 0.5}
    assert trained["classes"] == ["m0.5", "m1", "m2", "m4"]
    assert set(trained["pb_consistency"]) == {"loo_accuracy", "silhouette"}
    assert trained["val_loss"] < 0.8 * trained["no_change_loss"]
    # The last epoch's weights (train.restore_best off); its validation loss is the one reported.
    assert [r["epoch"] for r in trained["history"]] == list(range(1, 7)) and trained["epoch"] == 6
    assert trained["history"][-1]["val_loss"] == trained["val_loss"]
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
    assert info["persistence"] == pytest.approx(trained["persistence"])
    human = run("inspect", "model.safetensors", cwd=workdir).stdout
    assert "parametric bias" in human and "m0.5" in human
    assert "persistence" in human and f"{trained['persistence']['tau']:.3f}" in human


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


def test_adapt_writes_a_trajectory_and_saves_the_pb(trained, workdir):
    import shutil

    shutil.copy(workdir / "model.safetensors", workdir / "adapted.safetensors")
    out = last_json(
        run("adapt", "adapted.safetensors", "data/m4/ep01.csv", "-o", "traj.csv", "--save", "--json", cwd=workdir)
    )
    assert out["steps"] == 120 and len(out["trajectory_classes"]) == 120 and len(out["pb"]) == 2
    lines = (workdir / "traj.csv").read_text().splitlines()
    assert lines[0].split(",")[:3] == ['"step"', '"pb_0"', '"pb_1"'] and len(lines) == 121
    saved = last_json(run("inspect", "adapted.safetensors", "--json", cwd=workdir))
    assert saved["current_pb"] == pytest.approx(out["pb"], abs=1e-5)
    run("plot-pb", "adapted.safetensors", "--traj", "traj.csv", "-o", "traj.png", cwd=workdir)
    assert (workdir / "traj.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.parametrize("mass", list(synthetic.MASSES))
def test_recognize_json_names_the_mass_of_a_new_episode(good, workdir, mass):
    out = last_json(run("recognize", good, f"held/{mass}/ep00.csv", "--json", cwd=workdir))
    assert set(out) == {"class", "distance", "pb", "steps", "trajectory_classes"}
    assert out["class"] == mass and out["trajectory_classes"][-1] == mass and out["steps"] == 200


def test_fit_pb_adds_a_class_between_its_neighbours(good, workdir):
    import shutil

    shutil.copy(workdir / good, workdir / "plus.safetensors")
    synthetic.make_dataset(workdir / "new", masses=synthetic.UNSEEN, episodes=2, steps=120, seed=9)
    out = last_json(
        run("fit-pb", "plus.safetensors", "new/m1.4", "--add-class", "m1.4", "--json", "--epochs", "50", cwd=workdir)
    )
    assert len(out["pb"]) == 2 and out["nearest"] in ("m1", "m2")  # mass 1.4 lies between masses 1 and 2
    info = last_json(run("inspect", "plus.safetensors", "--json", cwd=workdir))
    assert info["classes"][-1] == "m1.4" and info["pb"][-1] == pytest.approx(out["pb"], abs=1e-5)


def test_detect_json_csv_and_plot(good, workdir):
    out = last_json(
        run(
            "detect",
            good,
            "held/m4/ep00.csv",
            "--pb",
            "m0.5",
            "--json",
            "--csv",
            "d.csv",
            "--plot",
            "d.png",
            cwd=workdir,
        )
    )
    assert {"threshold", "distances", "per_signal", "anomalies", "first_anomaly"} <= set(out)
    assert len(out["distances"]) == len(out["steps"]) == len(out["per_signal"]["q"])
    assert set(out["per_signal"]) == {"q", "dq"}
    # The heaviest mass predicted as the lightest: flagged at once and most of the time; with its own PB, quiet.
    assert out["first_anomaly"] is not None and out["first_anomaly"] <= 25
    assert len(out["anomalies"]) > 0.5 * len(out["steps"])
    assert (workdir / "d.png").exists() and "d_q" in (workdir / "d.csv").read_text().splitlines()[0]
    own = last_json(run("detect", good, "held/m4/ep00.csv", "--pb", "m4", "--json", cwd=workdir))
    assert len(own["anomalies"]) <= 0.02 * len(own["steps"])


def test_calibrate_on_given_episodes(trained, workdir):
    import shutil

    shutil.copy(workdir / "model.safetensors", workdir / "cal.safetensors")
    run("calibrate", "cal.safetensors", "data/m1", "data/m2/ep00.csv", "--sigma", "4", cwd=workdir)
    info = last_json(run("inspect", "cal.safetensors", "--json", cwd=workdir))
    assert info["report"]["anomaly_calibration"].startswith("4 given episodes")


def test_control_beats_its_baselines_and_reports_json(trained, workdir):
    def objective(*extra):
        out = last_json(
            run(
                "control",
                "model.safetensors",
                "--env",
                "dpmpb/PointMass-v0",
                "--condition",
                "m1",
                "--steps",
                "60",
                "--json",
                *extra,
                cwd=workdir,
            )
        )
        assert set(out) >= {"steps", "objective_mean", "objective_final", "overruns", "ms_per_step"}
        assert out["steps"] == 60 and out["errors"] == 0
        return out["objective_mean"]

    controlled = objective("--pb", "m1", "--log", "ctl.csv")
    assert controlled < objective("--baseline", "zero") and controlled < objective("--baseline", "random")
    assert len((workdir / "ctl.csv").read_text().splitlines()) == 61


def test_control_with_online_adaptation_recognises_the_mass(good, workdir):
    args = ["--env", "dpmpb.synthetic:make", "--condition", "m0.5", "--adapt", "--steps", "80", "--json"]
    adapted = last_json(run("control", good, *args, cwd=workdir))
    assert adapted["steps"] == 80 and adapted["errors"] == 0
    assert adapted["pb_class"] == "m0.5"


def test_control_with_an_objective_file_and_env_config(trained, workdir):
    (workdir / "obj.yaml").write_text("objective:\n  - {term: target, signal: q, ref: [0.0, 0.3]}\n")
    (workdir / "env.yaml").write_text("observation: {q: [0, 1], dq: [2, 3]}\naction: {tau: [0, 1]}\n")
    out = last_json(
        run(
            "control",
            "model.safetensors",
            "--env",
            "dpmpb/PointMass-v0",
            "--objective",
            "obj.yaml",
            "--env-config",
            "env.yaml",
            "--steps",
            "30",
            "--json",
            cwd=workdir,
        )
    )
    assert out["steps"] == 30
    bad = run(
        "control",
        "model.safetensors",
        "--env",
        "dpmpb/PointMass-v0",
        "--objective",
        "env.yaml",
        cwd=workdir,
        check=False,
    )
    assert bad.returncode == 2 and "expected a list of objective terms" in bad.stderr


@pytest.mark.parametrize(
    "args, expected",
    [
        (["train", "missing.yaml", "data", "-o", "x.safetensors"], "missing.yaml: config file not found"),
        (["train", "config.yaml", "nodata", "-o", "x.safetensors"], "nodata: dataset folder not found"),
        (["inspect", "config.yaml"], "config.yaml: not a readable dpmpb model file"),
        (["simulate", "model.safetensors", "data/m1/none.csv"], "none.csv: episode file not found"),
        (["simulate", "model.safetensors", "data/m1/ep00.csv", "--pb", "m9"], "unknown class 'm9'"),
        (["train", "config.yaml", "data", "-o", "x.safetensors", "--epochs", "0"], "--epochs"),
        (["plot-pb", "model.safetensors", "--traj", "config.yaml"], "not a PB trajectory of this model"),
        (["detect", "model.safetensors", "data/m1/ep00.csv", "--pb", "heavy"], "unknown class 'heavy'"),
        (["fit-pb", "model.safetensors", "data/m1/ep00.csv", "--add-class", "a/b"], "--add-class 'a/b'"),
        (["adapt", "model.safetensors", "config.yaml"], "unsupported episode format '.yaml'"),
        (["control", "model.safetensors", "--env", "nosuch:make"], "cannot import 'make' from 'nosuch'"),
        (["control", "model.safetensors", "--env", "dpmpb/PointMass-v0", "--pb", "m1", "--adapt"], "exclude"),
        (["control", "model.safetensors", "--env", "dpmpb/PointMass-v0", "--ref", "q=1,2,3"], "has 2 dimensions"),
        (["collect", "--env", "mystery", "-o", "x"], "not a built-in robot"),
        (["collect", "--env", "balance", "-o", "x", "--reset", "push_every"], "--reset 'push_every': write KEY=VALUE"),
        (["collect", "--env", "balance", "-o", "x", "--reset", "push_every=0"], "push_every: 0 must be a whole number"),
        (
            ["collect", "--env", "dpmpb/PointMass-v0", "--config", "config.yaml", "-o", "x", "--teach", "gamepad"],
            "no gamepad",
        ),
    ],
)
def test_bad_input_gives_one_clear_line(trained, workdir, args, expected):
    proc = run(*args, cwd=workdir, check=False)
    assert proc.returncode == 2
    assert expected in proc.stderr
    assert "Traceback" not in proc.stderr


REACHER = """
signals:
  - {name: q, kind: state, dim: 10}
  - {name: tau, kind: control, dim: 2, min: [-1, -1], max: [1, 1]}
model: {pb_dim: 2, units: [16, 16, 16, 16, 16, 16, 16, 16]}
env: {entry: "Reacher-v5", observation: {q: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]}, action: {tau: [0, 1]}}
"""


def test_a_gymnasium_mujoco_robot_records_conditions_set_by_env_args(tmp_path):
    """Gymnasium's Reacher (not written for dpmpb, takes no `condition`): each --condition names a class folder, and
    --env-arg reaches the robot's constructor (frame_skip 4 against 2: the same commands move the arm further per
    step); an argument the robot does not take is refused by name."""
    import numpy as np

    from dpmpb.config import load_config
    from dpmpb.data import load_dataset

    (tmp_path / "reacher.yaml").write_text(REACHER)
    common = ["collect", "--env", "Reacher-v5", "--config", "reacher.yaml", "-o", "data", "--steps", "40"]
    for name, skip in (("fine", 2), ("coarse", 4)):
        proc = run(*common, "--condition", name, "--env-arg", f"frame_skip={skip}", cwd=tmp_path)
        assert f"'{name}' names the episodes' class only" in proc.stderr
    long = run(*common[:-1], "60", "--condition", "long", cwd=tmp_path)  # Reacher's time limit: 50 steps
    assert "50 steps (the robot ended the episode" in long.stderr + long.stdout
    shutil.rmtree(tmp_path / "data" / "long")
    data = load_dataset(tmp_path / "data", load_config(tmp_path / "reacher.yaml"))
    assert sorted(data.classes) == ["coarse", "fine"]
    motion = {}
    for ep in data.episodes:  # Reacher's observation: cos, sin of the two joint angles first
        angles = np.unwrap(np.arctan2(ep.x[:, 2:4], ep.x[:, 0:2]), axis=0)
        motion[ep.cls] = float(np.mean(np.abs(np.diff(angles, axis=0))))
    assert motion["coarse"] > 1.4 * motion["fine"], motion
    bad = run(*common, "--condition", "x", "--env-arg", "wheel_size=3", cwd=tmp_path, check=False)
    assert bad.returncode == 2 and "takes no argument 'wheel_size'" in bad.stderr
