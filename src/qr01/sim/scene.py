"""What the pictures of a run draw besides the model: the ToF points, the estimated plane, a
sky, the chase camera that follows the vehicle, and the status text.

Drawn as user geoms of the MjvScene, not part of the model: every valid ToF zone as a small
sphere where perception placed the point (green when the plane fit used it, orange when it
rejected it, e.g. shadowed by a leg), a faint line from the sensor to each point, and the
estimated plane as a thin translucent blue disc. Used by the video (:mod:`qr01.sim.render`)
and the live viewer (:mod:`qr01.sim.view`).

Frames: world ENU, body FLU.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.ports import LegOutput

USED_RGBA = np.array([0.1, 0.85, 0.3, 1.0], dtype=np.float32)
REJECTED_RGBA = np.array([1.0, 0.5, 0.05, 1.0], dtype=np.float32)
RAY_ALPHA = 0.15
PLANE_RGBA = np.array([0.15, 0.5, 1.0, 0.35], dtype=np.float32)
POINT_RADIUS_M = 0.009
PLANE_RADIUS_M = 0.22
PLANE_HALF_THICKNESS_M = 0.002
SKY_RGBA = np.array([0.6, 0.68, 0.78, 1.0], dtype=np.float32)
SKY_DISTANCE_M = 60.0
PLANE_LIFT_M = 0.006  # above the fitted surface, so the disc does not z-fight the real plane
LEGEND = "green: zones in the fit   orange: rejected   blue: estimated plane"


def _next_geom(scene: mujoco.MjvScene) -> Any | None:
    if scene.ngeom >= scene.maxgeom:
        return None
    scene.ngeom += 1
    return scene.geoms[scene.ngeom - 1]


def _finish_geom(g: Any, emission: float = 0.0) -> None:
    """Scene aids cast no shadow and are drawn even if translucent."""
    g.castshadow = 0
    g.emission = emission
    g.category = mujoco.mjtCatBit.mjCAT_DECOR


def add_sphere(
    scene: mujoco.MjvScene, pos: NDArray[np.float64], radius: float, rgba: NDArray[np.float32]
) -> None:
    """A sphere at ``pos`` (world, m) of ``radius`` (m)."""
    g = _next_geom(scene)
    if g is not None:
        size = np.array([radius, 0.0, 0.0])
        eye = np.eye(3).ravel()
        mujoco.mjv_initGeom(
            g, mujoco.mjtGeom.mjGEOM_SPHERE, size, np.asarray(pos, float), eye, rgba
        )
        _finish_geom(g, emission=0.4)


def add_line(
    scene: mujoco.MjvScene,
    start: NDArray[np.float64],
    end: NDArray[np.float64],
    width_px: float,
    rgba: NDArray[np.float32],
) -> None:
    """A line from ``start`` to ``end`` (world, m), ``width_px`` pixels wide."""
    g = _next_geom(scene)
    if g is not None:
        mujoco.mjv_initGeom(
            g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba
        )
        mujoco.mjv_connector(
            g,
            mujoco.mjtGeom.mjGEOM_LINE,
            width_px,
            np.asarray(start, float),
            np.asarray(end, float),
        )
        _finish_geom(g)


def add_disc(
    scene: mujoco.MjvScene,
    centre: NDArray[np.float64],
    normal: NDArray[np.float64],
    radius: float,
    rgba: NDArray[np.float32],
) -> None:
    """A thin disc (cylinder) at ``centre`` perpendicular to ``normal`` (world frame, m)."""
    g = _next_geom(scene)
    if g is None:
        return
    quat = np.zeros(4)
    mujoco.mju_quatZ2Vec(quat, np.asarray(normal, float))
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    size = np.array([radius, PLANE_HALF_THICKNESS_M, 0.0])
    mujoco.mjv_initGeom(
        g, mujoco.mjtGeom.mjGEOM_CYLINDER, size, np.asarray(centre, float), mat, rgba
    )
    _finish_geom(g, emission=0.2)


def add_sky(scene: mujoco.MjvScene, camera: mujoco.MjvCamera) -> None:
    """A flat sky-coloured wall far behind the look-at point, facing a free camera.

    The model has no skybox, and MuJoCo clears to black: without this, any view that reaches
    the horizon shows a black band.
    """
    g = _next_geom(scene)
    if g is None:
        return
    az = math.radians(camera.azimuth)
    ahead = np.array([math.cos(az), math.sin(az), 0.0])
    side = np.array([-ahead[1], ahead[0], 0.0])
    mat = np.column_stack([side, np.array([0.0, 0.0, 1.0]), -ahead]).ravel()
    centre = np.asarray(camera.lookat, float) + SKY_DISTANCE_M * ahead
    size = np.array([4.0 * SKY_DISTANCE_M, 2.0 * SKY_DISTANCE_M, 0.1])
    mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_BOX, size, centre, mat, SKY_RGBA)
    _finish_geom(g, emission=0.5)


@dataclass(frozen=True)
class ZonePoints:
    """ToF points of one frame in the world frame, split by how the controller used them.

    Attributes
    ----------
    origin : ndarray, shape (3,)
        Sensor optical centre (world, m).
    used, rejected : ndarray, shape (k, 3)
        Valid zones the plane fit used, and valid zones it did not (world, m).
    """

    origin: NDArray[np.float64]
    used: NDArray[np.float64]
    rejected: NDArray[np.float64]


def zone_points(
    leg: LegOutput | None,
    origin_body: NDArray[np.float64],
    position: NDArray[np.float64],
    rotation: NDArray[np.float64],
) -> ZonePoints | None:
    """The zones' points as perception placed them (``leg.estimate.points_body``), in the
    world frame, split into those the plane fit used and those it did not; None without a
    leg-controller output or per-zone points.

    Parameters
    ----------
    leg : LegOutput or None
        The output whose estimate is drawn.
    origin_body : ndarray, shape (3,)
        Sensor optical centre in body FLU (m).
    position, rotation : ndarray, shape (3,) and (3, 3)
        Body origin (world, m) and world-from-body rotation.
    """
    split = None if leg is None else leg.estimate.split_points()
    if split is None:
        return None
    used, rejected = (position + pts @ rotation.T for pts in split)
    return ZonePoints(position + rotation @ origin_body, used, rejected)


def plane_disc(
    leg: LegOutput | None, position: NDArray[np.float64], rotation: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Centre and unit normal (world) of the estimated plane's disc, or None without one."""
    if leg is None or not leg.estimate.valid:
        return None
    n = rotation @ leg.estimate.normal
    n = n / np.linalg.norm(n)
    centre = position + rotation @ leg.estimate.point + PLANE_LIFT_M * n
    return centre, n


def decorate_tof(points: ZonePoints | None, disc: tuple[NDArray, NDArray] | None):
    """A scene decorator drawing ToF points, rays and the estimated plane."""

    def draw(scene: mujoco.MjvScene) -> None:
        if disc is not None:
            add_disc(scene, disc[0], disc[1], PLANE_RADIUS_M, PLANE_RGBA)
        if points is None:
            return
        for pts, rgba in ((points.used, USED_RGBA), (points.rejected, REJECTED_RGBA)):
            ray = rgba.copy()
            ray[3] = RAY_ALPHA
            for p in pts:
                add_line(scene, points.origin, p, 1.0, ray)
                add_sphere(scene, p, POINT_RADIUS_M, rgba)

    return draw


# ------------------------------------------------------------------ camera


@dataclass
class ChaseCamera:
    """A free camera that follows the vehicle from behind, slightly to one side and above.

    Looking along the body's x axis shows the legs in the plane they swing in, so the slope
    appears as a tilted line across which the legs spread. The camera frames both the vehicle
    and the ground under it: the higher the vehicle above the ground (up to ``max_frame_m``),
    the lower the look-at point and the farther the camera.

    Attributes
    ----------
    distance_m : float
        From the look-at point with the vehicle on the ground (m).
    distance_per_m : float
        Extra distance per metre of height above the ground.
    elevation_deg : float
        Negative looks down.
    azimuth_offset_deg : float
        Added to the vehicle's yaw; 0 looks exactly along body +x.
    max_frame_m : float
        Heights above this are framed like this one (the ground drops out of the picture).
    time_constant_s : float
        First-order smoothing of the framing (height above ground) and of the azimuth (s); 0
        follows exactly. The vehicle itself is followed without lag.
    """

    distance_m: float = 1.1
    distance_per_m: float = 0.6
    elevation_deg: float = -22.0
    azimuth_offset_deg: float = 25.0
    max_frame_m: float = 1.2
    time_constant_s: float = 0.5

    def __post_init__(self) -> None:
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.cam.elevation = self.elevation_deg
        self._t: float | None = None
        self._h = 0.0

    def follow(
        self, t: float, position: NDArray[np.float64], yaw_rad: float, ground_z: float = 0.0
    ) -> mujoco.MjvCamera:
        """Move toward the vehicle at time ``t`` (s).

        Parameters
        ----------
        t : float
            Simulated time (s); the smoothing uses the step since the last call.
        position : ndarray, shape (3,)
            Vehicle base, world (m).
        yaw_rad : float
            Vehicle heading (rad).
        ground_z : float
            Height of the ground under the vehicle, world z (m).
        """
        h = min(max(float(position[2]) - ground_z, 0.0), self.max_frame_m)
        azimuth = math.degrees(yaw_rad) + self.azimuth_offset_deg
        if self._t is None or self.time_constant_s <= 0.0 or t < self._t:
            self._h, self.cam.azimuth = h, azimuth
        else:
            k = 1.0 - math.exp(-(t - self._t) / self.time_constant_s)
            self._h += k * (h - self._h)
            self.cam.azimuth += k * ((azimuth - self.cam.azimuth + 180.0) % 360.0 - 180.0)
        # the vehicle itself is followed exactly: only the framing is smoothed
        self.cam.lookat[:] = np.asarray(position, float) - (0.0, 0.0, 0.05 + 0.3 * self._h)
        self.cam.distance = self.distance_m + self.distance_per_m * self._h
        self._t = t
        return self.cam


def ground_below(points: ZonePoints | None, default: float = 0.0) -> float:
    """Ground height under the vehicle from the ToF points (median world z, m)."""
    if points is None or len(points.used) + len(points.rejected) == 0:
        return default
    return float(np.median(np.concatenate([points.used, points.rejected])[:, 2]))


# ------------------------------------------------------------------ video writers


def status_lines(
    t: float,
    phase: str,
    plane_index: int,
    n_planes: int,
    leg: LegOutput | None,
    points: ZonePoints | None,
) -> str:
    """Two lines of status: time, plane and phase; the controller's estimate and zone count.

    Parameters
    ----------
    t : float
        Simulated time (s).
    phase : str
        Mission phase ("" before the first record).
    plane_index : int
        Target index (0-based, may equal ``n_planes`` when done).
    n_planes : int
    leg : LegOutput or None
    points : ZonePoints or None
    """

    def fmt(v: float | None, spec: str) -> str:
        return "-" if v is None or not math.isfinite(v) else format(v, spec)

    used = 0 if points is None else len(points.used)
    valid = used + (0 if points is None else len(points.rejected))
    plane = min(plane_index + 1, n_planes)
    line1 = f"t {t:6.2f} s   plane {plane} of {n_planes}   {phase or 'start'}"
    line2 = (
        f"pad {fmt(None if leg is None else leg.pad_distance_m, '.3f')} m   "
        f"slope {fmt(None if leg is None else leg.slope_deg, '.1f')} deg   "
        f"aspect {fmt(None if leg is None else leg.aspect_deg, '.0f')} deg   "
        f"zones {used}/{valid}"
    )
    return f"{line1}\n{line2}"
