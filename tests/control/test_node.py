"""The landing node on its own: a scripted world, a fake vehicle, no MuJoCo.

The world is a level floor and one inclined disc; ToF frames are cast geometrically from the
zone rays onto it; the fake :class:`~qr01.ports.VehicleLink` flies its set-points as a point
with a yaw, rests on the surface under its pads (gear forward kinematics) and has a simple
land detector. What is checked comes from the plane's geometry and the gear's kinematics, not
from the node: the estimate, the heading that puts the slope across the legs, the servo angle
for the slope, the mission rate, a refusal and determinism.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qr01.control.mission import Target
from qr01.control.node import LandingNode
from qr01.gear.linkage import LinkageGeometry, inverse, leg_segments_body
from qr01.geometry import rotation_z, wrap_pi
from qr01.perception.zones import ZoneGeometry
from qr01.ports import Odometry, PositionSetpoint, ToFFrame

CENTRE = np.array([3.0, 0.0, 0.4])  # top of the disc, world ENU
RADIUS_M = 0.9
DT = 1.0 / 150.0  # loop step: 10 steps a frame at 15 Hz, 6 a mission tick at 25 Hz


def plane_normal(slope_deg: float, aspect_deg: float) -> np.ndarray:
    s, a = math.radians(slope_deg), math.radians(aspect_deg)
    return np.array([math.sin(s) * math.cos(a), math.sin(s) * math.sin(a), math.cos(s)])


class World:
    """Floor z = 0 and an inclined disc around CENTRE."""

    def __init__(self, slope_deg: float, aspect_deg: float):
        self.n = plane_normal(slope_deg, aspect_deg)

    def height(self, x: float, y: float) -> float:
        d = np.array([x, y]) - CENTRE[:2]
        if np.hypot(*d) > RADIUS_M:
            return 0.0
        return float(CENTRE[2] - (self.n[0] * d[0] + self.n[1] * d[1]) / self.n[2])

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Distance along each ray (rows of ``dirs``, world) to the first surface (m)."""
        out = np.full(len(dirs), np.nan)
        for i, d in enumerate(dirs):
            hits = []
            den = float(self.n @ d)
            if abs(den) > 1e-9:
                t = float(self.n @ (CENTRE - origin)) / den
                p = origin + t * d
                if t > 0 and np.hypot(*(p[:2] - CENTRE[:2])) <= RADIUS_M:
                    hits.append(t)
            if d[2] < -1e-9:
                t = -origin[2] / d[2]
                p = origin + t * d
                if np.hypot(*(p[:2] - CENTRE[:2])) > RADIUS_M:
                    hits.append(t)
            out[i] = min(hits) if hits else np.nan
        return out


class FakeVehicle:
    """A :class:`VehicleLink` that flies set-points as a point mass with a yaw."""

    def __init__(self, cfg, world: World):
        self.cfg, self.world = cfg, world
        self.geom = LinkageGeometry.from_gear(cfg.gear)
        self.pos = np.zeros(3)
        self.yaw = 0.3
        self.servo = 0.0
        self.armed = False
        self.offboard = False
        self.sp: PositionSetpoint | None = None
        self.setpoint_times: list[float] = []
        self.pos[2] = self.touch_z()

    # VehicleLink
    def send_setpoint(self, sp: PositionSetpoint, time_s: float) -> None:
        self.sp = sp
        self.setpoint_times.append(time_s)

    def set_offboard(self, time_s: float) -> bool:
        self.offboard = self.sp is not None
        return self.offboard

    def arm(self) -> bool:
        self.armed = self.landed
        return self.armed

    def disarm(self) -> bool:
        if self.landed:
            self.armed = False
        return not self.armed

    @property
    def landed(self) -> bool:
        return self.pos[2] <= self.touch_z() + 1e-4

    @property
    def mode(self) -> str:
        return "offboard" if self.offboard else "hold"

    refusal = None

    # ServoSink
    def command(self, servo_rad: float) -> None:
        self.servo = servo_rad

    def touch_z(self) -> float:
        """Body height at which the lowest pad rests on the surface (gear FK)."""
        pads = leg_segments_body(self.geom, self.cfg.gear.servo_axis_body_m, self.servo).pads
        r = rotation_z(self.yaw)
        need = [self.world.height(*(self.pos[:2] + (r @ p)[:2])) - p[2] for p in pads]
        return max(need) + self.cfg.gear.pad_radius_m

    def step(self, dt: float) -> None:
        if not (self.armed and self.offboard and self.sp is not None):
            return
        sp = self.sp
        for k in range(3):
            target = sp.position_m[k]
            if math.isnan(target):
                self.pos[k] += sp.velocity_mps[k] * dt
            else:
                err = target - self.pos[k]
                self.pos[k] += max(
                    -1.0 * dt, min(1.0 * dt, 2.0 * err * dt + sp.velocity_mps[k] * dt)
                )
        self.yaw = wrap_pi(self.yaw + max(-0.8 * dt, min(0.8 * dt, wrap_pi(sp.yaw_rad - self.yaw))))
        self.pos[2] = max(self.pos[2], self.touch_z())

    def odometry(self, t: float) -> Odometry:
        half = 0.5 * self.yaw
        return Odometry(
            t,
            self.pos.copy(),
            np.array([math.cos(half), 0, 0, math.sin(half)]),
            np.zeros(3),
            np.zeros(3),
            np.zeros(3),
        )


def cast_frame(vehicle: FakeVehicle, world: World, zones: ZoneGeometry, t: float) -> ToFFrame:
    """The ToF frame the vehicle's sensor sees now (level body, its yaw), noise-free."""
    r = rotation_z(vehicle.yaw)
    origin = vehicle.pos + r @ zones.origin_body_m
    dist = world.cast(origin, zones.point_dirs_body @ r.T)
    return ToFFrame.from_arrays(dist * 1000.0, np.full(64, 5), t)


def scripted_flight(cfg, slope_deg: float, aspect_deg: float, max_time_s: float = 150.0):
    world = World(slope_deg, aspect_deg)
    vehicle = FakeVehicle(cfg, world)
    zones = ZoneGeometry.from_config(cfg.tof)
    node = LandingNode(cfg, [Target(*CENTRE)], vehicle, servo=vehicle)
    log = {"servo_at_descent": None, "yaw_at_touchdown": None, "lowest_clearance_m": math.inf}
    k = 0
    while not node.done and k * DT < max_time_s:
        t = k * DT
        odom = vehicle.odometry(t)
        frame = cast_frame(vehicle, world, zones, t) if k % 10 == 0 else None
        out = node.step(t, odom, frame)
        phase = out.phase.value
        if phase == "descend" and log["servo_at_descent"] is None:
            log["servo_at_descent"] = vehicle.servo
        if phase == "touchdown" and log["yaw_at_touchdown"] is None:
            log["yaw_at_touchdown"] = vehicle.yaw
        vehicle.step(DT)
        if vehicle.armed and phase not in ("stream", "arm", "takeoff"):
            clear = vehicle.pos[2] - vehicle.touch_z()
            log["lowest_clearance_m"] = min(log["lowest_clearance_m"], clear)
        k += 1
    return node, vehicle, log


@pytest.fixture(scope="module")
def landed(cfg):
    return scripted_flight(cfg, 18.0, 60.0)


def test_the_node_lands_on_the_scripted_plane(landed):
    node, vehicle, _ = landed
    a = node.mission.s.attempts[0]
    assert node.done and a.outcome == "landed", (a.outcome, a.reason)
    assert not vehicle.armed and vehicle.landed
    assert np.hypot(*(vehicle.pos[:2] - CENTRE[:2])) < 0.2


def test_the_estimate_is_the_plane(landed):
    a = landed[0].mission.s.attempts[0]
    assert math.degrees(a.est_slope_rad) == pytest.approx(18.0, abs=0.3)  # noise-free frames
    assert abs(math.degrees(wrap_pi(a.est_aspect_rad - math.radians(60.0)))) < 1.0


def test_the_slope_runs_across_the_legs(cfg, landed):
    _, _, log = landed
    # body y must point downhill or uphill: yaw = aspect -+ 90 deg
    err = min(abs(wrap_pi(log["yaw_at_touchdown"] - math.radians(60.0 + s))) for s in (-90.0, 90.0))
    assert math.degrees(err) < cfg.mission.align_tolerance_deg


def test_the_servo_is_set_for_the_slope(cfg, landed):
    log = landed[2]
    geom = LinkageGeometry.from_gear(cfg.gear)
    limit = math.radians(cfg.servo.range_deg)
    # level body, slope across the legs: the contact line must tilt by +-slope
    want = [float(inverse(geom, s * math.radians(18.0), limit)) for s in (-1.0, 1.0)]
    got = log["servo_at_descent"]
    assert min(abs(got - w) for w in want) < math.radians(1.0), (got, want)


def test_the_mission_runs_at_the_configured_rate(cfg, landed):
    times = np.array(landed[1].setpoint_times)
    periods = np.diff(times)
    assert np.median(periods) == pytest.approx(1.0 / cfg.mission.rate_hz, rel=1e-6)
    assert periods.max() < 1.5 / cfg.mission.rate_hz  # never a skipped tick


def test_a_steep_plane_is_refused_without_touching_it(cfg):
    node, _, log = scripted_flight(cfg, 35.0, 200.0)
    assert log["lowest_clearance_m"] > 0.5  # never went down to the plane
    a = node.mission.s.attempts[0]
    assert a.outcome == "refused", (a.outcome, a.reason)
    assert "beyond the gear" in (a.reason or "")
    assert math.degrees(a.est_slope_rad) == pytest.approx(35.0, abs=0.5)


def test_same_inputs_same_outputs(cfg, landed):
    again = scripted_flight(cfg, 18.0, 60.0)
    assert again[1].setpoint_times == landed[1].setpoint_times
    assert again[0].mission.s.attempts == landed[0].mission.s.attempts


def test_a_clock_that_does_not_start_at_zero(cfg):
    # PX4's clock is its time since boot; the mission must still stream before offboard
    world = World(0.0, 0.0)
    vehicle = FakeVehicle(cfg, world)
    node = LandingNode(cfg, [Target(*CENTRE)], vehicle, servo=vehicle)
    t0 = 1234.5
    for k in range(10):
        node.step(t0 + k / cfg.mission.rate_hz, vehicle.odometry(t0))
    assert not vehicle.offboard  # 0.4 s of streaming is less than stream_before_offboard_s
    assert len(vehicle.setpoint_times) == 10
