"""Regenerate the golden model and its expected predictions (only when the format or the network changes on purpose).

python tests/golden/make_golden.py
"""

import tempfile
from pathlib import Path

import numpy as np

from dpmpb import synthetic
from dpmpb.data import load_dataset
from dpmpb.modelfile import load_model, save_model
from dpmpb.trainer import train

HERE = Path(__file__).parent

with tempfile.TemporaryDirectory() as tmp:
    root = synthetic.make_dataset(Path(tmp) / "d", episodes=2, steps=60, seed=7)
    cfg = synthetic.config(model={"units": [8] * 8}, train={"epochs": 3, "structure": "STM"})
    save_model(train(load_dataset(root, cfg), cfg), HERE / "model.safetensors")
model = load_model(HERE / "model.safetensors")
x = synthetic.rollout(1.4, 40, np.random.default_rng(3))
np.savez(HERE / "expected.npz", x=x, simulate=model.simulate(x), one_step=model.one_step(x))
