"""Image signals' cost: encoding one 64 x 64 frame inside a control step, and training the autoencoder.

    python benchmarks/images.py encode          # one JSON line: encode_ms, controller_ms, step_ms (medians)
    python benchmarks/images.py train           # one JSON line: seconds per epoch on 2000 frames, reconstruction

`encode`: the run time's per-step work for a camera robot of the arm experiment's shape (image `z`, 64 x 64 x 3,
latent 16; control `theta_ref` 7; CTM, 2-D PB; the default autoencoder widths and a 50-20-10 network, random
weights): `encode_ms` is `Autoencoder.encode` of one frame, `step_ms` the whole sensing and control step the run
time makes (`images.sensed_state`: the frame resized if needed and encoded, then `Controller.step`: the LSTM
state advanced and the CTM's forward pass), `controller_ms` the controller alone. `--structure STM` times a learned
MPC on the same signals instead (horizon 8, 4 learning rates, 3 epochs, a target on z). Medians over `--steps`
calls after compilation.

`train`: `fit` of the default autoencoder on `--frames` (2000, the arm experiment's ~120 episodes of ~17 steps)
64 x 64 frames of the camera plant, `--epochs` epochs; seconds of the first epoch (compilation included) and the
median of the others, the total, and the reconstruction MSE of 200 held-out frames against their mean frame's.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))

from online import median_ms


def arm_like_model(structure: str):
    """A model of the arm experiment's shape with random weights and an untrained autoencoder."""
    import jax

    from dpmpb import network
    from dpmpb.autoencoder import AELayout, Autoencoder, init_params
    from dpmpb.config import config_from_dict
    from dpmpb.data import Normalizer
    from dpmpb.model import Model, make_layout

    raw = {
        "signals": [
            {"name": "z", "kind": "image", "size": [64, 64], "latent": 16},
            {"name": "theta_ref", "kind": "control", "dim": 7, "min": -1.5, "max": 1.5},
        ],
        "model": {"pb_dim": 2},
        "control": {"objective": [{"term": "target", "signal": "z", "ref": 0.0}]},
    }
    cfg = config_from_dict(raw, "benchmark")
    outputs = ["z", "theta_ref"] if structure == "CTM" else ["z"]
    layout = make_layout(cfg, outputs)
    dim = cfg.s_dim + cfg.u_dim
    z = cfg.signal("z")
    ae_layout = AELayout.of(z, cfg.autoencoder)
    return Model(
        config=cfg,
        params=network.init_params(jax.random.PRNGKey(0), layout),
        normalizer=Normalizer(np.zeros(dim, np.float32), np.ones(dim, np.float32)),
        pb=np.zeros((6, 2), np.float32),
        episodes=[f"c/{i}" for i in range(6)],
        episode_classes=[f"c{i // 2}" for i in range(6)],
        p=np.zeros(2, np.float32),
        structure=structure,
        outputs=outputs,
        losses={},
        autoencoders={"z": Autoencoder(ae_layout, init_params(jax.random.PRNGKey(1), ae_layout))},
    )


def bench_encode(structure: str, steps: int) -> dict:
    from dpmpb import synthetic
    from dpmpb.control import Controller
    from dpmpb.images import sensed_state

    model = arm_like_model(structure)
    ae, cfg = model.autoencoders["z"], model.config
    frames = [synthetic.render_frame(q) for q in np.random.default_rng(0).uniform(-0.8, 0.8, (steps + 10, 2))]
    ctrl = Controller(model)
    numeric = np.zeros(0)
    state = [None]
    x_prev = np.zeros(cfg.s_dim + cfg.u_dim)
    it = iter(frames * 4)

    def step():
        s, _ = sensed_state(cfg, numeric, {"camera": next(it)}, model.autoencoders)
        out = ctrl.step(state[0], s, x_prev=x_prev)
        state[0] = out.state

    s0, _ = sensed_state(cfg, numeric, {"camera": frames[0]}, model.autoencoders)
    for _ in range(5):  # compile and settle
        ae.encode(frames[0][None])
        ctrl.step(None, s0, x_prev=x_prev)
        step()
    encode_ms = median_ms(lambda: ae.encode(next(it)[None]), steps)
    controller_ms = median_ms(lambda: ctrl.step(None, s0, x_prev=x_prev), steps)
    step_ms = median_ms(step, steps)
    return {
        "bench": "encode",
        "structure": structure,
        "frame": [64, 64, 3],
        "latent": 16,
        "widths": list(ae.layout.widths),
        "encode_ms": round(encode_ms, 3),
        "controller_ms": round(controller_ms, 3),
        "step_ms": round(step_ms, 3),
    }


def bench_train(n_frames: int, epochs: int) -> dict:
    from dpmpb import synthetic
    from dpmpb.autoencoder import AELayout, fit
    from dpmpb.config import AutoencoderConfig, config_from_dict
    from dpmpb.progress import Reporter

    rng = np.random.default_rng(0)
    frames = []
    while sum(len(f) for f in frames) < n_frames + 200:
        frames.append(synthetic.image_rollout(float(rng.choice([0.5, 1.0, 2.0])), 17, rng)[2])
    frames = np.concatenate(frames)[: n_frames + 200]
    held, train = frames[n_frames:], frames[:n_frames]
    cfg = AutoencoderConfig(epochs=epochs)
    sig = config_from_dict(
        {"signals": [{"name": "z", "kind": "image", "size": [64, 64], "latent": 16}, synthetic.CONFIG["signals"][2]]}
    ).signal("z")
    layout = AELayout.of(sig, cfg)
    stamps = []

    class Clock(Reporter):
        def __init__(self):
            super().__init__(None)

        def epochs(self, label, total):
            import contextlib

            @contextlib.contextmanager
            def ctx():
                yield lambda row: stamps.append(time.perf_counter())

            return ctx()

    start = time.perf_counter()
    ae, history = fit(train, layout, cfg, 0, Clock(), "bench")
    total = time.perf_counter() - start
    per_epoch = np.diff([start, *stamps])
    baseline = float(((held / 255.0 - train.mean(0) / 255.0) ** 2).mean())
    return {
        "bench": "train",
        "frames": n_frames,
        "epochs": epochs,
        "widths": list(cfg.widths),
        "batch": cfg.batch,
        "first_epoch_s": round(float(per_epoch[0]), 2),
        "epoch_s": round(float(np.median(per_epoch[1:])), 2) if epochs > 1 else None,
        "total_s": round(total, 1),
        "ms_per_frame": round(1e3 * float(np.median(per_epoch[1:])) / n_frames, 3) if epochs > 1 else None,
        "held_out_mse": round(float(ae.errors(held).mean()), 6),
        "mean_frame_mse": round(baseline, 6),
        "final_loss": round(history[-1]["loss"], 6),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bench", choices=["encode", "train"])
    ap.add_argument("--steps", type=int, default=300, help="encode: timed calls of each")
    ap.add_argument("--structure", choices=["CTM", "STM"], default="CTM", help="encode: the controller")
    ap.add_argument("--frames", type=int, default=2000, help="train: frames")
    ap.add_argument("--epochs", type=int, default=20, help="train: epochs")
    args = ap.parse_args()
    row = bench_encode(args.structure, args.steps) if args.bench == "encode" else bench_train(args.frames, args.epochs)
    print(json.dumps(row))


if __name__ == "__main__":
    main()
