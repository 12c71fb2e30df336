"""The native controller kernels: they compute what the JAX passes compute, build once, and are optional."""

import logging
import os
import platform
import shutil
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpmpb import control, native, network, synthetic
from dpmpb.config import ObjectiveTerm
from dpmpb.control import Controller, MpcSpec
from dpmpb.data import Normalizer
from dpmpb.model import make_layout
from dpmpb.objectives import objective_from_terms

SUPPORTED = sys.platform == "linux" and platform.machine() == "x86_64" and shutil.which("g++") is not None
needs_native = pytest.mark.skipif(not SUPPORTED, reason="the native kernels build on Linux x86-64 with g++")

LAYOUTS = {
    # odd sizes: every product ends in a partial panel; mean-variance doubles the outputs
    "odd": ({"units": [8, 7, 6, 5, 4, 6, 7, 8], "mean_variance": True}, ["q", "dq"]),
    # panel-sized units, an output that is not (a dropped state)
    "panels": ({"units": [32, 16, 48, 32, 16, 16, 32, 40]}, ["q"]),
}


@needs_native
def test_the_kernels_build_and_load_here():
    assert native.available()
    default = 2 if (os.cpu_count() or 1) > 1 else 1
    assert native.threads() == int(os.environ.get("DPMPB_THREADS", default))


def _passes(layout_name, batch, steps):
    """(JAX outputs, JAX d u_seq of candidates 0 and the last, native passes) on random weights, state and controls."""
    model_cfg, outputs = LAYOUTS[layout_name]
    layout = make_layout(synthetic.config(model=model_cfg), outputs)
    params = network.init_params(jax.random.PRNGKey(3), layout)
    fp = control.prepare(params, layout, native=True)
    keys = jax.random.split(jax.random.PRNGKey(4), 8)
    l1, l2 = layout.units[3], layout.units[4]
    state = tuple(0.5 * jax.random.normal(k, (n,)) for k, n in zip(keys[:4], (l1, l1, l2, l2), strict=True))
    st = control._start(fp, layout, state, jax.random.normal(keys[4], (layout.s_dim,)), jnp.array([0.3, -0.2]))
    n_y = fp["wo"].shape[1]
    u = jax.random.uniform(keys[5], (batch, steps, layout.u_dim), minval=-1.0, maxval=1.0)
    dy = jax.random.normal(keys[6], (steps, n_y))
    size = native.sizes(layout.u_dim, n_y, layout.units)
    start = jnp.concatenate([st.base0, st.base1, *state])

    y_ref, res = jax.jit(control._forward)(fp, st, u)
    back_ref = jax.jit(control._backward, static_argnums=1)
    which = sorted({0, batch - 1})
    du_ref = [back_ref(fp, layout, res, k, dy) for k in which]
    fwd = jax.jit(lambda w, s, u: native.forward(w, s, u, size))
    bwd = jax.jit(lambda w, s, r, k, dy: native.backward(w, s, r, k, dy, size))

    def run():
        y, records = fwd(fp["packed"], start, u)
        return y, [bwd(fp["packed"], start, records, k, dy) for k in which]

    return y_ref, du_ref, run


def _assert_same(ref, got):
    (y_ref, du_ref), (y, du) = ref, got
    np.testing.assert_allclose(y, y_ref, atol=2e-6, rtol=2e-5)
    for a, b in zip(du, du_ref, strict=True):
        np.testing.assert_allclose(a, b, atol=2e-6, rtol=2e-5)


@needs_native
@pytest.mark.parametrize("layout_name", list(LAYOUTS))
@pytest.mark.parametrize(("batch", "steps"), [(1, 5), (2, 5), (7, 5), (13, 5), (1, 1), (3, 1)])
def test_the_kernels_compute_what_the_jax_passes_compute(layout_name, batch, steps):
    """1-3 candidates: the recurrent products on the second thread (and the backward pass); more: split by candidate
    (1-6 rows a block); one step: nothing to hand over."""
    y_ref, du_ref, run = _passes(layout_name, batch, steps)
    assert np.abs(y_ref).max() > 0.05  # a real signal, not zeros on both sides
    _assert_same((y_ref, du_ref), run())


@needs_native
def test_on_a_busy_cpu_they_fall_back_to_one_thread_and_compute_the_same():
    """A busy process on every core: the second thread is often not running when the first waits for it; the passes
    notice, run on one thread for a while (`contended` counts it), and give the same results."""
    y_ref, du_ref, run = _passes("panels", 1, 5)
    run()  # compiled before the clock starts
    before = native.contended()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(os.cpu_count() or 2)]
    try:
        deadline = time.monotonic() + 60.0
        while native.contended() == before and time.monotonic() < deadline:
            _assert_same((y_ref, du_ref), run())
        _assert_same((y_ref, du_ref), run())
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert native.contended() > before


@needs_native
def test_on_one_thread_they_compute_the_same(tmp_path):
    """DPMPB_THREADS=1 (read once per process, so in a child): the passes without a second thread."""
    env = {**os.environ, "DPMPB_THREADS": "1"}
    cases = "compute_what_the_jax_passes_compute and (1-5 or 2-5 or 7-5)"
    check = "import dpmpb.native as n; assert n.threads() == 1"
    subprocess.run([sys.executable, "-c", check], env=env, check=True)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k", cases],
        env=env, capture_output=True, text=True, cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "6 passed" in done.stdout


def _plans(native):
    """A compiled STM optimisation `(s_t, u_init) -> Plan` on random weights: 6 candidates a forward pass (split between
    every thread), then the backward pass of the best one (two threads), 4 epochs, all inside one call."""
    cfg = synthetic.config(model={"units": LAYOUTS["panels"][0]["units"]})
    layout = make_layout(cfg, ["q", "dq"])
    params = network.init_params(jax.random.PRNGKey(5), layout)
    norm = Normalizer(np.zeros(6, np.float32), np.ones(6, np.float32))
    terms = [ObjectiveTerm(term="target", signal="q", ref=[0.4, -0.3]), ObjectiveTerm(term="smooth", signal="tau")]
    objective = objective_from_terms(terms, cfg, ["q", "dq"], norm, 6)
    spec = MpcSpec(layout, 6, 6, 4, 1.0, False, (-1.0, -1.0), (1.0, 1.0), native=native)
    fp, state, refs = control.prepare(params, layout, native=native), network.zero_state(layout), objective.refs()
    p, u_prev = jnp.array([0.2, -0.1]), jnp.zeros(2)
    return jax.jit(lambda s_t, u0: control.stm_plan(fp, spec, objective, state, s_t, p, u0, u_prev, refs, 0))


@needs_native
def test_many_control_steps_in_a_row_compute_the_same():
    """What a controller does, many times: in every epoch a batched forward (the candidates split between every
    thread) right after the single-sequence backward (two threads). With more than two threads, the workers that sit
    out a two-thread pass must not run part of the next pass twice, nor let the caller return before the others
    have finished; the JAX path gives the reference."""
    rng = np.random.default_rng(0)
    problems = [(rng.normal(size=4), rng.uniform(-0.5, 0.5, (6, 2))) for _ in range(60)]
    jax_plan, native_plan = _plans(False), _plans(True)
    expected = [jax_plan(s, u) for s, u in problems]
    assert sum(int(e.epochs) for e in expected) > 3 * len(problems)  # real epochs, not an early stop
    for (s, u), want in zip(problems, expected, strict=True):
        got = native_plan(s, u)
        np.testing.assert_allclose(got.u_seq, want.u_seq, atol=2e-5)
        np.testing.assert_allclose(got.losses, want.losses, rtol=2e-5, atol=1e-6)


@needs_native
@pytest.mark.parametrize("n_threads", [3, 4])
def test_on_three_and_four_threads_they_compute_the_same(tmp_path, n_threads):
    """DPMPB_THREADS=3 and 4 (read once per process, so in a child; more threads than this machine's cores is fine for
    correctness): the control steps in a row above, and the kernels against the JAX passes."""
    env = {**os.environ, "DPMPB_THREADS": str(n_threads)}
    check = f"import dpmpb.native as n; assert n.threads() == {n_threads}, n.threads()"
    subprocess.run([sys.executable, "-c", check], env=env, check=True)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__, "-k",
         "many_control_steps_in_a_row or (compute_what_the_jax_passes_compute and panels)"],
        env=env, capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "7 passed" in done.stdout


@needs_native
def test_the_build_is_cached_and_leaves_no_partial_file(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    first = native._build()
    assert first.parent == tmp_path / "dpmpb" / "native"
    assert [p.name for p in first.parent.iterdir()] == [first.name]  # the temporary file was renamed, none left
    mtime = first.stat().st_mtime_ns
    assert native._build() == first and first.stat().st_mtime_ns == mtime  # not built again


def _fake_compiler(tmp_path, body):
    """An executable script standing in for the C++ compiler; it appends a line to `calls` every time it runs."""
    path = tmp_path / "fake-cxx"
    path.write_text(f"#!/bin/sh\necho run >> {tmp_path / 'calls'}\n{body}\n")
    path.chmod(0o755)
    return path


def _calls(tmp_path):
    calls = tmp_path / "calls"
    return len(calls.read_text().splitlines()) if calls.exists() else 0


def test_a_failed_build_is_remembered_with_the_compilers_output(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("CXX", str(_fake_compiler(tmp_path, "echo 'mpc.cc:1: error: no AVX here' >&2; exit 1")))
    with pytest.raises(RuntimeError, match=r"building them failed: exit status 1.*compiler's output is in") as info:
        native._build()
    assert "building the controller's native kernels" in capfd.readouterr().err  # said before the wait, on stderr
    (marker,) = (tmp_path / "cache" / "dpmpb" / "native").glob("*.failed")
    assert "no AVX here" in marker.read_text() and str(marker) in str(info.value)
    assert "DPMPB_NATIVE_REBUILD=1" in str(info.value)
    # A new process (here: a new call) does not run the compiler again, and says where to read why.
    with pytest.raises(RuntimeError, match=r"an earlier build of them failed.*" + str(marker)):
        native._build()
    assert _calls(tmp_path) == 1
    monkeypatch.setenv("DPMPB_NATIVE_REBUILD", "1")  # asked to: it tries again
    with pytest.raises(RuntimeError, match="building them failed"):
        native._build()
    assert _calls(tmp_path) == 2


def test_a_compiler_that_hangs_is_stopped_and_remembered(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("CXX", str(_fake_compiler(tmp_path, "exec sleep 60")))
    monkeypatch.setenv("DPMPB_BUILD_TIMEOUT", "1")
    start = time.monotonic()
    with pytest.raises(RuntimeError, match=r"did not finish within 1 s \(DPMPB_BUILD_TIMEOUT\)"):
        native._build()
    assert time.monotonic() - start < 30
    (marker,) = (tmp_path / "cache" / "dpmpb" / "native").glob("*.failed")
    assert "did not finish within 1 s" in marker.read_text()
    assert [p.name for p in marker.parent.iterdir()] == [marker.name]  # no partial library left
    with pytest.raises(RuntimeError, match="an earlier build of them failed"):
        native._build()
    assert _calls(tmp_path) == 1


@pytest.fixture
def reload_native():
    """Forget the loaded library before and after (the next caller loads it again from the cache)."""
    native._library.cache_clear()
    yield
    native._library.cache_clear()


def _controller(syn_model):
    return Controller(syn_model, control_config=syn_model.config.control.model_copy(update={"gamma_max": 1.0}))


def _held_controller(syn_model):
    ctrl = _controller(syn_model)
    out = ctrl.step(None, np.zeros(syn_model.layout.s_dim, np.float32))
    return ctrl, out


@needs_native
def test_without_a_compiler_the_controller_says_so_and_computes_the_same(
    syn_model, tmp_path, monkeypatch, caplog, reload_native
):
    fast, fast_out = _held_controller(syn_model)
    assert fast._call.args[0].native
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # an empty cache: it must build, and cannot
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    native._library.cache_clear()
    with caplog.at_level(logging.WARNING, logger="dpmpb.native"):
        slow, slow_out = _held_controller(syn_model)
    assert not slow._call.args[0].native
    assert "native controller kernels unavailable" in caplog.text and "using the JAX path" in caplog.text
    np.testing.assert_allclose(slow_out.u_seq, fast_out.u_seq, atol=1e-5)
    np.testing.assert_allclose(slow_out.losses, fast_out.losses, rtol=1e-5)


def test_dpmpb_native_0_turns_them_off(monkeypatch, reload_native):
    monkeypatch.setenv("DPMPB_NATIVE", "0")
    assert not native.available()
    assert native.threads() == 1


@needs_native
@pytest.mark.parametrize("off", [False, True], ids=["unpacked weights", "kernels off"])
def test_a_native_plan_without_what_it_needs_says_what_to_pass(syn_model, monkeypatch, reload_native, off):
    ctrl = _controller(syn_model)
    spec, layout = ctrl._call.args[0], syn_model.layout
    assert spec.native
    fp = control.prepare(syn_model.params, layout, native=off)
    if off:
        monkeypatch.setenv("DPMPB_NATIVE", "0")
        native._library.cache_clear()
    state, u = network.zero_state(layout), jnp.zeros((spec.horizon, layout.u_dim))
    with pytest.raises(ValueError, match=r"MpcSpec\(native=True\).*prepare\(params, layout, native="):
        control.stm_plan(fp, spec, ctrl.objective, state, jnp.zeros(layout.s_dim), syn_model.p, u, u[0], ctrl.refs(), 0)


@needs_native
def test_a_vmapped_plan_equals_its_items(syn_model):
    # stm_plan is usable inside other compiled code, vmap included: the kernels then run once per item.
    ctrl = _controller(syn_model)
    spec, objective = ctrl._call.args[0], ctrl.objective
    assert spec.native
    layout = syn_model.layout
    state = network.zero_state(layout)
    s_t = jnp.stack([jnp.zeros(layout.s_dim), jnp.full(layout.s_dim, 0.5)])
    u0, u_prev, refs = jnp.zeros((spec.horizon, layout.u_dim)), jnp.zeros(layout.u_dim), ctrl.refs()

    def plan(s):
        return control.stm_plan(ctrl._fp, spec, objective, state, s, jnp.asarray(syn_model.p), u0, u_prev, refs, 0)

    both = jax.jit(jax.vmap(plan))(s_t)
    for i in range(2):
        one = jax.jit(plan)(s_t[i])
        np.testing.assert_allclose(both.u_seq[i], one.u_seq, atol=1e-6)
        np.testing.assert_allclose(both.losses[i], one.losses, rtol=1e-6)
    assert not np.allclose(both.u_seq[0], both.u_seq[1])  # two different problems
