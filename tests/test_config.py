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
        ["signals[0] (q).kind", "'state', 'control' or 'image'"],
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


IMAGE = """
signals:
  - {name: z, kind: image, size: [64, 64], latent: 16}
  - {name: f, kind: state, dim: 2}
  - {name: tau, kind: control, dim: 2, min: -1.0, max: 1.0}
"""
Z = "{name: z, kind: image, size: [64, 64], latent: 16}"
BAD.update(
    {
        "image latent 0": (IMAGE.replace("latent: 16", "latent: 0"), ["signals[0] (z).latent", "greater than 0"]),
        "image without latent": (IMAGE.replace(", latent: 16", ""), ["signals[0] (z)", "needs latent"]),
        "image size of one value": (IMAGE.replace("[64, 64]", "[64]"), ["signals[0] (z)", "size: [height, width]"]),
        "image size zero": (IMAGE.replace("[64, 64]", "[0, 64]"), ["signals[0] (z).size", "greater than 0"]),
        "image size tiny": (IMAGE.replace("[64, 64]", "[2, 64]"), ["signals[0] (z)", "too small"]),
        "image without size": (IMAGE.replace("size: [64, 64], ", ""), ["signals[0] (z)", "needs size"]),
        "image unknown key": (IMAGE.replace("latent: 16", "latent: 16, chanels: 3"), ["(z).chanels", "'channels'"]),
        "image channels": (IMAGE.replace("latent: 16", "latent: 16, channels: 4"), ["(z).channels", "1 or 3"]),
        "image dim other than latent": (IMAGE.replace("latent: 16", "latent: 16, dim: 8"), ["(z)", "must equal"]),
        "image with a range": (IMAGE.replace("latent: 16", "latent: 16, min: 0, max: 1"), ["(z)", "min does not"]),
        "image as a control": (
            IMAGE.replace(Z, "{name: z, kind: control, dim: 16, min: 0, max: 1, size: [64, 64], latent: 16}"),
            ["signals[0] (z)", "cannot be a control signal"],
        ),
        "image fields on a state": (
            IMAGE.replace("{name: f, kind: state, dim: 2}", "{name: f, kind: state, dim: 2, camera: cam}"),
            ["signals[1] (f)", "camera apply to image signals only", "kind: image"],
        ),
        "image in env.observation": (
            IMAGE + "env: {observation: {z: [0]}, action: {tau: [0, 1]}}\n",
            ["env.observation.z", "image signal", "observation key 'camera'"],
        ),
        "image in env.action": (
            IMAGE + "env: {observation: {f: [0, 1]}, action: {z: [0]}}\n",
            ["env.action.z", "image signal"],
        ),
        "ref_image on a state signal": (
            IMAGE + "control: {objective: [{term: target, signal: f, ref_image: goal.png}]}\n",
            ["control.objective[0]", "ref_image", "image signal"],
        ),
        "ref_image on a smooth term": (
            IMAGE + "control: {objective: [{term: smooth, signal: z, ref_image: goal.png}]}\n",
            ["control.objective[0]", "ref_image", "'target' term"],
        ),
        "ref and ref_image": (
            IMAGE + "control: {objective: [{term: target, signal: z, ref: 0.0, ref_image: goal.png}]}\n",
            ["control.objective[0]", "not both"],
        ),
        "autoencoder unknown key": (IMAGE + "autoencoder: {epoch: 3}\n", ["autoencoder.epoch", "'epochs'"]),
        "autoencoder zero width": (IMAGE + "autoencoder: {widths: [16, 0]}\n", ["autoencoder.widths", "than 0"]),
    }
)


def test_an_image_signal_is_a_state_of_dimension_latent(tmp_path):
    cfg = load_config(write(tmp_path, IMAGE))
    assert [s.name for s in cfg.states] == ["z", "f"] and [s.name for s in cfg.numeric_states] == ["f"]
    assert [s.name for s in cfg.images] == ["z"]
    z = cfg.signal("z")
    assert (z.dim, z.channels, z.camera, z.frame_shape) == (16, 3, "camera", (64, 64, 3))
    assert (cfg.s_dim, cfg.u_dim) == (18, 2)
    assert cfg.slices() == {"z": slice(0, 16), "f": slice(16, 18), "tau": slice(18, 20)}
    assert z.column_names[:2] == ["z_0", "z_1"]
    assert load_config(write(tmp_path, cfg.to_yaml())) == cfg  # the written form reads back the same
    assert cfg.autoencoder.widths == [16, 32, 32, 32] and cfg.autoencoder.reuse is None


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
