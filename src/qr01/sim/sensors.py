"""Sensor models of the simulated vehicle: IMU, magnetometer, barometer and GPS.

Each model follows the PX4 Gazebo Classic plugin of the same sensor
(PX4-SITL_gazebo-classic at 807b67b, 2026): the same noise and bias processes, the same
default parameters (in :class:`qr01.config.schema.Px4SensorNoise`), the same standard
atmosphere. Every model draws from its own numpy ``Generator``, so one seed gives the same
readings and switching one sensor's noise off does not change the others'.
:class:`qr01.sim.sensor_suite.SensorSuite` runs them at PX4's rates for every loop.

Frames: world ENU / body FLU, as MuJoCo and the in-process estimator use them. PX4's NED / FRD
(and GPS's latitude and longitude) exist only at the MAVLink edge, in the PX4 bridge, through
:mod:`qr01.hw.frames` and :func:`enu_to_geodetic`. The noise processes are the same three
independent axes in either frame (isotropic densities), so a reading in FLU is the Gazebo
plugin's reading with y and z negated. Units as in MAVLink's HIL_SENSOR: m/s^2, rad/s,
gauss, hPa, degC; GPS in m and m/s (ENU).

Deviations from Gazebo, on purpose (see docs/px4.md):

- the barometer's white noise is a plain N(0, sigma) draw; Gazebo runs the polar Box-Muller
  transform on *normal* instead of uniform samples, which gives a narrower, odd distribution;
- GPS altitude noise is added with a plus sign (Gazebo subtracts the vertical noise but adds
  the vertical bias).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from qr01.config.schema import Px4Config, Px4SensorNoise
from qr01.geometry import (
    GRAVITY_MPS2,
    Quat,
    quat_conj,
    quat_mul,
    quat_rotate,
    quat_to_rotvec,
)
from qr01.hw.frames import ENU_FROM_NED

# PX4's own Earth radius (lib/geo, CONSTANTS_RADIUS_OF_EARTH), so PX4's local frame projects
# back onto ours exactly. (Gazebo Classic uses 6353 km here.)
EARTH_RADIUS_M = 6371000.0
# International Standard Atmosphere, troposphere: the constants of gazebo_barometer_plugin
TEMPERATURE_MSL_K = 288.15
PRESSURE_MSL_PA = 101325.0
LAPSE_RATE_K_PER_M = 0.0065
AIR_DENSITY_MSL_KG_M3 = 1.225
ABSOLUTE_ZERO_C = -273.15


# ------------------------------------------------------------------------------ processes


class GaussMarkovBias:
    """Three independent first-order Gauss-Markov biases with an exact discretisation.

    ``b[k+1] = exp(-dt/tau) b[k] + sqrt(sigma^2 tau / 2 (1 - exp(-2 dt/tau))) n``, the
    process of gazebo_imu_plugin and gazebo_magnetometer_plugin (Maybeck 4-114).

    Parameters
    ----------
    random_walk : float
        Bias random walk sigma (unit/s/sqrt(Hz)).
    correlation_time_s : float
        tau (s).
    turn_on_sigma : float
        Standard deviation of the bias at start (unit); drawn once per :meth:`reset`.
    rng : numpy.random.Generator
    """

    def __init__(
        self,
        random_walk: float,
        correlation_time_s: float,
        turn_on_sigma: float,
        rng: np.random.Generator,
    ):
        self.random_walk, self.tau, self.turn_on_sigma = (
            random_walk,
            correlation_time_s,
            turn_on_sigma,
        )
        self.rng = rng
        self.reset()

    def reset(self) -> None:
        """Draw the turn-on bias."""
        self.value = self.turn_on_sigma * self.rng.standard_normal(3)

    def step(self, dt: float) -> NDArray[np.float64]:
        """Advance by ``dt`` (s) and return the bias, shape (3,)."""
        if self.random_walk > 0.0:
            phi = math.exp(-dt / self.tau)
            sigma = math.sqrt(
                -(self.random_walk**2) * self.tau / 2.0 * (math.exp(-2.0 * dt / self.tau) - 1.0)
            )
            self.value = phi * self.value + sigma * self.rng.standard_normal(3)
        return self.value


# ------------------------------------------------------------------------------ IMU


class TrajectoryImu:
    """The true IMU sample of a period from the simulated trajectory, as PX4 consumes one:
    delta velocity and delta angle over the period, divided by its length.

    MuJoCo's own accelerometer reads the acceleration of one physics step, which
    ``implicitfast`` does not integrate exactly while the stiff leg actuators move: up to
    2.4 m/s^2 off the velocity change while the legs swing, which an EKF integrates into a
    velocity error. The deltas integrate back to the simulated velocity exactly. The IMU sits
    at the body origin (the model's ``imu`` site).
    """

    def __init__(self) -> None:
        self._prev: tuple[Quat, tuple[float, ...]] | None = None

    def sample(
        self, vel: list[float], quat: list[float], dt: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(specific force, rates) over the period that ends now, body FLU.

        Parameters
        ----------
        vel : list of 3 floats
            Body origin velocity now, world ENU (m/s).
        quat : list of 4 floats
            World-from-body attitude now (w, x, y, z).
        dt : float
            The period (s); the first call (no previous state) reads as at rest.

        Returns
        -------
        specific_force_flu_mps2, rate_flu_radps : tuple of 3 floats
            In the attitude at the period's start; at rest level (0, 0, +g).
        """
        w, x, y, z = quat
        q1 = (float(w), float(x), float(y), float(z))
        v1 = (vel[0], vel[1], vel[2])
        q0, v0 = self._prev if self._prev is not None else (q1, v1)
        self._prev = (q1, v1)
        rx, ry, rz = quat_to_rotvec(quat_mul(quat_conj(q0), q1))
        a_world = (
            (v1[0] - v0[0]) / dt,
            (v1[1] - v0[1]) / dt,
            (v1[2] - v0[2]) / dt + GRAVITY_MPS2,
        )
        return quat_rotate(quat_conj(q0), a_world), (rx / dt, ry / dt, rz / dt)


class ImuModel:
    """Accelerometer and gyroscope: white noise of a noise density plus a Gauss-Markov bias
    with a turn-on value (gazebo_imu_plugin).

    Parameters
    ----------
    noise : Px4SensorNoise
    rng : numpy.random.Generator
    enabled : bool
        False: the truth passes through unchanged.
    """

    def __init__(self, noise: Px4SensorNoise, rng: np.random.Generator, enabled: bool = True):
        self.noise, self.rng, self.enabled = noise, rng, enabled
        self.gyro_bias = GaussMarkovBias(
            noise.gyro_random_walk_radps2_per_sqrt_hz,
            noise.gyro_bias_correlation_time_s,
            noise.gyro_turn_on_bias_sigma_radps,
            rng,
        )
        self.accel_bias = GaussMarkovBias(
            noise.accel_random_walk_mps3_per_sqrt_hz,
            noise.accel_bias_correlation_time_s,
            noise.accel_turn_on_bias_sigma_mps2,
            rng,
        )

    def measure(
        self, specific_force_flu_mps2: ArrayLike, rate_flu_radps: ArrayLike, dt: float
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Noisy (accelerometer, gyroscope) from the truth, body FLU.

        Parameters
        ----------
        specific_force_flu_mps2 : array_like, shape (3,)
            True specific force (acceleration minus gravity), body FLU (m/s^2); at rest on
            level ground (0, 0, +g).
        rate_flu_radps : array_like, shape (3,)
            True body rates, FLU (rad/s).
        dt : float
            Sample interval (s); the white noise per sample is density / sqrt(dt).

        Returns
        -------
        accel : ndarray, shape (3,)
            m/s^2, body FLU.
        gyro : ndarray, shape (3,)
            rad/s, body FLU.
        """
        f = np.asarray(specific_force_flu_mps2, dtype=float).tolist()
        w = np.asarray(rate_flu_radps, dtype=float).tolist()
        acc, gyr = self.measure_tuples((f[0], f[1], f[2]), (w[0], w[1], w[2]), dt)
        return np.array(acc), np.array(gyr)

    def measure_tuples(
        self,
        specific_force_flu_mps2: tuple[float, float, float],
        rate_flu_radps: tuple[float, float, float],
        dt: float,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """:meth:`measure` on float tuples (the per-tick path): the same draws in the same
        order, the same sums."""
        if not self.enabled:
            return specific_force_flu_mps2, rate_flu_radps
        n = self.noise
        gx, gy, gz = rate_flu_radps
        bx, by, bz = self.gyro_bias.step(dt).tolist()
        k = n.gyro_noise_density_radps_per_sqrt_hz / math.sqrt(dt)
        nx, ny, nz = self.rng.standard_normal(3).tolist()
        gyr = ((gx + bx) + k * nx, (gy + by) + k * ny, (gz + bz) + k * nz)
        ax, ay, az = specific_force_flu_mps2
        bx, by, bz = self.accel_bias.step(dt).tolist()
        k = n.accel_noise_density_mps2_per_sqrt_hz / math.sqrt(dt)
        nx, ny, nz = self.rng.standard_normal(3).tolist()
        acc = ((ax + bx) + k * nx, (ay + by) + k * ny, (az + bz) + k * nz)
        return acc, gyr


# ------------------------------------------------------------------------------ magnetometer


def field_ned_gauss(declination_deg: float, inclination_deg: float, strength_gauss: float):
    """Earth's magnetic field from declination, inclination and total intensity, world NED.

    As gazebo_magnetometer_plugin computes it from the WMM tables: H = F cos I,
    (N, E, D) = (H cos D, H sin D, F sin I).

    Returns
    -------
    ndarray, shape (3,)
        Gauss, world NED.
    """
    d, i = math.radians(declination_deg), math.radians(inclination_deg)
    h = strength_gauss * math.cos(i)
    return np.array([h * math.cos(d), h * math.sin(d), strength_gauss * math.sin(i)])


class MagModel:
    """Three-axis magnetometer: the home's field rotated into the body, white noise and a
    Gauss-Markov bias (gazebo_magnetometer_plugin; no turn-on bias there).

    Parameters
    ----------
    px4 : Px4Config
        Field (declination, inclination, strength) and noise.
    rng : numpy.random.Generator
    enabled : bool
        False: no noise.
    """

    def __init__(self, px4: Px4Config, rng: np.random.Generator, enabled: bool = True):
        self.noise, self.rng, self.enabled = px4.noise, rng, enabled
        self.field_ned = field_ned_gauss(
            px4.mag_declination_deg, px4.mag_inclination_deg, px4.mag_strength_gauss
        )
        self.field_enu = ENU_FROM_NED @ self.field_ned
        n = px4.noise
        self.bias = GaussMarkovBias(
            n.mag_random_walk_gauss_sqrt_hz, n.mag_bias_correlation_time_s, 0.0, rng
        )

    def truth(self, world_from_body_enu_flu: ArrayLike) -> NDArray[np.float64]:
        """The field in body FLU (gauss) for an attitude.

        Parameters
        ----------
        world_from_body_enu_flu : array_like, shape (3, 3)
            Rotation world ENU <- body FLU (MuJoCo's ``xmat`` of the body).
        """
        r = np.asarray(world_from_body_enu_flu, dtype=float).reshape(3, 3)
        return r.T @ self.field_enu

    def measure(self, world_from_body_enu_flu: ArrayLike, dt: float) -> NDArray[np.float64]:
        """Noisy field in body FLU (gauss), ``dt`` (s) since the last sample."""
        m = self.truth(world_from_body_enu_flu)
        if not self.enabled:
            return m
        sigma = self.noise.mag_noise_density_gauss_per_sqrt_hz / math.sqrt(dt)
        return m + self.bias.step(dt) + sigma * self.rng.standard_normal(3)


# ------------------------------------------------------------------------------ barometer


@dataclass(frozen=True)
class BaroSample:
    """What HIL_SENSOR carries for the barometer.

    Attributes
    ----------
    abs_pressure_hpa : float
    pressure_alt_m : float
        Altitude AMSL the pressure stands for, noise and drift included (m).
    temperature_c : float
    """

    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float


def isa_pressure_pa(alt_amsl_m: float) -> float:
    """Standard-atmosphere pressure (Pa) at an altitude AMSL (m), as gazebo_barometer_plugin."""
    t = TEMPERATURE_MSL_K - LAPSE_RATE_K_PER_M * alt_amsl_m
    return PRESSURE_MSL_PA / (TEMPERATURE_MSL_K / t) ** 5.256


class BaroModel:
    """Barometer: ISA pressure and temperature, white noise and a linear drift
    (gazebo_barometer_plugin).

    Parameters
    ----------
    noise : Px4SensorNoise
    rng : numpy.random.Generator
    gravity_mps2 : float
        For the pressure altitude's noise term (the plugin uses the world's gravity).
    enabled : bool
    """

    def __init__(
        self,
        noise: Px4SensorNoise,
        rng: np.random.Generator,
        gravity_mps2: float,
        enabled: bool = True,
    ):
        self.noise, self.rng, self.g, self.enabled = noise, rng, gravity_mps2, enabled
        self.drift_pa = 0.0

    def measure(self, alt_amsl_m: float, dt: float) -> BaroSample:
        """A reading at an altitude AMSL (m), ``dt`` (s) since the last one."""
        temperature_k = TEMPERATURE_MSL_K - LAPSE_RATE_K_PER_M * alt_amsl_m
        pressure = isa_pressure_pa(alt_amsl_m)
        err = 0.0
        if self.enabled:
            self.drift_pa += self.noise.baro_drift_pa_per_s * dt
            err = self.noise.baro_noise_pa * float(self.rng.standard_normal()) + self.drift_pa
        density = AIR_DENSITY_MSL_KG_M3 / (TEMPERATURE_MSL_K / temperature_k) ** 4.256
        return BaroSample(
            abs_pressure_hpa=(pressure + err) * 0.01,
            pressure_alt_m=alt_amsl_m - err / (self.g * density),
            temperature_c=temperature_k + ABSOLUTE_ZERO_C,
        )


# ------------------------------------------------------------------------------ GPS


def enu_to_geodetic(
    enu_m: ArrayLike, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """Local ENU offset -> latitude, longitude (deg), altitude AMSL (m).

    PX4's azimuthal equidistant projection (``MapProjection::reproject`` in lib/geo, the
    inverse of what PX4 uses to build its local frame), so that a point's NED position in
    PX4 equals ours.
    """
    east, north, up = (float(c) for c in np.asarray(enu_m, dtype=float))
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    x, y = north / EARTH_RADIUS_M, east / EARTH_RADIUS_M
    c = math.hypot(x, y)
    if c == 0.0:
        return lat0_deg, lon0_deg, alt0_m + up
    sin_c, cos_c = math.sin(c), math.cos(c)
    lat = math.asin(cos_c * math.sin(lat0) + x * sin_c * math.cos(lat0) / c)
    lon = lon0 + math.atan2(y * sin_c, c * math.cos(lat0) * cos_c - x * math.sin(lat0) * sin_c)
    return math.degrees(lat), math.degrees(lon), alt0_m + up


def geodetic_to_enu(
    lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> NDArray[np.float64]:
    """Latitude, longitude (deg), altitude AMSL (m) -> local ENU offset (m), shape (3,).

    PX4's azimuthal equidistant projection (``MapProjection::project`` in lib/geo), the
    inverse of :func:`enu_to_geodetic`: it places PX4's local origin (``ref_lat``,
    ``ref_lon``, ``ref_alt`` of vehicle_local_position) in the simulator's world.
    """
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    cos_dlon = math.cos(lon - lon0)
    arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_dlon
    c = math.acos(min(1.0, max(-1.0, arg)))
    k = 1.0 if abs(c) < 1e-12 else c / math.sin(c)
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_dlon)
    east = k * math.cos(lat) * math.sin(lon - lon0)
    return np.array([east * EARTH_RADIUS_M, north * EARTH_RADIUS_M, alt_m - alt0_m])


def geodetic_wire(enu_m: ArrayLike, px4: Px4Config) -> tuple[int, int, int]:
    """MAVLink's integers for a world ENU point (m): latitude and longitude (1e-7 deg),
    altitude AMSL (mm), with world (0, 0, 0) at the config's home (``px4.home_*``), through
    PX4's own projection (:func:`enu_to_geodetic`). The one placement of HIL_GPS (the PX4
    bridge) and GLOBAL_POSITION_INT (``sim serve``)."""
    lat, lon, alt = enu_to_geodetic(enu_m, px4.home_lat_deg, px4.home_lon_deg, px4.home_alt_m)
    return round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0)


@dataclass(frozen=True)
class GpsFix:
    """One GPS fix in the world's frame; the PX4 bridge projects it onto latitude and
    longitude (:func:`enu_to_geodetic`) and NED for HIL_GPS.

    Attributes
    ----------
    position_enu_m : ndarray, shape (3,)
        Antenna position with the receiver's noise and bias, world ENU (m).
    velocity_enu_mps : ndarray, shape (3,)
        Velocity with noise, world ENU (m/s).
    """

    position_enu_m: NDArray[np.float64]
    velocity_enu_mps: NDArray[np.float64]

    @property
    def ground_speed_mps(self) -> float:
        """Horizontal speed (m/s)."""
        return math.hypot(float(self.velocity_enu_mps[0]), float(self.velocity_enu_mps[1]))

    @property
    def course_deg(self) -> float:
        """Course over ground from north clockwise, [0, 360) deg."""
        east, north = float(self.velocity_enu_mps[0]), float(self.velocity_enu_mps[1])
        return math.degrees(math.atan2(east, north)) % 360.0


class GpsModel:
    """GPS receiver at the vehicle's origin: white noise and a decaying random-walk bias,
    both updated on every sensor tick as gazebo_gps_plugin does on every world update.

    Gazebo's law, per tick of ``dt``: white noise ``density sqrt(dt) n``; random walk
    ``w = rw sqrt(dt) n``; bias ``b += w dt - b / N`` with N = ``gps_correlation_steps``.
    The decay is per tick, not per second, so the bias' statistics depend on the tick rate:
    run it at the HIL_SENSOR rate (250 Hz, Gazebo's 4 ms world step) to get Gazebo's numbers.

    Parameters
    ----------
    px4 : Px4Config
        Home position and noise.
    rng : numpy.random.Generator
    enabled : bool
    """

    def __init__(self, px4: Px4Config, rng: np.random.Generator, enabled: bool = True):
        self.px4, self.noise, self.rng, self.enabled = px4, px4.noise, rng, enabled
        self.bias_enu = np.zeros(3)
        self._pos_noise = np.zeros(3)
        self._vel_noise = np.zeros(3)

    def propagate(self, dt: float) -> None:
        """One tick of the noise processes (call at the sensor rate)."""
        if not self.enabled:
            return
        n, s = self.noise, math.sqrt(dt)
        xy, z = n.gps_xy_noise_density_m_per_sqrt_hz, n.gps_z_noise_density_m_per_sqrt_hz
        vxy, vz = n.gps_vxy_noise_density_mps_per_sqrt_hz, n.gps_vz_noise_density_mps_per_sqrt_hz
        rxy, rz = n.gps_xy_random_walk_mps_per_sqrt_hz, n.gps_z_random_walk_mps_per_sqrt_hz
        draw = self.rng.standard_normal(9)
        self._pos_noise = np.array([xy, xy, z]) * s * draw[0:3]
        self._vel_noise = np.array([vxy, vxy, vz]) * s * draw[3:6]
        walk = np.array([rxy, rxy, rz]) * s * draw[6:9]
        self.bias_enu = self.bias_enu + walk * dt - self.bias_enu / n.gps_correlation_steps

    def measure(self, position_enu_m: ArrayLike, velocity_enu_mps: ArrayLike) -> GpsFix:
        """A fix for the true antenna position and velocity, world ENU (m, m/s)."""
        pos = np.asarray(position_enu_m, dtype=float) + self._pos_noise + self.bias_enu
        vel = np.asarray(velocity_enu_mps, dtype=float) + self._vel_noise
        return GpsFix(pos, vel)
