"""PX4 parameters that ``qr01 sim serve`` serves and the PX4 airframe sets: PX4's names, types,
units and ranges, each the config field the simulated autopilot really uses.

One table, :data:`PARAMS`, generated from the schema: a field of
:class:`~qr01.config.VehicleConfig` that is a PX4 parameter says so in its
``json_schema_extra`` (:func:`qr01.config.schema.px4`: name, unit, MAV_PARAM_TYPE), and its
range and default are the field's own, as PX4's ``module.yaml`` declares a parameter once for
its code and its docs. Four served values are not configuration (:data:`FIXED`). A PARAM_SET
goes through the config's own validation, so a value the config refuses is refused here (the
parameter keeps its value, as PX4 answers with the value it holds).

Not served: PX4's rate-loop gains (MC_ROLLRATE_P, ...) act on a normalised torque whose scale
PX4's airframe sets; QR01's rate loop is written in angular acceleration, so a PX4 value would
mean something else here (config ``flight.rate_*``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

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
    minimum, maximum : float
        The field's range (open or closed as the field says; -inf/inf when it has none).
    """

    name: str
    type: ParamType
    unit: str
    section: str
    field: str
    index: int | None = None
    read_only: bool = False
    minimum: float = -math.inf
    maximum: float = math.inf


#: Served values that are not configuration: what the stand-in is, or what the model gives.
FIXED: tuple[Px4Param, ...] = (
    Px4Param("NAV_DLL_ACT", "INT32", "enum", "serve", "datalink_loss_action", read_only=True),
    # bit 2 (4): offboard needs no RC link, as the stand-in has none (qr01 doctor asks for it)
    Px4Param("COM_RCL_EXCEPT", "INT32", "bitmask", "serve", "rc_loss_exceptions", read_only=True),
    Px4Param("MAV_SYS_ID", "INT32", "-", "serve", "system_id", read_only=True),
    # what this model needs to hover (4:1 thrust to weight: a client's 0.7 climbs away)
    Px4Param("MPC_THR_HOVER", "REAL32", "norm", "derived", "hover_thrust", read_only=True),
)


def _range(info: FieldInfo) -> tuple[float, float]:
    """A field's bounds from its constraints (vector fields: components >= 0)."""
    lo, hi = -math.inf, math.inf
    for c in info.metadata:
        if isinstance(c, annotated_types.Ge | annotated_types.Gt):
            lo = float(c.ge if isinstance(c, annotated_types.Ge) else c.gt)  # type: ignore[arg-type]
        elif isinstance(c, annotated_types.Le | annotated_types.Lt):
            hi = float(c.le if isinstance(c, annotated_types.Le) else c.lt)  # type: ignore[arg-type]
    return lo, hi


def params_from_schema(model: type[BaseModel] = VehicleConfig) -> tuple[Px4Param, ...]:
    """Every field of ``model``'s sections that declares PX4 parameters, in schema order."""
    out: list[Px4Param] = []
    for section, sec_info in model.model_fields.items():
        sec_model = sec_info.annotation
        if not (isinstance(sec_model, type) and issubclass(sec_model, BaseModel)):
            continue
        for name, info in sec_model.model_fields.items():
            extra = info.json_schema_extra
            spec = extra.get("px4") if isinstance(extra, dict) else None
            if not isinstance(spec, dict):
                continue
            names = list(spec["names"])  # type: ignore[arg-type]
            kind: ParamType = "INT32" if spec["type"] == "INT32" else "REAL32"
            lo, hi = _range(info)
            if len(names) > 1:
                lo = max(lo, 0.0)  # the vector validators: every component finite and >= 0
            for i, px4_name in enumerate(names):
                index = i if len(names) > 1 else None
                unit = str(spec["unit"])
                p = Px4Param(str(px4_name), kind, unit, section, name, index, False, lo, hi)
                out.append(p)
    return tuple(out)


PARAMS: tuple[Px4Param, ...] = params_from_schema() + FIXED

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
