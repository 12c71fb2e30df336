"""Shared fixtures: synthetic datasets with a known answer and models trained on them once per session.

The numeric one: a point mass carrying four masses. The image one: the camera plant under three drags, seen only
through 64 x 64 frames. The hand one: the flexible hand, empty or holding the hammer. The autoencoder's defaults were
chosen on frames of seed 0 and the camera plant's `train.pb_l2` on datasets of seeds 1 and 2 (benchmarks/README.md);
the tests' data are seed 5, looked at by no choice.
"""

from __future__ import annotations

import ctypes.util
import fcntl
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MPLBACKEND", "Agg")
if ctypes.util.find_library("EGL"):  # headless offscreen rendering (Debian libegl1 libegl-mesa0; scripts/test.sh)
    os.environ.setdefault("MUJOCO_GL", "egl")

import pytest

from dpmpb import synthetic
from dpmpb.data import load_dataset
from dpmpb.modelfile import load_model, save_model
from dpmpb.trainer import train


def trained_once(tmp_path_factory, name: str, make):
    """`make()`'s model, trained by one of the test run's workers and loaded from its model file by the others.

    Under pytest-xdist every worker runs the session fixtures itself, so each of the run's workers would train the
    same model again (a minute each); the first one to ask trains it and saves it into the folder the run's
    workers share, while the others wait on a lock and load the file (the model file's round trip keeps
    everything, tests/test_modelfile.py). Without workers (DPMPB_TEST_WORKERS=0) it just trains.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return make()
    shared = tmp_path_factory.getbasetemp().parent  # this run's folder, above the workers' own
    path = shared / f"{name}.safetensors"
    with open(shared / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if path.exists():
            return load_model(path)
        model = make()
        save_model(model, path)
        return model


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
def syn_model(syn_dataset, syn_config, tmp_path_factory):
    """A DPMPB trained on the synthetic masses (structure selection included)."""
    return trained_once(tmp_path_factory, "syn_model", lambda: train(syn_dataset, syn_config))


IMAGE_TRAIN = {"epochs": 40, "seed": 0}


@pytest.fixture(scope="session")
def img_root(tmp_path_factory):
    """DATA/<drag>/<episode>.npz: the camera plant under three drags, 64 x 64 frames, held random forces."""
    return synthetic.make_image_dataset(tmp_path_factory.mktemp("img") / "data", episodes=5, steps=150, seed=5)


@pytest.fixture(scope="session")
def img_config():
    return synthetic.image_config(train=IMAGE_TRAIN)


@pytest.fixture(scope="session")
def img_model(img_root, img_config, tmp_path_factory):
    """A DPMPB seeing the camera plant only through its frames: autoencoder, structure selection, PB."""
    return trained_once(tmp_path_factory, "img_model", lambda: train(load_dataset(img_root, img_config), img_config))


HAND_OBJECTS = ("none", "hammer")
"""The hand's conditions in the session's hand model: the empty hand and the hammer."""
HAND_DATA = {"episodes": 3, "steps": 200}
HAND_TRAIN = {"epochs": 20, "structure": "STM", "seed": 0}
"""The hand model's training: 20 epochs, the structure fixed at STM (the paper's result, and what selection gives in the
quick hand experiment, tests/experiments/test_hand.py; selecting it here would cost its select_epochs again)."""


@pytest.fixture(scope="session")
def hand_root(tmp_path_factory):
    """DATA/<object>/ep*.parquet: the flexible hand holding each of `HAND_OBJECTS`, random motion around the grasp.

    The hand experiment's `grasp_motion` (`dpmpb ros sim --motion return --step 0.05`): with plain uniform or held
    draws the muscle targets random-walk away from the grasp, every episode into its own corner, and a model of this
    size did not tell the hammer from the empty hand offline (docs/ros.md).
    """
    from dpmpb.collect import collect
    from dpmpb.experiments.hand import grasp_motion
    from dpmpb.tasks import task_config

    root = tmp_path_factory.mktemp("hand") / "data"
    cfg = task_config("hand")
    for i, obj in enumerate(HAND_OBJECTS):
        n = HAND_DATA["episodes"]
        factory = lambda k, i=i: grasp_motion(cfg, seed=100 * i + k)
        collect("dpmpb.tasks.hand:make", cfg, obj, n, HAND_DATA["steps"], root, factory, seed=10 * i)
    return root


@pytest.fixture(scope="session")
def hand_config():
    from dpmpb.config import config_from_dict
    from dpmpb.tasks import task_config

    raw = task_config("hand").model_dump(mode="json")
    raw["train"].update(HAND_TRAIN)
    return config_from_dict(raw)


@pytest.fixture(scope="session")
def hand_model(hand_config, tmp_path_factory, request):
    """A DPMPB of the flexible hand (the shipped network size) that recognises the hammer: ROS, recognition tests.

    Its data (`hand_root`) are recorded only by the worker that trains it.
    """

    def make():
        return train(load_dataset(request.getfixturevalue("hand_root"), hand_config), hand_config)

    return trained_once(tmp_path_factory, "hand_model", make)


@pytest.fixture
def virtual_gamepad():
    """A gamepad that exists only in SDL (the library pygame reads joysticks with): set its axes and buttons.

    Attached through SDL's virtual-joystick API in pygame's own SDL library, so the code under test opens it with
    pygame as it would a real pad, headless.
    """
    import ctypes
    import glob

    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    pygame = pytest.importorskip("pygame")
    found = glob.glob(os.path.join(os.path.dirname(pygame.__file__), "..", "pygame.libs", "libSDL2-2*"))
    sdl = ctypes.CDLL(found[0] if found else "libSDL2-2.0.so.0")
    pygame.display.init()
    pygame.joystick.init()
    sdl.SDL_JoystickOpen.restype = ctypes.c_void_p
    index = sdl.SDL_JoystickAttachVirtual(0, 6, 12, 0)  # a plain joystick: 6 axes, 12 buttons, no hat
    assert index >= 0, "SDL could not attach a virtual joystick"
    handle = ctypes.c_void_p(sdl.SDL_JoystickOpen(index))

    class Pad:
        def set_axis(self, axis, value):
            sdl.SDL_JoystickSetVirtualAxis(handle, axis, ctypes.c_int16(round(max(-1.0, min(1.0, value)) * 32767)))

        def set_button(self, button, pressed):
            sdl.SDL_JoystickSetVirtualButton(handle, button, ctypes.c_uint8(int(pressed)))

    yield Pad()
    sdl.SDL_JoystickClose(handle)
    sdl.SDL_JoystickDetachVirtual(index)
    pygame.joystick.quit()
