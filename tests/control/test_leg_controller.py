"""The leg controller on synthetic frames, against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qr01.config import override
from qr01.control.leg_controller import (
    LegController,
    max_landing_slope_deg,
    pad_distance,
    thesis_pad_distance,
)
from qr01.gear.linkage import LinkageGeometry, inverse
from qr01.perception.frame import ToFFrame
from qr01.perception.zones import ZoneGeometry
from qr01.ports import Odometry


def _odom(yaw_deg=0.0, roll_deg=0.0, z=1.5):
    r, y = math.radians(roll_deg) / 2, math.radians(yaw_deg) / 2
    q_yaw = np.array([math.cos(y), 0, 0, math.sin(y)])
    q_roll = np.array([math.cos(r), math.sin(r), 0, 0])
    w1, x1, y1, z1 = q_yaw
    w2, x2, y2, z2 = q_roll
    q = np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )
    return Odometry(0.0, np.array([0, 0, z]), q, np.zeros(3), np.zeros(3), np.zeros(3))


def _frame(cfg, odom, slope_deg, aspect_deg, t=0.0):
    """World plane through the origin; ranges by ray-plane intersection (independent)."""
    zones = ZoneGeometry.from_config(cfg.tof)
    s, a = math.radians(slope_deg), math.radians(aspect_deg)
    n = np.array([math.sin(s) * math.cos(a), math.sin(s) * math.sin(a), math.cos(s)])
    rot = odom.rotation
    origin = odom.position_m + rot @ zones.origin_body_m
    dirs = zones.rays_body @ rot.T
    r = -(origin @ n) / (dirs @ n)
    if cfg.tof.range_kind == "depth":
        r = r * np.abs(zones.rays_body[:, 2])
    return ToFFrame.from_arrays(np.round(r * 1000), np.full(64, 5), t)


@pytest.fixture
def cfg0(cfg):
    return override(cfg, leg_control={"filter_time_s": 0.0})


def test_slope_across_legs_and_servo_by_ik(cfg0):
    lc = LegController(cfg0)
    odom = _odom(yaw_deg=0.0)
    out = lc.update(_frame(cfg0, odom, 20.0, 90.0), odom)
    assert out.status == "ok"
    assert out.slope_deg == pytest.approx(20.0, abs=0.1)
    assert out.aspect_deg == pytest.approx(90.0, abs=0.5)
    # downhill along world +y = body +y: already across the legs, no turn
    assert math.degrees(out.yaw_target_rad) == pytest.approx(0.0, abs=0.5)
    geom = LinkageGeometry.from_gear(cfg0.gear)
    assert out.servo_target_rad == pytest.approx(
        float(inverse(geom, math.radians(20.0))), abs=math.radians(0.3)
    )


def test_yaw_takes_the_smaller_turn(cfg0):
    lc = LegController(cfg0)
    odom = _odom(yaw_deg=10.0)
    out = lc.update(_frame(cfg0, odom, 15.0, 200.0), odom)
    # options: 200 - 90 = 110 deg or 200 + 90 = 290 = -70 deg; from 10 deg the nearer is -70
    assert math.degrees(out.yaw_target_rad) == pytest.approx(-70.0, abs=0.5)


def test_body_roll_is_compensated(cfg0):
    lc = LegController(cfg0)
    odom = _odom(roll_deg=5.0)
    out = lc.update(_frame(cfg0, odom, 0.0, 0.0), odom)
    assert out.slope_deg == pytest.approx(0.0, abs=0.1)
    geom = LinkageGeometry.from_gear(cfg0.gear)
    # level ground seen from a body rolled left-up by 5 deg: the right pad must be 5 deg higher
    assert out.servo_target_rad == pytest.approx(
        float(inverse(geom, math.radians(5.0))), abs=math.radians(0.3)
    )
    assert math.degrees(out.yaw_target_rad) == pytest.approx(0.0, abs=1e-9)  # level: held


def test_pad_distance_matches_eq_51_53_when_matched(cfg0):
    """With the legs set for the plane, the thesis's 2-D formula equals the 3-D distance."""
    geom = LinkageGeometry.from_gear(cfg0.gear)
    slope = math.radians(18.0)
    servo = float(inverse(geom, slope))
    n = np.array([0.0, math.sin(slope), math.cos(slope)])
    sensor = np.asarray(cfg0.tof.position_body_m)
    point = sensor - 0.8 * n  # plane 0.8 m from the sensor along its normal
    d3 = pad_distance(geom, cfg0, servo, n, point)
    assert thesis_pad_distance(geom, cfg0, servo, 0.8) == pytest.approx(d3, abs=1e-9)


def test_pad_distance_output(cfg0):
    lc = LegController(cfg0)
    odom = _odom(z=1.2)
    out = None
    for k in range(20):  # let the filter-free servo command and the shadows settle
        out = lc.update(_frame(cfg0, odom, 0.0, 0.0, t=k / 15), odom)
    geom = LinkageGeometry.from_gear(cfg0.gear)
    from qr01.gear.linkage import leg_segments_body

    pads = leg_segments_body(geom, cfg0.gear.servo_axis_body_m, out.servo_target_rad).pads
    expected = 1.2 + pads[:, 2].min() - cfg0.gear.pad_radius_m
    assert out.pad_distance_m == pytest.approx(expected, abs=2e-3)  # mm rounding of ranges


def test_first_order_filter(cfg):
    tau = cfg.leg_control.filter_time_s
    lc = LegController(cfg)
    odom = _odom()
    target = None
    for k in range(3):
        out = lc.update(_frame(cfg, odom, 20.0, 90.0, t=k / 15.0), odom)
        if k == 0:
            assert out.servo_target_rad == pytest.approx(0.0)  # dt = 0 on the first frame
        target = target or lc._servo_for(out.estimate.normal)
    a = (1 / 15) / (tau + 1 / 15)
    expected = target * (1 - (1 - a) ** 2)
    assert out.servo_target_rad == pytest.approx(expected, rel=0.01)


def test_steep_plane_is_out_of_envelope(cfg0):
    assert 25.0 < max_landing_slope_deg(cfg0) < 35.0
    lc = LegController(cfg0)
    odom = _odom()
    out = lc.update(_frame(cfg0, odom, 35.0, 90.0), odom)
    assert out.status == "out_of_envelope"
    assert out.servo_target_rad == 0.0  # legs not moved


def test_too_high_holds_yaw(cfg0):
    lc = LegController(cfg0)
    near = _odom(z=1.5)
    first = lc.update(_frame(cfg0, near, 20.0, 90.0), near)
    far = _odom(z=3.6, yaw_deg=0.0)
    out = lc.update(_frame(cfg0, far, 20.0, 180.0), far)
    assert out.status in ("too_high", "no_estimate")
    assert out.yaw_target_rad == first.yaw_target_rad


def test_a_yaw_target_no_frame_confirms_lapses(cfg0):
    """A target set over one surface (the floor before take-off, the last plane) is held
    through out-of-reach frames for yaw_target_hold_s, then lapses (None: the mission holds
    its heading), and the next plane's is the heading across its slope nearest the vehicle's,
    not the one nearest the old target. Before, the old target was kept and the approach to
    the next plane began with a turn the wrong way (trial 0:6: -44 deg)."""
    hold = cfg0.leg_control.yaw_target_hold_s
    lc = LegController(cfg0)
    near = _odom(yaw_deg=0.0)
    first = lc.update(_frame(cfg0, near, 10.0, 0.0, t=0.0), near)  # downhill +x: -90 or +90
    assert math.degrees(first.yaw_target_rad) == pytest.approx(-90.0, abs=0.5)
    far = _odom(z=3.6)
    held = lc.update(_frame(cfg0, far, 20.0, 180.0, t=0.5 * hold), far)
    assert held.status in ("too_high", "no_estimate")
    assert held.yaw_target_rad == first.yaw_target_rad
    lapsed = lc.update(_frame(cfg0, far, 20.0, 180.0, t=1.5 * hold), far)
    assert lapsed.yaw_target_rad is None
    turned = _odom(yaw_deg=80.0)  # the next plane, seen heading 80 deg: +90 is 10 deg away
    nxt = lc.update(_frame(cfg0, turned, 10.0, 0.0, t=2.0 * hold), turned)
    assert math.degrees(nxt.yaw_target_rad) == pytest.approx(90.0, abs=0.5)


def test_bad_frame_holds_last_outputs(cfg0):
    lc = LegController(cfg0)
    odom = _odom()
    good = lc.update(_frame(cfg0, odom, 20.0, 90.0), odom)
    bad = lc.update(ToFFrame.from_arrays([1, 2, 3], [5, 5, 5], 0.1), odom)
    assert bad.status == "no_estimate" and bad.reason
    assert bad.servo_target_rad == good.servo_target_rad
    assert bad.yaw_target_rad == good.yaw_target_rad
    nan = lc.update(ToFFrame.from_arrays(np.full(64, np.nan), np.full(64, 5), 0.2), odom)
    assert nan.status == "no_estimate"
