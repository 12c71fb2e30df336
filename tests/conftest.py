"""Shared fixtures: synthetic datasets with a known answer and models trained on them once per session.

The numeric one: a point mass carrying four masses. The image one: the camera plant under three drags, seen only
through 64 x 64 frames. The autoencoder's defaults were chosen on frames of seed 0 and the camera plant's
`train.pb_l2` on datasets of seeds 1 and 2 (benchmarks/README.md); the tests' data are seed 5, looked at by no choice.
"""

from __future__ import annotations

import ctypes.util
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if ctypes.util.find_library("EGL"):  # headless offscreen rendering (Debian libegl1 libegl-mesa0; scripts/test.sh)
    os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from dpmpb import synthetic
from dpmpb.data import load_dataset
from dpmpb.trainer import train

TRAIN_OVERRIDES = {"epochs": 40, "seed": 0}


@pytest.fixture(scope="session")
def syn_root(tmp_path_factory):
    """DATA/<mass>/<episode>.csv for the four synthetic masses, random inputs."""
    return synthetic.make_dataset(tmp_path_factory.mktemp("syn") / "data", episodes=6, steps=300, seed=0)


@pytest.fixture(scope="session")
def syn_config():
    return synthetic.config(train=TRAIN_OVERRIDES)


@pytest.fixture(scope="session")
def syn_dataset(syn_root, syn_config):
    return load_dataset(syn_root, syn_config)


@pytest.fixture(scope="session")
def syn_model(syn_dataset, syn_config):
    """A DPMPB trained on the synthetic masses (structure selection included)."""
    return train(syn_dataset, syn_config)


IMAGE_TRAIN = {"epochs": 40, "seed": 0}


@pytest.fixture(scope="session")
def img_root(tmp_path_factory):
    """DATA/<drag>/<episode>.npz: the camera plant under three drags, 64 x 64 frames, held random forces."""
    return synthetic.make_image_dataset(tmp_path_factory.mktemp("img") / "data", episodes=5, steps=150, seed=5)


@pytest.fixture(scope="session")
def img_config():
    return synthetic.image_config(train=IMAGE_TRAIN)


@pytest.fixture(scope="session")
def img_model(img_root, img_config):
    """A DPMPB seeing the camera plant only through its frames: autoencoder, structure selection, PB."""
    return train(load_dataset(img_root, img_config), img_config)
