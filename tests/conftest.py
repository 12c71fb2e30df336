"""Shared fixtures: a synthetic multi-mass dataset and a model trained on it once per session."""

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
