"""One simulated world under every simulation loop: MuJoCo, the sensors at PX4's rates, the
ToF's schedule, the physics judge at its configured rate, stepped by one method.

``qr01 simulate`` (:mod:`qr01.sim.run`), ``qr01 sim serve`` (:mod:`qr01.sim.serve`), the PX4
bridge (:mod:`qr01.sim.px4_bridge`) and ``qr01 stand`` (:mod:`qr01.sim.stand`) are adapters
around a :class:`SimWorld`: each decides where the rotor thrusts come from (the in-process
autopilot, the stand-in's autopilot, real PX4, nothing) and where the sensors go, and none
steps MuJoCo, schedules the ToF or judges a landing itself (``tests/arch/test_layering.py``).
So a landing is judged at the same rate, and a ToF frame is cast on the same ticks, whichever
loop flies it. As dm_control's ``Environment`` owns the one loop over ``Physics``.

One tick of a loop::

    frame = world.poll_tof()          # the ToF frame due at this tick, or None
    reading = world.sense()           # IMU, and the baro, mag, GPS readings due (if sensed)
    ...                                # the adapter: sensors out, thrusts in
    world.advance(thrust_n, armed)     # judge (if due) at the tick's state, then physics

Frames: world ENU, body FLU, as :class:`~qr01.sim.simulator.Simulator`.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence

import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.ports import Odometry, RunObserver, ToFFrame
from qr01.sim.judge import PhysicsJudge
from qr01.sim.model import FloorTexture, GearMode
from qr01.sim.rates import Every, sim_time_us
from qr01.sim.sensor_suite import SensorSample, SensorSuite
from qr01.sim.simulator import Simulator
from qr01.world import Scenario

__all__ = ["SimObserver", "SimWorld", "notify_simulator"]


class SimObserver(RunObserver):
    """A run observer that also sees the simulator: the video, the live viewer and the load
    probe render or read MuJoCo itself. ``on_simulator(sim)`` comes once, before
    ``on_start``, from the loops that have one; the port (:class:`qr01.ports.RunInfo`)
    carries no simulator, so the same observer list serves a real flight. Read only: an
    observer must not change the run."""

    hooks = (*RunObserver.hooks, "on_simulator")

    def on_simulator(self, sim: Simulator) -> None:
        """The run's simulator (MuJoCo model and data, the ToF's zones), before the start."""


def notify_simulator(observers: Sequence[RunObserver], sim: Simulator) -> None:
    """Hand ``sim`` to every :class:`SimObserver` among ``observers``."""
    for ob in observers:
        if isinstance(ob, SimObserver):
            ob.on_simulator(sim)


class SimWorld:
    """The vehicle in a scenario's world, stepped a tick at a time.

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``sim`` (timestep, gear), ``tof.rate_hz``, ``judge.rate_hz`` and, for the
        default tick, ``autopilot.control_hz``.
    scenario : Scenario
    gear : {"linkage", "kinematic"}, optional
        Gear fidelity (default ``cfg.sim.gear``).
    tick_hz : float, optional
        The loop's tick rate (Hz), rounded to a whole number of physics steps (at least one):
        the autopilot's control rate by default, PX4's sensor rate for the bridge, the
        physics rate for ``stand``.
    floor_texture : FloorTexture, optional
        An image on the floor (the tag map of ``--localization vision-render``).
    sensors : collection of str, optional
        The PX4 sensors the loop reads through :meth:`sense` (names of
        :data:`qr01.sim.sensor_suite.SENSORS`); none by default (truth, ``sim serve``).

    Attributes
    ----------
    sim : Simulator
        MuJoCo and the vehicle's named accessors; adapters read it, only :meth:`advance`
        steps it.
    judge : PhysicsJudge
        Fed MuJoCo's contacts at ``judge.rate_hz``.
    tick_steps : int
        Physics steps per tick.
    sensors : SensorSuite or None
        The sensor models, when any were asked for.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        scenario: Scenario,
        gear: GearMode | None = None,
        *,
        tick_hz: float | None = None,
        floor_texture: FloorTexture | None = None,
        sensors: Collection[str] = (),
    ):
        self.cfg, self.scenario = cfg, scenario
        self.sim = Simulator(cfg, scenario, gear, floor_texture)
        hz = cfg.autopilot.control_hz if tick_hz is None else tick_hz
        self.tick_steps = max(1, round(1.0 / hz / self.sim.timestep_s))
        self.judge = PhysicsJudge(cfg, scenario)
        tick_us = sim_time_us(self.tick_s)
        self._tof_rate = Every(cfg.tof.rate_hz, tick_us)
        self._judge_rate = Every(cfg.judge.rate_hz)
        self.sensors = (
            SensorSuite(cfg, scenario.seed, self.tick_s, self.gravity_mps2, sensors)
            if sensors
            else None
        )
        self._base = self.sim.data.body("base")
        self.ticks = 0

    @property
    def tick_s(self) -> float:
        """Simulated time per tick (s)."""
        return self.tick_steps * self.sim.timestep_s

    @property
    def gravity_mps2(self) -> float:
        """Magnitude of the model's gravity (m/s^2)."""
        return float(np.linalg.norm(self.sim.model.opt.gravity))

    @property
    def time_s(self) -> float:
        """Simulated time (s)."""
        return self.sim.time_s

    @property
    def time_us(self) -> int:
        """Simulated time in integer microseconds (the schedules' clock)."""
        return sim_time_us(self.sim.time_s)

    def poll_tof(self) -> ToFFrame | None:
        """The ToF frame of this tick when one is due (at ``tof.rate_hz``, rounded to whole
        ticks, the first at the first tick), else None. Ask once per tick, before
        :meth:`advance`."""
        if not self._tof_rate.due(self.time_us):
            return None
        return self.sim.read_tof()

    def sense(self) -> SensorSample:
        """The sensors' readings at this tick's state: ask once per tick, before
        :meth:`advance`.

        Raises
        ------
        RuntimeError
            For a world made without sensors.
        """
        if self.sensors is None:
            raise RuntimeError("this SimWorld was made without sensors (SimWorld(sensors=...))")
        state = self.sim.state_lists()
        return self.sensors.sample(self.time_us, state, self._base.xmat.reshape(3, 3))

    def advance(
        self,
        thrust_n: Sequence[float] | NDArray[np.float64],
        armed: bool,
        truth: Odometry | None = None,
    ) -> None:
        """End the tick: judge the state the tick started from (when due), hold the rotor
        thrusts for ``tick_steps`` physics steps.

        Parameters
        ----------
        thrust_n : sequence of 4 floats or ndarray, shape (4,)
            Rotor thrusts (N), PX4 motor order; clipped to [0, max].
        armed : bool
            The autopilot's armed state now (the judge counts a landing once disarmed).
        truth : Odometry, optional
            The simulator's odometry at this instant, if the caller has it already.
        """
        if self._judge_rate.due(self.time_us):
            self.judge.observe_sim(self.sim, armed, truth)
        self.sim.set_rotor_thrusts(thrust_n)
        self.sim.step(self.tick_steps)
        self.ticks += 1

    def instability(self) -> str | None:
        """What MuJoCo found unstable so far, or None (:meth:`Simulator.instability`)."""
        return self.sim.instability()
