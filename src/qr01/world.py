"""Worlds: a floor and finite inclined planes; scenarios and their seeded generator.

World frame ENU (x east, y north, z up). A plane's *slope* is its angle from level; its
*aspect* is the compass direction its surface faces downhill, measured from +x toward +y
(deg, [0, 360)). The plane is a thin box whose top face passes through ``centre_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

#: Thickness of every inclined plane's slab (m); its top face is the landing surface.
PLANE_THICKNESS_M = 0.04


class ScenarioError(ValueError):
    """An invalid scenario; the message names the field and its allowed range."""


def _check(name: str, value: float, lo: float, hi: float) -> None:
    if not (lo <= value <= hi) or math.isnan(value):
        raise ScenarioError(f"{name} must be in [{lo}, {hi}], got {value}")


@dataclass(frozen=True)
class Plane:
    """A finite inclined landing plane.

    Attributes
    ----------
    slope_deg : float
        Inclination from level, [0, 80] deg.
    aspect_deg : float
        Downhill direction from world +x toward +y (deg).
    centre_m : tuple of 3 floats
        Centre of the top face, world ENU (m).
    size_m : tuple of 2 floats
        Side lengths of the top face (m), along the downhill direction and across it.
    """

    slope_deg: float
    aspect_deg: float
    centre_m: tuple[float, float, float] = (0.0, 0.0, 0.3)
    size_m: tuple[float, float] = (1.2, 1.2)

    def __post_init__(self) -> None:
        _check("slope_deg", self.slope_deg, 0.0, 80.0)
        _check("aspect_deg", self.aspect_deg, -360.0, 720.0)
        for i, s in enumerate(self.size_m):
            _check(f"size_m[{i}]", s, 0.05, 100.0)
        _check("centre_m[2]", self.centre_m[2], 0.0, 50.0)

    @property
    def normal(self) -> NDArray[np.float64]:
        """Upward unit normal, world ENU, shape (3,)."""
        s, a = math.radians(self.slope_deg), math.radians(self.aspect_deg)
        # tilting the up vector toward the downhill direction
        return np.array([math.sin(s) * math.cos(a), math.sin(s) * math.sin(a), math.cos(s)])

    @property
    def rotation(self) -> NDArray[np.float64]:
        """World-from-plane rotation, shape (3, 3): columns downhill, across, normal."""
        n = self.normal
        a = math.radians(self.aspect_deg)
        across = np.array([-math.sin(a), math.cos(a), 0.0])
        downhill = np.cross(across, n)
        return np.column_stack([downhill, across, n])

    def height_at(self, x: float, y: float) -> float:
        """Height of the (infinite) plane at world (x, y), m."""
        n, c = self.normal, np.asarray(self.centre_m)
        return float(c[2] - (n[0] * (x - c[0]) + n[1] * (y - c[1])) / n[2])

    def contains_xy(self, point: NDArray[np.float64], margin_m: float = 0.0) -> bool:
        """Whether a world point projects inside the top face shrunk by ``margin_m``."""
        local = self.rotation.T @ (np.asarray(point) - np.asarray(self.centre_m))
        half = np.asarray(self.size_m) / 2.0 - margin_m
        return bool(abs(local[0]) <= half[0] and abs(local[1]) <= half[1])


@dataclass(frozen=True)
class Wind:
    """Steady wind plus Ornstein-Uhlenbeck gusts, world ENU.

    Attributes
    ----------
    mean_mps : tuple of 3 floats
        Steady wind velocity (m/s).
    gust_sigma_mps : float
        Standard deviation of each gust component (m/s).
    gust_time_s : float
        Correlation time of the gusts (s).
    """

    mean_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_time_s: float = 2.0

    def __post_init__(self) -> None:
        _check("gust_sigma_mps", self.gust_sigma_mps, 0.0, 20.0)
        _check("gust_time_s", self.gust_time_s, 0.01, 1000.0)
        for i, v in enumerate(self.mean_mps):
            _check(f"mean_mps[{i}]", v, -30.0, 30.0)

    @classmethod
    def steady(cls, speed_mps: float, from_deg: float = 0.0, gust_sigma_mps: float = 0.0) -> Wind:
        """A horizontal wind blowing toward ``from_deg`` + 180 deg (meteorological)."""
        a = math.radians(from_deg + 180.0)
        return cls((speed_mps * math.cos(a), speed_mps * math.sin(a), 0.0), gust_sigma_mps)


@dataclass(frozen=True)
class Scenario:
    """What a run happens in: the planes to land on, the wind, the start, the seed.

    Attributes
    ----------
    planes : tuple of Plane
        Landed on in order.
    wind : Wind
    start_m : tuple of 3 floats
        Vehicle start position on the floor (world ENU, m); the pads rest on the floor.
    start_yaw_deg : float
    seed : int
        Seeds every random process of the run (sensor noise, gusts).
    tof_noise : bool
        Whether the ToF noise, dropout and status model is on.
    """

    planes: tuple[Plane, ...]
    wind: Wind = field(default_factory=Wind)
    start_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_deg: float = 0.0
    seed: int = 0
    tof_noise: bool = True


def thesis_world(seed: int = 0) -> Scenario:
    """The thesis's test world (4.2.6): three planes of about 20 deg, random orientations.

    Aspects and slopes are drawn from ``seed``; positions are fixed, 3 m apart.
    """
    rng = np.random.default_rng(seed)
    slopes = rng.uniform(18.0, 22.0, 3)
    aspects = rng.uniform(0.0, 360.0, 3)
    centres = ((3.0, 0.0, 0.4), (3.0, 3.0, 0.6), (0.0, 3.0, 0.5))
    planes = tuple(
        Plane(round(float(s), 1), round(float(a), 1), c)
        for s, a, c in zip(slopes, aspects, centres, strict=True)
    )
    return Scenario(planes=planes, seed=seed)


def parse_planes(text: str) -> tuple[Plane, ...]:
    """Planes from ``"SLOPE:ASPECT,SLOPE:ASPECT,..."`` (deg), laid out 3 m apart.

    Raises
    ------
    ScenarioError
        For a malformed item or a value out of range, naming the item.
    """
    planes = []
    for i, item in enumerate(p for p in text.split(",") if p.strip()):
        try:
            slope, aspect = (float(v) for v in item.split(":"))
        except ValueError:
            raise ScenarioError(
                f"--planes item {i + 1} {item!r}: expected SLOPE:ASPECT in degrees"
            ) from None
        x = 3.0 * (i + 1)
        planes.append(Plane(slope, aspect, (x, 0.0, 0.4)))
    if not planes:
        raise ScenarioError("--planes: give at least one SLOPE:ASPECT")
    return tuple(planes)


def random_scenario(
    seed: int,
    index: int = 0,
    *,
    n_planes: int = 1,
    slope_deg: tuple[float, float] = (0.0, 25.0),
    wind_mps: float = 0.0,
    gusts: bool = True,
    tof_noise: bool = True,
) -> Scenario:
    """A random landing scenario that depends only on ``(seed, index)``.

    Planes get a uniform slope in ``slope_deg``, a uniform aspect, a side of 1.0-1.6 m (the ToF
    footprint at the approach height must fit on the plane: +-0.46 m at 1 m) and a
    top-face height of 0.2-0.8 m, 3-4 m apart; the wind is uniform in speed up to ``wind_mps``
    from a uniform direction, with gusts of a quarter of that speed when ``gusts`` is on.

    Raises
    ------
    ScenarioError
        For an empty or inverted slope range, a slope range outside [0, 80] deg, a negative
        wind or ``n_planes`` < 1.
    """
    lo, hi = slope_deg
    if not (0.0 <= lo <= hi <= 80.0):
        raise ScenarioError(f"slope_deg must satisfy 0 <= low <= high <= 80, got {slope_deg}")
    _check("wind_mps", wind_mps, 0.0, 30.0)
    if n_planes < 1:
        raise ScenarioError(f"n_planes must be >= 1, got {n_planes}")
    rng = np.random.default_rng([seed, index])
    planes = []
    for k in range(n_planes):
        bearing = rng.uniform(0.0, 2 * math.pi)
        dist = rng.uniform(3.0, 4.0) * (k + 1)
        planes.append(
            Plane(
                slope_deg=round(float(rng.uniform(lo, hi)), 2),
                aspect_deg=round(float(rng.uniform(0.0, 360.0)), 1),
                centre_m=(
                    dist * math.cos(bearing),
                    dist * math.sin(bearing),
                    float(rng.uniform(0.2, 0.8)),
                ),
                size_m=(float(rng.uniform(1.0, 1.6)),) * 2,
            )
        )
    speed = float(rng.uniform(0.0, wind_mps))
    wind = Wind.steady(speed, float(rng.uniform(0.0, 360.0)), speed / 4 if gusts else 0.0)
    return Scenario(
        planes=tuple(planes),
        wind=wind,
        start_yaw_deg=float(rng.uniform(-180.0, 180.0)),
        seed=int(rng.integers(0, 2**31 - 1)),
        tof_noise=tof_noise,
    )
