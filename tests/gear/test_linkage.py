"""Linkage kinematics against independent geometry (thesis 3.2-3.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from qr01.gear.linkage import (
    LinkageGeometry,
    check_closes,
    contact_angle,
    family,
    forward,
    inverse,
    solve_eq16,
    thesis_polyfits,
)

HALF_PI = 0.5 * math.pi
SERVO = np.linspace(-HALF_PI, HALF_PI, 181)


@pytest.fixture(scope="module")
def geom(cfg) -> LinkageGeometry:
    return LinkageGeometry.from_gear(cfg.gear)


def _closure_errors(geom: LinkageGeometry, pose) -> np.ndarray:
    """Coupler and lever length errors, from the pose's points alone (m)."""
    D = geom.pivots[0]
    errs = [
        np.linalg.norm(pose.left_pin - pose.crank_pin, axis=-1) - geom.coupler_m,
        np.linalg.norm(pose.right_pin - pose.crank_pin, axis=-1) - geom.coupler_m,
        np.linalg.norm(pose.left_pin - D, axis=-1) - geom.lever_m,
        np.linalg.norm(pose.left_pad - D, axis=-1) - geom.leg_m,
        np.linalg.norm(pose.crank_pin, axis=-1) - geom.crank_m,
    ]
    return np.abs(np.concatenate(errs))


def test_linkage_closes_over_servo_range(geom):
    pose = forward(geom, SERVO)
    assert np.max(_closure_errors(geom, pose)) < 1e-12


def test_pins_lie_on_legs(geom):
    """eq 16 puts each coupler pin on its leg: pivot, pin and pad are collinear."""
    pose = forward(geom, SERVO)
    D, _ = geom.pivots
    u, v = pose.left_pin - D, pose.left_pad - D
    cross = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    assert np.max(np.abs(cross)) < 1e-14


def test_mirror_symmetry(geom):
    """gamma -> -gamma swaps the legs and flips the contact line."""
    a, b = forward(geom, SERVO), forward(geom, -SERVO)
    np.testing.assert_allclose(a.left_leg_rad, b.right_leg_rad, atol=1e-12)
    np.testing.assert_allclose(a.contact_rad, -b.contact_rad, atol=1e-12)


def test_limit_configuration(geom):
    """At -90 deg the left leg is horizontal outward and the right one vertical (thesis 3.2)."""
    pose = forward(geom, -HALF_PI)
    assert math.degrees(float(pose.left_leg_rad)) == pytest.approx(90.0, abs=1e-6)
    assert math.degrees(float(pose.right_leg_rad)) == pytest.approx(0.0, abs=1e-6)
    l, b = geom.leg_m, geom.pivot_spacing_m
    assert float(pose.contact_rad) == pytest.approx(-math.atan(l / (b + l)), abs=1e-9)
    assert float(contact_angle(geom, HALF_PI)) == pytest.approx(math.atan(l / (b + l)), abs=1e-9)


def test_contact_angle_monotonic_and_near_linear(geom):
    theta = contact_angle(geom, SERVO)
    assert np.all(np.diff(theta) > 0)
    fits = thesis_polyfits(geom, HALF_PI)
    # SPEC 3.3: "within about 0.6 deg of a straight line"
    assert math.degrees(fits.contact_max_err) == pytest.approx(0.57, abs=0.05)


def test_scalar_forward_matches_vector(geom):
    from qr01.gear.linkage import forward_scalar

    pose = forward(geom, SERVO)
    for k, g in enumerate(SERVO):
        a, b, t, f, gg = forward_scalar(geom, float(g))
        assert (a, b, t) == pytest.approx(
            (pose.left_leg_rad[k], pose.right_leg_rad[k], pose.contact_rad[k]), abs=1e-12
        )
        assert f == pytest.approx(tuple(pose.left_pad[k]), abs=1e-12)
        assert gg == pytest.approx(tuple(pose.right_pad[k]), abs=1e-12)


def test_scalar_inverse_is_exact(geom):
    for g in np.linspace(-1.5, 1.5, 31):
        theta = float(contact_angle(geom, g))
        assert float(inverse(geom, theta)) == pytest.approx(g, abs=1e-10)


def test_inverse_is_exact(geom):
    theta = contact_angle(geom, SERVO)
    np.testing.assert_allclose(inverse(geom, theta), SERVO, atol=1e-10)


def test_inverse_rejects_unreachable_angle(geom):
    with pytest.raises(ValueError, match="contact_rad must lie in"):
        inverse(geom, math.radians(40.0))
    assert float(inverse(geom, math.radians(40.0), clip=True)) == pytest.approx(HALF_PI)


def test_design_slope_inside_servo_range(cfg, geom):
    gamma = float(inverse(geom, math.radians(cfg.design.target_slope_deg)))
    assert 0.0 < gamma < HALF_PI
    assert math.degrees(gamma) == pytest.approx(64.19, abs=0.05)


def test_other_crank_branch_is_not_monotonic(geom):
    """SPEC 3.3: the crank pointing toward the pivots does not give a usable theta(gamma)."""
    from dataclasses import replace

    other = replace(geom, crank_at_zero="toward_pivots")
    assert "not strictly increasing" in check_closes(other, HALF_PI)
    assert check_closes(geom, HALF_PI) is None


def test_eq16_solutions_close():
    for kw in ({"lever_m": 0.0385}, {"coupler_m": 0.0514}):
        sol = solve_eq16(0.05, 0.025, **kw)
        assert np.max(np.abs(sol.residual(0.05))) < 1e-12
    # SPEC 3.2's numbers for the two repairs of the thesis's inconsistent set
    s1 = solve_eq16(0.05, 0.025, coupler_m=0.0514)
    assert (s1.lever_m, s1.pivot_height_m) == pytest.approx((0.0418, 0.0299), abs=1e-4)
    s2 = solve_eq16(0.05, 0.025, lever_m=0.0385)
    assert (s2.coupler_m, s2.pivot_height_m) == pytest.approx((0.0504, 0.0325), abs=1e-4)


def test_thesis_values_do_not_satisfy_eq16():
    """x, y, z from the thesis: no pivot height d closes eq 16 (SPEC 3.2)."""
    y, z = family(0.05, np.linspace(0.0, 0.06, 6001), 0.025)
    ok = np.isfinite(y)
    err = np.hypot(y[ok] - 0.0514, z[ok] - 0.0385)
    assert err.min() > 5e-4


def test_family_matches_eq16():
    xs = np.linspace(0.015, 0.035, 9)
    ys, zs = family(0.05, 0.0325, xs)
    for x, y, z in zip(xs, ys, zs, strict=True):
        if not np.isfinite(y):
            continue
        sol = solve_eq16(0.05, float(x), lever_m=float(z))
        assert sol.coupler_m == pytest.approx(y, rel=1e-9)
        assert sol.pivot_height_m == pytest.approx(0.0325, abs=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    b=st.floats(0.03, 0.09),
    x=st.floats(0.012, 0.04),
    z=st.floats(0.025, 0.06),
    l=st.floats(0.06, 0.2),
)
def test_random_valid_geometries(b, x, z, l):
    """Any eq-16 geometry whose linkage works: closes, mirrors, limits, FK o IK = id."""
    sol = solve_eq16(b, x, lever_m=z)
    assume(sol.pivot_height_m > 0.0 and z < l)
    geom = LinkageGeometry(x, sol.coupler_m, z, l, b, sol.pivot_height_m)
    assume(check_closes(geom, HALF_PI) is None)
    pose = forward(geom, SERVO)
    assert np.max(_closure_errors(geom, pose)) < 1e-10
    np.testing.assert_allclose(pose.contact_rad, -forward(geom, -SERVO).contact_rad, atol=1e-10)
    assert float(pose.contact_rad[-1]) == pytest.approx(math.atan(l / (b + l)), abs=1e-7)
    np.testing.assert_allclose(inverse(geom, pose.contact_rad), SERVO, atol=1e-8)
