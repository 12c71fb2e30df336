"""LeRobot v3 datasets in and out: a fixture laid out as LeRobot documents it, a round trip, refusals by name.

The fixture follows LeRobot's documentation of the v3.0 layout (docs/source/lerobot-dataset-v3.mdx) and its writer
(src/lerobot/datasets/io_utils.py, dataset_metadata.py): meta/info.json, meta/tasks.parquet (pandas index `task`,
column `task_index`), meta/episodes/chunk-000/file-000.parquet, and frames of many episodes per data file.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from dpmpb import synthetic
from dpmpb.config import config_from_dict, lerobot_map
from dpmpb.data import load_dataset, load_episode, read_table, write_episode
from dpmpb.errors import ConfigError, DataError
from dpmpb.lerobot import episode_frames, export_lerobot, import_lerobot, read_dataset

TASKS = ["push the 1 kg mass", "push the 2 kg mass"]
EPISODES = [(0, 1.0, 30), (1, 2.0, 25), (0, 1.0, 28), (1, 2.0, 31)]
"""(task, mass, frames) per episode: two in data file-000, two in file-001."""


def frame(k: int) -> np.ndarray:
    """A small camera frame that differs from step to step, `(6, 8, 3)` uint8."""
    img = np.zeros((6, 8, 3), np.uint8)
    img[..., 0] = k
    img[k % 6, :, 1] = 255
    return img


def png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def pandas_tasks(tasks: list[str], index_name: str | None = "task") -> pa.Table:
    """tasks.parquet as `pd.DataFrame({"task_index": ...}, index=pd.Index(tasks, name="task")).to_parquet()` writes."""
    column = index_name or "__index_level_0__"
    meta = {"index_columns": [column], "columns": [{"name": "task_index"}, {"name": index_name, "field_name": column}]}
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), column: pa.array(tasks)})
    return table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def write_fixture(root: Path, rng: np.random.Generator, index_name: str | None = "task") -> list[np.ndarray]:
    """A LeRobot v3 dataset of the point mass; returns each episode's x `(T, 6)` as float32 values (float64)."""
    xs, rows, episodes = [], {0: [], 1: []}, []
    index = 0
    for ep, (task, mass, n) in enumerate(EPISODES):
        x = synthetic.rollout(mass, n, rng).astype(np.float32)
        xs.append(x.astype(np.float64))
        file = ep // 2
        rows[file] += [
            {
                "observation.state": x[k, :4].tolist(),
                "action": x[k, 4:].tolist(),
                "observation.images.front": {"bytes": png(frame(k)), "path": f"frame-{k:06d}.png"},
                "mass": float(mass),
                "timestamp": np.float32(k / 10),
                "frame_index": k,
                "episode_index": ep,
                "index": index + k,
                "task_index": task,
            }
            for k in range(n)
        ]
        episodes.append(
            {
                "episode_index": ep,
                "tasks": [TASKS[task]],
                "length": n,
                "data/chunk_index": 0,
                "data/file_index": file,
                "dataset_from_index": index,
                "dataset_to_index": index + n,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "stats/observation.state/mean": x[:, :4].mean(axis=0).tolist(),
            }
        )
        index += n
    vec = {"dtype": "float32", "names": None}
    info = {
        "codebase_version": "v3.0",
        "robot_type": None,
        "total_episodes": len(EPISODES),
        "total_frames": index,
        "total_tasks": len(TASKS),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": 10,
        "splits": {"train": f"0:{len(EPISODES)}"},
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            "observation.state": {**vec, "shape": [4]},
            "action": {**vec, "shape": [2]},
            "observation.images.front": {"dtype": "image", "shape": [6, 8, 3], "names": ["height", "width", "channel"]},
            "mass": {**vec, "shape": [1]},
            "timestamp": {**vec, "shape": [1]},
            "frame_index": {"dtype": "int64", "shape": [1], "names": None},
            "episode_index": {"dtype": "int64", "shape": [1], "names": None},
            "index": {"dtype": "int64", "shape": [1], "names": None},
            "task_index": {"dtype": "int64", "shape": [1], "names": None},
        },
    }
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    pq.write_table(pandas_tasks(TASKS, index_name), root / "meta" / "tasks.parquet")
    pq.write_table(pa.Table.from_pylist(episodes), root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    for file, part in rows.items():
        # One file with variable-length lists (as pandas writes them), one with fixed-size lists (as datasets does).
        vector = (lambda n: pa.list_(pa.float32())) if file == 0 else (lambda n: pa.list_(pa.float32(), n))
        schema = pa.schema(
            [
                ("observation.state", vector(4)),
                ("action", vector(2)),
                ("observation.images.front", image),
                ("mass", pa.float32()),
                ("timestamp", pa.float32()),
                ("frame_index", pa.int64()),
                ("episode_index", pa.int64()),
                ("index", pa.int64()),
                ("task_index", pa.int64()),
            ]
        )
        pq.write_table(pa.Table.from_pylist(part, schema), root / "data" / "chunk-000" / f"file-{file:03d}.parquet")
    return xs


@pytest.fixture
def fixture_root(tmp_path):
    root = tmp_path / "lerobot_pm"
    return root, write_fixture(root, np.random.default_rng(3))


def test_a_dataset_laid_out_as_lerobot_v3_documents_it_imports(fixture_root, tmp_path):
    root, xs = fixture_root
    cfg = synthetic.config()
    done = import_lerobot(root, cfg, "task", tmp_path / "data")
    assert [d.condition for d in done] == ["push_the_1_kg_mass", "push_the_2_kg_mass"] * 2
    assert [d.steps for d in done] == [n for _, _, n in EPISODES]
    dataset = load_dataset(tmp_path / "data", cfg)
    assert dataset.classes == ["push_the_1_kg_mass", "push_the_2_kg_mass"]
    for d, x in zip(done, xs, strict=True):
        episode = load_episode(d.path, cfg)
        assert d.path.name == f"episode_{d.episode_index:06d}.parquet"
        np.testing.assert_array_equal(episode.x, x)  # every value as stored (float32, exactly)
        table = read_table(d.path)
        np.testing.assert_array_equal(table["time"], np.arange(len(x), dtype=np.float32) / np.float32(10))
        assert set(table["mass"]) == {EPISODES[d.episode_index][1]}  # a scalar feature is kept as a column
    # The camera frames are read per episode, decoded from the PNG bytes in the data files.
    frames = episode_frames(root, "observation.images.front", 3)
    np.testing.assert_array_equal(frames, np.stack([frame(k) for k in range(EPISODES[3][2])]))


def test_tasks_written_without_an_index_name_and_a_condition_from_a_column(tmp_path):
    root = tmp_path / "ds"
    xs = write_fixture(root, np.random.default_rng(4), index_name=None)
    assert read_dataset(root).tasks == dict(enumerate(TASKS))
    done = import_lerobot(root, synthetic.config(), "mass", tmp_path / "data")
    assert [d.condition for d in done] == ["1", "2", "1", "2"]
    np.testing.assert_array_equal(load_episode(done[1].path, synthetic.config()).x, xs[1])


def test_the_config_maps_signals_onto_other_features(fixture_root, tmp_path):
    """q from observation.state[2:4] and dq from [0:2] (a robot that logs velocity first); tau from action."""
    root, xs = fixture_root
    raw = synthetic.config().model_dump(mode="json")
    mapped = {
        "state": [
            {"signal": "q", "feature": "observation.state", "index": [2, 3]},
            {"signal": "dq", "feature": "observation.state", "index": [0, 1]},
        ]
    }
    cfg = config_from_dict(raw | {"lerobot": mapped})
    done = import_lerobot(root, cfg, "task", tmp_path / "data")
    np.testing.assert_array_equal(load_episode(done[0].path, cfg).x, xs[0][:, [2, 3, 0, 1, 4, 5]])


def test_export_then_import_keeps_every_value(tmp_path):
    cfg = synthetic.config()
    data = synthetic.make_dataset(tmp_path / "data", {"m1": 1.0, "m2": 2.0}, episodes=2, steps=40, seed=5)
    # An extra column, present in one episode only, travels too (and stays absent from the others).
    first = data / "m1" / "ep00.csv"
    x = load_episode(first, cfg).x
    disturbed = (np.arange(len(x)) % 7 == 3).astype(np.int8)
    write_episode(first, x, cfg, {"disturbed": disturbed})
    summary = export_lerobot(data, cfg, tmp_path / "lr", fps=10)
    assert summary["episodes"] == 4 and summary["frames"] == 160 and summary["tasks"] == ["m1", "m2"]

    dataset = read_dataset(tmp_path / "lr")  # what LeRobot's reader looks at
    assert dataset.info["codebase_version"] == "v3.0" and dataset.info["fps"] == 10
    assert dataset.tasks == {0: "m1", 1: "m2"}
    assert [e["dataset_from_index"] for e in dataset.episodes] == [0, 40, 80, 120]
    assert dataset.features["observation.state"]["names"] == ["q_0", "q_1", "dq_0", "dq_1"]
    tasks = pq.read_table(tmp_path / "lr" / "meta" / "tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    stats = json.loads((tmp_path / "lr" / "meta" / "stats.json").read_text())
    assert stats["action"]["count"] == [160] and len(stats["action"]["mean"]) == 2

    done = import_lerobot(tmp_path / "lr", cfg, "task", tmp_path / "back")
    before, after = load_dataset(data, cfg), load_dataset(tmp_path / "back", cfg)
    assert [e.name for e in after.episodes] == [e.name for e in before.episodes]
    for b, a in zip(before.episodes, after.episodes, strict=True):
        np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(after.episodes[0].disturbed, disturbed.astype(bool))
    assert all(e.disturbed is None for e in after.episodes[1:])
    assert {d.condition for d in done} == {"m1", "m2"}


def camera_config(**lerobot):
    """The point mass with a camera: image signal `cam` (`6 x 8`, camera key `front`) beside q, dq and tau."""
    raw = synthetic.config().model_dump(mode="json")
    cam = {"name": "cam", "kind": "image", "size": [6, 8], "latent": 2, "camera": "front"}
    return config_from_dict(raw | {"signals": [cam, *raw["signals"]]} | ({"lerobot": lerobot} if lerobot else {}))


@pytest.mark.parametrize("suffix", [".npz", ".parquet"])
def test_image_features_import_as_the_episodes_frames_and_export_back(fixture_root, tmp_path, suffix):
    """observation.images.front (PNG bytes) -> the frames of image signal cam; export writes them back losslessly."""
    from dpmpb.frames import open_frames

    root, xs = fixture_root
    cfg = camera_config()  # cam from observation.images.<its camera> by default
    done = import_lerobot(root, cfg, "task", tmp_path / "data", suffix)
    for d, x in zip(done, xs, strict=True):
        episode = load_episode(d.path, cfg)
        np.testing.assert_array_equal(episode.x[:, 2:], x)  # the numeric signals as before
        assert np.isnan(episode.x[:, :2]).all()  # cam's latent: no encoder yet
        np.testing.assert_array_equal(episode.frames["cam"].read(), np.stack([frame(k) for k in range(len(x))]))
    assert (suffix == ".parquet") == (tmp_path / "data" / done[0].condition / "episode_000000.cam").is_dir()

    summary = export_lerobot(tmp_path / "data", cfg, tmp_path / "lr", fps=10)
    assert "observation.images.front" in summary["features"]
    spec = read_dataset(tmp_path / "lr").features["observation.images.front"]
    assert spec["dtype"] == "image" and spec["shape"] == [6, 8, 3]
    exported = episode_frames(tmp_path / "lr", "observation.images.front", 1)  # PNG bytes, as LeRobot stores them
    assert len(exported) == 28  # exported in class order: m1's second episode
    np.testing.assert_array_equal(exported, np.stack([frame(k) for k in range(28)]))
    back = import_lerobot(tmp_path / "lr", cfg, "task", tmp_path / "back", suffix)
    before = {d.path.name: x for d, x in zip(done, xs, strict=True)}
    assert sorted(b.path.name for b in back) == sorted(before)
    for b in back:
        x = before[b.path.name]
        frames = open_frames(b.path, cfg.signal("cam"), len(x)).read()
        np.testing.assert_array_equal(frames, np.stack([frame(k) for k in range(len(x))]))
        np.testing.assert_array_equal(load_episode(b.path, cfg).x[:, 2:], x)

    # Another feature by name; a missing one and a video one are refused naming the signal and the feature.
    other = camera_config(images=[{"signal": "cam", "feature": "observation.images.wrist"}])
    with pytest.raises(DataError, match=r"no feature 'observation.images.wrist' for image signal 'cam' \(its camera "):
        import_lerobot(root, other, "task", tmp_path / "none")
    edit_info(root, lambda info: info["features"]["observation.images.front"].update(dtype="video"))
    with pytest.raises(DataError, match=r"'observation.images.front' \(image signal 'cam'\) is stored as MP4 video"):
        import_lerobot(root, cfg, "task", tmp_path / "none")
    assert not (tmp_path / "none").exists()


def test_the_cli_imports_and_exports(fixture_root, tmp_path):
    root, xs = fixture_root
    cfg = tmp_path / "pm.yaml"
    cfg.write_text(synthetic.config().to_yaml())
    dpmpb = [sys.executable, "-m", "dpmpb"]
    args = ["import", "lerobot", str(root), "--config", str(cfg), "--condition-from", "task", "-o", str(tmp_path / "d")]
    out = subprocess.run([*dpmpb, *args, "--json"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["conditions"] == {"push_the_1_kg_mass": 2, "push_the_2_kg_mass": 2}
    args = ["export", "lerobot", str(tmp_path / "d"), "--config", str(cfg), "-o", str(tmp_path / "lr"), "--fps", "10"]
    out = subprocess.run([*dpmpb, *args, "--json"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    again = import_lerobot(tmp_path / "lr", synthetic.config(), "task", tmp_path / "d2")
    np.testing.assert_array_equal(load_episode(again[0].path, synthetic.config()).x, xs[0])
    out = subprocess.run([*dpmpb, *args], capture_output=True, text=True)  # the output exists now
    assert out.returncode == 2 and out.stderr.startswith("error: ") and "already exists" in out.stderr


# -- refusals by name ------------------------------------------------------------------------------------------
def edit_info(root: Path, change) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))


def rewrite_data(root: Path, file: int, change) -> None:
    path = root / "data" / "chunk-000" / f"file-{file:03d}.parquet"
    pq.write_table(change(pq.read_table(path)), path)


def mapped(config, section: dict):
    return config_from_dict(config.model_dump(mode="json") | {"lerobot": section})


def test_bad_datasets_are_refused_by_name(fixture_root, tmp_path):
    root, _ = fixture_root
    cfg = synthetic.config()

    def refused(match: str, condition_from: str = "task", config=cfg) -> None:
        with pytest.raises(DataError, match=match):
            import_lerobot(root, config, condition_from, tmp_path / "out")

    with pytest.raises(DataError, match=r"not a LeRobot dataset \(no meta/info.json\)"):
        import_lerobot(tmp_path, cfg, "task", tmp_path / "out")
    refused(r"--condition-from 'gripper': no such column .* use task or one of them", "gripper")
    refused(r"episode 0: column 'frame_index' takes 30 values in one episode", "frame_index")

    q = {"signal": "q", "feature": "observation.state", "index": [3, 4]}
    wide = mapped(cfg, {"state": [q, {"signal": "dq", "feature": "observation.velocity"}]})
    refused(r"no feature 'observation.velocity' for signal\(s\) dq .* fix lerobot: in the config", config=wide)
    wide = mapped(cfg, {"state": [q, {"signal": "dq", "feature": "observation.state", "index": [0, 1]}]})
    refused(r"signal 'q' takes observation.state\[4\], but the feature has 4 values", config=wide)
    pixels = mapped(cfg, {"action": [{"signal": "tau", "feature": "observation.images.front"}]})
    refused(
        r"feature 'observation.images.front' \(image, shape \[6, 8, 3\]\) is not a vector of numbers", config=pixels
    )

    with pytest.raises(DataError, match=r"no feature 'observation.images.back'"):
        episode_frames(root, "observation.images.back", 0)
    edit_info(root, lambda i: i["features"]["observation.images.front"].update(dtype="video"))
    with pytest.raises(DataError, match=r"'observation.images.front' is stored as MP4 video"):
        episode_frames(root, "observation.images.front", 0)

    def nan_in_action(t: pa.Table) -> pa.Table:
        rows = t.to_pylist()
        rows[5]["action"] = [float("nan"), 0.0]
        return pa.Table.from_pylist(rows, t.schema)

    rewrite_data(root, 1, lambda t: t.slice(0, 40))  # cut short: episode 3 lost frames
    refused(r"episode 3: data/chunk-000/file-001.parquet holds 12 of its frames, meta/episodes says length 31")
    assert not (tmp_path / "out").exists()  # episodes 0 to 2 were fine, but nothing is written
    rewrite_data(root, 1, nan_in_action)
    refused(r"episode 2, feature 'action': frame 5 value 0 is nan")
    (root / "data" / "chunk-000" / "file-001.parquet").write_bytes(b"PAR1 not really")
    refused(r"file-001.parquet: cannot read the parquet file")
    (root / "data" / "chunk-000" / "file-001.parquet").unlink()
    refused(r"file-001.parquet: file not found \(the LeRobot dataset is incomplete\)")
    edit_info(root, lambda i: i.update(codebase_version="v2.1"))
    refused(r"codebase_version 'v2.1'; dpmpb reads the LeRobot v3 layout")


def test_conditions_that_collapse_into_one_name_are_refused(tmp_path):
    root = tmp_path / "ds"
    write_fixture(root, np.random.default_rng(6))
    pq.write_table(pandas_tasks(["push the mass!", "push the mass?"]), root / "meta" / "tasks.parquet")
    episodes = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(episodes).drop_columns(["tasks"])  # the task then comes from task_index
    pq.write_table(table, episodes)
    with pytest.raises(
        DataError, match=r"'push the mass\?' and 'push the mass!' both give the condition 'push_the_mass'"
    ):
        import_lerobot(root, synthetic.config(), "task", tmp_path / "out")


def test_export_refusals(tmp_path):
    cfg = synthetic.config()
    data = synthetic.make_dataset(tmp_path / "data", {"m1": 1.0}, episodes=1, steps=20, seed=1)
    with pytest.raises(DataError, match="the frame rate is unknown: give --fps"):
        export_lerobot(data, cfg, tmp_path / "lr")
    (tmp_path / "lr").mkdir()
    with pytest.raises(DataError, match="already exists"):
        export_lerobot(data, cfg, tmp_path / "lr", fps=10)
    gap = config_from_dict(
        cfg.model_dump(mode="json") | {"lerobot": {"action": [{"signal": "tau", "feature": "action", "index": [0, 2]}]}}
    )
    with pytest.raises(DataError, match=r"no signal takes action\[1\]"):
        export_lerobot(data, gap, tmp_path / "lr2", fps=10)
    assert not (tmp_path / "lr2").exists()


@pytest.mark.parametrize(
    ("lerobot", "match"),
    [
        ({"state": [{"signal": "qq", "feature": "observation.state"}]}, r"lerobot.state\[0\] \(qq\): unknown signal"),
        ({"action": [{"signal": "q", "feature": "action"}]}, r"'q' is a state signal; lerobot.action maps control"),
        ({"state": [{"signal": "q", "feature": "s"}, {"signal": "q", "feature": "t"}]}, "mapped twice"),
        ({"state": [{"signal": "q", "feature": "s", "index": [0, 0]}, {"signal": "dq", "feature": "v"}]}, "repeats"),
        ({"state": [{"signal": "q", "feature": "s", "index": [0]}, {"signal": "dq", "feature": "v"}]}, "1 indices"),
        ({"state": [{"signal": "q", "feature": "s"}]}, r"lerobot.state: no feature for state signal\(s\) dq"),
        (
            {
                "state": [
                    {"signal": "q", "feature": "s", "index": [1, 2]},
                    {"signal": "dq", "feature": "s", "index": [2, 0]},
                ]
            },
            r"dq and q both take s\[2\]",
        ),
        ({"state": [{"signal": "q", "feature": "s", "column": 1}]}, "column"),
    ],
)
def test_bad_feature_maps_are_refused_by_name(lerobot, match):
    with pytest.raises(ConfigError, match=match):
        config_from_dict(synthetic.config().model_dump(mode="json") | {"lerobot": lerobot})


def test_the_default_map_fills_observation_state_and_action_in_config_order():
    assert lerobot_map(synthetic.config()) == {
        "observation.state": [("q", [0, 1]), ("dq", [2, 3])],
        "action": [("tau", [0, 1])],
    }
