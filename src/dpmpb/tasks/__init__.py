"""Simulated robots of the paper's experiments, each a Gymnasium `Env` with named conditions.

    env = dpmpb.tasks.make("hand", condition="hammer")
    config = dpmpb.tasks.task_config("hand")      # signals, model, train, control objective, env mapping

Every task module provides `CONDITIONS` (trained conditions), `UNSEEN` (conditions held back for
generalisation tests), `DEFAULT_CONDITION` and `make(condition=..., **kwargs) -> gymnasium.Env`.
Its observation vector is laid out as its config's `env.observation` says, its action vector as
`env.action` says, in the units and ranges of the config's signals.
"""

from __future__ import annotations

import ctypes.util
import importlib
import os
from importlib import resources
from types import ModuleType
from typing import Any

from dpmpb.config import Config, config_from_dict
from dpmpb.errors import ConfigError


def _headless_gl() -> None:
    """Choose EGL for MuJoCo's offscreen rendering on a machine without a display, before any robot imports MuJoCo.

    MuJoCo's default backend (GLFW) needs a display; EGL (Debian `libegl1 libegl-mesa0`) renders without one, on the
    GPU or on Mesa's CPU rasteriser. A `MUJOCO_GL` the user set is kept, and so is the default where there is a
    display (`DISPLAY` or `WAYLAND_DISPLAY`) or no EGL library.
    """
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return
    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"


_headless_gl()

TASKS = ("hand", "wheeled", "balance", "arm", "cloth", "musclearm")
GYM_IDS = {
    "dpmpb/Hand-v0": "dpmpb.tasks.hand:make",
    "dpmpb/Wheeled-v0": "dpmpb.tasks.wheeled:make",
    "dpmpb/Balance-v0": "dpmpb.tasks.balance:make",
    "dpmpb/Arm-v0": "dpmpb.tasks.arm:make",
    "dpmpb/Cloth-v0": "dpmpb.tasks.cloth:make",
    "dpmpb/MuscleArm-v0": "dpmpb.tasks.musclearm:make",
    "dpmpb/PointMass-v0": "dpmpb.synthetic:make",
}
"""Gymnasium ids of the simulated robots (`gymnasium.make("dpmpb/Hand-v0", condition="hammer")`)."""


def _register() -> None:
    import gymnasium

    for env_id, entry in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=entry, disable_env_checker=True)


_register()


def task_module(task: str) -> ModuleType:
    """The module `dpmpb.tasks.<task>`; a `ConfigError` naming the known tasks otherwise."""
    if task not in TASKS:
        raise ConfigError(f"unknown task {task!r}; tasks are {', '.join(TASKS)}")
    return importlib.import_module(f"dpmpb.tasks.{task}")


def conditions(task: str, unseen: bool = False) -> tuple[str, ...]:
    """The task's trained conditions (or, with `unseen`, those held back)."""
    mod = task_module(task)
    return tuple(mod.UNSEEN if unseen else mod.CONDITIONS)


def make(task: str, condition: str | None = None, **kwargs: Any):
    """A new environment of `task` in `condition` (default: the task's default condition)."""
    mod = task_module(task)
    return mod.make(condition or mod.DEFAULT_CONDITION, **kwargs)


def task_config(task: str) -> Config:
    """The ready config shipped with `task` (`dpmpb/tasks/configs/<task>.yaml`)."""
    import yaml

    task_module(task)
    text = resources.files("dpmpb.tasks").joinpath("configs", f"{task}.yaml").read_text()
    return config_from_dict(yaml.safe_load(text), f"dpmpb/tasks/configs/{task}.yaml")
