"""A fast stand-in for the whole vision path: noisy poses without rendering or detection.

Fitted by ``bench/bench_localization.py`` to frames rendered from the default 5 x 7 m map
through the default camera with blur, noise and random tilt (docs/localization.md), and
stored in ``data/vision_error_model.json``. Per height bin it holds the dropout rate (no
pose), the bias of the camera position error (map frame, m) and of the attitude error (small
rotation about map x, y, z, rad), and their spread as a two-part Gaussian mixture: a core
(sd from the median absolute deviation) and, with probability ``tail_fraction``, a wider tail
(the frames beyond 3 core sds: a frame that found few or only distant tags), because one
Gaussian cannot give both the median and the 95th percentile of these heavy-tailed errors.
Between bins values are interpolated linearly in height. Tilt scales the standard
deviations by ``1 + tilt_gain * tilt_deg / 10`` and adds ``dropout_per_10deg`` to the dropout
rate; a given tag count scales them by ``sqrt(n_median / n_tags)``.

Within each part errors are Gaussian and independent per axis, a simplification
(docs/localization.md compares the model with the rendered path).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from qr01.geometry import rotvec_to_matrix

__all__ = ["VisionErrorModel", "default_model_path"]


def default_model_path() -> Path:
    """The packaged fitted parameters."""
    return Path(str(resources.files("qr01.localization").joinpath("data/vision_error_model.json")))


@dataclass(frozen=True)
class VisionErrorModel:
    """Bias, noise and dropout of the vision pose vs height, tilt and tag count.

    Attributes
    ----------
    heights_m : ndarray, shape (H,)
        Bin centres (m), increasing.
    dropout : ndarray, shape (H,)
        Probability of no pose.
    pos_bias_m, pos_sd_m : ndarray, shape (H, 3)
        Camera position error mean and sd, map x, y, z (m).
    rot_bias_rad, rot_sd_rad : ndarray, shape (H, 3)
        Attitude error mean and sd about map x, y, z (rad).
    tail_fraction : ndarray, shape (H,)
        Probability that a pose comes from the wide tail.
    pos_tail_sd_m, rot_tail_sd_rad : ndarray, shape (H, 3)
        Tail sds.
    n_tags_median : ndarray, shape (H,)
    tilt_gain : ndarray, shape (2,)
        sd growth per 10 deg of tilt, for position and for rotation.
    dropout_per_10deg : float
    """

    heights_m: np.ndarray
    dropout: np.ndarray
    pos_bias_m: np.ndarray
    pos_sd_m: np.ndarray
    rot_bias_rad: np.ndarray
    rot_sd_rad: np.ndarray
    tail_fraction: np.ndarray
    pos_tail_sd_m: np.ndarray
    rot_tail_sd_rad: np.ndarray
    n_tags_median: np.ndarray
    tilt_gain: np.ndarray
    dropout_per_10deg: float = 0.0

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VisionErrorModel:
        arr = {k: np.asarray(v, dtype=float) for k, v in d.items() if isinstance(v, list)}
        return cls(
            heights_m=arr["heights_m"],
            dropout=arr["dropout"],
            pos_bias_m=arr["pos_bias_m"].reshape(-1, 3),
            pos_sd_m=arr["pos_sd_m"].reshape(-1, 3),
            rot_bias_rad=arr["rot_bias_rad"].reshape(-1, 3),
            rot_sd_rad=arr["rot_sd_rad"].reshape(-1, 3),
            tail_fraction=arr["tail_fraction"],
            pos_tail_sd_m=arr["pos_tail_sd_m"].reshape(-1, 3),
            rot_tail_sd_rad=arr["rot_tail_sd_rad"].reshape(-1, 3),
            n_tags_median=arr["n_tags_median"],
            tilt_gain=arr["tilt_gain"],
            dropout_per_10deg=float(d.get("dropout_per_10deg", 0.0)),
        )

    @classmethod
    def load(cls, path: str | Path | None = None) -> VisionErrorModel:
        """The fitted model (default: the packaged one)."""
        return cls.from_dict(json.loads(Path(path or default_model_path()).read_text()))

    def to_dict(self) -> dict[str, Any]:
        return {
            "heights_m": self.heights_m.tolist(),
            "dropout": self.dropout.tolist(),
            "pos_bias_m": self.pos_bias_m.tolist(),
            "pos_sd_m": self.pos_sd_m.tolist(),
            "rot_bias_rad": self.rot_bias_rad.tolist(),
            "rot_sd_rad": self.rot_sd_rad.tolist(),
            "tail_fraction": self.tail_fraction.tolist(),
            "pos_tail_sd_m": self.pos_tail_sd_m.tolist(),
            "rot_tail_sd_rad": self.rot_tail_sd_rad.tolist(),
            "n_tags_median": self.n_tags_median.tolist(),
            "tilt_gain": self.tilt_gain.tolist(),
            "dropout_per_10deg": self.dropout_per_10deg,
        }

    def _at(self, table: np.ndarray, h: float) -> np.ndarray:
        hs = self.heights_m
        if table.ndim == 1:
            return np.asarray(np.interp(h, hs, table))
        return np.array([np.interp(h, hs, table[:, k]) for k in range(table.shape[1])])

    def parameters(
        self, height_m: float, tilt_deg: float = 0.0, n_tags: int | None = None
    ) -> dict[str, Any]:
        """Dropout, biases, core and tail sds at one condition (height clamped to the fit)."""
        h = float(np.clip(height_m, self.heights_m[0], self.heights_m[-1]))
        t = abs(tilt_deg) / 10.0
        scale = np.ones(2) + self.tilt_gain * t
        if n_tags is not None and n_tags > 0:
            scale = scale * math.sqrt(max(float(self._at(self.n_tags_median, h)), 1.0) / n_tags)
        drop = float(np.clip(self._at(self.dropout, h) + self.dropout_per_10deg * t, 0.0, 1.0))
        return {
            "dropout": drop,
            "pos_bias_m": self._at(self.pos_bias_m, h),
            "pos_sd_m": self._at(self.pos_sd_m, h) * scale[0],
            "rot_bias_rad": self._at(self.rot_bias_rad, h),
            "rot_sd_rad": self._at(self.rot_sd_rad, h) * scale[1],
            "tail_fraction": float(np.clip(self._at(self.tail_fraction, h), 0.0, 1.0)),
            "pos_tail_sd_m": self._at(self.pos_tail_sd_m, h) * scale[0],
            "rot_tail_sd_rad": self._at(self.rot_tail_sd_rad, h) * scale[1],
        }

    def sample(
        self,
        rng: np.random.Generator,
        true_pose: tuple[np.ndarray, np.ndarray],
        height: float,
        tilt: float = 0.0,
        n_tags: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """A noisy camera pose, or None for a frame without a pose.

        Parameters
        ----------
        rng : numpy Generator
        true_pose : (ndarray (3,), ndarray (3, 3))
            True camera position (m) and R_map_cam, map frame.
        height : float
            Camera height above the map (m).
        tilt : float
            Optical axis from straight down (deg).
        n_tags : int, optional
            Tags in view, if known; default the fitted median at this height.

        Returns
        -------
        (position (3,), R_map_cam (3, 3)) or None
        """
        p = self.parameters(height, tilt, n_tags)
        if rng.random() < p["dropout"]:
            return None
        pos, R = (np.asarray(a, dtype=float) for a in true_pose)
        tail = rng.random() < p["tail_fraction"]
        sd_p, sd_r = (
            (p["pos_tail_sd_m"], p["rot_tail_sd_rad"]) if tail else (p["pos_sd_m"], p["rot_sd_rad"])
        )
        dp = p["pos_bias_m"] + sd_p * rng.standard_normal(3)
        dr = p["rot_bias_rad"] + sd_r * rng.standard_normal(3)
        return pos + dp, rotvec_to_matrix(dr) @ R
