"""Frames of image signals on disk: both SPEC 11 layouts round-trip, and every bad case is refused by name."""

import numpy as np
import pytest
from PIL import Image

from dpmpb import synthetic
from dpmpb.data import load_dataset, load_episode, write_episode
from dpmpb.errors import DataError
from dpmpb.frames import CHUNK, frame_folder, png_name

SIZE, LATENT = 16, 3
CFG = synthetic.image_config(size=SIZE, latent=LATENT, train={"n_step": 4, "n_burn": 2})


def episode(rows=20, seed=0, size=SIZE):
    rng = np.random.default_rng(seed)
    frames = rng.integers(0, 256, (rows, size, size, 3), dtype=np.uint8)
    x = np.concatenate([np.full((rows, LATENT), np.nan), rng.uniform(-1, 1, (rows, 2))], axis=1)
    return x, frames


@pytest.mark.parametrize("suffix", [".npz", ".parquet", ".csv"])
def test_frames_round_trip_in_both_layouts(tmp_path, suffix):
    x, frames = episode()
    path = tmp_path / "c1" / f"ep00{suffix}"
    write_episode(path, x, CFG, frames={"z": frames})
    if suffix == ".npz":
        with np.load(path) as z:
            assert z["z"].shape == (20, SIZE, SIZE, 3) and "z_0" not in z.files  # the frames are the data
    else:
        assert sorted(p.name for p in frame_folder(path, "z").iterdir()) == [png_name(i) for i in range(20)]
    ep = load_episode(path, CFG)
    np.testing.assert_array_equal(ep.frames["z"].read(), frames)
    np.testing.assert_allclose(ep.x[:, LATENT:], x[:, LATENT:])
    assert np.isnan(ep.x[:, :LATENT]).all()  # not encoded without an autoencoder
    assert not ep.frames["z"].resized


def test_frames_are_read_in_chunks_of_bounded_size(tmp_path):
    x, frames = episode(rows=CHUNK + 37)
    write_episode(tmp_path / "c" / "e.npz", x, CFG, frames={"z": frames})
    chunks = list(load_episode(tmp_path / "c" / "e.npz", CFG).frames["z"].chunks(100))
    assert [len(c) for c in chunks] == [100, 100, 93]
    np.testing.assert_array_equal(np.concatenate(chunks), frames)
    taken = load_episode(tmp_path / "c" / "e.npz", CFG).frames["z"].take([0, 150, CHUNK + 36])
    np.testing.assert_array_equal(taken, frames[[0, 150, CHUNK + 36]])


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_frames_of_another_size_are_resized(tmp_path, suffix):
    x, frames = episode(size=2 * SIZE)
    path = tmp_path / "c" / f"e{suffix}"
    write_episode(path, x, CFG, frames={"z": frames})
    ep = load_episode(path, CFG)
    assert ep.frames["z"].resized and ep.frames["z"].stored == (2 * SIZE, 2 * SIZE)
    got = ep.frames["z"].read()
    assert got.shape == (20, SIZE, SIZE, 3)
    # Downsampling by 2 averages 2x2 blocks (antialiased), up to the filter's support.
    blocks = frames.reshape(20, SIZE, 2, SIZE, 2, 3).mean((2, 4))
    assert np.abs(got - blocks).mean() < 25


def test_a_grey_signal_reads_one_channel(tmp_path):
    cfg = synthetic.image_config(size=SIZE, latent=LATENT)
    raw = cfg.model_dump(mode="json")
    raw["signals"][0]["channels"] = 1
    from dpmpb.config import config_from_dict

    grey = config_from_dict(raw)
    x, frames = episode()
    write_episode(tmp_path / "c" / "e.parquet", x, grey, frames={"z": frames[..., :1]})
    got = load_episode(tmp_path / "c" / "e.parquet", grey).frames["z"].read()
    np.testing.assert_array_equal(got, frames[..., :1])


def npz(tmp_path, **arrays):
    path = tmp_path / "c" / "e.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    x, _ = episode()
    np.savez(path, tau_0=x[:, LATENT], tau_1=x[:, LATENT + 1], **arrays)
    return path


def pngs(tmp_path, n=20, edit=None):
    x, frames = episode()
    path = tmp_path / "c" / "e.csv"
    write_episode(path, x, CFG, frames={"z": frames})
    if edit:
        edit(frame_folder(path, "z"))
    return path


def _frames(rows, size=SIZE, channels=3, dtype=np.uint8):
    return np.zeros((rows, size, size, channels), dtype)


BAD = {
    "npz frame count": (lambda d: npz(d, z=_frames(18)), ["e.npz", "18 frames", "20 rows"]),
    "npz missing array": (lambda d: npz(d), ["e.npz", "no array 'z'", "(T, H, W, 3) uint8"]),
    "npz channel count": (lambda d: npz(d, z=_frames(20, channels=4)), ["e.npz", "(20, 16, 16, 4)", "3 channels"]),
    "npz not frames": (lambda d: npz(d, z=np.zeros((20, SIZE), np.uint8)), ["e.npz", "shape (20, 16)"]),
    "npz not uint8": (lambda d: npz(d, z=_frames(20, dtype=np.float32)), ["e.npz", "float32", "uint8"]),
    "png folder missing": (
        lambda d: pngs(d, edit=lambda f: [p.unlink() for p in f.iterdir()] and f.rmdir()),
        ["e.csv", "no frames of image signal 'z'", "e.z/", "000000.png"],
    ),
    "png frame count": (lambda d: pngs(d, edit=lambda f: (f / png_name(19)).unlink()), ["e.z", "19 PNG", "20 rows"]),
    "png frame missing": (
        lambda d: pngs(d, edit=lambda f: (f / png_name(7)).rename(f / "000099.png")),
        ["000007.png", "frame 7 is missing"],
    ),
    "png unreadable": (
        lambda d: pngs(d, edit=lambda f: (f / png_name(5)).write_bytes(b"not a png")),
        ["000005.png", "frame 5", "not a readable PNG"],
    ),
    "png channel count": (
        lambda d: pngs(d, edit=lambda f: Image.new("RGBA", (SIZE, SIZE)).save(f / png_name(3))),
        ["000003.png", "frame 3", "RGBA (4 channels)", "channels: 3"],
    ),
    "png size differs within the episode": (
        lambda d: pngs(d, edit=lambda f: Image.new("RGB", (8, 12)).save(f / png_name(11))),
        ["000011.png", "frame 11 is 12 x 8", "000000.png is 16 x 16"],
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_frames_are_refused_naming_file_and_frame(tmp_path, case):
    make, expected = BAD[case]
    make(tmp_path)
    with pytest.raises(DataError) as info:
        load_dataset(tmp_path, CFG)
    for part in expected:
        assert part in str(info.value), f"{part!r} not in {info.value}"


def test_a_frame_that_fails_to_decode_is_named_when_read(tmp_path):
    path = pngs(tmp_path)
    target = frame_folder(path, "z") / png_name(13)
    target.write_bytes(target.read_bytes()[:60])  # the header still parses; the pixels are cut off
    ep = load_episode(path, CFG)
    with pytest.raises(DataError, match=r"000013\.png: frame 13 of image signal 'z' cannot be decoded"):
        ep.frames["z"].read()


def test_a_truncated_npz_is_refused(tmp_path):
    x, frames = episode()
    path = tmp_path / "c" / "e.npz"
    write_episode(path, x, CFG, frames={"z": frames})
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(DataError, match=r"e\.npz: cannot read"):
        load_episode(path, CFG)


def test_writing_frames_checks_them(tmp_path):
    x, frames = episode()
    with pytest.raises(DataError, match="no frames given for image signal"):
        write_episode(tmp_path / "e.npz", x, CFG)
    with pytest.raises(DataError, match="19 frames of 'z' for 20 rows"):
        write_episode(tmp_path / "e.npz", x, CFG, frames={"z": frames[:19]})
    with pytest.raises(DataError, match=r"\(T, height, width, 3\) uint8"):
        write_episode(tmp_path / "e.npz", x, CFG, frames={"z": frames.astype(np.float32)})


def test_rewriting_a_png_folder_replaces_it_whole(tmp_path):
    x, frames = episode()
    path = tmp_path / "c" / "e.parquet"
    write_episode(path, x, CFG, frames={"z": frames})
    write_episode(path, x[:16], CFG, frames={"z": frames[4:]})
    np.testing.assert_array_equal(load_episode(path, CFG).frames["z"].read(), frames[4:])
    assert sorted(p.name for p in path.parent.iterdir()) == ["e.parquet", "e.z"]  # no temporary left behind
