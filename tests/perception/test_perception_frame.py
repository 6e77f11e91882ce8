"""ToF frames, the strict JSON loader, zone validity and "no estimate" on every bad frame."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from qr01.perception import (
    FrameFormatError,
    ToFFrame,
    ZoneGeometry,
    ZoneReason,
    estimate_plane,
    fit_plane_robust,
    fit_plane_svd,
    load_frame_json,
    zone_validity,
)


@pytest.fixture(scope="module")
def geom(cfg):
    return ZoneGeometry.from_config(cfg.tof)


def level_frame(geom, height_m=1.0, status=5):
    """Level ground ``height_m`` below the sensor, radial ranges (mm)."""
    t = height_m / -geom.rays_body[:, 2]
    return t * 1000.0, np.full(geom.n_zones, status)


# ---------------------------------------------------------------- frame construction


def test_from_arrays_keeps_driver_order_and_types():
    d = np.arange(64) + 100
    f = ToFFrame.from_arrays(d, [5] * 64, 1.5)
    assert f.ok and f.reason is None and f.n_zones == 64
    assert f.distance_mm.dtype == np.float64 and f.target_status.dtype == np.uint8
    np.testing.assert_array_equal(f.distance_mm, d)
    assert f.timestamp_s == 1.5
    with pytest.raises(ValueError):
        f.distance_mm[0] = 3.0  # frames are immutable


@pytest.mark.parametrize(
    ("dist", "status", "fragment"),
    [
        ([1.0] * 63, [5] * 64, "distance_mm has 63 values"),
        ([1.0] * 64, [5] * 65, "target_status has 65 values"),
        ([[1.0] * 8] * 8, [5] * 64, "shape (8, 8)"),
        (["a"] * 64, [5] * 64, "not numeric"),
        (None, [5] * 64, "shape ()"),
        ([1.0] * 64, object(), "target_status"),
    ],
)
def test_from_arrays_never_raises_and_says_why(dist, status, fragment):
    f = ToFFrame.from_arrays(dist, status)
    assert not f.ok
    assert fragment in f.reason
    assert f.n_zones == 64 and np.all(np.isnan(f.distance_mm))
    assert np.all(f.target_status == 255)


def test_bad_status_values_become_no_target():
    f = ToFFrame.from_arrays([1000.0] * 64, [5, -1, 256, 5.5, np.nan] + [9] * 59)
    assert f.ok
    assert f.target_status[:5].tolist() == [5, 255, 255, 255, 255]


def test_bad_timestamp_becomes_zero():
    assert ToFFrame.from_arrays([1.0] * 64, [5] * 64, "x").timestamp_s == 0.0
    assert ToFFrame.from_arrays([1.0] * 64, [5] * 64, math.inf).timestamp_s == 0.0


def test_from_driver_reads_the_ctypes_like_object():
    data = SimpleNamespace(distance_mm=list(range(64)), target_status=[5] * 64)
    f = ToFFrame.from_driver(data, 2.0)
    assert f.ok and f.distance_mm[10] == 10 and f.timestamp_s == 2.0
    assert not ToFFrame.from_driver(object()).ok


# ---------------------------------------------------------------- strict JSON


def write(tmp_path, obj, name="frame.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def test_json_round_trip(tmp_path):
    d = [1000.0 + i for i in range(64)]
    d[3] = math.nan
    f = ToFFrame.from_arrays(d, [5] * 64, 3.0)
    g = load_frame_json(write(tmp_path, f.to_json_dict()))
    np.testing.assert_array_equal(g.distance_mm, f.distance_mm)  # NaN written as null
    np.testing.assert_array_equal(g.target_status, f.target_status)
    assert g.timestamp_s == 3.0


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("{not json", "not valid JSON"),
        ([1, 2, 3], "expected a JSON object"),
        ({"distance_mm": [1] * 64}, "missing key(s) target_status"),
        ({"distance_mm": [1] * 63, "target_status": [5] * 64}, "must have 64 values"),
        ({"distance_mm": 5, "target_status": [5] * 64}, "must be a list of 64"),
        ({"distance_mm": ["1"] * 64, "target_status": [5] * 64}, "'distance_mm'[0] must be"),
        ({"distance_mm": [True] * 64, "target_status": [5] * 64}, "must be a number"),
        ({"distance_mm": [1] * 64, "target_status": [5.5] * 64}, "integer status 0..255"),
        ({"distance_mm": [1] * 64, "target_status": [300] * 64}, "integer status 0..255"),
        ({"distance_mm": [1] * 64, "target_status": [None] * 64}, "must be a number"),
        ({"distance_mm": [1] * 64, "target_status": [5] * 64, "timestamp_s": "t"}, "timestamp"),
    ],
)
def test_json_loader_is_strict(tmp_path, content, fragment):
    with pytest.raises(FrameFormatError) as err:
        load_frame_json(write(tmp_path, content))
    assert fragment in str(err.value)


def test_json_loader_missing_file(tmp_path):
    with pytest.raises(FrameFormatError, match="cannot read frame file"):
        load_frame_json(tmp_path / "nope.json")


# ---------------------------------------------------------------- validity


def test_each_rejection_reason(cfg):
    d = np.full(64, 1000.0)
    s = np.full(64, 5)
    d[1], d[2], d[3], d[4], d[5], d[6], d[7] = np.nan, np.inf, 0.0, -5.0, 10.0, 4500.0, 3600.0
    s[8] = 255
    s[9] = 9  # valid with a large pulse
    s[10] = 4  # a failure code
    shadow = np.zeros(64, bool)
    shadow[[11, 12]] = True
    d[12] = np.nan  # a stronger reason wins over the shadow
    v = zone_validity(ToFFrame.from_arrays(d, s), cfg.tof, shadow)
    R = ZoneReason
    expected = {
        0: R.VALID,
        1: R.NOT_FINITE,
        2: R.NOT_FINITE,
        3: R.NON_POSITIVE,
        4: R.NON_POSITIVE,
        5: R.BELOW_MIN,
        6: R.ABOVE_MAX,
        7: R.ABOVE_GATE,
        8: R.STATUS,
        9: R.VALID,
        10: R.STATUS,
        11: R.SHADOWED,
        12: R.NOT_FINITE,
    }
    for k, reason in expected.items():
        assert v.reasons[k] == reason, k
    assert v.mask.sum() == 64 - 11
    assert v.mask[0] and v.mask[9] and not v.mask[11]


def _reason_of(d_mm: float, status: int, shadowed: bool, tof) -> ZoneReason:
    """One zone's reason by the documented precedence, written independently."""
    r = d_mm * 1e-3
    checks = (
        (status not in tof.valid_status, ZoneReason.STATUS),
        (not math.isfinite(r), ZoneReason.NOT_FINITE),
        (r <= 0.0, ZoneReason.NON_POSITIVE),
        (r < tof.min_range_m, ZoneReason.BELOW_MIN),
        (r > tof.max_range_m, ZoneReason.ABOVE_MAX),
        (r > tof.gate_m, ZoneReason.ABOVE_GATE),
        (shadowed, ZoneReason.SHADOWED),
    )
    return next((why for bad, why in checks if bad), ZoneReason.VALID)


_BAD_DISTANCES_MM = st.sampled_from(
    [1000.0, math.nan, math.inf, -math.inf, 0.0, -5.0, 10.0, 20.0, 4000.0, 4500.0, 3500.0, 3600.0]
)


@settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data(), n_bad=st.integers(0, 64))
def test_reasons_follow_the_precedence_however_many_zones_fail(cfg, data, n_bad):
    """A few rejected zones take a per-zone path, many the vectorised one: both give each
    zone the reason of the documented precedence, and the mask is exactly the VALID ones."""
    d, s, shadow = [1000.0] * 64, [5] * 64, [False] * 64
    bad = data.draw(st.lists(st.integers(0, 63), min_size=n_bad, max_size=n_bad, unique=True))
    for k in bad:
        d[k] = data.draw(_BAD_DISTANCES_MM)
        s[k] = data.draw(st.sampled_from([5, 9, 4, 255, 0]))
        shadow[k] = data.draw(st.booleans())
    v = zone_validity(ToFFrame.from_arrays(d, s), cfg.tof, np.array(shadow))
    want = [_reason_of(d[k], s[k], shadow[k], cfg.tof) for k in range(64)]
    assert v.reasons.tolist() == [int(w) for w in want]
    np.testing.assert_array_equal(v.mask, np.array(want) == ZoneReason.VALID)


def test_range_limits_are_inclusive(cfg):
    d = np.full(64, 1000.0)
    d[0], d[1] = cfg.tof.min_range_m * 1000, cfg.tof.gate_m * 1000
    v = zone_validity(ToFFrame.from_arrays(d, [5] * 64), cfg.tof)
    assert v.mask[0] and v.mask[1]


# ---------------------------------------------------------------- no estimate, never raise


@pytest.mark.parametrize("method", ["svd", "robust"])
def test_every_bad_frame_gives_a_defined_no_estimate(cfg, geom, method):
    good_d, good_s = level_frame(geom)
    cases = {
        "wrong length": ToFFrame.from_arrays(good_d[:60], good_s[:60]),
        "all NaN": ToFFrame.from_arrays(np.full(64, np.nan), good_s),
        "all invalid status": ToFFrame.from_arrays(good_d, np.full(64, 255)),
        "all beyond the gate": ToFFrame.from_arrays(good_d * 3.6, good_s),
        "two valid zones": ToFFrame.from_arrays(good_d, np.where(np.arange(64) < 2, 5, 255)),
        "collinear (one row)": ToFFrame.from_arrays(good_d, np.where(np.arange(64) < 8, 5, 255)),
        "collinear (one column)": ToFFrame.from_arrays(
            good_d, np.where(np.arange(64) % 8 == 3, 5, 255)
        ),
    }
    fragments = {
        "wrong length": "bad frame: distance_mm has 60 values",
        "all NaN": "fewer than 3 valid zones (0; rejected: 64 not_finite)",
        "all invalid status": "64 status",
        "all beyond the gate": "above_gate",
        "two valid zones": "fewer than 3 valid zones (2",
        "collinear (one row)": "collinear",
        "collinear (one column)": "collinear",
    }
    for name, frame in cases.items():
        est = estimate_plane(frame, geom, cfg, servo_rad=0.0, method=method)
        assert not est.valid, name
        assert fragments[name] in est.reason, (name, est.reason)
        assert math.isnan(est.slope_deg) and np.all(np.isnan(est.normal))
        assert est.to_json_dict()["valid"] is False
        json.dumps(est.to_json_dict(), allow_nan=False)  # no NaN leaks into JSON


def test_three_valid_zones_are_enough(cfg, geom):
    d, _ = level_frame(geom)
    s = np.full(64, 255)
    s[[0, 7, 60]] = 5
    est = estimate_plane(ToFFrame.from_arrays(d, s), geom, cfg, method="robust")
    assert est.valid and est.n_valid == 3 and est.n_inliers == 3
    assert est.slope_deg == pytest.approx(0.0, abs=1e-9)
    assert est.noise_m == 0.0


def test_zone_count_mismatch_is_no_estimate(cfg, geom):
    f = ToFFrame.from_arrays([1000.0] * 16, [5] * 16, n_zones=16)
    est = estimate_plane(f, geom, cfg)
    assert not est.valid and "16 zones" in est.reason


def test_fit_functions_reject_bad_points():
    for fit in (fit_plane_svd, fit_plane_robust):
        assert "shape (N, 3)" in fit(np.zeros((5, 2))).reason
        assert "numeric" in fit([["a", "b", "c"]]).reason
        assert "fewer than 3" in fit([[0, 0, -1], [1, 0, -1], [np.nan, 0, 0]]).reason
        assert "coincide" in fit([[0, 0, -1]] * 5).reason
        assert "collinear" in fit([[0, 0, -1], [1, 0, -1], [2, 0, -1], [3, 0, -1]]).reason
        through = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]  # the origin is on the plane
        assert "through the sensor" in fit(through).reason
        assert "origin" in fit(np.eye(3) - 2, origin=[np.nan, 0, 0]).reason
        assert "up" in fit(np.eye(3) - 2, up=[0, 0, 0]).reason


def test_nan_rows_are_dropped_and_reported_per_row():
    pts = np.array([[0, 0, -1], [1, 0, -1], [np.nan, 0, -1], [0, 1, -1], [1, 1, -1.0]])
    for fit in (fit_plane_svd, fit_plane_robust):
        est = fit(pts)
        assert est.valid and est.n_valid == 4
        assert est.inliers.tolist() == [True, True, False, True, True]


def test_bad_method_and_attitude_are_programming_errors(cfg, geom):
    f = ToFFrame.from_arrays(*level_frame(geom))
    with pytest.raises(ValueError, match="method"):
        estimate_plane(f, geom, cfg, method="ransac")
    with pytest.raises(ValueError, match="attitude"):
        estimate_plane(f, geom, cfg, attitude=[1.0, 0.0])
    nan_att = estimate_plane(f, geom, cfg, attitude=[np.nan, 0, 0, 0])
    assert not nan_att.valid and "attitude" in nan_att.reason


# ---------------------------------------------------------------- fuzzing

_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
_values = st.one_of(
    st.lists(_floats, min_size=0, max_size=70),
    st.lists(st.floats(0.0, 5000.0), min_size=64, max_size=64),
    st.lists(st.integers(-(2**40), 2**40), min_size=64, max_size=64),
)
_status = st.one_of(
    st.lists(st.sampled_from([5, 9, 255, 0, 4, 6]), min_size=64, max_size=64),
    st.lists(st.integers(-5, 300), min_size=60, max_size=66),
    st.lists(_floats, min_size=64, max_size=64),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    dist=_values,
    status=_status,
    servo=st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True)),
    method=st.sampled_from(["svd", "robust"]),
)
def test_random_frames_never_raise(cfg, geom, dist, status, servo, method):
    frame = ToFFrame.from_arrays(dist, status, 0.0)
    est = estimate_plane(frame, geom, cfg, servo_rad=servo, method=method)
    json.dumps(est.to_json_dict(), allow_nan=False)
    if est.valid:
        assert np.linalg.norm(est.normal) == pytest.approx(1.0)
        assert est.distance_m > 0.0 and 0.0 <= est.aspect_deg < 360.0
        assert 3 <= est.n_inliers <= est.n_valid <= 64
    else:
        assert est.reason


@settings(max_examples=100, deadline=None)
@given(
    pts=st.lists(st.tuples(_floats, _floats, _floats), min_size=0, max_size=40).map(
        lambda rows: np.array(rows, dtype=float).reshape(-1, 3)
    ),
)
def test_fits_on_random_points_never_raise(pts):
    for fit in (fit_plane_svd, fit_plane_robust):
        est = fit(pts)
        assert est.valid or est.reason


def test_overflowing_points_do_not_hang_the_svd():
    # regression: LAPACK's SVD looped forever on the inf/NaN that centring 1e308 produces
    v = 1e308
    pts = np.array([[v, 0, 1], [0, v, 2], [1, 2, v], [v, v, 0.5], [3, -v, 1], [2, 2, 2]])
    for fit in (fit_plane_svd, fit_plane_robust):
        est = fit(pts)
        assert not est.valid and "overflow" in est.reason
