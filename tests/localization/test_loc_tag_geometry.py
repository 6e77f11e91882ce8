"""What the detector reports for a tagStandard41h12 image from moms-apriltag.

Independent of the package: the tag is drawn here from moms-apriltag's 9x9 pattern and fed
to pupil-apriltags directly.
"""

from __future__ import annotations

import cv2
import numpy as np
import pupil_apriltags
import pytest
from moms_apriltag import TagGenerator3

CELL = 20  # px per cell
X0, Y0 = 120, 100  # top-left pixel of the printed 9x9 square


@pytest.fixture(scope="module")
def gen() -> TagGenerator3:
    return TagGenerator3("tagStandard41h12")


@pytest.fixture(scope="module")
def det() -> pupil_apriltags.Detector:
    return pupil_apriltags.Detector(families="tagStandard41h12", quad_decimate=1.0)


def _scene(pattern: np.ndarray, blur: float = 1.0) -> np.ndarray:
    img = np.full((400, 400), 255, np.uint8)
    img[Y0 : Y0 + 9 * CELL, X0 : X0 + 9 * CELL] = np.repeat(np.repeat(pattern, CELL, 0), CELL, 1)
    return cv2.GaussianBlur(img, (0, 0), blur) if blur else img


def test_family_has_2115_codes_and_a_black_ring_inside_a_data_ring(gen):
    assert gen.max_id == 2115
    p = gen.generate(123).astype(int)
    assert p.shape == (9, 9)
    ring1 = np.concatenate([p[1, 1:8], p[7, 1:8], p[1:8, 1], p[1:8, 7]])
    ring2 = np.concatenate([p[2, 2:7], p[6, 2:7], p[2:7, 2], p[2:7, 6]])
    assert np.all(ring1 == 0)  # black border: cells 1..7
    assert np.all(ring2 == 255)  # white inside it: cells 2..6
    assert {0, 255} <= set(np.unique(p[0]))  # the outer ring carries data bits


@pytest.mark.parametrize("tag_id", [0, 7, 1000, 2114])
def test_detected_square_is_the_inside_of_the_black_ring_5_of_9_cells(gen, det, tag_id):
    (d,) = det.detect(_scene(gen.generate(tag_id).astype(np.uint8)))
    assert d.tag_id == tag_id
    # OpenCV pixel centres: detector corners - 0.5 (AprilTag counts pixel centres at +0.5)
    c = np.asarray(d.corners) - 0.5
    side = np.linalg.norm(np.diff(np.vstack([c, c[:1]]), axis=0), axis=1)
    assert side == pytest.approx(5 * CELL, abs=0.5)
    # Inside edge of the ring: pixel edges at X0 + 2 cells and X0 + 7 cells (-0.5 in centres).
    lo_x, hi_x = X0 + 2 * CELL - 0.5, X0 + 7 * CELL - 0.5
    lo_y, hi_y = Y0 + 2 * CELL - 0.5, Y0 + 7 * CELL - 0.5
    assert c[:, 0].min() == pytest.approx(lo_x, abs=0.25)
    assert c[:, 0].max() == pytest.approx(hi_x, abs=0.25)
    assert c[:, 1].min() == pytest.approx(lo_y, abs=0.25)
    assert c[:, 1].max() == pytest.approx(hi_y, abs=0.25)


def test_corner_order_is_bottom_left_then_counter_clockwise_as_seen(gen, det):
    (d,) = det.detect(_scene(gen.generate(5).astype(np.uint8)))
    c = np.asarray(d.corners) - 0.5
    cx, cy = c.mean(0)
    # image y grows downward: "bottom" = larger y
    assert c[0, 0] < cx and c[0, 1] > cy  # bottom-left
    assert c[1, 0] > cx and c[1, 1] > cy  # bottom-right
    assert c[2, 0] > cx and c[2, 1] < cy  # top-right
    assert c[3, 0] < cx and c[3, 1] < cy  # top-left


def test_corner_order_turns_with_the_tag(gen, det):
    pattern = gen.generate(5).astype(np.uint8)
    (d0,) = det.detect(_scene(pattern))
    (d1,) = det.detect(_scene(np.rot90(pattern)))  # tag turned 90 deg CCW as displayed
    c0, c1 = np.asarray(d0.corners) - 0.5, np.asarray(d1.corners) - 0.5
    centre = np.array([X0 + 4.5 * CELL - 0.5, Y0 + 4.5 * CELL - 0.5])
    # CCW as displayed (y down): (dx, dy) -> (dy, -dx)
    v0 = c0 - centre
    expected = centre + np.column_stack([v0[:, 1], -v0[:, 0]])
    np.testing.assert_allclose(c1, expected, atol=0.3)


def test_apriltag_pixel_convention_is_half_a_pixel_off_opencv(gen, det):
    (d,) = det.detect(_scene(gen.generate(99).astype(np.uint8), blur=2.0))
    centre_opencv = np.array([X0 + 4.5 * CELL - 0.5, Y0 + 4.5 * CELL - 0.5])
    np.testing.assert_allclose(np.asarray(d.center) - 0.5, centre_opencv, atol=0.1)
