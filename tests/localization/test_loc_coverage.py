"""The coverage claim: >= 4 whole detectable tags in view from 0.55 m to 5 m, any yaw."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qr01.localization.coverage import critical_heights, map_coverage
from qr01.localization.render import look_down_pose
from qr01.localization.tagmap import generate_map

MIN_PX, BORDER = 24.0, 2.0


@pytest.fixture(scope="module")
def full_map():
    return generate_map(5.0, 7.0, seed=0)


def _brute_count(tag_map, camera, x, y, h, yaw) -> int:
    # Independent count: project each tag's printed corners through the camera.
    R, t = look_down_pose(x, y, h, yaw)
    n = 0
    for tag in tag_map.tags:
        if tag.printed_size_m * camera.fx / h < MIN_PX:
            continue
        uv = camera.project_map(tag.printed_corners_map(), R, t)
        lo, hi_u, hi_v = (
            -0.5 + BORDER,
            camera.width_px - 0.5 - BORDER,
            camera.height_px - 0.5 - BORDER,
        )
        n += bool(
            np.all((uv[:, 0] >= lo) & (uv[:, 0] <= hi_u) & (uv[:, 1] >= lo) & (uv[:, 1] <= hi_v))
        )
    return n


def test_critical_heights_are_where_each_size_drops_out(full_map, camera):
    hs = critical_heights(full_map, camera, 0.3, 5.0, MIN_PX)
    expected = [0.3] + [p * camera.fx / MIN_PX for p in (0.045, 0.099)]  # 0.234 m lasts past 5 m
    np.testing.assert_allclose(hs, expected, rtol=1e-5)


def test_at_least_four_tags_from_055_to_5_m_over_the_whole_map(full_map, camera):
    hs = critical_heights(full_map, camera, 0.55, 5.0, MIN_PX)
    rep = map_coverage(full_map, camera, heights_m=hs, step_m=0.02, yaw_step_deg=10.0)
    assert rep.worst >= 4, rep.to_dict()
    assert rep.holds_from_m() == pytest.approx(0.55)


def test_the_bound_is_a_lower_bound_of_a_brute_force_count(full_map, camera):
    rng = np.random.default_rng(11)
    heights = (0.3, 0.55, 1.0, 2.2, 4.5)
    rep = map_coverage(full_map, camera, heights_m=heights, step_m=0.02, yaw_step_deg=10.0)
    for h, worst in zip(rep.heights_m, rep.worst_count, strict=True):
        for _ in range(25):
            x, y = rng.uniform(0.25, 4.75), rng.uniform(0.25, 6.75)
            n = _brute_count(full_map, camera, x, y, h, rng.uniform(0, 360))
            assert n >= worst, (h, x, y, n, worst)
            if h >= 0.55:
                assert n >= 4
    # and the reported worst case is real: brute force at its place is close to it
    h = rep.heights_m[0]
    x, y, yaw = rep.worst_where[0]
    assert _brute_count(full_map, camera, x, y, h, yaw) <= rep.worst_count[0] + 2


def test_below_055_m_the_id_budget_cannot_guarantee_four(full_map, camera):
    rep = map_coverage(full_map, camera, heights_m=(0.3,), step_m=0.02, yaw_step_deg=15.0)
    assert rep.worst < 4
    # a 0.36 x 0.27 m view, 2115 codes over 35 m^2: at most ~6 whole tags on average
    view = (2 * 320 / camera.fx * 0.3) * (2 * 240 / camera.fy * 0.3)
    assert 2115 * view / 35.0 < 6.0 + math.ulp(1.0)
