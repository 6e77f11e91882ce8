"""Landing envelope (thesis 3.1): closed forms against hand values and brute-force geometry."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from qr01.gear import envelope as env

DEG = math.pi / 180.0
lengths = st.floats(0.005, 0.5)
spacings = st.floats(0.0, 0.3)
footprints = st.floats(0.05, 1.0)


# ------------------------------------------------------------------ brute-force geometry


def brute_max_slope(
    left_pivot: tuple[float, float],
    right_pivot: tuple[float, float],
    leg: float,
    d: float,
    leg_range: tuple[float, float],
    n: int = 1001,
) -> float:
    """Steepest ground (rising to the left) over a grid of both leg angles, by direct checks.

    A level plate spans x in [-d/2, d/2] at y = 0, centre of mass at the origin. Each leg
    swings outward from straight down by an angle in ``leg_range``; the ground is the line
    through the two pads. A placement counts if the plate's ends and both pivots are on or
    above the ground, both pads are on or below the plate, and x = 0 lies between the pads.
    """
    phi = np.linspace(*leg_range, n)
    pl, pr = np.meshgrid(phi, phi, indexing="ij")
    fx, fy = left_pivot[0] - leg * np.sin(pl), left_pivot[1] - leg * np.cos(pl)
    gx, gy = right_pivot[0] + leg * np.sin(pr), right_pivot[1] - leg * np.cos(pr)
    run = gx - fx
    ok = run > 1e-9
    run = np.where(ok, run, 1.0)

    def ground(x: float) -> np.ndarray:
        return fy + (gy - fy) * (x - fx) / run

    eps = 1e-12
    for x, y in ((-0.5 * d, 0.0), (0.5 * d, 0.0), left_pivot, right_pivot):
        ok &= ground(x) <= y + eps
    ok &= (fy <= eps) & (gy <= eps)  # interference: pads not above the plate
    ok &= (fx <= eps) & (gx >= -eps)  # tip-over
    alpha = np.arctan2(fy - gy, run)
    return float(np.max(np.where(ok, alpha, -np.inf)))


# ---------------------------------------------------------------------------------- case 1


def test_case1_limits_at_a_hand_point() -> None:
    lim = env.case1_max_slope(0.05, 0.314, 30.0 * DEG)
    # by hand: 90 - 30, 30, asin(2 * 0.05 / 0.314 * cos 30) = asin(0.275804) = 16.0099 deg
    assert lim.limits_deg()["interference"] == pytest.approx(60.0)
    assert lim.limits_deg()["tip_over"] == pytest.approx(30.0)
    assert lim.limits_rad["collision"] == pytest.approx(math.asin(0.1 / 0.314 * 0.8660254038))
    assert lim.binding_limit == "collision"
    assert lim.max_slope_deg == pytest.approx(16.0099, abs=1e-4)


def test_case1_small_gamma_is_tip_over_and_large_is_interference() -> None:
    assert env.case1_max_slope(0.3, 0.314, 10.0 * DEG).binding_limit == "tip_over"
    assert env.case1_max_slope(0.3, 0.314, 70.0 * DEG).binding_limit == "interference"


@given(leg=lengths, d=footprints, gamma_deg=st.floats(0.0, 90.0))
def test_case1_collision_never_binds_alone_for_long_legs(
    leg: float, d: float, gamma_deg: float
) -> None:
    assume(leg >= 0.5 * d)
    lim = env.case1_max_slope(leg, d, gamma_deg * DEG)
    assert lim.binding_limit != "collision"
    assert lim.max_slope_rad == pytest.approx(min(gamma_deg, 90.0 - gamma_deg) * DEG, abs=1e-12)


@given(leg=lengths, d=footprints)
@settings(max_examples=40)
def test_case1_best_gamma_beats_a_dense_gamma_grid(leg: float, d: float) -> None:
    gamma, best = env.case1_best_gamma(leg, d)
    grid = np.linspace(0.0, 0.5 * math.pi, 20001)
    on_grid = np.min(env.case1_limits(leg, d, grid), axis=-1)
    assert best.max_slope_rad >= on_grid.max() - 1e-12
    assert best.max_slope_rad == pytest.approx(on_grid.max(), abs=1e-4)
    assert best.max_slope_rad == pytest.approx(gamma, abs=1e-12)
    assert "tip_over" in best.binding_limits


@pytest.mark.parametrize("leg", [0.05, 0.107, 0.2])
def test_case1_best_matches_brute_force_over_leg_placements(leg: float) -> None:
    d = 0.314
    brute = brute_max_slope((0.0, 0.0), (0.0, 0.0), leg, d, (-0.5 * math.pi, 0.5 * math.pi))
    _, best = env.case1_best_gamma(leg, d)
    expected = math.atan(min(2.0 * leg / d, 1.0))
    assert best.max_slope_rad == pytest.approx(expected, abs=1e-12)
    assert brute <= best.max_slope_rad + 1e-6
    assert brute == pytest.approx(best.max_slope_rad, abs=0.3 * DEG)


@given(leg=lengths, d=footprints, gamma_deg=st.floats(0.0, 90.0), alpha_deg=st.floats(0.0, 89.0))
def test_case1_limit_is_where_the_built_configuration_stops_being_feasible(
    leg: float, d: float, gamma_deg: float, alpha_deg: float
) -> None:
    gamma, alpha = gamma_deg * DEG, alpha_deg * DEG
    # ground rising to the left at alpha; legs at +-gamma about its downward normal
    normal = np.array([-math.sin(alpha), -math.cos(alpha)])
    pads = []
    for g in (gamma, -gamma):
        c, s = math.cos(g), math.sin(g)
        pads.append(leg * np.array([c * normal[0] - s * normal[1], s * normal[0] + c * normal[1]]))
    up = -normal
    ground_c = float(up @ pads[0])
    feasible = (
        all(p[1] <= 1e-12 for p in pads)
        and min(p[0] for p in pads) <= 1e-12
        and max(p[0] for p in pads) >= -1e-12
        and all(up @ np.array([x, 0.0]) >= ground_c - 1e-12 for x in (-0.5 * d, 0.5 * d))
    )
    limit = env.case1_max_slope(leg, d, gamma).max_slope_rad
    assume(abs(alpha - limit) > 1e-7)
    assert feasible == (alpha < limit)


# ---------------------------------------------------------------------------------- case 2


def test_case2_thesis_design_point_is_34_3_deg_by_eq9() -> None:
    lim = env.case2_max_slope(0.107, 0.050, 0.200)  # d < b + 2l = 0.264: eq 9 binds
    assert lim.binding_limit == "interference"
    assert lim.max_slope_rad == pytest.approx(math.atan(0.107 / 0.157), abs=1e-12)
    assert round(lim.max_slope_deg, 1) == 34.3
    assert lim.limits_deg()["tip_over"] == 90.0


def test_case2_default_config_is_collision_limited(cfg) -> None:
    lim = env.case2_max_slope(cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m)
    # ground through the vertical leg's pad (b/2, -l) and the plate corner (-d/2, 0)
    assert lim.max_slope_rad == pytest.approx(math.atan(0.107 / (0.025 + 0.157)), abs=1e-12)
    assert lim.max_slope_deg == pytest.approx(30.4518, abs=1e-4)
    assert lim.binding_limit == "collision"
    assert lim.max_slope_deg > cfg.design.target_slope_deg


@given(leg=lengths, b=spacings)
def test_case2_binding_switches_at_d_equal_b_plus_2l(leg: float, b: float) -> None:
    d0 = b + 2.0 * leg
    below = env.case2_max_slope(leg, b, d0 * (1.0 - 1e-3))
    above = env.case2_max_slope(leg, b, d0 * (1.0 + 1e-3))
    at = env.case2_max_slope(leg, b, d0)
    assert below.binding_limit == "interference"
    assert above.binding_limit == "collision"
    assert set(at.binding_limits) == {"interference", "collision"}
    assert below.max_slope_rad == pytest.approx(math.atan(leg / (b + leg)), abs=1e-12)
    assert above.max_slope_rad < below.max_slope_rad


@pytest.mark.parametrize(
    ("leg", "b", "d"),
    [(0.107, 0.05, 0.2), (0.107, 0.05, 0.314), (0.04, 0.10, 0.314), (0.15, 0.02, 0.5)],
)
def test_case2_matches_brute_force_over_leg_placements(leg: float, b: float, d: float) -> None:
    brute = brute_max_slope((-0.5 * b, 0.0), (0.5 * b, 0.0), leg, d, (0.0, 0.5 * math.pi))
    lim = env.case2_max_slope(leg, b, d)
    assert brute <= lim.max_slope_rad + 1e-6
    assert brute == pytest.approx(lim.max_slope_rad, abs=0.2 * DEG)


@given(l1=lengths, l2=lengths, b=spacings, d=footprints)
def test_case2_longer_legs_never_reduce_the_slope(l1: float, l2: float, b: float, d: float) -> None:
    lo, hi = sorted((l1, l2))
    assert (
        env.case2_max_slope(lo, b, d).max_slope_rad <= env.case2_max_slope(hi, b, d).max_slope_rad
    )


@given(leg=lengths, b1=spacings, b2=spacings, d1=footprints, d2=footprints)
def test_case2_wider_pivots_or_footprint_never_raise_the_slope(
    leg: float, b1: float, b2: float, d1: float, d2: float
) -> None:
    (bl, bh), (dl, dh) = sorted((b1, b2)), sorted((d1, d2))
    assert (
        env.case2_max_slope(leg, bh, dl).max_slope_rad
        <= env.case2_max_slope(leg, bl, dl).max_slope_rad
    )
    assert (
        env.case2_max_slope(leg, bl, dh).max_slope_rad
        <= env.case2_max_slope(leg, bl, dl).max_slope_rad
    )


@given(leg=lengths, b=spacings, d=footprints)
def test_case2_never_exceeds_case1_at_its_best_gamma(leg: float, b: float, d: float) -> None:
    assert (
        env.case2_max_slope(leg, b, d).max_slope_rad
        <= env.case1_best_gamma(leg, d)[1].max_slope_rad + 1e-12
    )


# ---------------------------------------------------------------------------------- case 3


@given(leg=lengths, b=spacings, d=footprints, dx=st.floats(0.0, 0.1))
def test_case3_without_drop_is_case2_with_wider_pivots(
    leg: float, b: float, d: float, dx: float
) -> None:
    assert env.case3_max_slope(leg, b, d, 0.0, 0.0) == env.case2_max_slope(leg, b, d)
    knee = env.case3_max_slope(leg, b, d, dx, 0.0).max_slope_rad
    assert knee == pytest.approx(env.case2_max_slope(leg, b + 2.0 * dx, d).max_slope_rad, abs=1e-12)


@given(leg=lengths, b=spacings, d=footprints, dy1=st.floats(0.0, 0.2), dy2=st.floats(0.0, 0.2))
def test_case3_lowering_the_pivots_never_hurts(
    leg: float, b: float, d: float, dy1: float, dy2: float
) -> None:
    lo, hi = sorted((dy1, dy2))
    assert (
        env.case3_max_slope(leg, b, d, 0.0, lo).max_slope_rad
        <= env.case3_max_slope(leg, b, d, 0.0, hi).max_slope_rad
    )


@pytest.mark.parametrize(("dx", "dy"), [(0.0, 0.0275), (0.01, 0.01), (0.0, 0.005)])
def test_case3_matches_brute_force(dx: float, dy: float) -> None:
    leg, b, d = 0.107, 0.05, 0.314
    half = 0.5 * b + dx
    brute = brute_max_slope((-half, -dy), (half, -dy), leg, d, (0.0, 0.5 * math.pi))
    lim = env.case3_max_slope(leg, b, d, dx, dy)
    assert brute <= lim.max_slope_rad + 1e-6
    assert brute == pytest.approx(lim.max_slope_rad, abs=0.2 * DEG)


def test_case3_config_pivot_depth_lets_eq9_bind(cfg) -> None:
    dy = env.pivot_depth_m(cfg)
    assert dy == pytest.approx(0.060 - 0.0324675, abs=1e-6)
    lim = env.case3_max_slope(
        cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m, 0.0, dy
    )
    assert lim.binding_limit == "interference"
    assert lim.limits_rad["collision"] == pytest.approx(math.atan(2 * (0.107 + dy) / 0.364))


# ------------------------------------------------------------------------------------ maps


def test_slope_maps_have_grid_shape_and_match_the_scalar_api() -> None:
    leg, b = np.meshgrid(np.linspace(0.02, 0.2, 7), np.linspace(0.0, 0.15, 5))
    m2 = env.case2_slope_map(leg, b, 0.314)
    assert m2.shape == (5, 7)
    assert m2[3, 4] == env.case2_max_slope(leg[3, 4], b[3, 4], 0.314).max_slope_rad
    leg, d = np.meshgrid(np.linspace(0.02, 0.2, 7), np.linspace(0.1, 0.5, 4))
    m1 = env.case1_slope_map(leg, d)
    assert m1.shape == (4, 7)
    assert m1[2, 5] == pytest.approx(env.case1_best_gamma(leg[2, 5], d[2, 5])[1].max_slope_rad)
    assert env.case2_slope_map(leg, 0.05, d).shape == (4, 7)


# ------------------------------------------------------------------------------- selection


@given(
    target_deg=st.floats(1.0, 44.0),
    d=footprints,
    b=st.lists(st.floats(0.0, 0.3), min_size=1, max_size=6),
    res=st.sampled_from([0.0, 1e-3]),
)
def test_selection_reaches_the_target_with_the_shortest_leg(
    target_deg: float, d: float, b: list[float], res: float
) -> None:
    t = target_deg * DEG
    sel = env.select_shortest_legs(t, d, b, resolution_m=res)
    assert sel.reaches_target
    assert sel.pivot_spacing_m == min(b)
    shorter = sel.leg_m * (1.0 - 1e-9) - res
    if shorter > 0.0:
        for bi in b:
            assert env.case2_max_slope(shorter, bi, d).max_slope_rad < t
    if res:
        assert sel.leg_m / res == pytest.approx(round(sel.leg_m / res), abs=1e-6)


def test_selection_at_the_thesis_spacing() -> None:
    t = 25.0 * DEG
    sel = env.select_shortest_legs(t, 0.314, [0.05, 0.06, 0.08])
    assert sel.pivot_spacing_m == 0.05
    assert sel.leg_m == pytest.approx(math.tan(t) * (0.05 + 0.314) / 2.0, rel=1e-9)  # 84.9 mm
    assert sel.binding_limit == "collision"
    eq9 = env.select_shortest_legs(t, 0.314, [0.05], include_collision=False)
    assert eq9.leg_m == pytest.approx(0.05 * math.tan(t) / (1.0 - math.tan(t)), rel=1e-9)
    assert not eq9.reaches_target  # 43.7 mm legs hit the slope with the body
    # the thesis's l = 107 mm is longer than the rule needs under either reading
    assert eq9.leg_m < sel.leg_m < 0.107


# --------------------------------------------------------------------- summary, plots, errors


def test_envelope_summary_for_the_default_config(cfg) -> None:
    s = env.envelope_summary(cfg)
    json.dumps(s)
    assert s["case2_max_slope_deg"] == pytest.approx(30.4518, abs=1e-4)
    assert s["binding_limit"] == "collision"
    assert s["case2_eq9_slope_deg"] == pytest.approx(34.2756, abs=1e-4)
    assert s["case2_collision_free_footprint_below_m"] == pytest.approx(0.264)
    assert s["selected_leg_m"] == pytest.approx(0.08487, abs=1e-5)
    assert s["selected_max_slope_deg"] >= cfg.design.target_slope_deg
    assert s["case1_min_leg_m"] == pytest.approx(0.157 * math.tan(25.0 * DEG))


def test_plot_slope_maps_writes_pngs(cfg, tmp_path) -> None:
    from qr01.design import plots

    paths = plots.plot_slope_maps(cfg, tmp_path / "fig")
    assert [p.name for p in paths] == ["envelope_l_b.png", "envelope_l_d.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: env.case2_max_slope(-0.1, 0.05, 0.3), "l_m"),
        (lambda: env.case2_max_slope(0.1, -0.05, 0.3), "b_m"),
        (lambda: env.case2_max_slope(0.1, 0.05, 0.0), "d_m"),
        (lambda: env.case1_max_slope(0.1, 0.3, 2.0), "gamma_rad"),
        (lambda: env.case3_max_slope(0.1, 0.05, 0.3, 0.0, -0.01), "knee_dy_m"),
        (lambda: env.case3_max_slope(0.1, 0.05, 0.3, -0.05, 0.0), "effective pivot spacing"),
        (lambda: env.select_shortest_legs(50.0 * DEG, 0.3, [0.05]), "target_slope_rad"),
        (lambda: env.select_shortest_legs(0.3, 0.3, []), "b_candidates_m"),
        (lambda: env.case2_max_slope(float("nan"), 0.05, 0.3), "l_m"),
    ],
)
def test_bad_inputs_name_the_argument(call, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        call()
