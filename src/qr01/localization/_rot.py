"""Rotation helpers of the localization package, kept private and small.

Quaternions are (w, x, y, z), scalar first, Hamilton convention, unit norm. A rotation matrix
``R_a_b`` maps coordinates in frame b to frame a: ``p_a = R_a_b @ p_b``. Everything goes
through :class:`scipy.spatial.transform.Rotation` (which is scalar-last) so this module can be
swapped for the project's shared geometry module later without touching the callers.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "matrix_to_quat_wxyz",
    "matrix_to_rotvec",
    "quat_wxyz_to_matrix",
    "rotvec_to_matrix",
    "yaw_deg_of",
]


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a 3x3 rotation matrix."""
    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    q = np.array([w, x, y, z])
    return -q if q[0] < 0.0 else q


def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a quaternion (w, x, y, z); normalised first."""
    w, x, y, z = np.asarray(q, dtype=float)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def rotvec_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a rotation vector (axis times angle, rad), e.g. OpenCV's rvec."""
    return Rotation.from_rotvec(np.asarray(rvec, dtype=float).reshape(3)).as_matrix()


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) (rad) of a 3x3 rotation matrix; exact also for tiny angles.

    (OpenCV's Rodrigues returns zero below about 1e-5 rad, which breaks finite differences.)
    """
    return Rotation.from_matrix(np.asarray(R, dtype=float)).as_rotvec()


def yaw_deg_of(R: np.ndarray, axis: int = 0) -> float:
    """Heading (deg, CCW from +x about +z) of column ``axis`` of ``R`` projected on the xy plane.

    For a body FLU attitude in an ENU map, ``axis=0`` (body x, the nose) gives the usual yaw.
    """
    v = np.asarray(R, dtype=float)[:, axis]
    return math.degrees(math.atan2(v[1], v[0]))
