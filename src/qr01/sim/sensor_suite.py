"""The vehicle's IMU, magnetometer, barometer and GPS at PX4's rates: one suite for every loop.

The in-process estimator (:mod:`qr01.sim.navigation`) and the PX4 bridge
(:mod:`qr01.sim.px4_bridge`) read the same :class:`SensorSuite`, owned by the
:class:`~qr01.sim.sim_world.SimWorld`: the same models (:mod:`qr01.sim.sensors`), seeded the
same way from the scenario's seed, sampled on the same ticks (``px4.mag_hz``, ``px4.baro_hz``,
``px4.gps_hz`` at their exact long-run rates, :class:`qr01.sim.rates.Every` on the loop's
tick: 100 Hz on 4 ms ticks alternates 8 and 12 ms, as Gazebo's plugins do on its 4 ms
step). Readings are in world ENU / body FLU; the bridge alone converts to PX4's NED / FRD
and latitude / longitude, at the MAVLink edge.

A loop asks for the sensors it uses: the in-process vision modes fly on IMU and barometer
only, so they neither draw nor pay for GPS and magnetometer samples nobody reads.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.sim.rates import Every
from qr01.sim.sensors import (
    BaroModel,
    BaroSample,
    GpsFix,
    GpsModel,
    ImuModel,
    MagModel,
    TrajectoryImu,
)

__all__ = ["SENSORS", "SENSOR_SEED_TAG", "SensorSample", "SensorSuite"]

#: Every sensor the suite has; IMU and barometer are always on.
SENSORS = frozenset({"imu", "baro", "mag", "gps"})
#: The generators are spawned from [scenario seed, SENSOR_SEED_TAG]: IMU, baro, GPS, mag.
SENSOR_SEED_TAG = 15

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class SensorSample:
    """The readings of one tick, and the true state they were made from.

    Attributes
    ----------
    t_us : int
        Simulated time of the readings (us).
    accel_flu_mps2, gyro_flu_radps : tuple of 3 floats
        IMU over the tick that just ended: specific force (m/s^2) and rates (rad/s), body
        FLU, noise and bias included. At rest level the accelerometer reads (0, 0, +g).
    mag_flu_gauss : ndarray, shape (3,), or None
        A new magnetometer reading, body FLU (gauss); None when none was due.
    baro : BaroSample or None
        A new barometer reading; None when none was due.
    gps : GpsFix or None
        A new GPS fix (world ENU); None when none was due or GPS is off.
    position_m, velocity_mps : list of 3 floats
        True body origin position and velocity, world ENU (m, m/s).
    quat_wxyz : list of 4 floats
        True world-from-body attitude.
    rate_radps : list of 3 floats
        True body rates, FLU (rad/s).
    """

    t_us: int
    accel_flu_mps2: Vec3
    gyro_flu_radps: Vec3
    mag_flu_gauss: NDArray[np.float64] | None
    baro: BaroSample | None
    gps: GpsFix | None
    position_m: list[float]
    velocity_mps: list[float]
    quat_wxyz: list[float]
    rate_radps: list[float]


class SensorSuite:
    """PX4's sensors on the simulated vehicle, sampled once per loop tick.

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``px4`` (noise, rates, home, magnetic field).
    seed : int
        The scenario's seed.
    tick_s : float
        The loop's tick (s): the IMU's sample interval and the schedules' granularity.
    gravity_mps2 : float
        The world's gravity, for the barometer's altitude noise.
    sensors : collection of str
        Which of :data:`SENSORS` to run (IMU and barometer always run).

    Raises
    ------
    ValueError
        For a name not in :data:`SENSORS`.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        seed: int,
        tick_s: float,
        gravity_mps2: float,
        sensors: Collection[str] = SENSORS,
    ):
        unknown = sorted(set(sensors) - SENSORS)
        if unknown:
            raise ValueError(f"sensors must be among {sorted(SENSORS)}, got {unknown}")
        px4 = cfg.px4
        self.home_alt_m, self.tick_s = px4.home_alt_m, tick_s
        rngs = np.random.default_rng([seed, SENSOR_SEED_TAG]).spawn(4)
        on = px4.noise.enabled
        self.imu = ImuModel(px4.noise, rngs[0], on)
        self.baro = BaroModel(px4.noise, rngs[1], gravity_mps2, on)
        self.gps = GpsModel(px4, rngs[2], on) if "gps" in sensors else None
        self.mag = MagModel(px4, rngs[3], on) if "mag" in sensors else None
        self.trajectory_imu = TrajectoryImu()
        self._baro_rate = Every(px4.baro_hz)
        self._mag_rate = Every(px4.mag_hz)
        self._gps_rate = Every(px4.gps_hz)
        self._baro_us: int | None = None
        self._mag_us: int | None = None
        #: the last readings (HIL_SENSOR repeats them between updates)
        self.last_baro: BaroSample | None = None
        self.last_mag_flu_gauss: NDArray[np.float64] = np.zeros(3)

    def sample(
        self,
        t_us: int,
        state: tuple[list[float], list[float], list[float], list[float]],
        world_from_body: NDArray[np.float64],
    ) -> SensorSample:
        """The readings at ``t_us`` from the true state: call once per tick, in tick order.

        Parameters
        ----------
        t_us : int
            Simulated time (us).
        state : tuple of lists
            (position, velocity, quaternion w-x-y-z, body rates), world ENU / body FLU, as
            :meth:`qr01.sim.simulator.Simulator.state_lists` gives.
        world_from_body : ndarray, shape (3, 3)
            Rotation world ENU <- body FLU (the base's ``xmat``).
        """
        pos, vel, quat, rate = state
        accel, gyro = self.imu.measure_tuples(
            *self.trajectory_imu.sample(vel, quat, self.tick_s), self.tick_s
        )
        mag = None
        if self.mag is not None and self._mag_rate.due(t_us):
            mag = self.mag.measure(world_from_body, self._since(self._mag_us, t_us))
            self._mag_us, self.last_mag_flu_gauss = t_us, mag
        baro = None
        if self._baro_rate.due(t_us):
            baro = self.baro.measure(self.home_alt_m + pos[2], self._since(self._baro_us, t_us))
            self._baro_us, self.last_baro = t_us, baro
        fix = None
        if self.gps is not None:
            self.gps.propagate(self.tick_s)  # Gazebo's noise processes run every world step
            if self._gps_rate.due(t_us):
                fix = self.gps.measure(pos, vel)
        return SensorSample(t_us, accel, gyro, mag, baro, fix, pos, vel, quat, rate)

    def _since(self, last_us: int | None, t_us: int) -> float:
        """Seconds since a sensor's last reading (one tick for the first)."""
        return self.tick_s if last_us is None else (t_us - last_us) * 1e-6
