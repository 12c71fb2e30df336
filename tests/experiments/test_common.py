"""The experiments' shared steps."""

import pytest
import yaml

from dpmpb import synthetic
from dpmpb.config import load_config, save_config
from dpmpb.errors import ConfigError
from dpmpb.experiments import run_experiment
from dpmpb.experiments.common import Experiment, collect_conditions
from dpmpb.tasks import task_config


def test_a_second_run_into_the_same_folder_collects_the_same_data(tmp_path):
    cfg = synthetic.config()
    sizes = []
    for _ in range(2):
        exp = Experiment("synthetic", tmp_path / "run")
        data = collect_conditions(exp, "dpmpb.synthetic:make", cfg, ["m1", "m2"], 2, 30)
        # Within one run, a second call into the same folder adds to it (as the balance experiment's unseen ones).
        more = collect_conditions(exp, "dpmpb.synthetic:make", cfg, ["m4"], 1, 30, seed_offset=500)
        sizes.append((len(data.episodes), len(more.episodes)))
    assert sizes == [(4, 5), (4, 5)]


def test_a_users_config_replaces_the_tasks_and_is_kept_with_the_run(tmp_path):
    shipped = task_config("balance")
    mine = shipped.model_copy(deep=True)
    mine.model.units = [48, 32, 16, 16, 16, 16, 32, 48]
    mine.control.horizon = 12
    save_config(mine, tmp_path / "mine.yaml")
    exp = Experiment("balance", tmp_path / "run", config_file=tmp_path / "mine.yaml")
    got = exp.config()
    assert got.model.units == mine.model.units and got.control.horizon == 12
    assert load_config(tmp_path / "run" / "config.yaml") == got and exp.results["config"] == str(tmp_path / "mine.yaml")
    default = Experiment("balance", tmp_path / "shipped")
    assert default.config() == shipped and default.results["config"] == "dpmpb/tasks/configs/balance.yaml"


@pytest.mark.parametrize("field", ["signals", "env"])
def test_a_config_for_another_robot_is_refused_before_anything_runs(tmp_path, field):
    raw = yaml.safe_load(task_config("hand").to_yaml())
    if field == "signals":  # a valid config, but of a robot that measures one wrist angle, not two
        theta = next(sig for sig in raw["signals"] if sig["name"] == "theta")
        theta["dim"] = 1
        raw["env"]["observation"]["theta"] = raw["env"]["observation"]["theta"][:1]
    else:
        raw["env"]["period"] = 0.05
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=rf"other.yaml: the hand experiment's robot needs the {field}"):
        run_experiment("hand", tmp_path / "run", quick=True, config=tmp_path / "other.yaml")
    assert not (tmp_path / "run" / "data").exists()  # refused before collecting
