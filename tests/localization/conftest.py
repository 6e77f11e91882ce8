"""Fixtures of the localization tests: a small seeded map, its image, the default camera."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import pytest

from qr01.config import load_config
from qr01.localization.calibrate import chessboard_texture
from qr01.localization.camera import PinholeCamera
from qr01.localization.render import MapRenderer, degrade, render_plane
from qr01.localization.tagmap import TagMap, generate_map, render_png


@pytest.fixture(scope="session")
def camera() -> PinholeCamera:
    """The configured Pi Camera v2 model (640x480, no distortion)."""
    return PinholeCamera.from_config(load_config().camera)


@pytest.fixture(scope="session")
def small_map() -> TagMap:
    """A 2 x 2 m map, seed 7: every tag size and yaw appears."""
    return generate_map(2.0, 2.0, seed=7)


@pytest.fixture(scope="session")
def small_png(small_map: TagMap) -> np.ndarray:
    return render_png(small_map)


@pytest.fixture(scope="session")
def renderer(small_map: TagMap, small_png: np.ndarray, camera: PinholeCamera) -> MapRenderer:
    return MapRenderer(small_map, small_png, camera)


# Calibration tests: a camera with distortion, a 7x10 inner-corner board of 50 mm squares.
K_TRUE = np.array([[505.0, 0.0, 322.0], [0.0, 503.0, 236.0], [0.0, 0.0, 1.0]])
D_TRUE = np.array([0.15, -0.25, 0.0, 0.0, 0.0])
SQUARE = 0.05


def _board_views(n: int, seed: int = 0) -> list[np.ndarray]:
    cam = PinholeCamera(640, 480, K_TRUE, D_TRUE)
    tex, A = chessboard_texture((7, 10), 40)
    A_m = np.diag([SQUARE, SQUARE, 1.0]) @ A
    rng = np.random.default_rng(seed)
    centre = np.array([3 * SQUARE, 4.5 * SQUARE, 0.0])
    out = []
    for _ in range(n):
        d, tilt, az = rng.uniform(0.55, 0.85), np.radians(rng.uniform(5, 35)), rng.uniform(0, 6.28)
        pos = centre + d * np.array(
            [np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)]
        )
        z = (centre - pos) / np.linalg.norm(centre - pos)
        x = np.array([1.0, 0, 0]) - z * z[0]
        x /= np.linalg.norm(x)
        R = (
            np.column_stack([x, np.cross(z, x), z])
            @ cv2.Rodrigues(np.array([0, 0, rng.uniform(-0.3, 0.3)]))[0]
        )
        img = render_plane(tex, A_m, cam, R, pos + rng.normal(0, 0.03, 3) * [1, 1, 0], 200)
        out.append(degrade(img, 0.6, 2.0, rng))
    return out


@pytest.fixture(scope="session")
def board_views() -> Callable[..., list[np.ndarray]]:
    """``board_views(n, seed=0)``: n rendered views of the board, blurred and noisy."""
    return _board_views


@pytest.fixture(scope="session")
def board_truth() -> tuple[np.ndarray, np.ndarray, float]:
    """(K, distortion, square_m) the board views were rendered with."""
    return K_TRUE, D_TRUE, SQUARE
