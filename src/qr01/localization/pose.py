"""One camera frame to a pose in the map frame: AprilTag detection and PnP over all tags.

Path: pupil-apriltags (tagStandard41h12) finds tags; each tag id in the map gives four
2-D/3-D corner pairs (detector order, :meth:`~qr01.localization.tagmap.Tag.corners_map`);
the own IPPE poses of the largest few tags are hypotheses and the one most other tags agree
with (corners within ``inlier_px``) picks the inlier tags (a RANSAC over tags, exhaustive over
those few); one IPPE + Levenberg-Marquardt (``cv2.solvePnPRefineLM``) fit over all inlier corners
gives the pose. AprilTag reports pixel centres at +0.5 (AprilRobotics/apriltag#121), OpenCV at
0: corners are shifted by -0.5 px before the fit.

Output frames: the camera pose is OpenCV's optical frame (x right, y down, z forward) in the
map frame (ENU, :mod:`~qr01.localization.tagmap`); the body pose is body FLU in the map
frame through the camera mount. Covariances are 6 x 6 over (position x, y, z in m; small
rotation about map x, y, z in rad, applied on the left: R = exp([d]) R_est), from the
reprojection Jacobian and the residual variance (floored at ``sigma_floor_px``); poses whose
predicted position sd exceeds ``max_position_sd_m`` are refused. Nothing here raises on a
bad frame: :class:`PoseResult` has ``valid=False`` and a ``reason``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from qr01.geometry import (
    heading_of,
    matrix_to_rotvec,
    quat_canonical,
    quat_from_matrix,
    quat_to_matrix,
    rotvec_to_matrix,
)
from qr01.localization.camera import PinholeCamera
from qr01.localization.tagmap import FAMILY, TagMap

__all__ = ["APRILTAG_PIXEL_OFFSET", "PoseResult", "TagDetector", "localize"]

APRILTAG_PIXEL_OFFSET = 0.5  # AprilTag's pixel (0, 0) spans [0, 1); OpenCV's spans [-0.5, 0.5)


@dataclass(frozen=True)
class Detection:
    """One detected tag: id and corners (4, 2) in OpenCV pixels, detector order."""

    tag_id: int
    corners_px: np.ndarray
    decision_margin: float
    hamming: int


class TagDetector:
    """pupil-apriltags for tagStandard41h12 with settings for small tags in 640x480 frames.

    ``quad_decimate=1`` keeps 24 px tags findable (2 halves the quad search resolution and
    loses tags below about 28 px; docs/localization.md).
    """

    def __init__(
        self,
        quad_decimate: float = 1.0,
        nthreads: int = 2,
        quad_sigma: float = 0.0,
        decode_sharpening: float = 0.25,
        max_hamming: int = 1,
        min_decision_margin: float = 20.0,
    ) -> None:
        import pupil_apriltags

        self._det = pupil_apriltags.Detector(
            families=FAMILY,
            nthreads=nthreads,
            quad_decimate=quad_decimate,
            quad_sigma=quad_sigma,
            refine_edges=1,
            decode_sharpening=decode_sharpening,
        )
        self.max_hamming, self.min_decision_margin = max_hamming, min_decision_margin

    def detect(self, gray: np.ndarray) -> list[Detection]:
        """Tags in a uint8 grayscale image (rows, cols)."""
        out = []
        for d in self._det.detect(np.ascontiguousarray(gray)):
            if d.hamming > self.max_hamming or d.decision_margin < self.min_decision_margin:
                continue
            corners = np.asarray(d.corners, dtype=float) - APRILTAG_PIXEL_OFFSET
            out.append(Detection(int(d.tag_id), corners, float(d.decision_margin), int(d.hamming)))
        return out


_DEFAULT_DETECTOR: list[TagDetector] = []


def _default_detector() -> TagDetector:
    if not _DEFAULT_DETECTOR:
        _DEFAULT_DETECTOR.append(TagDetector())
    return _DEFAULT_DETECTOR[0]


@dataclass(frozen=True)
class PoseResult:
    """A pose from one frame, or why there is none.

    Attributes
    ----------
    valid : bool
    reason : str
        Empty when valid.
    position_m : ndarray, shape (3,)
        Camera optical centre in the map frame (m).
    quaternion_wxyz : ndarray, shape (4,)
        Rotation optical frame -> map frame.
    yaw_deg : float
        Body heading: body x (nose) projected on the floor, CCW from map +x (deg).
    body_position_m, body_quaternion_wxyz : ndarray
        Body FLU origin in the map and rotation body -> map.
    covariance : ndarray, shape (6, 6)
        Camera pose: position (m), then left rotation about map x, y, z (rad).
    body_covariance : ndarray, shape (6, 6)
        The same for the body pose.
    n_tags, tag_ids : int, tuple of int
        Map tags used (inliers); ``rejected_ids``: detected map tags dropped as outliers;
        ``unknown_ids``: detected ids absent from the map.
    reprojection_rms_px : float
    """

    valid: bool
    reason: str = ""
    position_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    quaternion_wxyz: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    yaw_deg: float = math.nan
    body_position_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    body_quaternion_wxyz: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    covariance: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    body_covariance: np.ndarray = field(default_factory=lambda: np.full((6, 6), np.nan))
    n_tags: int = 0
    tag_ids: tuple[int, ...] = ()
    rejected_ids: tuple[int, ...] = ()
    unknown_ids: tuple[int, ...] = ()
    reprojection_rms_px: float = math.nan

    @property
    def rotation_map_cam(self) -> np.ndarray:
        """Rotation optical frame -> map frame (3, 3)."""
        return quat_to_matrix(self.quaternion_wxyz)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (NaN becomes null)."""

        def num(a: Any) -> Any:
            arr = np.asarray(a, dtype=float)
            out = np.where(np.isfinite(arr), arr, np.nan).tolist()
            return _nan_to_none(out)

        return {
            "valid": self.valid,
            "reason": self.reason,
            "position_m": num(self.position_m),
            "quaternion_wxyz": num(self.quaternion_wxyz),
            "yaw_deg": num(self.yaw_deg),
            "n_tags": self.n_tags,
            "tag_ids": list(self.tag_ids),
            "rejected_ids": list(self.rejected_ids),
            "unknown_ids": list(self.unknown_ids),
            "reprojection_rms_px": num(self.reprojection_rms_px),
            "covariance": num(self.covariance),
            "body_position_m": num(self.body_position_m),
            "body_quaternion_wxyz": num(self.body_quaternion_wxyz),
            "body_covariance": num(self.body_covariance),
        }


def _nan_to_none(x: Any) -> Any:
    if isinstance(x, list):
        return [_nan_to_none(v) for v in x]
    return None if isinstance(x, float) and math.isnan(x) else x


def _no_pose(reason: str, **kw: Any) -> PoseResult:
    return PoseResult(valid=False, reason=reason, **kw)


def _gray(image: Any) -> np.ndarray | str:
    """uint8 grayscale view of ``image``, or the reason it is not an image."""
    if not isinstance(image, np.ndarray):
        return f"not an image array ({type(image).__name__})"
    if image.ndim == 3 and image.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if image.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        image = cv2.cvtColor(image, code)
    if image.ndim != 2 or min(image.shape) < 8:
        return f"image must be 2-D grayscale or 3/4-channel, got shape {image.shape}"
    if image.dtype != np.uint8:
        if not np.issubdtype(image.dtype, np.number):
            return f"image must be numeric, got {image.dtype}"
        image = np.clip(image, 0, 255).astype(np.uint8)
    return image


def _reproject(
    obj: np.ndarray, rvec: np.ndarray, tvec: np.ndarray, cam: PinholeCamera
) -> np.ndarray:
    uv, _ = cv2.projectPoints(obj, rvec, tvec, cam.K, cam.dist)
    return uv.reshape(-1, 2)


def _tag_hypotheses(
    obj: np.ndarray, img: np.ndarray, cam: PinholeCamera, order: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]]:
    # Both IPPE solutions of each tag (4 corners) in ``order``, camera above the floor.
    hyps = []
    for k in order:
        sl = slice(4 * k, 4 * k + 4)
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj[sl], img[sl], cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE
        )
        for r, t in zip(rvecs[:n], tvecs[:n], strict=True):
            if _camera_height(r, t) > 0.0:
                hyps.append((r.reshape(3), t.reshape(3)))
    return hyps


def _camera_height(rvec: np.ndarray, tvec: np.ndarray) -> float:
    R = rotvec_to_matrix(rvec)
    return float((-R.T @ np.asarray(tvec).reshape(3))[2])


def _inlier_tags(
    obj: np.ndarray, img: np.ndarray, cam: PinholeCamera, inlier_px: float, n_hyp: int
) -> np.ndarray:
    """Boolean mask over tags: the largest set agreeing with one tag's pose.

    Hypotheses come from the ``n_hyp`` tags largest in the image (their own poses are the
    best conditioned); the search stops early once one explains every tag.
    """
    n_tags = len(obj) // 4
    quads = img.reshape(n_tags, 4, 2)
    area = 0.5 * np.abs(
        np.sum(quads[:, :, 0] * np.roll(quads[:, :, 1], -1, 1), 1)
        - np.sum(quads[:, :, 1] * np.roll(quads[:, :, 0], -1, 1), 1)
    )
    order = np.argsort(-area)[:n_hyp]
    best_mask, best_key = np.zeros(n_tags, bool), (-1, math.inf)
    for r, t in _tag_hypotheses(obj, img, cam, order):
        err = np.linalg.norm(_reproject(obj, r, t, cam) - img, axis=1).reshape(n_tags, 4).max(1)
        mask = err <= inlier_px
        key = (int(mask.sum()), float(np.sum(np.minimum(err, inlier_px) ** 2)))
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] < best_key[1]):
            best_mask, best_key = mask, key
        if key[0] == n_tags:
            break
    return best_mask


def _refine_inliers(
    obj: np.ndarray,
    img: np.ndarray,
    cam: PinholeCamera,
    inlier_px: float,
    mask: np.ndarray,
    rounds: int = 3,
) -> np.ndarray:
    """Refit on the inliers and re-test every tag, until the set stops changing.

    One small tag's pose can be too coarse to vouch for far tags; the fit over a whole
    consensus set is not (RANSAC's local optimisation step).
    """
    n_tags = len(mask)
    for _ in range(rounds):
        if mask.sum() == 0:
            break
        fit = _fit(obj[np.repeat(mask, 4)], img[np.repeat(mask, 4)], cam)
        if fit is None:
            break
        err = np.linalg.norm(_reproject(obj, *fit, cam) - img, axis=1).reshape(n_tags, 4).max(1)
        new = err <= inlier_px
        if new.sum() < mask.sum() or np.array_equal(new, mask):
            break
        mask = new
    return mask


def _fit(
    obj: np.ndarray, img: np.ndarray, cam: PinholeCamera
) -> tuple[np.ndarray, np.ndarray] | None:
    ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, cam.K, cam.dist, rvec, tvec)
    return rvec.reshape(3), tvec.reshape(3)


def _pose_of(rvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # PnP gives map -> camera (x_c = R x_m + t); the camera pose in the map is its inverse.
    R_cm = rotvec_to_matrix(rvec)
    return R_cm.T, -R_cm.T @ tvec


def _covariances(
    obj: np.ndarray,
    img: np.ndarray,
    rvec: np.ndarray,
    tvec: np.ndarray,
    cam: PinholeCamera,
    sigma_floor_px: float,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Camera and body pose covariances (6, 6) and the reprojection RMS (px)."""
    uv, jac = cv2.projectPoints(obj, rvec, tvec, cam.K, cam.dist)
    res = (uv.reshape(-1, 2) - img).ravel()
    rms = float(np.sqrt(np.mean(np.sum(res.reshape(-1, 2) ** 2, axis=1))))
    dof = max(res.size - 6, 1)
    var = max(float(res @ res) / dof, sigma_floor_px**2)
    J = jac[:, :6]
    cov_params = var * np.linalg.pinv(J.T @ J)
    R0, p0 = _pose_of(rvec, tvec)
    Rb0 = R0 @ cam.R_body_cam.T
    pb0 = p0 - Rb0 @ cam.t_body_cam_m

    def state(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        R, p = _pose_of(x[:3], x[3:])
        Rb = R @ cam.R_body_cam.T
        pb = p - Rb @ cam.t_body_cam_m
        dcam = matrix_to_rotvec(R @ R0.T)
        dbody = matrix_to_rotvec(Rb @ Rb0.T)
        return np.concatenate([p - p0, dcam]), np.concatenate([pb - pb0, dbody])

    x0 = np.concatenate([rvec, tvec])
    Jc, Jb = np.zeros((6, 6)), np.zeros((6, 6))
    for i in range(6):
        h = 1e-6
        dx = np.zeros(6)
        dx[i] = h
        (cp, bp), (cm, bm) = state(x0 + dx), state(x0 - dx)
        Jc[:, i], Jb[:, i] = (cp - cm) / (2 * h), (bp - bm) / (2 * h)
    return Jc @ cov_params @ Jc.T, Jb @ cov_params @ Jb.T, rms


def localize(
    image: Any,
    tag_map: TagMap,
    camera: PinholeCamera,
    detector: TagDetector | None = None,
    min_tags: int = 1,
    inlier_px: float = 3.0,
    sigma_floor_px: float = 0.3,
    max_position_sd_m: float = 0.1,
    n_hypotheses: int = 6,
    detections: list[Detection] | None = None,
) -> PoseResult:
    """Camera and body pose in the map frame from one frame.

    Parameters
    ----------
    image : ndarray
        uint8 grayscale (rows, cols) or BGR/BGRA; other numeric types are clipped to 0..255.
    tag_map : TagMap
    camera : PinholeCamera
        Intrinsics of the frame and the mount on the body.
    detector : TagDetector, optional
        Reused between frames; default one shared instance.
    min_tags : int
        Fewest inlier map tags for a pose (one tag's four corners fix a pose; more tags make
        it far better conditioned).
    inlier_px : float
        A tag is an inlier when all four corners reproject within this (px).
    sigma_floor_px : float
        Lower bound on the per-coordinate pixel noise used for the covariance (px); 0.3 px
        is about the corner noise of blurred 640x480 frames (docs/localization.md), and a
        lower floor makes one- or two-tag poses from far away look far too sure.
    max_position_sd_m : float
        Poses whose predicted position sd (root of the covariance trace) exceeds this are
        refused (far, small, few tags: the planar pose is then barely determined).
    n_hypotheses : int
        Tags (largest in the image first) whose own poses are tried as consensus hypotheses.
    detections : list of Detection, optional
        Skip detection and use these (for timing and tests).

    Returns
    -------
    PoseResult
        ``valid=False`` with a ``reason`` for anything short of a pose; never raises on the
        image's content.
    """
    if detections is None:
        gray = _gray(image)
        if isinstance(gray, str):
            return _no_pose(gray)
        detections = (detector or _default_detector()).detect(gray)
    if not detections:
        return _no_pose("no tags detected")
    known = [d for d in detections if d.tag_id in tag_map.by_id]
    unknown = tuple(sorted(d.tag_id for d in detections if d.tag_id not in tag_map.by_id))
    if len(known) < min_tags:
        return _no_pose(
            f"{len(known)} map tag(s) detected, need {min_tags}"
            + (f" (ids not in the map: {list(unknown)})" if unknown else ""),
            unknown_ids=unknown,
        )
    obj = np.concatenate([tag_map.by_id[d.tag_id].corners_map() for d in known])
    img = np.concatenate([d.corners_px for d in known])
    mask = _refine_inliers(
        obj, img, camera, inlier_px, _inlier_tags(obj, img, camera, inlier_px, n_hypotheses)
    )
    inl = [d for d, m in zip(known, mask, strict=True) if m]
    rejected = tuple(sorted(d.tag_id for d, m in zip(known, mask, strict=True) if not m))
    if len(inl) < min_tags:
        return _no_pose(
            f"{len(inl)} consistent map tag(s) of {len(known)}, need {min_tags}",
            rejected_ids=rejected,
            unknown_ids=unknown,
        )
    sel = np.repeat(mask, 4)
    fit = _fit(obj[sel], img[sel], camera)
    if fit is None or _camera_height(*fit) <= 0.0:
        return _no_pose("PnP failed or put the camera below the map", rejected_ids=rejected)
    rvec, tvec = fit
    cov, body_cov, rms = _covariances(obj[sel], img[sel], rvec, tvec, camera, sigma_floor_px)
    R, p = _pose_of(rvec, tvec)
    sd = math.sqrt(max(float(np.trace(cov[:3, :3])), 0.0))
    if sd > max_position_sd_m:
        return _no_pose(
            f"pose too uncertain: position sd {sd:.3f} m > {max_position_sd_m} m "
            f"from {len(inl)} tag(s)",
            n_tags=len(inl),
            tag_ids=tuple(d.tag_id for d in inl),
            rejected_ids=rejected,
            unknown_ids=unknown,
        )
    Rb = R @ camera.R_body_cam.T
    return PoseResult(
        valid=True,
        position_m=p,
        quaternion_wxyz=quat_canonical(quat_from_matrix(R)),
        yaw_deg=math.degrees(heading_of(Rb, 0)),
        body_position_m=p - Rb @ camera.t_body_cam_m,
        body_quaternion_wxyz=quat_canonical(quat_from_matrix(Rb)),
        covariance=cov,
        body_covariance=body_cov,
        n_tags=len(inl),
        tag_ids=tuple(d.tag_id for d in inl),
        rejected_ids=rejected,
        unknown_ids=unknown,
        reprojection_rms_px=rms,
    )
