"""--view rerun:FILE.rrd saves a Rerun recording of a run; read it back with `rerun rrd print`."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rerun", reason="pip install -e '.[view]' (scripts/test.sh does)")


def adapt_recording(model, episode: Path, tmp_path: Path) -> tuple[dict[str, int], subprocess.CompletedProcess]:
    """`dpmpb adapt MODEL EPISODE --view rerun:FILE.rrd`, read back with `rerun rrd print`: (entity -> rows, run)."""
    from dpmpb.modelfile import save_model

    path = tmp_path / "m.safetensors"
    save_model(model, path)
    rrd = tmp_path / "adapt.rrd"
    env = dict(os.environ, HOME=str(tmp_path), XDG_CONFIG_HOME=str(tmp_path / "config"))  # analytics off, privately
    run = subprocess.run(
        [sys.executable, "-m", "dpmpb", "adapt", str(path), str(episode), "--view", f"rerun:{rrd}"],
        env=env,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    cli = Path(sys.executable).with_name("rerun")
    subprocess.run([cli, "analytics", "disable"], env=env, capture_output=True, check=True)
    printed = subprocess.run([cli, "rrd", "print", "-v", str(rrd)], env=env, capture_output=True, text=True)
    assert printed.returncode == 0, printed.stderr[-2000:]
    chunks = [(e, int(n)) for n, e in re.findall(r"with (\d+) rows .*? - (/\S+)", printed.stdout)]
    return {e: sum(n for f, n in chunks if f == e) for e, _ in chunks}, run


def test_adapt_saves_a_recording_that_reads_back(syn_root, syn_model, tmp_path):
    episode = sorted((Path(syn_root) / "m2").iterdir())[0]
    rows, run = adapt_recording(syn_model, episode, tmp_path)
    steps = 300  # the episode's rows: one per step
    for entity in ("/pb/map/current", "/signals/q/0/observed", "/signals/dq/1/observed"):
        assert sum(n for e, n in rows.items() if e == entity) == steps, (entity, rows)
    assert sum(n for e, n in rows.items() if e == "/signals/q/0/predicted") == steps - 1
    assert any(e == "/anomaly/all" for e in rows) and any(e == "/pb/map/trained" for e in rows)
    assert any(e == "/condition" for e in rows)
    assert "rerun:" not in run.stderr and "Rerun recording written" in run.stderr + run.stdout
    assert not any(e.startswith("/camera") for e in rows)  # no image signal, no frames


def test_the_recording_of_an_image_model_has_the_frames_and_their_predictions(img_root, img_model, tmp_path):
    episode = sorted((Path(img_root) / "c1").glob("*.npz"))[0]
    rows, _ = adapt_recording(img_model, episode, tmp_path)
    steps = 150  # the camera plant's episodes
    assert rows.get("/camera/z/observed") == steps and rows.get("/camera/z/predicted") == steps - 1, rows
    assert rows.get("/signals/z/0/observed") == steps  # the latent, as any state


def test_a_bad_view_is_refused():
    from dpmpb.errors import ConfigError
    from dpmpb.view import parse

    with pytest.raises(ConfigError, match=r"--view 'foxglove': use rerun"):
        parse("foxglove")
    with pytest.raises(ConfigError, match=r"a Rerun recording is a \.rrd file"):
        parse("rerun:out.mcap")
