"""The controller's hot loops as native CPU code (`csrc/mpc.cc`), built on first use and called from compiled JAX.

The STM controller's batched forward pass over the candidates and its single-sequence backward pass are XLA FFI
custom calls: the same arithmetic as `control._forward` / `control._backward`, written for a handful of rows on a CPU
(register-blocked AVX2 products, bias and activation applied on the rows just written; on two threads, which split
four or more candidates between them, and otherwise share the products: the second takes the LSTMs' recurrent ones,
which are off the critical path). They run inside the compiled optimisation like any other operation, so it stays
one call; under `jax.vmap` they run once per item.

The source is compiled once per machine with the system's C++ compiler (`g++` or `$CXX`) into the user's cache
(`$XDG_CACHE_HOME/dpmpb/native`, by a temporary file and a rename) and loaded from there afterwards; the build (about
15 s) says so on stderr. A build that fails or runs past `DPMPB_BUILD_TIMEOUT` leaves a marker beside where the library
would be (`mpc-<key>.failed`, with the compiler's command and output), so that later processes do not try again; the
key covers the source, the compiler (its path, size and time), the flags, jax and the CPU, so a changed one does try.
Where the kernels cannot run (no compiler, a failed build, not Linux/x86-64, a GPU backend) `available()` warns once
and the controller uses its JAX path, which computes the same thing. Environment:

- `DPMPB_NATIVE=0`: never use the native code (the JAX path);
- `DPMPB_NATIVE_REBUILD=1`: build again even where a marker says an earlier build failed;
- `DPMPB_BUILD_TIMEOUT=S`: seconds the compiler may take (default 300);
- `DPMPB_THREADS=N`: threads for the passes (default 2 where the CPU has two; N is taken as given, up to 64, even
  beyond the cores, which only makes it slower). Where other work keeps the CPU busy, two threads wait for each
  other; the kernels notice and run on one for a while (`contended()` counts it).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dpmpb.fileio import atomic_path, atomic_write_text, cache_dir

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("csrc") / "mpc.cc"
FLAGS = ["-O3", "-march=native", "-std=c++17", "-shared", "-fPIC", "-pthread"]


def _compiler() -> str | None:
    return os.environ.get("CXX") or shutil.which("g++") or shutil.which("c++")


def _cpu() -> bytes:
    """What `-march=native` compiles for: the CPU's model and flags."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return platform.processor().encode()
    return "\n".join(sorted({ln for ln in lines if ln.startswith(("model name", "flags"))})).encode()


BUILD_TIMEOUT = 300.0
"""Seconds the compiler may take by default (`DPMPB_BUILD_TIMEOUT`); a build takes about 15 s."""


def _identity(cxx: str) -> bytes:
    """The compiler as the cache key sees it: its resolved path, size and modification time (a new one is rebuilt)."""
    path = shutil.which(cxx) or cxx
    try:
        st = os.stat(path)
    except OSError:
        return path.encode()
    return f"{os.path.realpath(path)}:{st.st_size}:{st.st_mtime_ns}".encode()


def _timeout() -> float:
    raw = os.environ.get("DPMPB_BUILD_TIMEOUT")
    try:
        return float(raw) if raw else BUILD_TIMEOUT
    except ValueError:
        log.warning("DPMPB_BUILD_TIMEOUT=%r is not a number of seconds: using %g", raw, BUILD_TIMEOUT)
        return BUILD_TIMEOUT


def _build() -> Path:
    """The compiled library for this source, compiler and jaxlib, building it if the cache lacks it.

    Raises `RuntimeError` (saying why, where the compiler's output is kept and how to retry) if the build fails, runs
    past the timeout, or failed in an earlier process (its marker is there).
    """
    cxx = _compiler()
    if cxx is None:
        raise RuntimeError("no C++ compiler (install g++, or set CXX)")
    include = jax.ffi.include_dir()
    key = hashlib.sha256()
    for part in (SOURCE.read_bytes(), _identity(cxx), " ".join(FLAGS).encode(), jax.__version__.encode(), _cpu()):
        key.update(part)
    target = cache_dir("native") / f"mpc-{key.hexdigest()[:16]}.so"
    failed = target.with_suffix(".failed")
    retry = f"delete {failed} or set DPMPB_NATIVE_REBUILD=1 to try again"
    if target.exists():
        return target
    if failed.exists() and os.environ.get("DPMPB_NATIVE_REBUILD") != "1":
        raise RuntimeError(f"an earlier build of them failed; the compiler's output is in {failed} ({retry})")
    timeout = _timeout()
    with atomic_path(target) as tmp:
        cmd = [cxx, *FLAGS, "-isystem", include, str(SOURCE), "-o", str(tmp)]
        print(
            f"dpmpb: building the controller's native kernels, once for this machine (about 15 s): {target}",
            file=sys.stderr,
            flush=True,
        )
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
            why, output = (None, "") if done.returncode == 0 else (f"exit status {done.returncode}", done.stderr)
        except subprocess.TimeoutExpired as err:
            why = f"the compiler did not finish within {timeout:g} s (DPMPB_BUILD_TIMEOUT)"
            output = err.stderr.decode(errors="replace") if isinstance(err.stderr, bytes) else err.stderr or ""
        except OSError as err:
            why, output = f"the compiler could not be run ({err})", ""
        if why is not None:
            atomic_write_text(failed, f"{' '.join(cmd)}\n{why}\n\n{output}")
            raise RuntimeError(f"building them failed: {why}; the compiler's output is in {failed} ({retry})")
    failed.unlink(missing_ok=True)
    return target


_registered: set[str] = set()


@functools.cache
def _library() -> ctypes.CDLL | None:
    if os.environ.get("DPMPB_NATIVE", "1") == "0":
        log.info("native controller kernels off (DPMPB_NATIVE=0): using the JAX path")
        return None
    if sys.platform != "linux" or platform.machine() not in ("x86_64", "AMD64"):
        log.info("native controller kernels need Linux on x86-64: using the JAX path")
        return None
    try:
        lib = ctypes.CDLL(str(_build()))
        for name in ("dpmpb_mpc_forward", "dpmpb_mpc_backward"):
            if name not in _registered:  # XLA keeps a target for the process; the first library loaded serves it
                jax.ffi.register_ffi_target(name, jax.ffi.pycapsule(getattr(lib, name)), platform="cpu")
                _registered.add(name)
    except Exception as exc:  # any failure leaves the JAX path, which computes the same thing
        log.warning("native controller kernels unavailable: %s; using the JAX path (same results, slower)", exc)
        return None
    lib.dpmpb_mpc_record_size.restype = ctypes.c_int64
    lib.dpmpb_mpc_record_size.argtypes = [ctypes.POINTER(ctypes.c_int64)]
    lib.dpmpb_mpc_contended.restype = ctypes.c_int64
    return lib


def available() -> bool:
    """Whether the native kernels can run here (CPU backend, built and loaded)."""
    return jax.default_backend() == "cpu" and _library() is not None


def threads() -> int:
    """Threads the native forward pass splits the candidates between."""
    lib = _library()
    return int(lib.dpmpb_mpc_threads()) if lib is not None else 1


def contended() -> int:
    """How often two-thread passes found the CPU busy with other work, so that the next 200 ms of passes ran on one."""
    lib = _library()
    return int(lib.dpmpb_mpc_contended()) if lib is not None else 0


def sizes(u_dim: int, n_y: int, units: tuple[int, ...]) -> np.ndarray:
    """The kernels' size attribute."""
    return np.asarray([u_dim, n_y, *units], np.int64)


def record_size(size: np.ndarray) -> int:
    """Floats stored per candidate and step for the backward pass."""
    lib = _library()
    assert lib is not None
    return int(lib.dpmpb_mpc_record_size(np.ascontiguousarray(size).ctypes.data_as(ctypes.POINTER(ctypes.c_int64))))


PANEL = 16
"""Columns per panel of the forward pass's weight layout (`kPanel` in mpc.cc)."""


def _panels(w: jax.Array) -> jax.Array:
    """(K, N) -> panels of 16 columns, each (K, 16) contiguous, zero columns past N."""
    k, n = w.shape
    n_pad = -(-n // PANEL) * PANEL
    w = jnp.pad(w, ((0, 0), (0, n_pad - n)))
    return w.reshape(k, n_pad // PANEL, PANEL).transpose(1, 0, 2)


def pack(fp: dict[str, jax.Array]) -> jax.Array:
    """The controller's split weights (`control.prepare`) as the one vector the kernels read (`unpack` in mpc.cc).

    Every matrix row-major (the backward pass), then the biases, then every matrix as panels (the forward pass).
    """
    matrices = [
        jnp.concatenate([fp["w0u"], fp["wfb"]]), fp["w1"], fp["w2"],
        jnp.concatenate([fp["l1x"], fp["l1h"]]), jnp.concatenate([fp["l2x"], fp["l2h"]]),
        fp["d0"], fp["d1"], fp["d2"], fp["wo"],
    ]  # fmt: skip
    biases = [fp[k] for k in ("b1", "b2", "bl1", "bl2", "bd0", "bd1", "bd2", "bo")]
    parts = matrices + biases + [_panels(w) for w in matrices]
    return jnp.concatenate([jnp.ravel(a) for a in parts]).astype(jnp.float32)


def forward(weights: jax.Array, start: jax.Array, u: jax.Array, size: np.ndarray) -> tuple[jax.Array, jax.Array]:
    """(outputs `(B, N, N_y)`, records `(B, N, R)`) of the candidates `u` `(B, N, U)`."""
    b, n, _ = u.shape
    out = (jax.ShapeDtypeStruct((b, n, int(size[1])), jnp.float32),
           jax.ShapeDtypeStruct((b, n, record_size(size)), jnp.float32))  # fmt: skip
    return jax.ffi.ffi_call("dpmpb_mpc_forward", out, vmap_method="sequential")(weights, start, u, sizes=size)


def backward(
    weights: jax.Array, start: jax.Array, records: jax.Array, k: jax.Array, dy: jax.Array, size: np.ndarray
) -> jax.Array:
    """d(loss)/d(u_seq) `(N, U)` of candidate `k` from its records, given d(loss)/d(outputs) `dy` `(N, N_y)`."""
    out = jax.ShapeDtypeStruct((records.shape[1], int(size[0])), jnp.float32)
    return jax.ffi.ffi_call("dpmpb_mpc_backward", out, vmap_method="sequential")(
        weights, start, records, jnp.asarray(k, jnp.int32), dy, sizes=size
    )
