"""The body camera in MuJoCo: offscreen grey frames of the MJCF camera ``downcam``.

``--localization vision-render`` renders what the downward camera (``cfg.camera``, placed by
:func:`qr01.sim.model.vehicle_xml`) sees at the camera rate and hands the frames to
:func:`qr01.localization.pose.localize` (:class:`qr01.sim.vision.VisionRenderSource`). The
floor shows map.png (:func:`qr01.sim.vision.floor_map`); the inclined planes stay plain. The
vehicle's own legs and pads are rendered too, so they hide tags as they would.

Rendering needs an OpenGL context (EGL or OSMesa, see :mod:`qr01.sim.gl`).
"""

from __future__ import annotations

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.config.schema import CameraConfig

__all__ = ["CameraRenderer", "renderable"]


def renderable(camera: CameraConfig) -> str | None:
    """Why MuJoCo cannot render ``camera`` exactly, or None: its pinhole has square pixels, the
    principal point at the image centre and no distortion."""
    w, h = camera.image_width_px, camera.image_height_px
    if abs(camera.fx_px - camera.fy_px) > 1e-6:
        return f"fx ({camera.fx_px}) != fy ({camera.fy_px})"
    if abs(camera.cx_px - (w - 1) / 2.0) > 1e-6 or abs(camera.cy_px - (h - 1) / 2.0) > 1e-6:
        return "the principal point is not the image centre"
    if any(camera.distortion):
        return "the lens has distortion"
    return None


class CameraRenderer:
    """Grey frames of the model's ``downcam`` through a private offscreen GL context.

    Parameters
    ----------
    model : mujoco.MjModel
        With the ``downcam`` camera (and usually the ``tagmap`` floor texture).
    camera : CameraConfig
        Image size; MuJoCo's pinhole has square pixels and the principal point at the image
        centre, so ``fx == fy`` and ``(cx, cy) == ((W - 1) / 2, (H - 1) / 2)`` are required,
        and no distortion.
    backend : str, optional
        GL backend (default :func:`qr01.sim.gl.gl_backend`).

    Raises
    ------
    ValueError
        For a camera MuJoCo cannot render exactly (:func:`renderable`).
    """

    def __init__(self, model: mujoco.MjModel, camera: CameraConfig, backend: str | None = None):
        from qr01.sim.gl import OffscreenRenderer

        why = renderable(camera)
        if why is not None:
            raise ValueError(f"MuJoCo cannot render this camera: {why}")
        w, h = camera.image_width_px, camera.image_height_px
        self.size = (w, h)
        self._r = OffscreenRenderer(model, self.size, backend, max_user_geoms=16)
        self._r.option.geomgroup[:] = (1, 1, 1, 1, 0, 0)  # world, vehicle, tag map, visual
        # no shadows (an indoor floor lit from everywhere; they also cost 60 % of a frame
        # under llvmpipe) and no sky (the camera looks down)
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self._r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
        self._cam = mujoco.MjvCamera()
        self._cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._cam.fixedcamid = model.camera("downcam").id

    def render_gray(self, data: mujoco.MjData) -> NDArray[np.uint8]:
        """The camera's frame at ``data``'s state: uint8 (H, W), row 0 at the image top."""
        rgb = self._r.render(data.qpos, self._cam, self.size)
        # ITU-R BT.601 luma, as cv2.cvtColor(RGB2GRAY)
        g = rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114
        return np.clip(np.rint(g), 0, 255).astype(np.uint8)

    def close(self) -> None:
        self._r.close()
