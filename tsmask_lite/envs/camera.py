"""Camera observables that keep their MuJoCo ``Camera`` from frame to frame.

``dm_control``'s ``MJCFCamera`` observable calls ``physics.render`` every step, which builds a new
``Camera`` (and allocates a fresh ``mjvScene`` for up to 10,000 geoms) for every image and frees it
again. At 64 x 64 that set-up costs more than the drawing: on this machine one front-camera frame
took 4.4-6.3 ms through ``physics.render`` and 0.7-1.8 ms from a kept ``Camera`` (same pixels,
byte for byte). ``CachedCamera`` makes one ``Camera`` per physics binding (once per episode) and
reuses it; ``python -m tsmask_lite.envs.bench`` measures the whole step.
"""

from __future__ import annotations

import numpy as np
from dm_control.composer.observation import observable
from dm_control.mujoco.engine import Camera


class CachedCamera(observable.MJCFCamera):
    """An ``MJCFCamera`` (RGB, no depth or segmentation) that renders through one kept ``Camera``."""

    def _callable(self, physics):
        camera = Camera(physics, height=self._height, width=self._width,
                        camera_id=self._mjcf_element.full_identifier)

        def get_observation() -> np.ndarray:
            return np.atleast_3d(camera.render(scene_option=self._scene_option,
                                               render_flag_overrides=self._render_flag_overrides))

        return get_observation
