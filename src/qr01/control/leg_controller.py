"""The leg controller (thesis 4.2.5): per ToF frame, a servo command, a yaw target and the pad
distance. Pure logic between typed messages: it runs unchanged in simulation and on the Pi.

Per frame:

1. perception: valid, unshadowed zones (shadows from the *commanded* servo angle, as the
   thesis does) -> landing plane in the body frame (robust fit by default);
2. the plane in a gravity-aligned frame (odometry attitude): slope and downhill azimuth;
3. yaw target: of the two headings that put the downhill direction across the legs (body +y
   or -y downhill), the one nearer the previous target (hysteresis against flipping); held
   when the plane is almost level, when there is no estimate, and above the sensor's useful
   height;
4. servo target: exact inverse kinematics of the angle between the plane and the body's
   lateral axis, theta = atan(n_y / n_z) with n the plane normal in the body frame, which
   compensates body roll; then a first-order low-pass filter;
5. pad distance: the lowest pad (forward kinematics of the filtered command) to the plane,
   minus the pad radius (the 3-D form of eq 51-53, see :func:`thesis_pad_distance`).

Below ``freeze_below_m`` of pad distance the servo and yaw targets are held at their last
values, until a take-off lifts the pads clearly above it again. So close, the footprint is a
few centimetres wide, the legs fill part of it and the sensor's noise floor (7.5 mm) is a
large fraction of the range: new estimates are worse than the last good one (measured: an
18 deg plane read as 25.6 deg at touchdown).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.gear.envelope import case2_max_slope
from qr01.gear.linkage import (
    LinkageGeometry,
    contact_range,
    forward,
    forward_scalar,
    inverse,
)
from qr01.geometry import wrap_2pi, wrap_pi
from qr01.perception.estimate import estimate_plane
from qr01.perception.shadows import shadow_model
from qr01.perception.zones import ZoneGeometry
from qr01.ports import LegOutput, LegStatus, Odometry, PlaneEstimate, ToFFrame


def max_landing_slope_rad(cfg: VehicleConfig) -> float:
    """Steepest plane the gear is asked to take: reach and envelope, minus the margin (rad)."""
    geom = LinkageGeometry.from_gear(cfg.gear)
    reach = contact_range(geom, math.radians(cfg.servo.range_deg))[1]
    env = case2_max_slope(cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m)
    return min(reach, env.max_slope_rad) - math.radians(cfg.leg_control.envelope_margin_deg)


def max_landing_slope_deg(cfg: VehicleConfig) -> float:
    """:func:`max_landing_slope_rad` in degrees, for reports and refusal checks."""
    return math.degrees(max_landing_slope_rad(cfg))


def rest_height_m(cfg: VehicleConfig, servo_rad: float = 0.0) -> float:
    """Height of the body origin above level ground with the pads resting on it (m)."""
    _, _, _, left, right = forward_scalar(LinkageGeometry.from_gear(cfg.gear), servo_rad)
    lowest = min(left[1], right[1])
    return -(cfg.gear.servo_axis_body_m[2] + lowest) + cfg.gear.pad_radius_m


def _pad_centre_heights(
    geom: LinkageGeometry,
    cfg: VehicleConfig,
    servo_rad: float,
    normal_body: NDArray[np.float64],
    point_body: NDArray[np.float64],
) -> tuple[float, float]:
    """Each pad's centre (left, right) above a plane, both in the body frame (m)."""
    _, _, _, left, right = forward_scalar(geom, servo_rad)
    ax, ay, az = cfg.gear.servo_axis_body_m
    nx, ny, nz = normal_body.tolist()
    px, py, pz = point_body.tolist()
    # gear frame (x right, y up) -> body: y = y_axis - x_gear, z = z_axis + y_gear
    hl, hr = (
        nx * (ax - px) + ny * (ay - pad[0] - py) + nz * (az + pad[1] - pz) for pad in (left, right)
    )
    return hl, hr


def pad_heights(
    geom: LinkageGeometry,
    cfg: VehicleConfig,
    servo_rad: float,
    normal_body: NDArray[np.float64],
    point_body: NDArray[np.float64],
) -> tuple[float, float]:
    """Each pad's surface (left, right) to a plane, both in the body frame (m); negative if
    below it."""
    hl, hr = _pad_centre_heights(geom, cfg, servo_rad, normal_body, point_body)
    return hl - cfg.gear.pad_radius_m, hr - cfg.gear.pad_radius_m


def pad_distance(
    geom: LinkageGeometry,
    cfg: VehicleConfig,
    servo_rad: float,
    normal_body: NDArray[np.float64],
    point_body: NDArray[np.float64],
) -> float:
    """Lowest pad surface to a plane, both in the body frame (m); negative if below it."""
    return min(_pad_centre_heights(geom, cfg, servo_rad, normal_body, point_body)) - (
        cfg.gear.pad_radius_m
    )


def thesis_pad_distance(
    geom: LinkageGeometry, cfg: VehicleConfig, servo_rad: float, plane_distance_m: float
) -> float:
    """The thesis's eq 51-53: sensor-to-plane distance minus the sensor-to-pad-line distance
    in the gear plane. Exact only when the pad line is parallel to the plane."""
    pose = forward(geom, servo_rad)
    f, g = pose.left_pad, pose.right_pad
    m = (g[1] - f[1]) / (g[0] - f[0])
    q = f[1] - m * f[0]
    # the sensor H in the gear frame: body y -> -x_gear, body z -> y_gear
    axis = np.asarray(cfg.gear.servo_axis_body_m)
    h = np.asarray(cfg.tof.position_body_m) - axis
    x_h, y_h = -h[1], h[2]
    d_line = abs(y_h - (m * x_h + q)) / math.sqrt(1.0 + m * m)
    return plane_distance_m - d_line - cfg.gear.pad_radius_m


class LegController:
    """The thesis's ``leg_controller`` node as an object: ``update(frame, odom)`` per frame.

    Parameters
    ----------
    cfg : VehicleConfig
    initial_servo_rad : float
        The servo command before the first frame.
    """

    def __init__(self, cfg: VehicleConfig, initial_servo_rad: float = 0.0):
        self.cfg = cfg
        self.geometry = LinkageGeometry.from_gear(cfg.gear)
        self.zones = ZoneGeometry.from_config(cfg.tof)
        self.shadows = shadow_model(cfg, flip_columns=self.zones.flip_columns)
        self.servo_limit_rad = math.radians(cfg.servo.range_deg)
        lc = cfg.leg_control
        self.max_slope_rad = max_landing_slope_rad(cfg)
        self.level_enter_rad = math.radians(lc.level_enter_deg)
        self.level_leave_rad = math.radians(lc.level_leave_deg)
        # a frame count, not a time: frames are what the controller sees
        self.on_plane_frames = max(1, round(lc.on_plane_s * cfg.tof.rate_hz))
        self.servo_cmd_rad = initial_servo_rad
        self.yaw_target_rad: float | None = None
        self._yaw_target_s = -math.inf  # when a frame last set or confirmed the yaw target
        self._last_time: float | None = None
        self._held: tuple[float, float] | None = None
        self._frozen = False
        self._frozen_target = 0.0
        self._rest_target = 0.0
        self._on_plane = 0
        self._above = 0
        self.level = False

    def _servo_for(self, normal_body: NDArray[np.float64]) -> float:
        theta = math.atan2(normal_body[1], normal_body[2])
        return float(inverse(self.geometry, theta, self.servo_limit_rad, clip=True))

    def _filter(self, target: float, t: float) -> float:
        tau = self.cfg.leg_control.filter_time_s
        dt = 0.0 if self._last_time is None else max(0.0, t - self._last_time)
        a = 1.0 if tau <= 0.0 else dt / (tau + dt)
        self.servo_cmd_rad += a * (target - self.servo_cmd_rad)
        return self.servo_cmd_rad

    def _yaw_target_at(self, t: float) -> float | None:
        """The yaw target, or None once no frame has confirmed it for ``yaw_target_hold_s``:
        a target set over the floor before take-off, or over the last plane, must not turn
        the vehicle on its way to the next one."""
        fresh = t - self._yaw_target_s <= self.cfg.leg_control.yaw_target_hold_s
        return self.yaw_target_rad if fresh else None

    def _set_yaw_target(self, t: float, yaw_rad: float) -> None:
        self.yaw_target_rad, self._yaw_target_s = yaw_rad, t

    def _yaw_for(self, downhill_az: float, ref: float) -> float:
        """Of the two headings across the slope, the one nearer ``ref`` (rad)."""
        options = (wrap_pi(downhill_az - 0.5 * math.pi), wrap_pi(downhill_az + 0.5 * math.pi))
        return min(options, key=lambda y: abs(wrap_pi(y - ref)))

    def _output(
        self,
        t: float,
        status: LegStatus,
        reason: str | None,
        est: PlaneEstimate,
        slope: float | None = None,
        aspect: float | None = None,
        distance: float | None = None,
    ) -> LegOutput:
        yaw = self._yaw_target_at(t)
        return LegOutput(t, self.servo_cmd_rad, yaw, distance, slope, aspect, status, reason, est)

    def update(self, frame: ToFFrame, odom: Odometry) -> LegOutput:
        """Process one frame; never raises on bad data (a bad frame holds the last outputs)."""
        t = frame.timestamp_s
        est = estimate_plane(
            frame,
            self.zones,
            self.cfg,
            self.servo_cmd_rad,
            self.cfg.leg_control.method,
            odom.quat_wxyz,
            shadows=self.shadows,
        )
        if not est.valid:
            self._last_time = t
            return self._output(t, LegStatus.NO_ESTIMATE, est.reason, est)
        n_world = odom.rotation @ est.normal
        wx, wy, wz = n_world.tolist()
        slope = math.acos(max(-1.0, min(1.0, wz)))
        downhill = math.atan2(wy, wx)
        aspect = wrap_2pi(downhill)
        if est.distance_m > self.cfg.leg_control.useful_height_m:
            self._last_time = t
            return self._output(
                t, LegStatus.TOO_HIGH, f"plane {est.distance_m:.2f} m away", est, slope, aspect
            )
        if self._frozen:  # the gear is set: only the pad distance follows the (noisy) plane
            if self.yaw_target_rad is not None:  # and the yaw target is held, not lapsed
                self._yaw_target_s = t
            self._filter(self._frozen_target, t)
            self._last_time = t
            dist = pad_distance(self.geometry, self.cfg, self.servo_cmd_rad, est.normal, est.point)
            on_plane = dist < self.cfg.leg_control.on_plane_m
            self._on_plane = self._on_plane + 1 if on_plane else 0
            if self._on_plane >= self.on_plane_frames:
                # the weight is on the pads: now level the body relative to gravity
                self._frozen_target = self._rest_target
            self._update_freeze(dist)
            held_slope, held_aspect = self._held if self._held is not None else (slope, aspect)
            return self._output(t, LegStatus.OK, None, est, held_slope, held_aspect, dist)
        if slope > self.max_slope_rad:
            self._last_time = t
            why = (
                f"slope {math.degrees(slope):.1f} deg beyond the gear's "
                f"{math.degrees(self.max_slope_rad):.1f} deg"
            )
            return self._output(t, LegStatus.OUT_OF_ENVELOPE, why, est, slope, aspect)
        # nearly level, the downhill direction is noise: hold the heading (with hysteresis)
        self.level = slope < (self.level_leave_rad if self.level else self.level_enter_rad)
        held = self._yaw_target_at(t)
        ref = odom.yaw_rad if held is None else held  # a lapsed target: from the heading
        self._set_yaw_target(t, ref if self.level else self._yaw_for(downhill, ref))
        self._filter(self._servo_for(est.normal), t)
        self._held = (slope, aspect)
        self._last_time = t
        dist = pad_distance(self.geometry, self.cfg, self.servo_cmd_rad, est.normal, est.point)
        if self._update_freeze(dist):
            # touch down with the pads parallel to the plane at the current roll, so both
            # touch together; once resting, switch to the gravity-referenced setting
            self._frozen_target = self.servo_cmd_rad
            self._rest_target = self._servo_for(self._level_normal(n_world, odom.yaw_rad))
            self._on_plane = 0
        return self._output(t, LegStatus.OK, None, est, slope, aspect, dist)

    @staticmethod
    def _level_normal(n_world: NDArray[np.float64], yaw_rad: float) -> NDArray[np.float64]:
        """The plane normal in a level, yaw-only body frame: on the ground the body rests on
        its pads, so the legs must match the slope across them relative to gravity, not to
        the roll the body hovers at (in wind, that roll would be built into the legs)."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        return np.array(
            [c * n_world[0] + s * n_world[1], -s * n_world[0] + c * n_world[1], n_world[2]]
        )

    def _update_freeze(self, pad_distance_m: float) -> bool:
        """Freeze below ``freeze_below_m`` of pad distance; thaw only after ``thaw_frames``
        frames well above it (a take-off), so that one bad fit near the ground cannot undo the
        freeze. Returns True on the frame that freezes."""
        lc = self.cfg.leg_control
        if not self._frozen:
            self._frozen = pad_distance_m < lc.freeze_below_m
            self._above = 0
            return self._frozen
        well_above = pad_distance_m > lc.freeze_below_m + lc.thaw_margin_m
        self._above = self._above + 1 if well_above else 0
        if self._above >= lc.thaw_frames:
            self._frozen = False
        return False
