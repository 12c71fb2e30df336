import textwrap

import pytest

from dpmpb.config import load_config
from dpmpb.errors import ConfigError

GOOD = """
signals:
  - {name: q, kind: state, dim: 2}
  - {name: dq, kind: state, dim: 2}
  - {name: tau, kind: control, dim: 2, min: -1.0, max: 1.0}
model: {pb_dim: 2, units: [32, 32, 32, 32, 32, 32, 32, 32], mean_variance: false}
train: {n_step: 10, n_burn: 5, batch: 64, epochs: 100, lr: 0.001, l_thre: 0.3, seed: 0}
"""


def write(tmp_path, text):
    path = tmp_path / "config.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_issue_example_is_accepted_with_defaults(tmp_path):
    cfg = load_config(write(tmp_path, GOOD))
    assert [s.name for s in cfg.ordered] == ["q", "dq", "tau"]
    assert (cfg.s_dim, cfg.u_dim) == (4, 2)
    assert cfg.train.n_step == 10 and cfg.online.n_max == 200 and cfg.control.horizon == 8
    assert cfg.anomaly.sigma == 3.0
    assert cfg.signal("tau").bounds() == ([-1.0, -1.0], [1.0, 1.0])
    assert cfg.slices()["tau"] == slice(4, 6)


def test_minimal_config_gets_documented_defaults(tmp_path):
    cfg = load_config(
        write(
            tmp_path,
            "signals: [{name: s, kind: state, dim: 1}, {name: u, kind: control, dim: 1, min: 0, max: 1}]",
        )
    )
    assert cfg.model.units == [50, 20, 10, 10, 10, 10, 20, 50]
    for section in (cfg.model, cfg.train, cfg.online, cfg.control, cfg.anomaly):
        for name, field in type(section).model_fields.items():
            assert field.description, f"{type(section).__name__}.{name} has no docstring"


BAD = {
    "unknown key": (GOOD.replace("epochs: 100", "epoch: 100"), ["train.epoch", "unknown key", "epochs"]),
    "unknown section": (GOOD + "trainer: {lr: 1}\n", ["trainer", "unknown key"]),
    "wrong type": (GOOD.replace("batch: 64", "batch: many"), ["train.batch", "integer", "many"]),
    "missing signals": ("model: {pb_dim: 2}\n", ["signals", "missing"]),
    "objective names a missing signal": (
        GOOD + "control: {objective: [{term: target, signal: theta, ref: 0.0}]}\n",
        ["control.objective[0]", "theta", "signals are q, dq, tau"],
    ),
    "control without range": (
        GOOD.replace(", min: -1.0, max: 1.0", ""),
        ["signals[2] (tau)", "needs a range"],
    ),
    "min >= max": (
        GOOD.replace("min: -1.0, max: 1.0", "min: 1.0, max: 1.0"),
        ["signals[2] (tau)", "min must be < max"],
    ),
    "non-positive dim": (
        GOOD.replace("{name: dq, kind: state, dim: 2}", "{name: dq, kind: state, dim: 0}"),
        ["signals[1] (dq).dim", "greater than 0"],
    ),
    "non-positive pb_dim": (GOOD.replace("pb_dim: 2", "pb_dim: -1"), ["model.pb_dim", "greater than 0"]),
    "non-positive unit": (GOOD.replace("units: [32, 32", "units: [0, 32"), ["model.units", "greater than 0"]),
    "seven units": (GOOD.replace("units: [32, 32,", "units: [32,"), ["model.units", "8 sizes"]),
    "non-positive lr": (GOOD.replace("lr: 0.001", "lr: 0"), ["train.lr", "greater than 0"]),
    "bad kind": (
        GOOD.replace("kind: state, dim: 2}\n  - {name: dq", "kind: sensor, dim: 2}\n  - {name: dq"),
        ["signals[0] (q).kind", "'state' or 'control'"],
    ),
    "duplicate signal": (GOOD.replace("name: dq", "name: q"), ["unique", "q"]),
    "range length": (
        GOOD.replace("min: -1.0, max: 1.0", "min: [-1.0], max: 1.0"),
        ["tau", "min has 1 values"],
    ),
    "not yaml": ("signals: [unclosed\n", ["line", "not valid YAML"]),
    "not a mapping": ("- just\n- a list\n", ["mapping"]),
    "n_thre above n_max": (GOOD + "online: {n_thre: 300, n_max: 200}\n", ["online", "n_thre"]),
    "variance term without mean-variance": (
        GOOD + "control: {objective: [{term: variance, signal: q}]}\n",
        ["control.objective[0]", "mean_variance"],
    ),
    "env index count": (
        GOOD + "env: {observation: {q: [0]}, action: {tau: [0, 1]}}\n",
        ["env.observation.q", "dim 2"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_config_is_refused_naming_file_and_field(tmp_path, case):
    text, expected = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert str(path) in message
    for part in expected:
        assert part in message, f"{part!r} not in {message!r}"


def test_missing_config_file(tmp_path):
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.yaml")
