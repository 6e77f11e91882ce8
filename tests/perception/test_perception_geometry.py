"""Zone rays (driver order, frames, field of view, range kind) and leg shadows."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qr01.config import override
from qr01.gear.linkage import LinkageGeometry, leg_segments_body
from qr01.perception import ZoneGeometry, shadow_mask
from qr01.perception.shadows import ShadowModel, ray_hits_capsule, ray_hits_x_cylinder

# ---------------------------------------------------------------- zone rays


def projected_angles(rays):
    """Angles from the boresight (-z) seen in the x-z and y-z planes (rad)."""
    return np.arctan2(rays[:, 0], -rays[:, 2]), np.arctan2(rays[:, 1], -rays[:, 2])


def test_default_rays_are_the_parts_45_deg_grid(cfg):
    g = ZoneGeometry.from_config(cfg.tof)
    assert g.n_zones == 64 and g.rays_body.shape == (64, 3)
    np.testing.assert_allclose(np.linalg.norm(g.rays_body, axis=1), 1.0)
    assert np.all(g.rays_body[:, 2] < 0.0)  # all look down
    np.testing.assert_allclose(g.origin_body_m, cfg.tof.position_body_m)
    step, left = math.radians(45.0) / 8, math.radians(-22.5 + 45.0 / 16)
    assert g.step_rad == pytest.approx(step) and g.left_limit_rad == pytest.approx(left)
    a, b = projected_angles(g.rays_body)
    k = np.arange(64)
    # driver order: row-major; row -> x angle, column -> y angle (LEFTLIM + STEPANG * i)
    np.testing.assert_allclose(a, left + step * (k // 8), atol=1e-12)
    np.testing.assert_allclose(b, left + step * (k % 8), atol=1e-12)
    # zone 0 looks aft-right, zone 7 aft-left, zone 56 forward-right, zone 63 forward-left
    assert np.sign(g.rays_body[[0, 7, 56, 63], :2]).tolist() == [
        [-1, -1],
        [-1, 1],
        [1, -1],
        [1, 1],
    ]
    np.testing.assert_allclose(g.rays_body.mean(axis=0)[:2], 0.0, atol=1e-15)
    # the outer zone edges sit at +-22.5 deg
    assert a.max() + step / 2 == pytest.approx(math.radians(22.5))


def test_thesis_field_of_view_is_selectable(cfg):
    g = ZoneGeometry.from_config(override(cfg, tof={"fov_deg": 90.0}).tof)
    a, _ = projected_angles(g.rays_body)
    assert a.max() == pytest.approx(math.radians(45.0 - 90.0 / 16))


def test_yaw_rotates_the_grid_about_body_z(cfg):
    g0 = ZoneGeometry.from_config(cfg.tof)
    g90 = ZoneGeometry.from_config(override(cfg, tof={"yaw_deg": 90.0}).tof)
    expected = np.stack([-g0.rays_body[:, 1], g0.rays_body[:, 0], g0.rays_body[:, 2]], axis=1)
    np.testing.assert_allclose(g90.rays_body, expected, atol=1e-15)
    np.testing.assert_allclose(g90.rays_sensor, g0.rays_sensor)


def test_flip_columns_mirrors_the_grid(cfg):
    g = ZoneGeometry.from_config(cfg.tof)
    f = ZoneGeometry.from_config(cfg.tof, flip_columns=True)
    np.testing.assert_allclose(f.to_grid(f.beta_rad), g.to_grid(g.beta_rad)[:, ::-1])


def test_range_kind_radial_and_depth(cfg):
    r = np.full(64, 2.0)
    radial = ZoneGeometry.from_config(cfg.tof).points_body(r)
    depth = ZoneGeometry.from_config(override(cfg, tof={"range_kind": "depth"}).tof).points_body(r)
    o = np.asarray(cfg.tof.position_body_m)
    np.testing.assert_allclose(np.linalg.norm(radial - o, axis=1), 2.0)
    np.testing.assert_allclose(depth[:, 2], o[2] - 2.0)  # depth along the boresight (-z)


def test_rays_json_is_self_describing(cfg):
    d = ZoneGeometry.from_config(cfg.tof).rays_json()
    assert set(d) >= {"origin_m", "rays", "range_kind"}
    assert len(d["rays"]) == 64 and d["range_kind"] == "radial"


@pytest.mark.parametrize(
    "kwargs",
    [{"fov_deg": 0.0}, {"fov_deg": 180.0}, {"zones_per_side": 0}, {"range_kind": "x"}],
)
def test_build_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        ZoneGeometry.build(**kwargs)


# ---------------------------------------------------------------- exact ray tests


def sampled_min(origin, dirs, max_t, sdf, n=4001):
    """Independent check: smallest value of a 1-Lipschitz inside-test along each ray."""
    t = np.linspace(0.0, max_t, n)
    pts = origin + t[None, :, None] * dirs[:, None, :]  # (rays, samples, 3)
    return sdf(pts.reshape(-1, 3)).reshape(len(dirs), n).min(axis=1), max_t / (n - 1)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_ray_solid_tests_match_dense_sampling(seed):
    rng = np.random.default_rng(seed)
    origin = rng.normal(0, 0.05, 3)
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    a, b = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
    radius, max_t = 0.02, 0.5
    centre, half, rc = rng.normal(0, 0.1, 3), 0.06, 0.015

    def capsule_sdf(p):  # distance to the axis segment minus the radius
        ab = b - a
        s = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
        return np.linalg.norm(p - (a + s[:, None] * ab), axis=1) - radius

    def cylinder_sdf(p):  # <= 0 inside; 1-Lipschitz
        q = p - centre
        return np.maximum(np.abs(q[:, 0]) - half, np.hypot(q[:, 1], q[:, 2]) - rc)

    for exact, sdf in (
        (ray_hits_capsule(origin, dirs, max_t, a, b, radius), capsule_sdf),
        (ray_hits_x_cylinder(origin, dirs, max_t, centre, half, rc), cylinder_sdf),
    ):
        low, h = sampled_min(origin, dirs, max_t, sdf)
        assert np.all(exact[low <= 0.0])  # a sample inside: must be a hit
        assert not np.any(exact[low > h])  # every sample clear by more than a step: a miss


def test_ray_along_cylinder_axis_and_degenerate_capsule():
    o = np.zeros(3)
    d = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    hit = ray_hits_x_cylinder(o, d, 1.0, np.array([0.5, 0.0, 0.001]), 0.1, 0.01)
    assert hit.tolist() == [True, False, False]
    p = np.array([0.0, 0.0, -0.5])
    assert ray_hits_capsule(o, d, 1.0, p, p, 0.01).tolist() == [False, False, True]


# ---------------------------------------------------------------- shadows


def column_model(cfg, servo_deg):
    """Independent 2-D model of the pad shadows (the thesis's planar view, done exactly).

    A pad is a cylinder along body x, so a ray meets it (ignoring the pad's ends) iff the ray's
    projection on the y-z plane meets the pad's circle: iff the ray's projected y-angle beta
    lies within asin(R / rho) of the angle of the pad centre seen from the sensor. A column is
    hidden when its beta interval overlaps that. Legs are checked out of the field below.
    """
    tof, gear = cfg.tof, cfg.gear
    seg = leg_segments_body(
        LinkageGeometry.from_gear(gear), gear.servo_axis_body_m, math.radians(servo_deg)
    )
    o = np.asarray(tof.position_body_m)
    n, half = tof.zones_per_side, math.radians(tof.fov_deg) / 2
    step = 2 * half / n
    edges = -half + step * np.arange(n + 1)
    hidden = np.zeros(n, bool)
    for pad in seg.pads:
        y, z = pad[1] - o[1], pad[2] - o[2]
        if z >= 0:  # above the sensor: cannot be seen
            continue
        centre = math.atan2(y, -z)
        width = math.asin(gear.pad_radius_m / math.hypot(y, z))
        hidden |= (edges[1:] >= centre - width) & (edges[:-1] <= centre + width)
    return np.tile(hidden, (n, 1))  # every row: the pad spans the field along x


def test_default_gear_at_servo_minus_90_hides_right_columns(cfg):
    seg = leg_segments_body(
        LinkageGeometry.from_gear(cfg.gear), cfg.gear.servo_axis_body_m, math.radians(-90.0)
    )
    # the right leg is vertical under its pivot at body y = -b/2 (thesis 3.2)
    assert seg.pads[1][1] == pytest.approx(-cfg.gear.pivot_spacing_m / 2, abs=1e-9)
    assert seg.pads[1][2] == pytest.approx(seg.pivots[1][2] - cfg.gear.leg_m, abs=1e-9)
    mask = shadow_mask(cfg, math.radians(-90.0)).reshape(8, 8)
    expected = column_model(cfg, -90.0)
    np.testing.assert_array_equal(mask, expected)
    assert expected[:, :2].all() and not expected[:, 2:].any()  # the two right-most columns


def test_default_gear_at_servo_plus_90_hides_left_columns(cfg):
    mask = shadow_mask(cfg, math.radians(90.0)).reshape(8, 8)
    np.testing.assert_array_equal(mask, column_model(cfg, 90.0))
    np.testing.assert_array_equal(
        mask, shadow_mask(cfg, math.radians(-90.0)).reshape(8, 8)[:, ::-1]
    )


@pytest.mark.parametrize("fov", [45.0, 90.0])
def test_nothing_hidden_at_servo_zero(cfg, fov):
    c = override(cfg, tof={"fov_deg": fov})
    assert not shadow_mask(c, 0.0).any()


def test_legs_stay_outside_the_45_deg_field(cfg):
    # the column model ignores the leg struts; check independently that they are out of view
    tof = cfg.tof
    o = np.asarray(tof.position_body_m)
    lim = math.radians(tof.fov_deg) / 2 + math.radians(tof.fov_deg) / 16
    for servo in np.linspace(-90, 90, 13):
        seg = leg_segments_body(
            LinkageGeometry.from_gear(cfg.gear), cfg.gear.servo_axis_body_m, math.radians(servo)
        )
        for piv, pad in zip(seg.pivots, seg.pads, strict=True):
            pts = piv + np.linspace(0, 1, 200)[:, None] * (pad - piv) - o
            below = pts[pts[:, 2] < -1e-3]
            if len(below):
                ax = np.abs(np.arctan2(below[:, 0], -below[:, 2]))
                assert np.all(ax > lim), servo  # x-angle beyond the field: strut is aft of it


def brute_force_shadow(cfg, servo_deg, k=3):
    """Independent 3-D check: k x k rays per zone footprint (edges included), each sampled
    densely against 1-Lipschitz inside-tests of the leg capsules and pad cylinders.

    Returns (hidden, ambiguous) per zone; ambiguous where a ray grazes within a sample step.
    """
    tof, gear = cfg.tof, cfg.gear
    seg = leg_segments_body(
        LinkageGeometry.from_gear(gear), gear.servo_axis_body_m, math.radians(servo_deg)
    )
    o = np.asarray(tof.position_body_m)
    n, half = tof.zones_per_side, math.radians(tof.fov_deg) / 2
    step = 2 * half / n
    centres = -half + step * (np.arange(n) + 0.5)
    offs = np.linspace(-0.5, 0.5, k) * step

    def sdf(p):
        out = np.full(len(p), np.inf)
        for piv, pad in zip(seg.pivots, seg.pads, strict=True):
            ab = pad - piv
            s = np.clip((p - piv) @ ab / (ab @ ab), 0, 1)
            leg = np.linalg.norm(p - (piv + s[:, None] * ab), axis=1) - gear.leg_radius_m
            q = p - pad
            cyl = np.maximum(
                np.abs(q[:, 0]) - gear.pad_length_m / 2,
                np.hypot(q[:, 1], q[:, 2]) - gear.pad_radius_m,
            )
            out = np.minimum(out, np.minimum(leg, cyl))
        return out

    hidden, ambiguous = np.zeros(n * n, bool), np.zeros(n * n, bool)
    for zone in range(n * n):
        a = centres[zone // n] + offs
        b = centres[zone % n] + offs
        aa, bb = np.meshgrid(a, b, indexing="ij")
        d = np.stack([np.tan(aa).ravel(), np.tan(bb).ravel(), -np.ones(aa.size)], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        low, h = sampled_min(o, d, 0.4, sdf, n=2001)  # the gear is within 0.4 m of the sensor
        hidden[zone] = np.any(low <= 0.0)
        ambiguous[zone] = not hidden[zone] and np.any(low <= h)
    return hidden.reshape(n, n), ambiguous.reshape(n, n)


@pytest.mark.parametrize(("leg_m", "servo_deg"), [(0.2, -90.0), (0.15, 60.0), (0.107, -75.0)])
def test_other_gears_match_an_independent_3d_cast(cfg, leg_m, servo_deg):
    c = override(cfg, gear={"leg_m": leg_m})
    mask = ShadowModel(c.gear, c.tof, samples_per_side=3).exact(math.radians(servo_deg))
    hidden, ambiguous = brute_force_shadow(c, servo_deg)
    mask = mask.reshape(8, 8)
    assert mask.any() and ambiguous.sum() <= 4  # the comparison is not vacuous
    np.testing.assert_array_equal(mask[~ambiguous], hidden[~ambiguous])


def test_long_legs_break_the_thesis_column_model(cfg):
    # with 0.2 m legs the pad is deep enough that its end leaves the forward row uncovered,
    # and the vertical strut enters the aft rows: a whole-column table (ExclRay) is wrong here
    c = override(cfg, gear={"leg_m": 0.2})
    mask = shadow_mask(c, math.radians(-90.0)).reshape(8, 8)
    columns = column_model(c, -90.0)
    assert columns[7].any() and not (mask & columns)[7].all()
    assert (mask & ~columns)[0].any()


def test_shadow_cache_and_conventions(cfg):
    model = ShadowModel(cfg.gear, cfg.tof, servo_limit_rad=math.radians(cfg.servo.range_deg))
    m1 = model.mask(math.radians(-90.0))
    assert model.mask(math.radians(-90.1)) is m1  # same quantum: the model's cached array
    assert not m1.flags.writeable
    assert model.mask(-10.0) is model.mask(-math.pi / 2)  # clipped to the range
    np.testing.assert_array_equal(shadow_mask(cfg, math.radians(-90.0)), m1)  # one-off call
    assert not shadow_mask(cfg, None).any()  # unknown servo: nothing masked
    union = shadow_mask(cfg, math.nan)  # glitch: everything the legs can ever hide
    assert np.all(union >= m1) and np.all(union >= shadow_mask(cfg, math.radians(90.0)))


def test_single_ray_samples_only_the_centre(cfg):
    centre_only = ShadowModel(cfg.gear, cfg.tof, samples_per_side=1).exact(math.radians(-90))
    cone = ShadowModel(cfg.gear, cfg.tof).exact(math.radians(-90))
    assert np.all(cone >= centre_only) and centre_only.any()


def test_shadows_follow_a_mirrored_grid(cfg):
    plain = shadow_mask(cfg, math.radians(-90.0)).reshape(8, 8)
    flipped = shadow_mask(cfg, math.radians(-90.0), flip_columns=True).reshape(8, 8)
    np.testing.assert_array_equal(flipped, plain[:, ::-1])
