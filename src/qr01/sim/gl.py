"""Offscreen OpenGL for MuJoCo on machines with or without a GPU.

MuJoCo renders through OpenGL. On a machine without a GPU or a display the context comes from
Mesa's software rasteriser (llvmpipe) through EGL (Debian ``libegl1`` + ``libegl-mesa0`` +
``libgl1-mesa-dri``) or OSMesa (``libosmesa6``). :func:`gl_backend` picks ``MUJOCO_GL`` when it
names one of ``egl``, ``osmesa`` or ``glfw`` (a real window system), ``egl`` otherwise; if EGL
fails, OSMesa is tried. ``mujoco`` chooses its own default context class when it is first
imported, which the simulator does long before this module, so this module creates its GL
context itself (:func:`make_context`) instead of going through :class:`mujoco.Renderer`; no
environment variable needs to be set before the program starts.

Used by the run video (:mod:`qr01.sim.render`) and the rendered camera
(:mod:`qr01.sim.camera_render`); nothing imports it unless a run renders.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.sim.scene import add_sky

BACKENDS = ("egl", "osmesa", "glfw")
VIDEO_SIZE = (640, 360)  # width, height (px)
SNAPSHOT_SIZE = (960, 540)


def gl_backend() -> str:
    """The OpenGL platform to render with: ``MUJOCO_GL`` if it names one we support, else egl."""
    name = os.environ.get("MUJOCO_GL", "").strip().lower()
    return name if name in BACKENDS else "egl"


def _context_class(backend: str) -> type:
    """MuJoCo's GLContext class for a backend (importing it points PyOpenGL at the platform)."""
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise ValueError(f"unknown GL backend {backend!r}; expected one of {BACKENDS}")
    return GLContext


class RenderError(RuntimeError):
    """No OpenGL context could be made; the message says what to install."""


def make_context(width: int, height: int, backend: str | None = None) -> tuple[Any, str]:
    """An offscreen GL context of at least ``width`` x ``height`` px and the backend used.

    Tries ``backend`` (default :func:`gl_backend`), then OSMesa if that was EGL.

    Raises
    ------
    RenderError
        When no backend works (e.g. the Mesa packages are missing).
    """
    first = backend or gl_backend()
    tried = [first] + (["osmesa"] if first == "egl" else [])
    preset = os.environ.get("PYOPENGL_PLATFORM")
    errors = []
    for name in tried:
        try:
            return _context_class(name)(width, height), name
        except Exception as err:  # ImportError, EGL or OSMesa errors, missing libraries
            errors.append(f"{name}: {type(err).__name__}: {err}")
            if preset is None:  # mujoco.egl set it: let the next backend set its own
                os.environ.pop("PYOPENGL_PLATFORM", None)
    raise RenderError(
        "no offscreen OpenGL context ("
        + "; ".join(errors)
        + "). On Debian install libegl1 libgl1-mesa-dri (EGL) or libosmesa6 (OSMesa), "
        "see scripts/system-deps.sh; MUJOCO_GL picks the backend."
    )


class OffscreenRenderer:
    """Renders a model's scene into RGB arrays through a private offscreen GL context.

    Parameters
    ----------
    model : mujoco.MjModel
        Only read. The image size is limited by ``model.vis.global_.offwidth/offheight``.
    size : tuple of 2 int
        Largest (width, height) that :meth:`render` will be asked for (px).
    backend : {"egl", "osmesa", "glfw"}, optional
        Default :func:`gl_backend`.
    max_user_geoms : int
        Room for scene aids on top of the model's geoms.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        size: tuple[int, int] = SNAPSHOT_SIZE,
        backend: str | None = None,
        max_user_geoms: int = 300,
    ):
        w, h = size
        if w > model.vis.global_.offwidth or h > model.vis.global_.offheight:
            raise ValueError(f"image {w}x{h} exceeds the model's offscreen buffer")
        # a private copy, so that render-only settings never touch the simulation's model
        self.model = model = copy.copy(model)
        # coarser built-in spheres and cylinders: the 64 ToF points cost a third of a frame
        # under llvmpipe at MuJoCo's default 28 x 16, and look the same at 12 x 8
        model.vis.quality.numslices, model.vis.quality.numstacks = 12, 8
        self._gl, self.backend = make_context(w, h, backend)
        self._gl.make_current()
        self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self.scene = mujoco.MjvScene(model, maxgeom=model.ngeom + max_user_geoms)
        # the floor's 5 % reflectance doubles the cost under llvmpipe for little to see
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = (1, 1, 0, 1, 0, 0)  # world, vehicle, visual-only (crank)
        self._data = mujoco.MjData(model)

    def render(
        self,
        qpos: NDArray[np.float64],
        camera: mujoco.MjvCamera,
        size: tuple[int, int] = VIDEO_SIZE,
        decorate: Callable[[mujoco.MjvScene], None] | None = None,
        overlay: tuple[str, str, str] | None = None,
    ) -> NDArray[np.uint8]:
        """One image of the model at ``qpos``.

        Parameters
        ----------
        qpos : ndarray, shape (nq,)
            Generalised positions (copied into the renderer's own MjData).
        camera : mujoco.MjvCamera
        size : tuple of 2 int
            (width, height) in px.
        decorate : callable, optional
            Adds user geoms to the scene (see :func:`add_sphere` and friends).
        overlay : tuple of 3 str, optional
            Top-left title and values (two columns, lines separated by newlines) and a
            bottom-left note.

        Returns
        -------
        ndarray of uint8, shape (height, width, 3)
        """
        m, d = self.model, self._data
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_camlight(m, d)
        self._gl.make_current()
        mujoco.mjv_updateScene(
            m, d, self.option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
        )
        if camera.type == mujoco.mjtCamera.mjCAMERA_FREE:
            add_sky(self.scene, camera)
        if decorate is not None:
            decorate(self.scene)
        rect = mujoco.MjrRect(0, 0, *size)
        mujoco.mjr_render(rect, self.scene, self._con)
        if overlay is not None:
            font = mujoco.mjtFont.mjFONT_NORMAL
            title, values, note = overlay
            mujoco.mjr_overlay(
                font, mujoco.mjtGridPos.mjGRID_TOPLEFT, rect, title, values, self._con
            )
            mujoco.mjr_overlay(font, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, rect, note, "", self._con)
        rgb = np.empty((size[1], size[0], 3), dtype=np.uint8)
        mujoco.mjr_readPixels(rgb, None, rect, self._con)
        return np.flipud(rgb)

    def close(self) -> None:
        """Free the GL resources (the renderer is unusable afterwards)."""
        if self._gl is not None:
            self._gl.make_current()
            self._con.free()
            self._gl.free()
            self._gl = None
