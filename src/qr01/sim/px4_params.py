"""PX4 parameters that ``qr01 sim serve`` serves: PX4's names, types and units, each mapped onto
the config field the simulated autopilot really uses.

One table, :data:`PARAMS`, next to the field names of :class:`~qr01.config.schema.FlightConfig`,
:class:`~qr01.config.schema.AutopilotConfig` and :class:`~qr01.config.schema.ServeConfig`. A
PARAM_SET goes through the config's own validation, so a value the config refuses is refused
here (the parameter keeps its value, as PX4 answers with the value it holds).

Not served: PX4's rate-loop gains (MC_ROLLRATE_P, ...) act on a normalised torque whose scale
PX4's airframe sets; QR01's rate loop is written in angular acceleration, so a PX4 value would
mean something else here (config ``flight.rate_*``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import ValidationError

from qr01.config import VehicleConfig

ParamType = Literal["REAL32", "INT32"]

#: COM_OBL_RC_ACT values (PX4: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold,
#: 6 Terminate, 7 Disarm); the stand-in flies the three an offboard companion needs.
OBL_ACTIONS = {3: "return", 4: "land", 5: "hold"}


@dataclass(frozen=True)
class Px4Param:
    """One PX4 parameter and the config field behind it.

    Attributes
    ----------
    name : str
        PX4's name (at most 16 characters).
    type : {"REAL32", "INT32"}
        MAV_PARAM_TYPE as PX4 declares it.
    unit : str
        PX4's unit.
    section, field : str
        ``VehicleConfig.<section>.<field>``.
    index : int or None
        Component of a vector field (e.g. MC_PITCH_P is ``flight.att_p_per_s[1]``).
    read_only : bool
        Served, but a PARAM_SET is answered with the value held.
    """

    name: str
    type: ParamType
    unit: str
    section: str
    field: str
    index: int | None = None
    read_only: bool = False


PARAMS: tuple[Px4Param, ...] = (
    # position and velocity loops (mc_pos_control)
    Px4Param("MPC_XY_P", "REAL32", "1/s", "flight", "pos_xy_p_per_s"),
    Px4Param("MPC_Z_P", "REAL32", "1/s", "flight", "pos_z_p_per_s"),
    Px4Param("MPC_XY_VEL_P_ACC", "REAL32", "1/s", "flight", "vel_xy_p_per_s"),
    Px4Param("MPC_XY_VEL_I_ACC", "REAL32", "1/s^2", "flight", "vel_xy_i_per_s2"),
    Px4Param("MPC_XY_VEL_D_ACC", "REAL32", "-", "flight", "vel_xy_d"),
    Px4Param("MPC_Z_VEL_P_ACC", "REAL32", "1/s", "flight", "vel_z_p_per_s"),
    Px4Param("MPC_Z_VEL_I_ACC", "REAL32", "1/s^2", "flight", "vel_z_i_per_s2"),
    Px4Param("MPC_Z_VEL_D_ACC", "REAL32", "-", "flight", "vel_z_d"),
    Px4Param("MPC_XY_VEL_MAX", "REAL32", "m/s", "flight", "vel_xy_max_mps"),
    Px4Param("MPC_Z_VEL_MAX_UP", "REAL32", "m/s", "flight", "vel_up_max_mps"),
    Px4Param("MPC_Z_VEL_MAX_DN", "REAL32", "m/s", "flight", "vel_down_max_mps"),
    Px4Param("MPC_TILTMAX_AIR", "REAL32", "deg", "flight", "tilt_max_deg"),
    Px4Param("MPC_THR_MIN", "REAL32", "norm", "flight", "thrust_min_frac"),
    Px4Param("MPC_THR_MAX", "REAL32", "norm", "flight", "thrust_max_frac"),
    Px4Param("MPC_YAWRAUTO_MAX", "REAL32", "deg/s", "flight", "yaw_rate_auto_max_dps"),
    # attitude loop (mc_att_control)
    Px4Param("MC_ROLL_P", "REAL32", "1/s", "flight", "att_p_per_s", 0),
    Px4Param("MC_PITCH_P", "REAL32", "1/s", "flight", "att_p_per_s", 1),
    Px4Param("MC_YAW_P", "REAL32", "1/s", "flight", "att_p_per_s", 2),
    Px4Param("MC_YAW_WEIGHT", "REAL32", "-", "flight", "yaw_weight"),
    Px4Param("MC_ROLLRATE_MAX", "REAL32", "deg/s", "flight", "rate_max_dps", 0),
    Px4Param("MC_PITCHRATE_MAX", "REAL32", "deg/s", "flight", "rate_max_dps", 1),
    Px4Param("MC_YAWRATE_MAX", "REAL32", "deg/s", "flight", "rate_max_dps", 2),
    # commander, land detector, navigator
    Px4Param("COM_OF_LOSS_T", "REAL32", "s", "autopilot", "offboard_loss_timeout_s"),
    Px4Param("COM_OBL_RC_ACT", "INT32", "enum", "autopilot", "offboard_loss_action"),
    Px4Param("LNDMC_Z_VEL_MAX", "REAL32", "m/s", "autopilot", "land_z_vel_max_mps"),
    Px4Param("LNDMC_XY_VEL_MAX", "REAL32", "m/s", "autopilot", "land_xy_vel_max_mps"),
    Px4Param("LNDMC_ROT_MAX", "REAL32", "deg/s", "autopilot", "land_rot_max_dps"),
    Px4Param("LNDMC_TRIG_TIME", "REAL32", "s", "autopilot", "land_time_s"),
    Px4Param("COM_DISARM_LAND", "REAL32", "s", "autopilot", "disarm_land_s"),
    Px4Param("RTL_RETURN_ALT", "REAL32", "m", "autopilot", "return_altitude_m"),
    Px4Param("MIS_TAKEOFF_ALT", "REAL32", "m", "serve", "takeoff_alt_m"),
    Px4Param("COM_DL_LOSS_T", "INT32", "s", "serve", "client_lost_s"),
    Px4Param("NAV_DLL_ACT", "INT32", "enum", "serve", "datalink_loss_action", read_only=True),
    # bit 2 (4): offboard needs no RC link, as the stand-in has none (qr01 doctor asks for it)
    Px4Param("COM_RCL_EXCEPT", "INT32", "bitmask", "serve", "rc_loss_exceptions", read_only=True),
    Px4Param("MAV_SYS_ID", "INT32", "-", "serve", "system_id", read_only=True),
    # what this model needs to hover (4:1 thrust to weight: a client's 0.7 climbs away)
    Px4Param("MPC_THR_HOVER", "REAL32", "norm", "derived", "hover_thrust", read_only=True),
)

BY_NAME: dict[str, Px4Param] = {p.name: p for p in PARAMS}


def get_value(
    cfg: VehicleConfig, p: Px4Param, derived: dict[str, float] | None = None
) -> float | int:
    """The parameter's value in PX4's unit, from the config, or (section ``derived``) from
    ``derived``: what the simulated vehicle gives (``hover_thrust``; NaN if not given)."""
    if p.section == "derived":
        return float((derived or {}).get(p.field, math.nan))
    if p.field == "offboard_loss_action":
        return {v: k for k, v in OBL_ACTIONS.items()}[cfg.autopilot.offboard_loss_action]
    if p.field == "datalink_loss_action":
        return 0  # NAV_DLL_ACT 0: disabled, PX4's default
    if p.field == "rc_loss_exceptions":
        return 4
    if p.field == "system_id":
        return 1
    v = getattr(getattr(cfg, p.section), p.field)
    if p.index is not None:
        v = v[p.index]
    return round(v) if p.type == "INT32" else float(v)


def with_value(cfg: VehicleConfig, p: Px4Param, value: float) -> VehicleConfig | None:
    """A new config with the parameter set to ``value`` (PX4's unit), or None if refused."""
    if p.read_only or not math.isfinite(value):
        return None
    new: Any
    if p.field == "offboard_loss_action":
        new = OBL_ACTIONS.get(int(value))
        if new is None or value != int(value):
            return None
    elif p.type == "INT32":
        if value != int(value):
            return None
        new = int(value)
    else:
        new = float(value)
    section = getattr(cfg, p.section)
    if p.index is not None:
        vec = list(getattr(section, p.field))
        vec[p.index] = new
        new = tuple(vec)
    try:
        sec = type(section).model_validate({**section.model_dump(), p.field: new})
        return VehicleConfig.model_validate({**cfg.model_dump(), p.section: sec.model_dump()})
    except (ValidationError, ValueError, TypeError):
        return None


def encode(p: Px4Param, value: float | int) -> float:
    """PARAM_VALUE.param_value: floats as they are, INT32 byte-wise in the float's bytes
    (PX4 announces MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    if p.type == "INT32":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode(p: Px4Param, raw: float) -> float:
    """PARAM_SET.param_value back to a number in PX4's unit (NaN if not representable)."""
    if p.type == "INT32":
        try:
            return float(struct.unpack("<i", struct.pack("<f", raw))[0])
        except (OverflowError, struct.error):
            return math.nan
    return float(raw)
