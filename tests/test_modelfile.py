import json
import struct

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from dpmpb.errors import ModelFileError
from dpmpb.modelfile import FORMAT_VERSION, load_model, save_model


@pytest.fixture(scope="module")
def saved(syn_model, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "m.safetensors"
    save_model(syn_model, path)
    return path


def test_save_then_load_gives_identical_predictions(syn_model, syn_dataset, saved):
    loaded = load_model(saved)
    x = syn_dataset.episodes[0].x[:60]
    np.testing.assert_array_equal(loaded.simulate(x), syn_model.simulate(x))
    np.testing.assert_array_equal(loaded.one_step(x), syn_model.one_step(x))
    np.testing.assert_array_equal(loaded.pb, syn_model.pb)
    np.testing.assert_array_equal(loaded.p, syn_model.p)
    assert loaded.structure == syn_model.structure and loaded.outputs == syn_model.outputs
    assert loaded.episodes == syn_model.episodes and loaded.episode_classes == syn_model.episode_classes
    assert loaded.losses == syn_model.losses
    assert loaded.config == syn_model.config
    assert loaded.report["pb_consistency"] == syn_model.report["pb_consistency"]


def test_write_is_atomic_and_leaves_no_temporary(saved, syn_model, monkeypatch):
    before = saved.read_bytes()

    def crash(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("safetensors.numpy.save_file", crash)
    with pytest.raises(KeyboardInterrupt):
        save_model(syn_model, saved)
    assert saved.read_bytes() == before
    assert [p.name for p in saved.parent.iterdir()] == [saved.name]


def rewrite(src, dst, tensors=None, meta=None):
    from safetensors import safe_open

    with safe_open(str(src), framework="numpy") as f:
        m = dict(f.metadata())
    t = load_file(str(src))
    if tensors:
        tensors(t)
    if meta:
        meta(m)
    save_file(t, str(dst), metadata=m)
    return dst


def _set(d, k, v):
    d[k] = v


BAD = {
    "missing": (lambda src, dst: dst, "model file not found"),
    "truncated": (
        lambda src, dst: dst.write_bytes(src.read_bytes()[: len(src.read_bytes()) // 2]) and dst,
        "truncated",
    ),
    "garbage": (lambda src, dst: dst.write_bytes(b"\x00" * 64) and dst, "not a readable dpmpb model file"),
    "foreign safetensors": (
        lambda src, dst: save_file({"w": np.zeros(3, np.float32)}, str(dst)) or dst,
        "not a dpmpb model",
    ),
    "other version": (
        lambda src, dst: rewrite(src, dst, meta=lambda m: _set(m, "format_version", "99")),
        f"model format version 99, but this dpmpb (v0.1.0) reads versions 1, {FORMAT_VERSION}",
    ),
    "wrong shape": (
        lambda src, dst: rewrite(src, dst, tensors=lambda t: _set(t, "params/enc/0/w", np.zeros((3, 3), np.float32))),
        "tensor 'params/enc/0/w' has shape (3, 3)",
    ),
    "missing tensor": (
        lambda src, dst: rewrite(src, dst, tensors=lambda t: t.pop("pb/table")),
        "missing tensor(s) pb/table",
    ),
    "pb table of other episodes": (
        lambda src, dst: rewrite(src, dst, meta=lambda m: _set(m, "episodes", json.dumps(["a/b"]))),
        "tensor 'pb/table' has shape",
    ),
    "corrupt metadata": (
        lambda src, dst: rewrite(src, dst, meta=lambda m: _set(m, "outputs", "[not json")),
        "metadata entry",
    ),
    "broken embedded config": (
        lambda src, dst: rewrite(src, dst, meta=lambda m: _set(m, "config", json.dumps({"signals": []}))),
        "embedded config",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_model_file_is_refused_with_a_reason(saved, tmp_path, case):
    make, expected = BAD[case]
    path = make(saved, tmp_path / "bad.safetensors")
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    assert str(path) in str(info.value)
    assert expected in str(info.value), str(info.value)


def test_model_file_holds_no_pickle(saved):
    header_len = struct.unpack("<Q", saved.read_bytes()[:8])[0]
    header = json.loads(saved.read_bytes()[8 : 8 + header_len])
    meta = header.pop("__metadata__")
    assert meta["format"] == "dpmpb-model"
    assert all(v["dtype"] == "F32" for v in header.values())
    assert {"pb/table", "pb/current", "norm/mean", "norm/std", "params/lstm1/w"} <= set(header)
