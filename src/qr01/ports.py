"""Typed messages between the landing controller and the world (simulated or real).

The leg controller and the mission only ever see these types, so the same objects run in
simulation and on the Raspberry Pi (ARCHITECTURE.md). Frames: world ENU, body FLU,
quaternions (w, x, y, z). The MAVLink adapter converts from PX4's NED/FRD in one place.
The ToF frame type is :class:`qr01.perception.frame.ToFFrame`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qr01.control.flight import quat_to_matrix
from qr01.perception.plane import PlaneEstimate


@dataclass(frozen=True)
class Odometry:
    """State of the main body, as the thesis's odometry plugin publishes it.

    Attributes
    ----------
    time_s : float
    position_m : ndarray, shape (3,)
        Body origin, world ENU.
    quat_wxyz : ndarray, shape (4,)
        World-from-body rotation.
    velocity_mps : ndarray, shape (3,)
        Linear velocity of the body origin, world ENU.
    angular_velocity_radps : ndarray, shape (3,)
        Body rates, body FLU.
    acceleration_mps2 : ndarray, shape (3,)
        Linear acceleration, world ENU (gravity not included).
    """

    time_s: float
    position_m: NDArray[np.float64]
    quat_wxyz: NDArray[np.float64]
    velocity_mps: NDArray[np.float64]
    angular_velocity_radps: NDArray[np.float64]
    acceleration_mps2: NDArray[np.float64]

    @property
    def rotation(self) -> NDArray[np.float64]:
        """World-from-body rotation matrix, shape (3, 3)."""
        q = self.quat_wxyz / np.linalg.norm(self.quat_wxyz)
        return quat_to_matrix(tuple(q))

    @property
    def yaw_rad(self) -> float:
        """Heading of body x from world x toward world y (rad)."""
        w, x, y, z = self.quat_wxyz
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    @property
    def tilt_rad(self) -> float:
        """Angle between body z and world z (rad)."""
        _, x, y, _ = self.quat_wxyz / np.linalg.norm(self.quat_wxyz)
        return math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))


@dataclass(frozen=True)
class LegOutput:
    """What the leg controller publishes per ToF frame (thesis 4.2.5).

    Attributes
    ----------
    time_s : float
    servo_target_rad : float
        Filtered servo command, as on ``/joint_command``.
    yaw_target_rad : float or None
        Heading that puts the slope across the legs; None until a first estimate.
    pad_distance_m : float or None
        Lowest pad to the estimated plane (m); None without an estimate.
    slope_deg, aspect_deg : float or None
        Estimated plane in the world frame (aspect: downhill, from world x toward y).
    status : str
        "ok", "no_estimate", "too_high" (yaw held), or "out_of_envelope".
    reason : str or None
        Why, when the status is not "ok".
    estimate : PlaneEstimate
        The perception result behind it (body frame).
    """

    time_s: float
    servo_target_rad: float
    yaw_target_rad: float | None
    pad_distance_m: float | None
    slope_deg: float | None
    aspect_deg: float | None
    status: str
    reason: str | None
    estimate: PlaneEstimate
