"""Sensors and the state estimator of the in-process loop: what the autopilot flies on.

``qr01 simulate --localization MODE`` (and ``qr01 campaign``) chooses where the autopilot's
position, velocity and attitude come from:

- ``truth``: the simulator's state, as before the estimator existed (the judge's view);
- ``gps``: :class:`~qr01.px4like.estimator.Estimator` on IMU, barometer, GPS and magnetic
  heading;
- ``vision-model``: IMU, barometer and AprilTag vision poses drawn from the fitted
  :class:`~qr01.localization.error_model.VisionErrorModel` at the camera's true pose, with
  the map's coverage and the planes' occlusion decided by casting rays (fast: campaigns);
- ``vision-render``: IMU, barometer and vision poses from MuJoCo-rendered camera frames of
  the floor textured with the tag map, through :func:`qr01.localization.pose.localize`.

IMU, barometer, GPS and magnetometer are the world's
:class:`~qr01.sim.sensor_suite.SensorSuite` (PX4's Gazebo plugins at PX4's rates), the very
readings the PX4 bridge feeds to PX4, each model with its own generator seeded from the
scenario's seed, so the run stays deterministic and the simulator's own random draws (ToF
noise, gusts) are the same in every mode. The landing node gets the estimate as its
:class:`~qr01.ports.Odometry`; the physics judge keeps the truth.

The tag map lies on the floor with its frame the world's shifted by its south-west corner
(``p_world = p_map + (x0, y0, 0)``, :mod:`qr01.sim.vision`).

Frames: world ENU, body FLU, as the sensors read (no PX4 frames in process).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from qr01.config import VehicleConfig
from qr01.ports import Odometry, RecordTruth, VisionRecord
from qr01.px4like.estimator import Estimator
from qr01.sim.rates import Every
from qr01.sim.sensor_suite import SENSORS
from qr01.sim.vision import (
    LocalizationError,
    MapPlacement,
    VisionFix,
    VisionModelSource,
    VisionRenderSource,
    map_for_scenario,
)
from qr01.world import Scenario

if TYPE_CHECKING:
    from qr01.sim.sensor_suite import SensorSample
    from qr01.sim.sim_world import SimWorld

__all__ = [
    "DEFAULT_LOCALIZATION",
    "LOCALIZATION_MODES",
    "LocalizationError",
    "MapPlacement",
    "Navigation",
    "VisionFix",
    "check_mode",
    "check_scenario",
    "map_for_scenario",
]

LOCALIZATION_MODES = ("truth", "gps", "vision-model", "vision-render")
#: ``qr01 simulate`` and ``qr01 campaign`` default (docs/localization.md says why).
DEFAULT_LOCALIZATION = "vision-model"
#: The vision model's generator: the 5th spawned from [scenario seed, NAV_SEED_TAG].
NAV_SEED_TAG = 15
#: What each mode reads of the world's sensors (IMU and barometer always).
INERTIAL = frozenset({"imu", "baro"})
MODE_SENSORS = {"gps": SENSORS, "vision-model": INERTIAL, "vision-render": INERTIAL}
#: Rendered frames go to the log at most this often (Hz); their detections with every record.
IMAGE_LOG_HZ = 5.0
#: EKF2_BARO_RATE (Hz): the barometer is fused at most this often.
BARO_FUSION_HZ = 20.0
#: EKF2's zero-velocity update while at rest runs every 200 ms.
ZERO_VELOCITY_HZ = 5.0


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`LOCALIZATION_MODES`.

    Raises
    ------
    LocalizationError
    """
    if mode not in LOCALIZATION_MODES:
        raise LocalizationError(
            f"--localization must be one of {', '.join(LOCALIZATION_MODES)}, got {mode!r}"
        )
    return mode


def check_scenario(scenario: Scenario, mode: str) -> None:
    """Raise :class:`LocalizationError` now if ``mode`` cannot fly ``scenario`` (an unknown
    mode, or a tag map larger than the family allows), before a run starts."""
    check_mode(mode)
    if mode.startswith("vision"):
        map_for_scenario(scenario)


class Navigation:
    """The sensors and the estimator of one run, stepped once per control tick.

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``estimator``, ``px4`` (sensor noise and rates, home), ``camera``,
        ``autopilot.control_hz``.
    scenario : Scenario
    world : SimWorld
        Made with ``sensors=MODE_SENSORS[mode]`` (or more); read only: its sensors, its
        simulator's state and (vision-render) model, and its tick.
    mode : {"gps", "vision-model", "vision-render"}
    tag_map : TagMap, optional
        vision-render: the map the floor is textured with (in its own frame).
    placement : MapPlacement, optional
        Where the map lies (default :func:`map_for_scenario`).
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        world: SimWorld,
        mode: str,
        tag_map: Any | None = None,
        placement: MapPlacement | None = None,
    ):
        check_mode(mode)
        if mode == "truth":
            raise LocalizationError("truth mode flies without a Navigation")
        if world.sensors is None or (mode == "gps" and world.sensors.gps is None):
            raise LocalizationError(f"{mode} needs a SimWorld with sensors {MODE_SENSORS[mode]}")
        sim = world.sim
        self.cfg, self.sim, self.world, self.mode, self.scenario = cfg, sim, world, mode, scenario
        px4 = cfg.px4
        self.dt = world.tick_s
        rngs = np.random.default_rng([scenario.seed, NAV_SEED_TAG]).spawn(6)
        self.estimator = Estimator(cfg.estimator, 1.0 / self.dt)
        self.placement = placement
        self.vision: VisionModelSource | VisionRenderSource | None = None
        if mode != "gps":  # a vision mode sees the scenario's map unless given one
            vision_map = placement or map_for_scenario(scenario)
            self.placement = vision_map
            if mode == "vision-model":
                self.vision = VisionModelSource(cfg, scenario, vision_map, rngs[4])
            elif mode == "vision-render":
                if tag_map is None:
                    raise LocalizationError("vision-render needs the tag map the floor shows")
                self.vision = VisionRenderSource(cfg, sim, tag_map, vision_map, rngs[4])
        self._rates = {
            # EKF2_BARO_RATE: barometer fused at most at 20 Hz
            "baro": Every(min(px4.baro_hz, BARO_FUSION_HZ)),
            "camera": Every(cfg.camera.rate_hz),
            "rest": Every(ZERO_VELOCITY_HZ),
        }
        self.last_fix: VisionFix | None = None
        self.fixes = 0
        self.fixes_valid = 0
        self._new_fix: VisionFix | None = None
        self._next_image_s = -math.inf

    def _initialize(self, t: float, pos: list[float]) -> None:
        """Start at the scenario's start pose: level, at the start yaw, where the vehicle
        stands (the mission's home), at rest."""
        yaw = math.radians(self.scenario.start_yaw_deg)
        self.estimator.initialize(t, pos, (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))

    def step(self, t: float, landed: bool) -> None:
        """One control tick at time ``t``: the world's IMU reading into the filter, then
        whatever barometer, GPS, magnetometer or camera sample is due. ``landed``: the
        autopilot's land detector (EKF2 fuses zero velocity at rest)."""
        reading = self.world.sense()
        pos, quat = reading.position_m, reading.quat_wxyz
        t_us = reading.t_us
        est = self.estimator
        if not est.initialized:
            self._initialize(t, pos)  # the first IMU reading ends no period: not fused
        else:
            est.predict(self.dt, reading.accel_flu_mps2, reading.gyro_flu_radps)
        ec = self.cfg.estimator
        if reading.baro is not None and self._rates["baro"].due(t_us):
            est.fuse_height(
                "baro", reading.baro.pressure_alt_m - self.cfg.px4.home_alt_m, ec.baro_noise_m
            )
        if self._rates["rest"].due(t_us) and landed:
            est.fuse_zero_velocity()
        if reading.gps is not None:
            self._fuse_gps(t, reading)
        elif self.vision is not None and self._rates["camera"].due(t_us):
            fix = self.vision.measure(t, pos, quat)
            self.fixes += 1
            if fix.valid:
                self.fixes_valid += 1
                est.fuse_vision(fix.position_m, fix.quat_wxyz, fix.covariance, t)
            self.last_fix = self._new_fix = fix

    def _fuse_gps(self, t: float, reading: SensorSample) -> None:
        """A GPS fix's position and velocity, and the magnetometer's heading with it."""
        assert reading.gps is not None and self.world.sensors is not None
        est, ec = self.estimator, self.cfg.estimator
        sd = ec.gps_pos_noise_m
        cov = np.diag([sd * sd, sd * sd, (1.5 * sd) ** 2])
        est.fuse_position("gps", reading.gps.position_enu_m, cov, t)
        est.fuse_velocity("gps", reading.gps.velocity_enu_mps, ec.gps_vel_noise_mps)
        suite = self.world.sensors
        if suite.mag is not None:
            est.fuse_mag_heading(suite.last_mag_flu_gauss, suite.mag.field_enu)

    def state_lists(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """The estimate for :meth:`qr01.px4like.autopilot.Autopilot.update`."""
        return self.estimator.state_lists()

    def odometry(self, t: float) -> Odometry:
        """The estimate for the landing node."""
        return self.estimator.odometry(t)

    def record(self, base: RecordTruth, truth: Odometry) -> RecordTruth:
        """``base`` with what only this loop knows at a mission tick: the true pose, the
        estimate's position sds and the vision fix since the last record (with, when
        rendering, its tag detections and at most at :data:`IMAGE_LOG_HZ` its image)."""
        sd = self.estimator.position_sd_m
        fix, self._new_fix = self._new_fix, None
        vision = None
        if fix is not None:
            image = None
            rendered = self.mode == "vision-render"
            if rendered and fix.image is not None and fix.time_s >= self._next_image_s:
                self._next_image_s = fix.time_s + 1.0 / IMAGE_LOG_HZ
                image = fix.image
            detections = fix.detections if rendered else None
            vision = VisionRecord(fix.valid, fix.n_tags, fix.time_s, detections, image)
        return replace(
            base,
            pose=truth,
            position_sd_m=(float(sd[0]), float(sd[1]), float(sd[2])),
            vision=vision,
        )

    def summary(self) -> dict[str, Any]:
        """Counts for the run's summary: vision frames and fixes, fused and rejected samples."""
        s = self.estimator.stats
        return {
            "mode": self.mode,
            "camera_frames": self.fixes,
            "camera_poses": self.fixes_valid,
            "fused": dict(s.fused),
            "rejected": dict(s.rejected),
            "resets": s.resets,
        }

    def close(self) -> None:
        if isinstance(self.vision, VisionRenderSource):
            self.vision.close()
