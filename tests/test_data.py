import numpy as np
import pytest

from dpmpb import synthetic
from dpmpb.data import Normalizer, load_dataset, load_episode, write_episode
from dpmpb.errors import DataError


@pytest.fixture
def cfg():
    return synthetic.config()


def episode_x(rows=40, seed=0):
    return np.random.default_rng(seed).normal(size=(rows, 6))


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".npz"])
def test_round_trip_every_format(tmp_path, cfg, suffix):
    x = episode_x()
    write_episode(tmp_path / "a" / f"e{suffix}", x, cfg)
    ep = load_episode(tmp_path / "a" / f"e{suffix}", cfg)
    assert ep.cls == "a" and ep.name == "a/e"
    np.testing.assert_allclose(ep.x, x)


def test_npz_with_one_array_per_signal(tmp_path, cfg):
    x = episode_x()
    np.savez(tmp_path / "e.npz", q=x[:, :2], dq=x[:, 2:4], tau=x[:, 4:])
    np.testing.assert_allclose(load_episode(tmp_path / "e.npz", cfg, cls="c").x, x)


def test_explicit_columns_and_column_order(tmp_path):
    cfg = synthetic.config()
    cfg = cfg.model_copy(deep=True)
    cfg.signals[0].columns = ["pos_x", "pos_y"]
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "e.csv").write_text(
        "tau_1,tau_0,dq_1,dq_0,pos_y,pos_x\n" + "\n".join(f"{i},{i},{i},{i},{i + 0.5},{i}" for i in range(20))
    )
    ep = load_episode(tmp_path / "c" / "e.csv", cfg)
    np.testing.assert_allclose(ep.x[3], [3, 3.5, 3, 3, 3, 3])


def csv_lines(rows=20, bad=None):
    head = "q_0,q_1,dq_0,dq_1,tau_0,tau_1"
    lines = [",".join(str(0.1 * i + j) for j in range(6)) for i in range(rows)]
    if bad:
        row, value = bad
        parts = lines[row].split(",")
        parts[1] = value
        lines[row] = ",".join(parts)
    return head + "\n" + "\n".join(lines) + "\n"


def test_a_disturbed_column_marks_rows(tmp_path, cfg):
    flags = np.zeros(40)
    flags[[7, 30]] = 1
    write_episode(tmp_path / "a" / "e.parquet", episode_x(), cfg, extra={"disturbed": flags})
    ep = load_episode(tmp_path / "a" / "e.parquet", cfg)
    assert ep.disturbed.dtype == bool and list(np.flatnonzero(ep.disturbed)) == [7, 30]
    write_episode(tmp_path / "a" / "f.parquet", episode_x(), cfg)
    assert load_episode(tmp_path / "a" / "f.parquet", cfg).disturbed is None


def add_column(text, name, values):
    head, *lines = text.splitlines()
    return "\n".join([f"{head},{name}"] + [f"{line},{v}" for line, v in zip(lines, values, strict=True)]) + "\n"


BAD_EPISODES = {
    "missing column": (
        csv_lines().replace("q_1,", "q_one,"),
        ["e.csv", "missing column 'q_1'", "signal 'q'"],
    ),
    "non-numeric": (csv_lines(bad=(6, "oops")), ["e.csv", "column 'q_1'", "row 7", "'oops'", "not a number"]),
    "non-finite": (csv_lines(bad=(3, "inf")), ["e.csv", "column 'q_1'", "row 4", "not finite"]),
    "missing value": (csv_lines(bad=(2, "")), ["e.csv", "column 'q_1'", "row 3", "not finite"]),
    "too short": (csv_lines(rows=15), ["e.csv", "15 rows", "at least 16", "n_burn + n_step + 1"]),
    "disturbed not 0 or 1": (
        add_column(csv_lines(), "disturbed", ["0", "0.5"] + ["1"] * 18),
        ["e.csv", "column 'disturbed'", "row 2", "0.5 is not 0 or 1"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_EPISODES))
def test_bad_episode_is_refused_naming_file_and_column(tmp_path, cfg, case):
    text, expected = BAD_EPISODES[case]
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "e.csv").write_text(text)
    with pytest.raises(DataError) as info:
        load_dataset(tmp_path, cfg)
    for part in expected:
        assert part in str(info.value), f"{part!r} not in {info.value}"


def test_bad_dataset_folders(tmp_path, cfg):
    with pytest.raises(DataError, match="dataset folder not found"):
        load_dataset(tmp_path / "none", cfg)
    with pytest.raises(DataError, match="no data"):
        load_dataset(tmp_path, cfg)
    write_episode(tmp_path / "full" / "e.csv", episode_x(), cfg)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")
    with pytest.raises(DataError, match=r"empty.*empty class folder"):
        load_dataset(tmp_path, cfg)


def test_corrupt_parquet_names_the_file(tmp_path, cfg):
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "e.parquet").write_bytes(b"PAR1 not really")
    with pytest.raises(DataError, match=r"e\.parquet: cannot read"):
        load_dataset(tmp_path, cfg)


def test_normalizer_zscores_with_a_floor_per_signal(tmp_path, cfg):
    x = episode_x(200)
    x[:, 1] = 3.0  # a constant sensor dimension: its std is floored, not zero
    write_episode(tmp_path / "c" / "e.csv", x, cfg)
    norm = Normalizer.fit(load_dataset(tmp_path, cfg), cfg)
    z = norm.encode(x)
    np.testing.assert_allclose(z[:, [0, 2, 3, 4, 5]].mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(z[:, [0, 2, 3, 4, 5]].std(0), 1, atol=1e-4)
    assert norm.std[1] == pytest.approx(cfg.train.std_floor * x[:, 0].std(), rel=1e-4)
    np.testing.assert_allclose(norm.decode(z), x, atol=1e-5)
