"""Which zones of a frame can be used for the plane fit, and why the others cannot.

A zone is used if its status is one of ``cfg.tof.valid_status`` (ST: 5 valid, 9 valid with a
large pulse), its range is finite and positive, inside the datasheet's
``[min_range_m, max_range_m]`` (2-400 cm), not beyond the thesis's gate ``gate_m`` (3.5 m,
4.2.5.1), and, when a shadow mask is given, not hidden by a leg or pad.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum
from functools import lru_cache
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from qr01.config.schema import ToFConfig
    from qr01.perception.frame import ToFFrame

__all__ = ["ZoneReason", "ZoneValidity", "describe_reasons", "status_table", "zone_validity"]

# Up to this many rejected zones, their reasons are worked out per zone in Python floats.
_FEW_REJECTED = 12


class ZoneReason(IntEnum):
    """Why a zone is not used; the first that applies, in this order of precedence."""

    VALID = 0
    FRAME = 1  #: the whole frame was malformed (ToFFrame.reason)
    STATUS = 2  #: target status not in valid_status
    NOT_FINITE = 3  #: NaN or infinite distance
    NON_POSITIVE = 4  #: zero or negative distance
    BELOW_MIN = 5  #: shorter than min_range_m
    ABOVE_MAX = 6  #: longer than max_range_m
    ABOVE_GATE = 7  #: longer than gate_m (thesis's 3.5 m)
    SHADOWED = 8  #: hidden by a leg or pad at this servo angle


class ZoneValidity(NamedTuple):
    """Result of :func:`zone_validity`.

    Attributes
    ----------
    mask : ndarray of bool, shape (n_zones,)
        True for zones to use, driver order.
    reasons : ndarray of uint8, shape (n_zones,)
        A :class:`ZoneReason` value per zone (0 = used).
    """

    mask: NDArray[np.bool_]
    reasons: NDArray[np.uint8]


@lru_cache(maxsize=32)
def _status_table(valid_status: tuple[int, ...]) -> NDArray[np.bool_]:
    table = np.zeros(256, dtype=bool)
    for s in valid_status:
        if 0 <= s <= 255:
            table[s] = True
    table.setflags(write=False)
    return table


def status_table(valid_status: Sequence[int]) -> NDArray[np.bool_]:
    """Which ULD status codes count as a measurement, indexed by code: shape (256,), cached.

    ``status_table(valid)[frame.target_status]`` is ``np.isin(frame.target_status, valid)``
    for a uint8 status array, as one fancy-index instead of a sort (16 us per frame).
    """
    return _status_table(tuple(valid_status))


def zone_validity(
    frame: ToFFrame, tof: ToFConfig, shadow: NDArray[np.bool_] | None = None
) -> ZoneValidity:
    """Mask of usable zones and a reason code for every zone; never raises.

    Parameters
    ----------
    frame : ToFFrame
    tof : ToFConfig
        Uses ``valid_status``, ``min_range_m``, ``max_range_m`` and ``gate_m``.
    shadow : ndarray of bool, shape (n_zones,), optional
        True for zones hidden by the gear (:func:`qr01.perception.shadows.shadow_mask`).

    Returns
    -------
    ZoneValidity
    """
    n = frame.n_zones
    if frame.reason is not None:
        return ZoneValidity(np.zeros(n, bool), np.full(n, ZoneReason.FRAME, np.uint8))
    r = frame.distance_mm * 1e-3
    status_ok = status_table(tof.valid_status)[frame.target_status]
    # NaN compares False, so this one expression rejects every failure mode at once
    ok = status_ok & (r >= tof.min_range_m) & (r <= min(tof.max_range_m, tof.gate_m))
    if shadow is not None and shadow.shape == (n,):
        ok &= ~shadow
    if ok.all():  # the common case: no reason to work out
        return ZoneValidity(ok, np.zeros(n, dtype=np.uint8))
    bad = np.flatnonzero(~ok)
    if len(bad) <= _FEW_REJECTED:
        return ZoneValidity(ok, _few_reasons(n, bad, r, status_ok, tof))
    reasons = np.zeros(n, dtype=np.uint8)
    # assigned from the lowest precedence up, so the strongest reason is the one left
    if shadow is not None and shadow.shape == (n,):
        reasons[shadow] = ZoneReason.SHADOWED
    # comparisons with NaN are False, so NaN zones fall through to NOT_FINITE below
    reasons[r > tof.gate_m] = ZoneReason.ABOVE_GATE
    reasons[r > tof.max_range_m] = ZoneReason.ABOVE_MAX
    reasons[(r > 0.0) & (r < tof.min_range_m)] = ZoneReason.BELOW_MIN
    reasons[r <= 0.0] = ZoneReason.NON_POSITIVE
    reasons[~np.isfinite(r)] = ZoneReason.NOT_FINITE
    reasons[~status_ok] = ZoneReason.STATUS
    return ZoneValidity(ok, reasons)


def _few_reasons(
    n: int,
    bad: NDArray[np.intp],
    r: NDArray[np.float64],
    status_ok: NDArray[np.bool_],
    tof: ToFConfig,
) -> NDArray[np.uint8]:
    """The reasons of :func:`zone_validity` when only the zones ``bad`` are rejected: the same
    precedence, decided per zone on floats (a dozen numpy calls cost more for a few zones)."""
    lo, hi, gate = tof.min_range_m, tof.max_range_m, tof.gate_m
    codes: list[int] = []
    for ri, si in zip(r[bad].tolist(), status_ok[bad].tolist(), strict=True):
        if not si:
            code = ZoneReason.STATUS.value
        elif not math.isfinite(ri):
            code = ZoneReason.NOT_FINITE.value
        elif ri <= 0.0:
            code = ZoneReason.NON_POSITIVE.value
        elif ri < lo:
            code = ZoneReason.BELOW_MIN.value
        elif ri > hi:
            code = ZoneReason.ABOVE_MAX.value
        elif ri > gate:
            code = ZoneReason.ABOVE_GATE.value
        else:  # in range with a good status, yet rejected: only a shadow does that
            code = ZoneReason.SHADOWED.value
        codes.append(code)
    reasons = np.zeros(n, dtype=np.uint8)
    reasons[bad] = codes
    return reasons


def describe_reasons(reasons: NDArray[np.uint8]) -> str:
    """Counts of the rejection reasons, e.g. ``"40 status, 22 above_gate"``."""
    counts = np.bincount(reasons, minlength=len(ZoneReason))
    parts = [
        f"{int(counts[r])} {r.name.lower()}"
        for r in ZoneReason
        if r is not ZoneReason.VALID and counts[r]
    ]
    return ", ".join(parts) if parts else "none rejected"
