"""Milliseconds per STM control step on SPEC section 13's presets, beside the PyTorch reference in the same run.

    python benchmarks/control.py --preset light      # one JSON line: preset, ms_per_step, torch_ms_per_step, ratio

The network is the SPEC's (`s` = 27 in signals of 8, 8, 2, 9; `u` = 8; `p` = 8; 128 units everywhere; float32,
random weights), the objective a sum of squared errors to a fixed random reference on all of `s`, the LSTM state
zero, `N_burn` = 0, normalisation the identity, controls clipped to [-1, 1], warm start from the shifted solution.
A step is one `Controller.step` call as a user makes it (conversions included), after compilation; the figure is
the median over `--steps` steps. The reference, `../shared/bench/torch_reference.py` (best of 1 and 2 threads), is
run in the same invocation so that the ratio compares the two under the same machine load.

    python benchmarks/control.py --preset light --period-ms 10   # steps paced at 100 Hz, as a control loop runs

    python benchmarks/control.py --preset light --restarts 8   # the search from 8 random starts besides the warm one

`--restarts K` sets `control.restarts` (the reference has no restarts: its figure is one start's, so the ratio
then says what K + 1 starts cost against one start of the reference).

`--period-ms P` starts a step every P ms and sleeps in between, as a loop at a fixed rate does (the reference still
runs back to back): after the idle time a step finds colder caches and sleeping threads, and takes longer
(`benchmarks/README.md`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

PRESETS = {"light": (8, 4, 3), "heavy": (10, 10, 10)}  # horizon, learning rates, epochs
SIGNALS = {"l": 8, "f": 8, "theta": 2, "F": 9}
TORCH_REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "bench" / "torch_reference.py"


def build(preset: str, seed: int = 0, restarts: int = 0):
    """(controller, observed state) for `preset`."""
    import jax
    import numpy as np

    from dpmpb import network
    from dpmpb.config import config_from_dict
    from dpmpb.control import Controller
    from dpmpb.data import Normalizer
    from dpmpb.model import Model, make_layout

    horizon, n_batch, n_epoch = PRESETS[preset]
    rng = np.random.default_rng(seed)
    terms = [
        {"term": "target", "signal": name, "norm": "squared", "ref": (0.1 * rng.standard_normal((horizon, d))).tolist()}
        for name, d in SIGNALS.items()
    ]
    control = {
        "horizon": horizon,
        "n_batch": n_batch,
        "n_epoch": n_epoch,
        "gamma_max": 1.0,
        "restarts": restarts,
        "objective": terms,
    }
    raw = {
        "signals": [{"name": n, "kind": "state", "dim": d} for n, d in SIGNALS.items()]
        + [{"name": "u", "kind": "control", "dim": 8, "min": -1.0, "max": 1.0}],
        "model": {"pb_dim": 8, "units": [128] * 8},
        "control": control,
    }
    cfg = config_from_dict(raw, f"benchmark preset {preset}")
    outputs = list(SIGNALS)
    layout = make_layout(cfg, outputs)
    dim = cfg.s_dim + cfg.u_dim
    model = Model(
        config=cfg,
        params=network.init_params(jax.random.PRNGKey(seed), layout),
        normalizer=Normalizer(np.zeros(dim, np.float32), np.ones(dim, np.float32)),
        pb=np.zeros((1, 8), np.float32),
        episodes=["bench"],
        episode_classes=["bench"],
        p=np.zeros(8, np.float32),
        structure="STM",
        outputs=outputs,
        losses={},
    )
    return Controller(model), np.zeros(cfg.s_dim, np.float32)


def time_ours(preset: str, steps: int, period_ms: float = 0.0, restarts: int = 0) -> tuple[float, float, float]:
    """(median ms per control step, mean epochs computed per step, seconds of the first step: compilation).

    `period_ms` > 0: a step starts every `period_ms` (sleeping in between); 0: back to back.
    """
    import numpy as np

    ctrl, s = build(preset, restarts=restarts)
    start = time.perf_counter()
    ctrl.step(None, s)
    compile_s = time.perf_counter() - start
    for _ in range(4):  # settle
        ctrl.step(None, s)
    times, epochs = [], []
    due = time.perf_counter()
    for _ in range(steps):
        if period_ms > 0:
            due += period_ms / 1e3
            time.sleep(max(0.0, due - time.perf_counter()))
        start = time.perf_counter()
        out = ctrl.step(None, s)
        times.append(time.perf_counter() - start)
        epochs.append(out.epochs)
    return 1e3 * float(np.median(times)), float(np.mean(epochs)), compile_s


def time_torch(preset: str, steps: int) -> float | None:
    """Best median of the reference at 1 and 2 threads (ms), or None where it cannot run."""
    if not TORCH_REFERENCE.is_file():
        return None
    best = None
    for threads in (1, 2):
        cmd = [sys.executable, str(TORCH_REFERENCE), "--preset", preset, "--threads", str(threads)]
        out = subprocess.run([*cmd, "--steps", str(steps)], capture_output=True, text=True, check=True)
        ms = json.loads(out.stdout.strip().splitlines()[-1])["ms_per_step"]
        best = ms if best is None else min(best, ms)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=list(PRESETS), default="light")
    ap.add_argument("--steps", type=int, default=200, help="timed control steps (at least 100 for the record)")
    ap.add_argument("--no-torch", action="store_true", help="skip the PyTorch reference")
    ap.add_argument("--period-ms", type=float, default=0.0, help="start a step every this many ms (0: back to back)")
    ap.add_argument("--restarts", type=int, default=0, help="control.restarts: random starts besides the warm one")
    args = ap.parse_args()
    if args.restarts < 0:
        ap.error(f"--restarts must be 0 or more, not {args.restarts}")
    if args.period_ms < 0:
        ap.error(f"--period-ms must be 0 (back to back) or a positive period in ms, not {args.period_ms}")
    from dpmpb import native

    ms, epochs, compile_s = time_ours(args.preset, args.steps, args.period_ms, args.restarts)
    torch_ms = None if args.no_torch else time_torch(args.preset, max(100, args.steps // 2))
    row = {
        "preset": args.preset,
        "ms_per_step": round(ms, 3),
        "torch_ms_per_step": torch_ms,
        "ratio": None if torch_ms is None else round(torch_ms / ms, 2),
        "restarts": args.restarts,
        "epochs_per_step": epochs,
        "compile_s": round(compile_s, 2),
        "native": native.available(),
        "threads": native.threads(),
        "contended": native.contended(),  # times the kernels fell back to one thread for 200 ms (a busy CPU)
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    if args.period_ms > 0:
        row["period_ms"] = args.period_ms
    print(json.dumps(row))


if __name__ == "__main__":
    main()
