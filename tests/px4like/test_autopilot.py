"""PX4-like semantics of the simulated autopilot: offboard stream rule, loss failsafe,
arming/disarming rules, land detector."""

from __future__ import annotations

import numpy as np
import pytest

from qr01.config import override
from qr01.control.mission import touchdown_descent_mps
from qr01.ports import PositionSetpoint
from qr01.px4like.autopilot import LAND_DETECT_DESCENT_FACTOR, Autopilot, Mode
from qr01.sim.model import hover_thrust_n
from qr01.sim.simulator import Simulator, airframe_of
from qr01.world import Scenario


def _fly(cfg, seconds, ap, sim, setpoint=None, stream_until=None):
    dt = 1.0 / cfg.autopilot.control_hz
    for _ in range(round(seconds / dt)):
        t = sim.time_s
        if setpoint is not None and (stream_until is None or t < stream_until):
            ap.send_setpoint(setpoint, t)
        p, v, q, w = sim.state_lists()
        sim.set_rotor_thrusts(ap.update(t, p, v, q, w))
        sim.step(round(dt / sim.timestep_s))


def _setup(cfg):
    sim = Simulator(cfg, Scenario(planes=()), "kinematic")
    return sim, Autopilot(cfg, airframe_of(sim))


def test_offboard_needs_a_stream(cfg):
    _, ap = _setup(cfg)
    assert not ap.set_offboard(0.0)
    assert ap.events.rejected[-1].startswith("offboard")
    ap.send_setpoint(PositionSetpoint(np.zeros(3)), 0.0)
    assert ap.set_offboard(0.2)
    assert not ap.set_offboard(5.0) or ap.mode == Mode.OFFBOARD


def test_offboard_loss_falls_back_to_hold(cfg):
    cfg = override(cfg, autopilot={"offboard_loss_action": "hold"})
    sim, ap = _setup(cfg)
    _fly(cfg, 1.2, ap, sim)  # land detector settles on the floor
    sp = PositionSetpoint(np.array([0.0, 0.0, 1.5]))
    ap.send_setpoint(sp, sim.time_s)
    assert ap.set_offboard(sim.time_s) and ap.arm()
    _fly(cfg, 4.0, ap, sim, sp)
    assert ap.mode == Mode.OFFBOARD
    stop = sim.time_s
    _fly(cfg, 0.9, ap, sim)
    assert ap.mode == Mode.OFFBOARD  # still within COM_OF_LOSS_T = 1 s
    _fly(cfg, 0.3, ap, sim)
    assert ap.mode == Mode.HOLD and ap.events.offboard_losses == 1
    z_loss = sim.odometry().position_m[2]
    _fly(cfg, 3.0, ap, sim)
    assert abs(sim.odometry().position_m[2] - z_loss) < 0.1  # holds where it was
    assert sim.time_s - stop > 1.0 and ap.armed


def test_no_disarm_in_the_air_and_land_mode_disarms(cfg):
    sim, ap = _setup(cfg)
    _fly(cfg, 1.2, ap, sim)
    sp = PositionSetpoint(np.array([0.0, 0.0, 1.0]))
    ap.send_setpoint(sp, sim.time_s)
    ap.set_offboard(sim.time_s)
    ap.arm()
    _fly(cfg, 3.0, ap, sim, sp)
    assert not ap.landed and not ap.disarm() and ap.armed
    ap.land()
    _fly(cfg, 6.0, ap, sim)
    assert ap.landed and not ap.armed
    assert sim.odometry().position_m[2] < sim.rest_height_m() + 0.01


def test_disarmed_it_says_landed_whatever_the_vehicle_does_as_px4(cfg):
    """PX4's MulticopterLandDetector: ground contact, maybe landed and landed are all
    ``!_armed || ...``. The stand-in's detector kept judging motion while disarmed, so a
    vehicle rocking on its pads after the disarm read "not landed" to qr01 fly, whose verdict
    then failed a good landing ("land detector: not landed in 9 of 52 samples", the e2e test
    under load)."""
    _, ap = _setup(cfg)
    assert not ap.armed and ap.landed
    rocking = (0.3, -0.2, 0.4)  # m/s and rad/s, well above LNDMC_*_VEL_MAX and LNDMC_ROT_MAX
    for k in range(50):
        ap.update(0.004 * k, [0.0, 0.0, 0.1], rocking, [1.0, 0.0, 0.0, 0.0], rocking)
        assert ap.landed, k


def test_land_detector_on_ground_contact(cfg):
    """Descending into the floor: ground contact ramps the thrust down, then 'landed'."""
    sim, ap = _setup(cfg)
    sim.reset(position_m=(0.0, 0.0, 0.5), thrust_n=hover_thrust_n(sim.model))
    vz = -touchdown_descent_mps(cfg)
    sp = PositionSetpoint(np.array([0.0, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, vz]))
    ap.landed = True
    ap.arm()
    ap.send_setpoint(sp, 0.0)
    ap.set_offboard(0.0)
    _fly(cfg, 6.0, ap, sim, sp)
    assert ap.landed
    assert sum(sim.rotor_thrusts_n) < 0.3 * hover_thrust_n(sim.model) * 4
    assert ap.disarm()


def test_offboard_loss_returns_home_and_lands_by_default(cfg):
    # PX4 without RC: COM_OBL_RC_ACT falls through to NAV_RCL_ACT = Return
    assert cfg.autopilot.offboard_loss_action == "return"
    sim, ap = _setup(cfg)
    _fly(cfg, 1.2, ap, sim)
    home = sim.odometry().position_m.copy()
    sp = PositionSetpoint(np.array([2.0, 1.0, 1.5]))
    ap.send_setpoint(sp, sim.time_s)
    assert ap.set_offboard(sim.time_s) and ap.arm()
    _fly(cfg, 6.0, ap, sim, sp)
    _fly(cfg, 1.3, ap, sim)  # the stream stopped: COM_OF_LOSS_T
    assert ap.mode == Mode.RETURN
    top = 0.0
    for _ in range(30):
        _fly(cfg, 1.0, ap, sim)
        top = max(top, sim.odometry().position_m[2])
        if not ap.armed:
            break
    assert top > home[2] + cfg.autopilot.return_altitude_m - 0.4  # climbed before returning
    assert not ap.armed and ap.landed  # landed and disarmed itself
    assert np.hypot(*(sim.odometry().position_m[:2] - home[:2])) < 0.6


def _hover_at_0_6_m(cfg):
    """Armed in offboard, hovering 0.6 m above the floor: (sim, autopilot)."""
    sim, ap = _setup(cfg)
    _fly(cfg, 1.2, ap, sim)
    sp = PositionSetpoint(np.array([0.0, 0.0, 0.6]))
    ap.send_setpoint(sp, sim.time_s)
    assert ap.set_offboard(sim.time_s) and ap.arm()
    _fly(cfg, 4.0, ap, sim, sp)
    return sim, ap


def _touchdown(cfg, descent_mps, seconds=8.0):
    """Descend onto the floor at a commanded speed and keep commanding it; landed?"""
    sim, ap = _hover_at_0_6_m(cfg)
    down = PositionSetpoint(np.array([0.0, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, -descent_mps]))
    _fly(cfg, seconds, ap, sim, down)
    return ap.landed, ap.disarm()


def test_the_land_detector_needs_a_commanded_descent_as_px4s(cfg):
    """PX4's MulticopterLandDetector counts ground contact only while the commanded descent
    is at least 1.1 x LNDMC_Z_VEL_MAX: the thesis's slow 0.15 m/s touchdown is never landed
    (with real PX4 SITL: "Disarming denied: not landed"), the mission's touchdown speed is."""
    least = LAND_DETECT_DESCENT_FACTOR * cfg.autopilot.land_z_vel_max_mps
    assert cfg.mission.descent_slow_mps < least < touchdown_descent_mps(cfg)
    assert _touchdown(cfg, cfg.mission.descent_slow_mps) == (False, False)
    assert _touchdown(cfg, touchdown_descent_mps(cfg)) == (True, True)


def _land_and_watch(cfg, seconds=8.0):
    """Take off to 0.6 m, descend at the mission's touchdown speed onto the floor; the times
    at which 'landed' came and the autopilot disarmed itself (None: it did not)."""
    sim, ap = _hover_at_0_6_m(cfg)
    assert not ap.landed
    down = PositionSetpoint(np.array([0.0, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, -0.5]))
    landed_at = disarmed_at = None
    for _ in range(round(seconds * cfg.autopilot.control_hz)):
        _fly(cfg, 1.0 / cfg.autopilot.control_hz, ap, sim, down)
        if ap.landed and landed_at is None:
            landed_at = sim.time_s
        if not ap.armed and disarmed_at is None:
            disarmed_at = sim.time_s
    return ap, landed_at, disarmed_at


def test_it_disarms_itself_com_disarm_land_after_landing_as_px4(cfg):
    """PX4's commander disarms once "landed" held COM_DISARM_LAND (2 s by default) after a
    take-off since arming (handleAutoDisarm): real PX4 did so in every campaign trial, and
    the in-process autopilot, without it, held the mission's whole 5 s touchdown."""
    ap, landed_at, disarmed_at = _land_and_watch(cfg)
    assert landed_at is not None and disarmed_at is not None
    tick = 1.0 / cfg.autopilot.control_hz
    assert disarmed_at - landed_at == pytest.approx(cfg.autopilot.disarm_land_s, abs=2 * tick)
    assert ap.events.disarmed_by_landing == 1 and ap.landed


def test_no_auto_disarm_when_switched_off_or_before_a_take_off(cfg):
    off = override(cfg, autopilot={"disarm_land_s": 0.0})
    ap, landed_at, disarmed_at = _land_and_watch(off)
    assert landed_at is not None and disarmed_at is None and ap.armed
    # armed on the ground and never airborne: COM_DISARM_LAND does not apply
    sim, ap = _setup(cfg)
    _fly(cfg, 1.2, ap, sim)
    assert ap.arm()
    _fly(cfg, 3.0 * cfg.autopilot.disarm_land_s, ap, sim)
    assert ap.armed and ap.landed and ap.events.disarmed_by_landing == 0


def _tilt_after_contact_with_a_drifting_setpoint(cfg, offset_m=1.0, seconds=2.0):
    """Descend onto the floor; once in ground contact, move the horizontal set-point
    ``offset_m`` away, as an estimate dead-reckoning over a plain plane makes it seem; the
    largest tilt (deg) in the next ``seconds``."""
    sim, ap = _hover_at_0_6_m(cfg)
    vz = -touchdown_descent_mps(cfg)
    down = PositionSetpoint(np.array([0.0, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, vz]))
    dt = 1.0 / cfg.autopilot.control_hz
    for _ in range(round(6.0 / dt)):
        _fly(cfg, dt, ap, sim, down)
        if ap._contact_s > 0.5:  # the contact timer: what the test waits for
            break
    else:
        raise AssertionError("no ground contact")
    away = PositionSetpoint(np.array([offset_m, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, vz]))
    tilt = 0.0
    for _ in range(round(seconds / dt)):
        _fly(cfg, dt, ap, sim, away)
        tilt = max(tilt, sim.tilt_deg())
    return tilt


def test_in_ground_contact_a_drifting_setpoint_does_not_tilt_the_vehicle(cfg, monkeypatch):
    """PX4's position controller makes no correction once its land detector has ground
    contact; a cascade that kept correcting tipped the vehicle on its pads (in process,
    vision-model trials 0:40 and 0:41 aborted with 20 deg of tilt, real PX4 landed them)."""
    level = _tilt_after_contact_with_a_drifting_setpoint(cfg)
    assert level < 2.0
    from qr01.px4like.flight import FlightController

    monkeypatch.setattr(FlightController, "hold_level", lambda self: None)
    assert _tilt_after_contact_with_a_drifting_setpoint(cfg) > 2.0 + level  # the defect
