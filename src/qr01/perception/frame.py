"""One VL53L5CX ranging frame, shaped like the real driver's output.

Driver order
------------
Pimoroni's ``vl53l5cx-ctypes`` wraps ST's ultra-lite driver (ULD); its ``get_data()`` returns
the ULD's ``VL53L5CX_ResultsData`` with ``distance_mm`` (int16, mm) and ``target_status``
(uint8) of 64 entries each in 8x8 mode (one target per zone). The ULD orders zones row-major:
zone ``k`` is row ``k // 8``, column ``k % 8`` of the SPAD grid (16 zones, ``k // 4``,
``k % 4`` in 4x4 mode). How rows and columns map to directions in space is the job of
:class:`qr01.perception.zones.ZoneGeometry`; this module only keeps the order untouched.

Run time versus load time
-------------------------
:meth:`ToFFrame.from_arrays` is what a driver adapter or the simulator calls inside the control
loop: it never raises. Data of the wrong length, non-numeric data or anything else that cannot
be a frame gives a frame whose :attr:`ToFFrame.reason` says why, with every zone set to "no
target", so the estimator reports "no estimate" and the loop goes on (ARCHITECTURE.md,
Conventions). NaN, negative or zero ranges are *zone* problems, kept as they are and rejected
zone by zone by :func:`qr01.perception.validity.zone_validity`.

:func:`load_frame_json` is for files given on the command line: it is strict and raises
:class:`FrameFormatError` with a message naming the key and the problem.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "NO_TARGET_STATUS",
    "FrameFormatError",
    "ToFFrame",
    "load_frame_json",
]

#: Status the ULD reports for a zone with no target; used to fill frames that are invalid.
NO_TARGET_STATUS = 255

_DEFAULT_ZONES = 64


class FrameFormatError(ValueError):
    """A frame file (JSON) that is not a well-formed frame; the message says what is wrong."""


@dataclass(frozen=True, eq=False)
class ToFFrame:
    """One multizone ranging frame in driver order.

    Attributes
    ----------
    distance_mm : ndarray of float64, shape (n_zones,)
        Reported distance per zone (mm), driver order (row-major, see module docstring).
        Float so that a missing value can be NaN; the driver itself gives integers.
    target_status : ndarray of uint8, shape (n_zones,)
        ULD target status per zone (5 = valid, 9 = valid with large pulse, 255 = no target).
    timestamp_s : float
        Time of the frame (s), any clock the caller uses consistently.
    reason : str or None
        None for a well-formed frame; otherwise why the input could not be used. A frame with a
        reason has NaN distances and status 255 everywhere.
    """

    distance_mm: NDArray[np.float64]
    target_status: NDArray[np.uint8]
    timestamp_s: float = 0.0
    reason: str | None = None

    @property
    def n_zones(self) -> int:
        """Number of zones (64 in 8x8 mode)."""
        return int(self.distance_mm.shape[0])

    @property
    def ok(self) -> bool:
        """True if the frame is well-formed (its zones may still all be invalid)."""
        return self.reason is None

    @classmethod
    def invalid(
        cls, reason: str, timestamp_s: float = 0.0, n_zones: int = _DEFAULT_ZONES
    ) -> ToFFrame:
        """A frame that carries only a reason: every zone NaN with status 255."""
        return cls(
            distance_mm=_readonly(np.full(n_zones, np.nan)),
            target_status=_readonly(np.full(n_zones, NO_TARGET_STATUS, dtype=np.uint8)),
            timestamp_s=_safe_time(timestamp_s),
            reason=reason,
        )

    @classmethod
    def from_arrays(
        cls,
        distance_mm: Any,
        target_status: Any,
        timestamp_s: Any = 0.0,
        *,
        n_zones: int = _DEFAULT_ZONES,
    ) -> ToFFrame:
        """Build a frame from driver-like arrays; never raises.

        Parameters
        ----------
        distance_mm : array_like, shape (n_zones,)
            Distances (mm) in driver order: a list, numpy array or ctypes array.
        target_status : array_like, shape (n_zones,)
            ULD status codes; values outside 0..255 or not integral become 255.
        timestamp_s : float
            Frame time (s); a non-finite or non-numeric value becomes 0.0.
        n_zones : int
            Expected zone count (64 for 8x8, 16 for 4x4).

        Returns
        -------
        ToFFrame
            ``reason`` is None if both arrays were usable, else a short explanation.
        """
        t = _safe_time(timestamp_s)
        dist, why = _as_vector(distance_mm, "distance_mm", n_zones)
        if why is not None:
            return cls.invalid(why, t, n_zones)
        fast = _as_uint8(target_status, n_zones)
        if fast is not None:  # the driver's own type: nothing to check
            return cls(_readonly(dist), _readonly(fast), t, None)
        stat, why = _as_vector(target_status, "target_status", n_zones)
        if why is not None:
            return cls.invalid(why, t, n_zones)
        # A status that is not an integer in 0..255 cannot be a ULD code: treat as no target.
        good = np.isfinite(stat) & (stat >= 0) & (stat <= 255) & (stat == np.round(stat))
        status = np.where(good, stat, NO_TARGET_STATUS).astype(np.uint8)
        return cls(_readonly(dist), _readonly(status), t, None)

    @classmethod
    def from_driver(cls, data: Any, timestamp_s: float = 0.0) -> ToFFrame:
        """From the object ``vl53l5cx-ctypes``' ``get_data()`` returns; never raises.

        Uses its ``distance_mm`` and ``target_status`` (first 64 entries: one target per zone).
        """
        try:
            dist = np.asarray(data.distance_mm, dtype=float).reshape(-1)[:_DEFAULT_ZONES]
            stat = np.asarray(data.target_status, dtype=float).reshape(-1)[:_DEFAULT_ZONES]
        except Exception as err:  # a driver glitch must not stop the loop
            return cls.invalid(f"driver data unusable: {type(err).__name__}", timestamp_s)
        return cls.from_arrays(dist, stat, timestamp_s)

    def to_json_dict(self) -> dict[str, Any]:
        """The frame as the JSON object :func:`load_frame_json` reads (NaN written as null)."""
        return {
            "distance_mm": [None if math.isnan(v) else float(v) for v in self.distance_mm],
            "target_status": [int(s) for s in self.target_status],
            "timestamp_s": self.timestamp_s,
        }


def _readonly(a: NDArray) -> NDArray:
    a.setflags(write=False)
    return a


def _safe_time(t: Any) -> float:
    try:
        v = float(t)
    except (TypeError, ValueError):
        return 0.0
    return v if math.isfinite(v) else 0.0


def _as_uint8(x: Any, n: int) -> NDArray[np.uint8] | None:
    """A copy of ``x`` if it already is a uint8 vector of length n (numpy or ctypes), else None."""
    try:
        a = np.asarray(x) if not isinstance(x, list | tuple) else None
    except Exception:  # an object numpy cannot look at: the slow path reports it
        return None
    if a is None or a.dtype != np.uint8 or a.shape != (n,):
        return None
    return a.copy()


def _as_vector(x: Any, name: str, n: int) -> tuple[NDArray[np.float64], str | None]:
    """``x`` as a float vector of length n, or a reason why it is not one."""
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError, OverflowError) as err:
        return np.empty(0), f"{name} is not numeric ({type(err).__name__})"
    if a.ndim != 1:
        return np.empty(0), f"{name} has shape {a.shape}, expected ({n},)"
    if a.shape[0] != n:
        return np.empty(0), f"{name} has {a.shape[0]} values, expected {n}"
    return a, None


# ---------------------------------------------------------------- strict JSON (CLI)


def _strict_numbers(values: Any, key: str, n: int, *, integers: bool) -> list[float]:
    if not isinstance(values, list):
        kind = type(values).__name__
        raise FrameFormatError(f"'{key}' must be a list of {n} numbers, got {kind}")
    if len(values) != n:
        raise FrameFormatError(f"'{key}' must have {n} values (driver order), got {len(values)}")
    out = []
    for i, v in enumerate(values):
        if v is None and not integers:
            out.append(math.nan)  # null: no reading in this zone (JSON has no NaN)
            continue
        # bool is an int in Python; a true/false in a range list is a mistake, not a number
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise FrameFormatError(f"'{key}'[{i}] must be a number, got {json.dumps(v)}")
        if integers and not (float(v).is_integer() and 0 <= v <= 255):
            raise FrameFormatError(f"'{key}'[{i}] must be an integer status 0..255, got {v!r}")
        out.append(float(v))
    return out


def parse_frame_obj(obj: Any, source: str = "<json>", n_zones: int = _DEFAULT_ZONES) -> ToFFrame:
    """Strictly validate a decoded JSON object into a frame.

    Raises
    ------
    FrameFormatError
        If ``obj`` is not an object with ``distance_mm`` and ``target_status`` of ``n_zones``
        numbers each (statuses integers 0..255), or ``timestamp_s`` is not a number. A
        distance may be ``null`` (or Python's non-standard ``NaN``): that is zone data, read as
        NaN and rejected zone by zone, not a malformed file.
    """
    if not isinstance(obj, dict):
        raise FrameFormatError(f"{source}: expected a JSON object, got {type(obj).__name__}")
    missing = [k for k in ("distance_mm", "target_status") if k not in obj]
    if missing:
        raise FrameFormatError(f"{source}: missing key(s) {', '.join(missing)}")
    try:
        dist = _strict_numbers(obj["distance_mm"], "distance_mm", n_zones, integers=False)
        stat = _strict_numbers(obj["target_status"], "target_status", n_zones, integers=True)
    except FrameFormatError as err:
        raise FrameFormatError(f"{source}: {err}") from None
    t = obj.get("timestamp_s", 0.0)
    if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t):
        raise FrameFormatError(f"{source}: 'timestamp_s' must be a finite number, got {t!r}")
    return ToFFrame.from_arrays(dist, stat, float(t), n_zones=n_zones)


def load_frame_json(path: str | Path, n_zones: int = _DEFAULT_ZONES) -> ToFFrame:
    """Read a frame file: ``{"distance_mm": [64], "target_status": [64], "timestamp_s": t}``.

    ``timestamp_s`` is optional (default 0). Other keys are ignored, so that files written by
    loggers with extra metadata still load.

    Raises
    ------
    FrameFormatError
        If the file cannot be read, is not JSON, or is not a well-formed frame.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise FrameFormatError(f"cannot read frame file {p}: {err.strerror}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as err:
        raise FrameFormatError(f"{p} is not valid JSON: {err}") from None
    return parse_frame_obj(obj, str(p), n_zones)
