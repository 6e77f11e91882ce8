"""PX4-like semantics of the simulated autopilot: offboard stream rule, loss failsafe,
arming/disarming rules, land detector."""

from __future__ import annotations

import numpy as np

from qr01.control.autopilot import Autopilot, Mode
from qr01.ports import PositionSetpoint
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


def test_land_detector_on_ground_contact(cfg):
    """Descending into the floor: ground contact ramps the thrust down, then 'landed'."""
    sim, ap = _setup(cfg)
    sim.reset(position_m=(0.0, 0.0, 0.5), thrust_n=hover_thrust_n(sim.model))
    sp = PositionSetpoint(np.array([0.0, 0.0, np.nan]), 0.0, np.array([0.0, 0.0, -0.2]))
    ap.landed = True
    ap.arm()
    ap.send_setpoint(sp, 0.0)
    ap.set_offboard(0.0)
    _fly(cfg, 6.0, ap, sim, sp)
    assert ap.landed
    assert sum(sim.rotor_thrusts_n) < 0.3 * hover_thrust_n(sim.model) * 4
    assert ap.disarm()
