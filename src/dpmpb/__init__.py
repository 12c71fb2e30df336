"""dpmpb: Deep Predictive Model with Parametric Bias.

The public API (imported lazily, so that `dpmpb --help` starts fast)::

    config = dpmpb.load_config("config.yaml")
    dataset = dpmpb.load_dataset("data/", config)
    model = dpmpb.train(dataset, config)
    dpmpb.save_model(model, "model.safetensors")
    model = dpmpb.load_model("model.safetensors")
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_API = {
    "Config": "dpmpb.config",
    "load_config": "dpmpb.config",
    "save_config": "dpmpb.config",
    "Dataset": "dpmpb.data",
    "Episode": "dpmpb.data",
    "load_dataset": "dpmpb.data",
    "load_episode": "dpmpb.data",
    "write_episode": "dpmpb.data",
    "train": "dpmpb.trainer",
    "structure_selection": "dpmpb.trainer",
    "Model": "dpmpb.model",
    "save_model": "dpmpb.modelfile",
    "load_model": "dpmpb.modelfile",
    "fit_pb": "dpmpb.online",
    "Reporter": "dpmpb.progress",
    "DpmpbError": "dpmpb.errors",
}

__all__ = [*sorted(_API), "__version__"]


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'dpmpb' has no attribute {name!r}")
