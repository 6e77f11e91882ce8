"""The whole perception path: one ToF frame to one landing-plane estimate (thesis 4.2.5.1-3).

frame -> zone validity (status, range limits, 3.5 m gate) -> leg shadows at the servo angle
(cached) -> 3-D points in body FLU -> plane fit (robust or the thesis's SVD) -> slope, aspect,
distance, the thesis's sigma and tau, and their uncertainty. It never raises on bad data: every
failure is a :class:`~qr01.perception.plane.PlaneEstimate` with ``valid=False`` and a reason.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qr01.geometry import normalize_quat
from qr01.perception.plane import PlaneEstimate, fit_points
from qr01.perception.shadows import ShadowModel, shadow_mask
from qr01.perception.validity import describe_reasons, status_table, zone_validity

if TYPE_CHECKING:
    from qr01.config.schema import VehicleConfig
    from qr01.perception.frame import ToFFrame
    from qr01.perception.zones import ZoneGeometry

__all__ = ["Method", "estimate_plane", "up_in_body"]

Method = Literal["robust", "svd"]

_BODY_UP = np.array([0.0, 0.0, 1.0])
_BODY_UP.setflags(write=False)


def up_in_body(attitude: ArrayLike | None) -> NDArray[np.float64] | None:
    """World up (+z, ENU) expressed in the body frame; None if it is not finite.

    Parameters
    ----------
    attitude : array_like or None
        Body-to-world rotation: a quaternion (w, x, y, z), shape (4,), or a rotation matrix,
        shape (3, 3), with ``v_world = R @ v_body``. None: body +z.

    Raises
    ------
    ValueError
        If ``attitude`` has another shape (a programming error, not a sensor glitch).
    """
    if attitude is None:
        return _BODY_UP
    a = np.asarray(attitude, dtype=float)
    if a.shape == (4,):
        w, x, y, z = a.tolist()
        norm = math.sqrt(w * w + x * x + y * y + z * z)
        if not (math.isfinite(norm) and norm > 0.0):
            return None
        # the third row of R(q), world z seen from the body: quat_to_matrix's own expressions,
        # without building the other two rows
        w, x, y, z = normalize_quat((w, x, y, z))
        up = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    elif a.shape == (3, 3):
        up = a[2].copy()
    else:
        raise ValueError(
            f"attitude must be a quaternion (w, x, y, z) of shape (4,) or a rotation matrix of "
            f"shape (3, 3), got shape {a.shape}"
        )
    norm = float(np.linalg.norm(up))
    return up / norm if math.isfinite(norm) and norm > 0.0 else None


def estimate_plane(
    frame: ToFFrame,
    geometry: ZoneGeometry,
    cfg: VehicleConfig,
    servo_rad: float | None = None,
    method: Method = "robust",
    attitude: ArrayLike | None = None,
    *,
    rng: np.random.Generator | None = None,
    seed: int = 0,
    shadows: ShadowModel | None = None,
) -> PlaneEstimate:
    """Landing plane from one ToF frame, in body FLU; never raises on bad data.

    Parameters
    ----------
    frame : ToFFrame
        Driver-order frame.
    geometry : ZoneGeometry
        Zone rays for ``cfg.tof`` (build once with :meth:`ZoneGeometry.from_config`).
    cfg : VehicleConfig
        Uses ``tof`` (validity), ``gear`` and ``servo`` (shadows).
    servo_rad : float, optional
        Current servo angle (rad) to mask zones hidden by the legs; None masks nothing.
    method : {"robust", "svd"}
        The robust LMedS + least-squares fit, or the thesis's plain SVD.
    attitude : array_like, optional
        Body-to-world rotation (quaternion w, x, y, z or 3x3 matrix): slope and aspect are then
        measured from world up instead of body +z. Everything else stays in the body frame.
    rng : numpy.random.Generator, optional
        Fresh hypotheses for the robust fit; default: the fixed table of ``seed``.
    seed : int
        Seed of the robust fit's hypothesis table.
    shadows : ShadowModel, optional
        The vehicle's shadow model with its per-angle cache (a loop keeps one); default: one
        built for this call.

    Returns
    -------
    PlaneEstimate
        ``inliers`` and ``zone_reasons`` are per zone, driver order.

    Raises
    ------
    ValueError
        For an unknown ``method`` or a malformed ``attitude`` shape (programming errors).
    """
    if method not in ("robust", "svd"):
        raise ValueError(f"method must be 'robust' or 'svd', got {method!r}")
    n = geometry.n_zones
    if frame.reason is not None or frame.n_zones != n:
        why = frame.reason or f"frame has {frame.n_zones} zones, geometry {n}"
        reasons = zone_validity(frame, cfg.tof).reasons if frame.n_zones == n else None
        return PlaneEstimate.no_estimate(f"bad frame: {why}", zone_reasons=reasons, method=method)
    points = zone_points_body(frame, geometry, cfg.tof.valid_status)
    return _fit_zones(frame, geometry, points, cfg, servo_rad, method, attitude, rng, seed, shadows)


def zone_points_body(
    frame: ToFFrame, geometry: ZoneGeometry, valid_status: tuple[int, ...]
) -> NDArray[np.float64]:
    """Every zone's point as perception places it (body FLU, m), shape (n_zones, 3); NaN
    where the zone has no measurement (a status not in ``valid_status``, a range not finite
    or not positive)."""
    d = np.asarray(frame.distance_mm, dtype=float) * 1e-3
    measured = status_table(valid_status)[frame.target_status] & (d > 0) & np.isfinite(d)
    # every zone at once, then NaN over the unmeasured ones: the same arithmetic per zone as
    # placing only the measured ones, in a third of the numpy calls
    points = geometry.points_body(np.where(measured, d, 0.0))
    points[~measured] = np.nan
    return points


def _fit_zones(
    frame: ToFFrame,
    geometry: ZoneGeometry,
    points_body: NDArray[np.float64],
    cfg: VehicleConfig,
    servo_rad: float | None,
    method: Method,
    attitude: ArrayLike | None,
    rng: np.random.Generator | None,
    seed: int,
    shadows: ShadowModel | None,
) -> PlaneEstimate:
    """:func:`estimate_plane` on a well-formed frame, fitting the usable zones of
    ``points_body`` (:func:`zone_points_body`; every usable zone has a point there)."""
    if servo_rad is None:
        shadow = None
    elif shadows is not None:
        shadow = shadows.mask(servo_rad)
    else:
        shadow = shadow_mask(cfg, servo_rad, flip_columns=geometry.flip_columns)
    mask, reasons = zone_validity(frame, cfg.tof, shadow)
    k = int(np.count_nonzero(mask))
    if k < 3:
        why = f"fewer than 3 valid zones ({k}; rejected: {describe_reasons(reasons)})"
        none = PlaneEstimate.no_estimate(
            why, n_valid=k, inliers=mask, zone_reasons=reasons, method=method
        )
        return replace(none, points_body=points_body)
    up = up_in_body(attitude)
    if up is None:
        none = PlaneEstimate.no_estimate(
            "attitude is not finite", n_valid=k, inliers=mask, zone_reasons=reasons, method=method
        )
        return replace(none, points_body=points_body)
    return fit_points(
        points_body[mask],
        geometry.origin_body_m,
        up,
        method,
        mask,
        reasons,
        rng=rng,
        seed=seed,
        points_body=points_body,
    )
