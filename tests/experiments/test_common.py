"""The experiments' shared steps."""

import json
import platform

import pytest
import yaml

from dpmpb import synthetic
from dpmpb.config import load_config, save_config
from dpmpb.errors import ConfigError
from dpmpb.experiments import run_experiment
from dpmpb.experiments.common import SOFTWARE, Experiment, collect_conditions, tuning_text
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


def test_each_experiment_seed_initialises_the_networks_with_its_own_seed(tmp_path):
    # Several experiment seeds must be several trainings, not several datasets fitted from one initial draw.
    shipped = task_config("hand")
    seeds = []
    for s in (0, 3, 7):
        exp = Experiment("hand", tmp_path / f"run{s}", seed=s)
        got = exp.config(train={"epochs": 5})
        assert got.train.epochs == 5 and load_config(exp.out / "config.yaml").train.seed == got.train.seed
        assert exp.results["train_seed"] == got.train.seed
        assert f"networks initialised with train.seed {got.train.seed}" in tuning_text(exp)
        seeds.append(got.train.seed)
    assert seeds == [shipped.train.seed, shipped.train.seed + 3, shipped.train.seed + 7]
    mine = shipped.model_copy(deep=True)
    mine.train.seed = 40  # a user's own seed is the base that the experiment seed offsets
    save_config(mine, tmp_path / "mine.yaml")
    assert Experiment("hand", tmp_path / "own", seed=3, config_file=tmp_path / "mine.yaml").config().train.seed == 43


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


def test_seeds_of_each_role_never_overlap_across_experiment_seeds():
    from dpmpb.experiments.common import MAX_EXPERIMENT_SEED, SEED_STRIDE, Seeds

    taken = {}
    for s in (0, 1, 7, MAX_EXPERIMENT_SEED - 1):
        seeds = Seeds(s)
        for role, block in (
            ("data", seeds.data(SEED_STRIDE)),
            ("tuning", seeds.tuning(SEED_STRIDE)),
            ("evaluation", seeds.evaluation(SEED_STRIDE)),
        ):
            assert {Seeds.role(x) for x in block} == {role}
            clash = taken.keys() & set(block)
            assert not clash, (s, role, sorted(clash)[:3])
            taken.update(dict.fromkeys(block, (s, role)))
    with pytest.raises(ValueError, match="leave"):
        Seeds(0).tuning(2, SEED_STRIDE - 1)
    with pytest.raises(ConfigError, match="--seed"):
        Seeds(MAX_EXPERIMENT_SEED)


def test_sign_tests():
    from dpmpb.experiments.common import binomial_tail, paired_sign_test, sign_test

    assert sign_test(5, 0) == pytest.approx(1 / 32)
    assert sign_test(9, 1) == pytest.approx(11 / 1024)
    assert sign_test(3, 3) == pytest.approx(42 / 64)
    assert sign_test(0, 0) == 1.0
    t = paired_sign_test([0.1, 0.2, 0.3, 0.5], [0.2, 0.2, 0.4, 0.4], "lower")
    assert (t["wins"], t["losses"], t["ties"]) == (2, 1, 1) and t["p_value"] == pytest.approx(0.5)
    assert paired_sign_test([1, 1, 0], [0, 0, 0], "higher")["wins"] == 2
    assert binomial_tail(6, 6, 1 / 6) == pytest.approx((1 / 6) ** 6)
    with pytest.raises(ValueError, match="paired"):
        paired_sign_test([1, 2], [1], "lower")


def test_tuning_refuses_seeds_that_are_not_tuning_seeds(tmp_path):
    from dpmpb.experiments.common import tune

    exp = Experiment("hand", tmp_path / "run", seed=3)
    chosen = tune(exp, "gain", {"a": 1.0, "b": 0.5}, lambda g: g, exp.seeds.tuning(2))
    assert chosen == "b" and exp.results["tuning"]["gain"]["scores"] == {"a": 1.0, "b": 0.5}
    with pytest.raises(ValueError, match="tuning"):
        tune(exp, "gain", {"a": 1.0}, lambda g: g, exp.seeds.evaluation(2))


def test_a_summary_over_seeds_has_every_figure_and_ordering(tmp_path):
    from dpmpb.experiments import summarize, write_summary

    class Task:
        @staticmethod
        def summary_figures(r):
            return {"error": r["error"]}

        @staticmethod
        def pooled(per_seed):
            return {"all": {"claim": "c", "holds": True, "ours": 1.0, "baseline": 0.0, "test": "t", "p_value": 0.01}}

    def run(error, holds):
        o = {"claim": "ours is lower", "holds": holds, "ours": error, "baseline": 1.0, "test": "t", "p_value": None}
        return {"error": error, "orderings": {"lower": o}, "quick": True, "seconds": 1.0}

    summary = summarize("toy", [3, 4, 5], [run(0.5, True), run(0.7, True), run(1.2, False)], Task)
    f = summary["figures"]["error"]
    assert f["per_seed"] == [0.5, 0.7, 1.2] and f["mean"] == pytest.approx(0.8)
    assert f["std"] == pytest.approx(0.3605551, rel=1e-5)
    o = summary["orderings"]["lower"]
    assert o["holds"] == [True, True, False] and not o["holds_at_every_seed"] and o["held"] == "2/3"
    write_summary(tmp_path, summary)
    text = (tmp_path / "summary.md").read_text()
    assert "| error | 0.5 | 0.7 | 1.2 | 0.8 |" in text and "**no** (1.2 vs 1)" in text and "| 2/3 |" in text


def test_the_cli_takes_several_seeds_after_one_flag():
    from dpmpb.cli import _expand_seeds

    assert _expand_seeds(["experiment", "hand", "--seeds", "0", "1", "2", "--quick"]) == [
        "experiment",
        "hand",
        "--seeds",
        "0",
        "--seeds",
        "1",
        "--seeds",
        "2",
        "--quick",
    ]
    assert _expand_seeds(["--seeds", "3,4"]) == ["--seeds", "3", "--seeds", "4"]


def test_the_headline_ends_with_how_many_claimed_orderings_hold(tmp_path):
    exp = Experiment("hand", tmp_path / "run", seed=3)
    exp.ordering("a", "A beats B", True, 1.0, 2.0, "compared", None)
    exp.ordering("b", "A beats C", False, 1.0, 0.5, "compared", None)
    exp.write("title", [("figure", "1", "2")])
    assert (
        "| figure | 1 | 2 |\n| orderings the paper claims that hold | 1 of 2 |  |"
        in (exp.out / "report.md").read_text()
    )
    assert exp.results["headline"][-1] == {
        "figure": "orderings the paper claims that hold",
        "value": "1 of 2",
        "paper": "",
    }


def test_a_run_records_the_versions_its_figures_depend_on(tmp_path):
    import mujoco

    exp = Experiment("wheeled", tmp_path, quick=True)
    exp.write_results()
    software = json.loads((tmp_path / "results.json").read_text())["software"]
    assert software["mujoco"] == mujoco.__version__
    assert software["python"] == platform.python_version()
    assert set(software) == {"python", *SOFTWARE}
    exp.write("a title", [])
    assert f"mujoco {mujoco.__version__}" in (tmp_path / "report.md").read_text()
