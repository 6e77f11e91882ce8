"""How many whole, detectable tags a level camera sees anywhere over a map.

The check is a lower bound, not a sample: for a nadir camera (optical axis straight down,
pinhole without distortion) at height h and yaw psi, a tag is counted when its whole printed
9-cell square lies inside the image with ``border_px`` to spare and its printed side spans at
least ``min_tag_px`` pixels. For one tag the camera positions that see it whole form a
rectangle in camera-aligned coordinates, so the count over a map is a sum of rectangles,
rasterised with a difference array at ``step_m``; a raster cell is credited only with the
rectangles that contain all of it, so every position inside the cell sees at least that many.
The yaw is sampled every ``yaw_step_deg`` and each rectangle is shrunk by the farthest
corner's travel over half a step, so the bound holds for every yaw in between. Over height the
count of one tag size only grows with h (a larger footprint) until the size drops below
``min_tag_px``, so the worst case over [h_min, h_max] is at h_min or just above a size's
limit: those heights are checked (plus any the caller adds for the table).

Coordinates: the map frame of :mod:`qr01.localization.tagmap`; the domain is the map inset by
``edge_margin_m``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from qr01.localization.camera import PinholeCamera
from qr01.localization.tagmap import TagMap

__all__ = ["CoverageReport", "critical_heights", "map_coverage"]


@dataclass(frozen=True)
class CoverageReport:
    """Worst case of whole detectable tags in view.

    Attributes
    ----------
    heights_m : tuple of float
        Heights checked (m).
    worst_count : tuple of int
        Minimum over positions and yaws, per height.
    worst_where : tuple of (x_m, y_m, yaw_deg)
        A position and yaw reaching that minimum, per height.
    share_ok : tuple of float
        Share of raster cells and yaws with at least ``need`` tags (a lower bound), per height.
    need : int
        The count the map is meant to guarantee (4).
    worst : int
        Minimum over everything.
    worst_height_m : float
    min_tag_px, border_px, edge_margin_m, step_m, yaw_step_deg : float
        The criterion and resolution used.
    """

    heights_m: tuple[float, ...]
    worst_count: tuple[int, ...]
    worst_where: tuple[tuple[float, float, float], ...]
    share_ok: tuple[float, ...]
    need: int
    min_tag_px: float
    border_px: float
    edge_margin_m: float
    step_m: float
    yaw_step_deg: float

    @property
    def worst(self) -> int:
        return min(self.worst_count)

    def holds_from_m(self) -> float | None:
        """Lowest checked height from which every checked height has ``need`` tags, or None.

        Between two critical heights the count only grows with height, so when the checked
        heights include the critical ones (the default) the guarantee holds on the whole
        interval from this height to the top of the range.
        """
        out = None
        for h, n in sorted(zip(self.heights_m, self.worst_count, strict=True), reverse=True):
            if n < self.need:
                break
            out = h
        return out

    @property
    def worst_height_m(self) -> float:
        return self.heights_m[int(np.argmin(self.worst_count))]

    def to_dict(self) -> dict[str, object]:
        return {
            "worst": self.worst,
            "worst_height_m": self.worst_height_m,
            "holds_from_m": self.holds_from_m(),
            "heights_m": list(self.heights_m),
            "worst_count": list(self.worst_count),
            "worst_where": [list(w) for w in self.worst_where],
            "share_ok": list(self.share_ok),
            "need": self.need,
            "min_tag_px": self.min_tag_px,
            "border_px": self.border_px,
            "edge_margin_m": self.edge_margin_m,
            "step_m": self.step_m,
            "yaw_step_deg": self.yaw_step_deg,
        }


def critical_heights(
    tag_map: TagMap, camera: PinholeCamera, h_min: float, h_max: float, min_tag_px: float
) -> list[float]:
    """h_min and, for each tag size, the height just above which it stops being detectable."""
    f = min(camera.fx, camera.fy)
    sizes = sorted({t.printed_size_m for t in tag_map.tags})
    hs = [h_min] + [s * f / min_tag_px * (1 + 1e-6) for s in sizes]
    return sorted({round(h, 6) for h in hs if h_min <= h <= h_max})


def _view_box(camera: PinholeCamera, h: float, border_px: float) -> tuple[float, ...]:
    # Floor extent (m) of the image minus the border, along image right (a) and down (b).
    cx, cy = camera.K[0, 2], camera.K[1, 2]
    a_lo = (-0.5 + border_px - cx) * h / camera.fx
    a_hi = (camera.width_px - 0.5 - border_px - cx) * h / camera.fx
    b_lo = (-0.5 + border_px - cy) * h / camera.fy
    b_hi = (camera.height_px - 0.5 - border_px - cy) * h / camera.fy
    return a_lo, a_hi, b_lo, b_hi


def _count_at(
    centres: np.ndarray,
    halves: np.ndarray,
    box: tuple[float, ...],
    psi: float,
    shrink: float,
    domain: tuple[float, float, float, float],
    step: float,
    need: int,
) -> tuple[int, float, float, float]:
    """Min count over the domain at one yaw: (count, x, y of a worst cell, share >= need)."""
    xa, ya, xb, yb = domain
    ex, ey = np.array([math.cos(psi), math.sin(psi)]), np.array([math.sin(psi), -math.cos(psi)])
    a_lo, a_hi, b_lo, b_hi = box
    corners = np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]])
    A0, A1 = (corners @ ex).min() - step, (corners @ ex).max() + step
    B0, B1 = (corners @ ey).min() - step, (corners @ ey).max() + step
    na, nb = math.ceil((A1 - A0) / step), math.ceil((B1 - B0) / step)
    ext = halves * (abs(math.cos(psi)) + abs(math.sin(psi)))  # tag half-extent along a and b
    ta, tb = centres @ ex, centres @ ey
    # Camera positions (A, B) that see the tag whole: A in [ta + ext - a_hi, ta - ext - a_lo].
    lo_a, hi_a = ta + ext - a_hi + shrink, ta - ext - a_lo - shrink
    lo_b, hi_b = tb + ext - b_hi + shrink, tb - ext - b_lo - shrink
    # Raster cells fully inside [lo, hi]: first index ceil((lo - A0)/step), last floor(...)-1.
    i0 = np.clip(np.ceil((lo_a - A0) / step).astype(int), 0, na)
    i1 = np.clip(np.floor((hi_a - A0) / step).astype(int), 0, na)
    j0 = np.clip(np.ceil((lo_b - B0) / step).astype(int), 0, nb)
    j1 = np.clip(np.floor((hi_b - B0) / step).astype(int), 0, nb)
    ok = (i1 > i0) & (j1 > j0)
    diff = np.zeros((na + 1, nb + 1), np.int32)
    for ii, jj, w in ((i0, j0, 1), (i1, j0, -1), (i0, j1, -1), (i1, j1, 1)):
        np.add.at(diff, (ii[ok], jj[ok]), w)
    count = diff.cumsum(0).cumsum(1)[:na, :nb]
    # Cells touching the domain: centre within the domain grown by half a cell diagonal.
    Ac = A0 + (np.arange(na) + 0.5) * step
    Bc = B0 + (np.arange(nb) + 0.5) * step
    AA, BB = np.meshgrid(Ac, Bc, indexing="ij")
    X, Y = AA * ex[0] + BB * ey[0], AA * ex[1] + BB * ey[1]
    g = step * math.sqrt(0.5)
    inside = (X >= xa - g) & (X <= xb + g) & (Y >= ya - g) & (Y <= yb + g)
    masked = np.where(inside, count, np.iinfo(np.int32).max)
    k = int(np.argmin(masked))
    share = float(np.mean(count[inside] >= need))
    return int(masked.flat[k]), float(X.flat[k]), float(Y.flat[k]), share


def map_coverage(
    tag_map: TagMap,
    camera: PinholeCamera,
    heights_m: Sequence[float] | None = None,
    h_range_m: tuple[float, float] = (0.3, 5.0),
    min_tag_px: float = 24.0,
    border_px: float = 2.0,
    edge_margin_m: float = 0.25,
    step_m: float = 0.01,
    yaw_step_deg: float = 5.0,
    need: int = 4,
) -> CoverageReport:
    """Worst-case count of whole detectable tags seen by a level camera over the map.

    Parameters
    ----------
    tag_map : TagMap
    camera : PinholeCamera
        Intrinsics only (distortion ignored; the optical axis is taken as straight down).
    heights_m : sequence of float, optional
        Heights to check (m); default :func:`critical_heights` over ``h_range_m``, which bounds
        every height in the range.
    min_tag_px : float
        Smallest printed tag side counted (px); pupil-apriltags finds 41h12 tags reliably from
        about 24 px with quad_decimate 1 (docs/localization.md).
    border_px : float
        Pixels to spare between the printed square and the image edge.
    edge_margin_m : float
        Camera positions closer than this to the map's edge are not checked (m).
    step_m : float
        Position raster (m).
    yaw_step_deg : float
        Yaw sampling (deg) over [0, 360).
    need : int
        Count whose share of positions is reported.
    """
    if heights_m is None:
        heights_m = critical_heights(tag_map, camera, *h_range_m, min_tag_px)
    heights_m = sorted(set(heights_m))
    xy = np.array([[t.x_m, t.y_m] for t in tag_map.tags])
    printed = np.array([t.printed_size_m for t in tag_map.tags])
    domain = (
        edge_margin_m,
        edge_margin_m,
        tag_map.width_m - edge_margin_m,
        tag_map.height_m - edge_margin_m,
    )
    f = min(camera.fx, camera.fy)
    half_step = math.radians(yaw_step_deg) / 2
    counts, wheres, shares = [], [], []
    for h in heights_m:
        keep = printed * f / h >= min_tag_px
        box = _view_box(camera, h, border_px)
        reach = math.hypot(max(-box[0], box[1]), max(-box[2], box[3]))
        shrink = reach * half_step  # farthest corner's travel over half a yaw step
        best = (np.iinfo(np.int32).max, 0.0, 0.0, 0.0)
        share = []
        for psi_deg in np.arange(0.0, 360.0, yaw_step_deg):
            n, x, y, ok = _count_at(
                xy[keep],
                printed[keep] / 2,
                box,
                math.radians(psi_deg),
                shrink,
                domain,
                step_m,
                need,
            )
            share.append(ok)
            if n < best[0]:
                best = (n, x, y, float(psi_deg))
        counts.append(best[0])
        shares.append(round(float(np.mean(share)), 4))
        wheres.append((round(best[1], 3), round(best[2], 3), best[3]))
    return CoverageReport(
        tuple(float(h) for h in heights_m),
        tuple(counts),
        tuple(wheres),
        tuple(shares),
        need,
        min_tag_px,
        border_px,
        edge_margin_m,
        step_m,
        yaw_step_deg,
    )
