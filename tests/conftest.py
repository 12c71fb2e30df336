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
