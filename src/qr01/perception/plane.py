"""Plane fitting: the thesis's centroid + SVD least squares and a robust LMedS + refit.

Least squares (thesis 4.2.5.2, eq 44-48): subtract the centroid, take the SVD of the N x 3
matrix of centred points; the normal is the right singular vector of the *smallest* singular
value (the thesis says "the 3 smallest singular values"; it means that vector) and the centroid
is a point of the plane. This minimises the sum of squared perpendicular distances (total least
squares) and is optimal for independent isotropic Gaussian noise.

Robust fit (for zones that see the floor beyond the plane's edge, a leg, or multipath):

1. Least median of squares (LMedS, Rousseeuw 1984) over a fixed number of random 3-point
   hypotheses, all scored at once as one (H, N) residual matrix: the plane whose h-th smallest
   squared residual is least, h = floor((N + 4) / 2). It needs no threshold and tolerates up
   to half the points being outliers.
2. Rousseeuw's scale estimate from that median, sigma = 1.4826 (1 + 5 / (N - 3)) sqrt(med),
   and inliers |r| <= 2.5 sigma (never below ``threshold_floor_m``, so that noise-free data keep
   every point).
3. Least-squares refit on the inliers (the same total least squares, computed by the
   eigen-decomposition of the 3x3 scatter matrix, which is faster than the SVD and equal to
   it within 1e-15 here), then ``refits`` rounds of: inliers |r| <= 3 sigma_rms of the
   current inliers, refit.

On clean data step 3 keeps nearly every point, so the result is the SVD fit's (the benchmark
shows the error within a few per cent of it); with outliers the least-squares step only sees
the inliers. The hypotheses come from a numpy Generator: pass ``rng`` for fresh draws, or a
``seed`` (default 0) to use a table drawn once per seed, so the same frame always gives the
same estimate and no Generator is built per frame.

Uncertainty (SPEC 9): with perpendicular noise sigma and in-plane scatter variances
lambda_k = S_k^2 / N along the in-plane singular vectors v_k, to first order
cov(n) = sigma^2 / N (v1 v1^T / lambda_1 + v2 v2^T / lambda_2) = sigma^2 sum_k v_k v_k^T / S_k^2,
with sigma^2 estimated from the residuals as sum r^2 / (N - 3). Slope and aspect variances
follow by the chain rule, with analytic gradients (:func:`_angles_with_cov`).
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from typing import TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qr01.geometry import wrap_2pi
from qr01.ports import PlaneEstimate

__all__ = [
    "MIN_ROBUST_POINTS",
    "PlaneEstimate",
    "fit_plane_robust",
    "fit_plane_svd",
    "fit_points",
    "plane_angles",
]

#: Below this many points the robust fit cannot tell outliers apart: it returns the LS fit.
MIN_ROBUST_POINTS = 6
#: Number of 3-point hypotheses of the robust fit.
DEFAULT_HYPOTHESES = 64
#: Smallest inlier threshold (m): the driver's 1 mm quantisation and a margin.
DEFAULT_THRESHOLD_FLOOR_M = 0.003
#: Collinearity: second singular value below this fraction of the first.
_COLLINEAR_RATIO = 1e-6
#: Below this slope (rad) the aspect is undefined and reported as 0.
_LEVEL_RAD = 1e-9
_UP = np.array([0.0, 0.0, 1.0])
_UP.setflags(write=False)


# ---------------------------------------------------------------- angles


def plane_angles(
    normals: NDArray[np.float64], up: NDArray[np.float64] = _UP
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Slope and aspect (rad) of unit normals pointing toward the sensor.

    Parameters
    ----------
    normals : ndarray, shape (..., 3)
        Unit normals in the body frame.
    up : ndarray, shape (3,)
        Unit "up" in the body frame (body +z, or world up seen from the body).

    Returns
    -------
    slope, aspect : ndarray, shape (...)
        slope in [0, pi]; aspect in [0, 2 pi): azimuth in the body x-y plane, from +x toward
        +y, of the steepest-descent direction ``(up . n) n - up``; 0 where slope < 1e-9.
    """
    cos_s = normals @ up
    down = cos_s[..., None] * normals - up  # steepest descent; |down| = sin(slope)
    slope = np.arctan2(np.linalg.norm(down, axis=-1), cos_s)
    aspect = np.mod(np.arctan2(down[..., 1], down[..., 0]), 2.0 * math.pi)
    aspect = np.where(aspect >= 2.0 * math.pi, 0.0, aspect)  # [0, 2 pi): never 2 pi itself
    return slope, np.where(slope < _LEVEL_RAD, 0.0, aspect)


def _angles_with_cov(
    n: NDArray[np.float64],
    vt: NDArray[np.float64],
    w: tuple[float, float],
    up: NDArray[np.float64],
) -> tuple[float, float, NDArray[np.float64]]:
    """Slope, aspect (rad) of one normal and their first-order 2x2 covariance (rad^2).

    With d = (u.n) n - u the steepest-descent vector (|d| = sin s) and a perturbation dn
    tangent to the plane: ds = (d / |d|) . dn, and for aspect = atan2(d_y, d_x) with
    J = (-d_y, d_x, 0) / (d_x^2 + d_y^2): da = ((J . n) u + (u . n) J) . dn. The normal's
    covariance is sum_k w_k v_k v_k^T (module doc), so each variance is sum_k w_k (g . v_k)^2.
    Scalar float arithmetic: for one 3-vector it is several times faster than numpy calls.
    """
    nx, ny, nz = n.tolist()
    ux, uy, uz = up.tolist()
    c = nx * ux + ny * uy + nz * uz
    dx, dy, dz = c * nx - ux, c * ny - uy, c * nz - uz
    sin_s = math.sqrt(dx * dx + dy * dy + dz * dz)
    slope = math.atan2(sin_s, c)
    v1, v2 = vt[0].tolist(), vt[1].tolist()
    w1, w2 = w
    rho2 = dx * dx + dy * dy
    if slope < _LEVEL_RAD or rho2 <= 1e-300:
        # level: aspect undefined, slope error is the tilt noise along the worse axis
        big = max(w1, w2)
        return slope, 0.0, np.array([[big, 0.0], [0.0, math.inf]])
    gs = (dx / sin_s, dy / sin_s, dz / sin_s)
    jx, jy = -dy / rho2, dx / rho2
    jn = jx * nx + jy * ny
    ga = (jn * ux + c * jx, jn * uy + c * jy, jn * uz)
    s1 = gs[0] * v1[0] + gs[1] * v1[1] + gs[2] * v1[2]
    s2 = gs[0] * v2[0] + gs[1] * v2[1] + gs[2] * v2[2]
    a1 = ga[0] * v1[0] + ga[1] * v1[1] + ga[2] * v1[2]
    a2 = ga[0] * v2[0] + ga[1] * v2[1] + ga[2] * v2[2]
    ss = w1 * s1 * s1 + w2 * s2 * s2
    sa = w1 * s1 * a1 + w2 * s2 * a2
    aa = w1 * a1 * a1 + w2 * a2 * a2
    aspect = wrap_2pi(math.atan2(dy, dx))
    return slope, aspect, np.array([[ss, sa], [sa, aa]])


# ---------------------------------------------------------------- least squares


def _mean(points: NDArray[np.float64]) -> NDArray[np.float64]:
    """``points.mean(axis=0)``, shape (3,): the same sum and division, bit for bit, without
    the 4 us of ``np.mean``'s Python wrapper."""
    return np.add.reduce(points, axis=0) / len(points)


def _svd(
    points: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Centroid (3,), singular values (3,) and right singular vectors (3, 3) (eq 44-48)."""
    centroid = _mean(points)
    centred = points - centroid
    # LAPACK's SVD can loop forever on inf/NaN (overflowing inputs): never hand it one
    if not np.isfinite(centred).all():
        return centroid, np.full(3, np.nan), np.full((3, 3), np.nan)
    try:
        _, s, vt = np.linalg.svd(centred, full_matrices=False)
    except np.linalg.LinAlgError:
        return centroid, np.full(3, np.nan), np.full((3, 3), np.nan)
    return centroid, s, vt


def _eig(
    points: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Same as :func:`_svd` via the 3x3 scatter matrix's eigen-decomposition (faster).

    S_k = sqrt(eigenvalues), rows of vt = eigenvectors, both in descending order. Squaring
    the matrix squares its condition number: the normal's error grows as eps S_1^2 / S_2^2,
    ~1e-15 for the zone grids met here (S_1 / S_2 < 10) but 1e-4 near the collinearity limit,
    so the robust fit redoes a thin final set (S_2 < 0.01 S_1) with the SVD, and the thesis's
    method always uses the SVD.
    """
    centroid = _mean(points)
    centred = points - centroid
    scatter = centred.T @ centred
    a = scatter.ravel().tolist()
    if not all(math.isfinite(x) for x in a):  # LAPACK can loop forever on inf/NaN
        return centroid, np.full(3, np.nan), np.full((3, 3), np.nan)
    try:
        w, v = np.linalg.eigh(scatter)
    except np.linalg.LinAlgError:
        return centroid, np.full(3, np.nan), np.full((3, 3), np.nan)
    return centroid, np.sqrt(np.maximum(w[::-1], 0.0)), v[:, ::-1].T


def _finalise(
    points: NDArray[np.float64],
    inl: NDArray[np.bool_],
    fit: tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]],
    origin: NDArray[np.float64],
    up: NDArray[np.float64],
    method: str,
    inliers_out: NDArray[np.bool_],
    zone_reasons: NDArray[np.uint8] | None,
    points_body: NDArray[np.float64] | None = None,
) -> PlaneEstimate:
    """Orient the normal, derive every output field, or say why there is no estimate."""
    centroid, s, vt = fit
    k = len(points)

    def none(why: str) -> PlaneEstimate:
        est = PlaneEstimate.no_estimate(
            why, n_valid=k, inliers=inliers_out, zone_reasons=zone_reasons, method=method
        )
        return est if points_body is None else replace(est, points_body=points_body)

    s0, s1, _ = sv = s.tolist()
    if not all(math.isfinite(v) for v in (*sv, *centroid.tolist())):
        return none("fit failed (numerical overflow)")
    if not s0 > 0.0 or s1 <= _COLLINEAR_RATIO * s0:
        return none("points coincide" if not s0 > 0.0 else "points are collinear")
    n = vt[2]
    dist = float(n @ (origin - centroid))
    if dist < 0.0:
        n, dist = -n, -dist
    if dist <= 1e-9:
        return none("plane passes through the sensor")
    m = int(np.count_nonzero(inl))
    used = points if m == k else points[inl]
    resid = (used - centroid) @ n
    ss = float(resid @ resid)
    noise2 = ss / (m - 3) if m > 3 else 0.0
    w = (noise2 / max(s0 * s0, 1e-300), noise2 / max(s1 * s1, 1e-300))  # sigma^2 / S_k^2
    slope, aspect, sa_cov = _angles_with_cov(n, vt, w, up)
    a, b, c = (-n).tolist()  # thesis's normal points away from the sensor (class doc)
    return PlaneEstimate(
        valid=True,
        reason=None,
        normal=n,
        point=centroid,
        distance_m=dist,
        slope_rad=slope,
        aspect_rad=aspect,
        sigma_rad=0.0 if slope < _LEVEL_RAD else math.atan2(a, b),
        tau_rad=-math.atan2(b, -c),
        rms_m=math.sqrt(ss / m),
        noise_m=math.sqrt(noise2),
        n_valid=k,
        n_inliers=m,
        normal_cov=(vt[:2].T * np.array(w)) @ vt[:2],
        slope_aspect_cov_rad2=sa_cov,
        slope_std_rad=math.sqrt(max(float(sa_cov[0, 0]), 0.0)),
        aspect_std_rad=min(math.sqrt(max(float(sa_cov[1, 1]), 0.0)), math.pi),
        inliers=inliers_out,
        zone_reasons=zone_reasons,
        method=method,
        points_body=points_body,
    )


def _prepare(
    points: ArrayLike, origin: ArrayLike | None, up: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64]] | str:
    """(points (N, 3), finite-row mask (N,), origin (3,), unit up (3,)), or why not."""
    try:
        p = np.asarray(points, dtype=float)
        o = np.zeros(3) if origin is None else np.asarray(origin, dtype=float)
        u = _UP if up is None else np.asarray(up, dtype=float)
    except (TypeError, ValueError):
        return "points, origin and up must be numeric"
    if p.ndim != 2 or p.shape[1] != 3:
        return f"points must have shape (N, 3), got {p.shape}"
    if o.shape != (3,) or not np.all(np.isfinite(o)):
        return "origin must be 3 finite numbers"
    norm_u = float(np.linalg.norm(u)) if u.shape == (3,) else math.nan
    if not (math.isfinite(norm_u) and norm_u > 0.0):
        return "up must be a finite non-zero 3-vector"
    return p, np.all(np.isfinite(p), axis=1), o, u / norm_u


class RobustOptions(TypedDict, total=False):
    """The keyword options of :func:`fit_plane_robust` passed through to :func:`fit_points`."""

    rng: np.random.Generator | None
    seed: int
    n_hypotheses: int
    threshold_floor_m: float
    refits: int


def _fit_checked(
    points: ArrayLike,
    origin: ArrayLike | None,
    up: ArrayLike | None,
    method: str,
    robust: RobustOptions,
) -> PlaneEstimate:
    """Validate raw inputs, drop non-finite rows, fit, and report inliers per input row."""
    # huge but finite inputs may overflow: that is a failed fit, reported, not a warning
    with np.errstate(all="ignore"):
        return _fit_checked_quiet(points, origin, up, method, robust)


def _fit_checked_quiet(
    points: ArrayLike,
    origin: ArrayLike | None,
    up: ArrayLike | None,
    method: str,
    robust: RobustOptions,
) -> PlaneEstimate:
    prep = _prepare(points, origin, up)
    if isinstance(prep, str):
        return PlaneEstimate.no_estimate(prep, method=method)
    p, finite, o, u = prep
    k = int(np.count_nonzero(finite))
    if k < 3:
        return PlaneEstimate.no_estimate(
            f"fewer than 3 valid points ({k})", n_valid=k, inliers=finite, method=method
        )
    scatter = None if k == len(p) else finite
    return fit_points(p[finite] if scatter is not None else p, o, u, method, scatter, **robust)


def fit_points(
    points: NDArray[np.float64],
    origin: NDArray[np.float64],
    up: NDArray[np.float64],
    method: str,
    scatter: NDArray[np.bool_] | None = None,
    zone_reasons: NDArray[np.uint8] | None = None,
    *,
    rng: np.random.Generator | None = None,
    seed: int = 0,
    n_hypotheses: int = DEFAULT_HYPOTHESES,
    threshold_floor_m: float = DEFAULT_THRESHOLD_FLOOR_M,
    refits: int = 2,
    points_body: NDArray[np.float64] | None = None,
) -> PlaneEstimate:
    """Fit already-checked points (k >= 3, finite) without re-validating them (fast path).

    ``scatter`` (bool, shape (n,), k True entries) maps the points back to n slots (the zones)
    for the ``inliers`` mask; None keeps it per point. ``points_body`` (every zone's point,
    NaN where none) goes into the estimate as it is. See :func:`fit_plane_robust`.
    """
    if method == "robust":
        inl, fit = _robust(points, rng, seed, n_hypotheses, threshold_floor_m, refits)
    else:
        inl, fit = np.ones(len(points), dtype=bool), _svd(points)
    if scatter is None:
        out = inl
    else:
        out = np.zeros(scatter.shape, dtype=bool)
        out[scatter] = inl
    return _finalise(points, inl, fit, origin, up, method, out, zone_reasons, points_body)


def fit_plane_svd(
    points: ArrayLike, *, origin: ArrayLike | None = None, up: ArrayLike | None = None
) -> PlaneEstimate:
    """Least-squares plane through points: centroid + SVD (thesis eq 44-48); never raises.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Points (m) in the frame of ``origin`` and ``up`` (body FLU in the pipeline). Rows with
        a NaN or infinity are ignored.
    origin : array_like, shape (3,), optional
        Sensor position (default the frame origin): orients the normal, gives ``distance_m``.
    up : array_like, shape (3,), optional
        Direction slope is measured from (default +z).

    Returns
    -------
    PlaneEstimate
        ``valid=False`` with a reason for fewer than 3 finite points, coincident or
        collinear points, a plane through the sensor, or malformed arguments. ``inliers`` is
        per input row.
    """
    return _fit_checked(points, origin, up, "svd", {})


# ---------------------------------------------------------------- robust


@lru_cache(maxsize=8)
def _hypothesis_table(seed: int, n_hypotheses: int) -> NDArray[np.float64]:
    """Uniform draws (H, 3) in [0, 1), one table per seed: the 3-point samples of LMedS."""
    table = np.random.default_rng(seed).random((n_hypotheses, 3))
    table.setflags(write=False)
    return table


def _triplets(u: NDArray[np.float64], n: int) -> NDArray[np.intp]:
    """Three distinct indices in [0, n) per row of uniforms ``u`` (H, 3), vectorised."""
    i0 = (u[:, 0] * n).astype(np.intp)
    i1 = (u[:, 1] * (n - 1)).astype(np.intp)
    i1 += i1 >= i0
    lo, hi = np.minimum(i0, i1), np.maximum(i0, i1)
    i2 = (u[:, 2] * (n - 2)).astype(np.intp)
    i2 += i2 >= lo
    i2 += i2 >= hi
    return np.stack([i0, i1, i2], axis=1)


_YZX = np.array([1, 2, 0])
_ZXY = np.array([2, 0, 1])


@lru_cache(maxsize=512)
def _table_triplets(seed: int, n_hypotheses: int, n: int) -> NDArray[np.intp]:
    # the seed's table gives the same triplets for every frame with n points: cache them
    t = _triplets(_hypothesis_table(seed, n_hypotheses), n)
    t.setflags(write=False)
    return t


def _lmeds(
    p: NDArray[np.float64], idx: NDArray[np.intp]
) -> tuple[NDArray[np.float64], float] | None:
    """Best LMedS hypothesis: its absolute residuals over all points (N,) and its median r^2."""
    n = len(p)
    tri = p[idx]  # (H, 3 points, 3 coordinates)
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    # cross product by index permutation: np.cross costs ~15 us of axis handling here
    nrm = e1[:, _YZX] * e2[:, _ZXY] - e1[:, _ZXY] * e2[:, _YZX]
    length = np.sqrt(np.einsum("ij,ij->i", nrm, nrm))
    ok = length > 1e-12  # m^2: a degenerate (collinear) triplet has no plane
    if not ok.any():
        return None
    nrm /= np.where(ok, length, 1.0)[:, None]
    # homogeneous form: one matmul gives every point's distance to every hypothesis, (H, N)
    planes = np.concatenate([nrm, -np.einsum("ij,ij->i", tri[:, 0], nrm)[:, None]], axis=1)
    resid = np.abs(planes @ np.concatenate([p, np.ones((n, 1))], axis=1).T)
    h = min((n + 4) // 2, n - 1)  # Rousseeuw's h = floor((N + p + 1) / 2), p = 3
    kth = np.partition(resid, h - 1, axis=1)[:, h - 1]
    kth[~ok] = np.inf
    best = int(np.argmin(kth))
    return resid[best], float(kth[best]) ** 2


def _robust(
    q: NDArray[np.float64],
    rng: np.random.Generator | None,
    seed: int,
    n_hypotheses: int,
    floor: float,
    refits: int,
) -> tuple[NDArray[np.bool_], tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]]:
    """Inlier mask over ``q`` and the least-squares fit on those inliers (module doc)."""
    k = len(q)
    inl = np.ones(k, dtype=bool)
    if k < MIN_ROBUST_POINTS:
        return inl, _svd(q)
    idx = (
        _triplets(rng.random((n_hypotheses, 3)), k)
        if rng is not None
        else _table_triplets(seed, n_hypotheses, k)
    )
    best = _lmeds(q, idx)
    if best is not None:
        resid, med2 = best
        sigma = 1.4826 * (1.0 + 5.0 / (k - 3)) * math.sqrt(med2)
        cand = resid <= max(2.5 * sigma, floor)
        if np.count_nonzero(cand) >= 3:
            inl = cand
    fit = _eig(q[inl])
    for _ in range(refits):
        resid = np.abs((q - fit[0]) @ fit[2][2])
        r_in = resid[inl]
        sigma = math.sqrt(float(r_in @ r_in) / max(len(r_in) - 3, 1))
        cand = resid <= max(3.0 * sigma, floor)
        if np.count_nonzero(cand) < 3 or (cand == inl).all():  # same shape: array_equal
            break
        inl = cand
        fit = _eig(q[inl])
    if not fit[1][1] >= 0.01 * fit[1][0]:  # thin point set: redo with the SVD's precision
        fit = _svd(q[inl])
    return inl, fit


def fit_plane_robust(
    points: ArrayLike,
    *,
    origin: ArrayLike | None = None,
    up: ArrayLike | None = None,
    rng: np.random.Generator | None = None,
    seed: int = 0,
    n_hypotheses: int = DEFAULT_HYPOTHESES,
    threshold_floor_m: float = DEFAULT_THRESHOLD_FLOOR_M,
    refits: int = 2,
) -> PlaneEstimate:
    """Robust plane: LMedS over random 3-point planes, then least squares on the inliers.

    Parameters
    ----------
    points, origin, up
        As in :func:`fit_plane_svd`.
    rng : numpy.random.Generator, optional
        Source of the hypotheses; if None, a table drawn once from ``seed`` is reused, so
        results depend only on the points and the seed.
    seed : int
        Seed of that table (ignored when ``rng`` is given).
    n_hypotheses : int
        Number of 3-point hypotheses. With 64, the chance that none is outlier-free is about
        0.49^64 ~ 1e-20 at 20 % outliers, 0.66^64 ~ 2e-12 at 30 % and 2e-4 at 50 %.
    threshold_floor_m : float
        Smallest inlier threshold (m).
    refits : int
        Rounds of re-selecting inliers at 3 sigma and refitting.

    Returns
    -------
    PlaneEstimate
        ``method="robust"``; ``inliers`` per input row. Fewer than ``MIN_ROBUST_POINTS``
        finite points: the least-squares fit of all of them.
    """
    opts: RobustOptions = {
        "rng": rng,
        "seed": seed,
        "n_hypotheses": n_hypotheses,
        "threshold_floor_m": threshold_floor_m,
        "refits": refits,
    }
    return _fit_checked(points, origin, up, "robust", opts)
