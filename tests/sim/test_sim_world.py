"""The one simulated world (issue 22): its rate divider, its schedules, and one geodetic
projection for every loop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qr01.sim.rates import Every
from qr01.sim.sensors import GpsModel, geodetic_wire
from qr01.sim.sim_world import SimWorld
from qr01.world import Scenario, thesis_world


def _due_ticks(every: Every, tick_us: int, n: int, start_us: int = 0) -> list[int]:
    return [k for k in range(n) if every.due(start_us + k * tick_us)]


@settings(max_examples=200, deadline=None)
@given(
    hz=st.floats(0.5, 500.0),
    tick_us=st.integers(500, 20_000),
    start_us=st.integers(0, 10**9),
)
def test_the_long_run_rate_is_exact_and_never_bursts(hz, tick_us, start_us):
    every = Every(hz)
    period = every.period_us
    assert abs(period - 1e6 / hz) <= 0.5  # the period in whole microseconds
    n = max(2000, 5 * period // tick_us)
    ticks = _due_ticks(every, tick_us, n, start_us)
    if period <= tick_us:  # faster than the loop: once per tick, never twice
        assert len(ticks) == n
        return
    # one per period over the span, give or take the partial periods at both ends
    assert abs(len(ticks) - n * tick_us / period) <= 1
    gaps = np.diff(ticks) * tick_us  # at least a period less a tick, at most a period and one
    assert gaps.min() > period - tick_us and gaps.max() < period + tick_us


@given(hz=st.floats(0.5, 100.0), tick_us=st.integers(500, 20_000))
def test_whole_tick_periods_fall_on_the_same_ticks_every_time(hz, tick_us):
    every = Every(hz, tick_us)
    ticks = _due_ticks(every, tick_us, 5 * every.period_us // tick_us + 1)
    gaps = set(np.diff(ticks).tolist())
    assert len(gaps) == 1 and gaps.pop() * tick_us == every.period_us


def test_the_tof_of_the_config_is_every_17_control_ticks(cfg):
    """15 Hz on the 4 ms control tick: 68 ms (14.7 Hz) in every loop, the first at t = 0."""
    world = SimWorld(cfg, Scenario(planes=(), tof_noise=False))
    due = []
    for _ in range(60):
        due.append(world.poll_tof() is not None)
        world.advance((0.0,) * 4, armed=False)
    assert [k for k, d in enumerate(due) if d] == [0, 17, 34, 51]


def test_a_stall_does_not_burst():
    every = Every(100.0)
    assert every.due(0) and not every.due(5_000) and every.due(10_000)
    assert every.due(1_000_000)  # a second later: due once ...
    assert not every.due(1_004_000)  # ... and not again until a period after it


@pytest.mark.parametrize("hz", [0.0, -1.0, math.inf, math.nan])
def test_a_bad_rate_is_refused(hz):
    with pytest.raises(ValueError, match="rate"):
        Every(hz)


def test_the_judge_sees_the_world_at_its_configured_rate(cfg):
    """The physics judge samples at judge.rate_hz whatever loop advances the world."""
    world = SimWorld(cfg, thesis_world(0))
    seen: list[float] = []
    observe = world.judge.observe_sim
    world.judge.observe_sim = lambda sim, armed, truth=None: (  # type: ignore[method-assign]
        seen.append(sim.time_s),
        observe(sim, armed, truth),
    )
    while world.time_s < 1.0 - 1e-9:
        world.advance((0.0,) * 4, armed=False)
    assert len(seen) == round(1.0 * cfg.judge.rate_hz)
    assert np.allclose(np.diff(seen), 1.0 / cfg.judge.rate_hz)


@settings(max_examples=300, deadline=None)
@given(
    east=st.floats(-20_000.0, 20_000.0),
    north=st.floats(-20_000.0, 20_000.0),
    up=st.floats(-50.0, 500.0),
)
def test_sim_serve_and_the_px4_bridge_place_gps_identically(cfg, east, north, up):
    """The stand-in's GLOBAL_POSITION_INT and the bridge's HIL_GPS (a noise-free fix) give a
    world point the same latitude, longitude and altitude, to the last unit of the wire
    format (1e-7 deg, mm). Before, the stand-in had a flat-Earth projection of its own."""
    from qr01.sim.serve import Px4SimServer

    gps = GpsModel(cfg.px4, np.random.default_rng(0), enabled=False)
    fix = gps.measure([east, north, up], [0.0, 0.0, 0.0])
    wire = geodetic_wire(fix.position_enu_m, cfg.px4)  # what the bridge's HIL_GPS carries
    server = Px4SimServer.__new__(Px4SimServer)  # the projection only: no sockets
    server.cfg = cfg
    assert server._geodetic([east, north, up]) == wire
    lat, lon, alt = (c * k for c, k in zip(wire, (1e-7, 1e-7, 1e-3), strict=True))
    back = server._world_of(lat, lon, alt)
    assert np.allclose(back[:2], [east, north], atol=0.02) and abs(back[2] - up) <= 5e-4
