"""A ToF frame never raises at run time, whatever the driver hands over (hardening issue)."""

from __future__ import annotations

import datetime
import math

import numpy as np
import pytest

from qr01.geometry import wrap_2pi
from qr01.perception.frame import FrameFormatError, parse_frame_obj
from qr01.perception.plane import fit_points
from qr01.ports import ToFFrame


class _Raises:
    def __float__(self):
        raise RuntimeError("a driver object that cannot be read")


@pytest.mark.parametrize(
    "distance, status, stamp",
    [
        ([1000] * 64, [5] * 64, 10**400),  # an int timestamp beyond the float range
        ([_Raises()] * 64, [5] * 64, 0.0),  # elements whose __float__ raises
        ([1000] * 64, [_Raises()] * 64, 0.0),
        ([1000] * 64, [5] * 64, _Raises()),
        ([1 + 2j] * 64, [5] * 64, 0.0),  # complex
        ([True] * 64, [5] * 64, 0.0),  # bools are not ranges
        ([datetime.datetime(2026, 1, 1)] * 64, [5] * 64, 0.0),
        ([10**400] * 64, [5] * 64, 0.0),
    ],
)
def test_from_arrays_never_raises(distance, status, stamp):
    frame = ToFFrame.from_arrays(distance, status, stamp)
    assert math.isfinite(frame.timestamp_s)
    if not isinstance(distance[0], int) or isinstance(distance[0], bool) or distance[0] > 1e308:
        assert frame.reason is not None and "not numeric" in frame.reason
        assert np.isnan(frame.distance_mm).all()


def test_a_good_frame_still_passes():
    frame = ToFFrame.from_arrays(np.full(64, 1000, dtype=np.int16), [5] * 64, 3)
    assert frame.reason is None and frame.timestamp_s == 3.0


def test_huge_integers_in_a_file_are_a_format_error():
    with pytest.raises(FrameFormatError, match="finite"):
        parse_frame_obj({"distance_mm": [10**400] * 64, "target_status": [5] * 64})


def test_aspect_is_never_360_degrees():
    # -1e-17 % (2 pi) is 2 pi in floating point: 819 of 2,000 synthetic 10 deg planes said 360
    assert wrap_2pi(-1e-17) == 0.0
    rng = np.random.default_rng(5)
    for _ in range(200):
        a = rng.uniform(-1e-16, 1e-16)  # downhill along +x, within rounding
        n = np.array([math.sin(0.17) * math.cos(a), math.sin(0.17) * math.sin(a), math.cos(0.17)])
        xy = rng.uniform(-1, 1, (40, 2))
        z = -(n[0] * xy[:, 0] + n[1] * xy[:, 1]) / n[2] - 1.0
        est = fit_points(np.c_[xy, z], np.zeros(3), np.array([0.0, 0.0, 1.0]), "svd")
        assert 0.0 <= est.aspect_deg < 360.0
        assert 0.0 <= est.aspect_rad < 2 * math.pi
