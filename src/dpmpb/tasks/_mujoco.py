"""What the simulated robots share: offscreen rendering of their MuJoCo scene."""

from __future__ import annotations

from typing import ClassVar

import mujoco
import numpy as np

from dpmpb.errors import RobotError


class Rendering:
    """`render()` and `close()` for a Gymnasium env with `model`, `data` and `render_mode` (`None` or "rgb_array").

    Headless machines need an OpenGL backend: `MUJOCO_GL=egl` (Debian `libegl1 libegl-mesa0`) set before MuJoCo is
    imported. A robot sets `RENDER_SIZE` and `_camera()`.
    """

    RENDER_SIZE: ClassVar[tuple[int, int]] = (480, 640)
    """(height, width) of a rendered image."""
    _renderer: mujoco.Renderer | None = None

    def _camera(self) -> str | mujoco.MjvCamera:
        """The camera to render from: a camera of the model by name, or a free camera."""
        raise NotImplementedError

    def render(self):
        """An RGB image `(height, width, 3)` uint8 in `rgb_array` mode; None otherwise."""
        if self.render_mode != "rgb_array":
            return None
        return self.frame()

    def frame(self) -> np.ndarray:
        """The camera's current image `(height, width, 3)` uint8, whatever the render mode.

        A camera robot observes it every step; one renderer per env, made on first use.
        """
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, *self.RENDER_SIZE)
            except mujoco.FatalError as err:
                raise RobotError(
                    f"{type(self).__name__}: cannot render offscreen ({err}). On a machine without a display set "
                    "MUJOCO_GL=egl before importing mujoco (Debian packages libegl1 libegl-mesa0)"
                ) from None
        self._renderer.update_scene(self.data, self._camera())
        return self._renderer.render()

    def close(self) -> None:
        """Free the renderer."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
