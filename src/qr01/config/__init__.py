"""Vehicle configuration: load, validate and report errors by field name.

>>> from qr01.config import load_config
>>> cfg = load_config()            # the packaged QAV250 default
>>> cfg.gear.leg_m
0.107
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from qr01.config.schema import (
    BodyConfig,
    DesignConfig,
    GearConfig,
    PropulsionConfig,
    RotorConfig,
    ServoConfig,
    ToFConfig,
    VehicleConfig,
)
from qr01.files import FileReadError, read_text

__all__ = [
    "BodyConfig",
    "ConfigError",
    "DesignConfig",
    "GearConfig",
    "PropulsionConfig",
    "RotorConfig",
    "ServoConfig",
    "ToFConfig",
    "VehicleConfig",
    "default_config_path",
    "load_config",
    "override",
]


class ConfigError(ValueError):
    """An invalid configuration; the message names each offending field."""


def default_config_path() -> Path:
    """Path of the packaged QAV250 configuration file."""
    return Path(str(resources.files("qr01.config").joinpath("qav250.toml")))


def _format(err: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for e in err.errors():
        field = ".".join(str(p) for p in e["loc"]) or "(top level)"
        msg = e["msg"].removeprefix("Value error, ")
        got = e.get("input")
        shown = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"  {field}: {msg}{shown}")
    return "\n".join(lines)


def from_dict(data: dict[str, Any], source: str = "<dict>") -> VehicleConfig:
    """Validate a nested dict (the parsed TOML) into a :class:`VehicleConfig`.

    Raises
    ------
    ConfigError
        Naming every invalid field with the reason and the allowed range.
    """
    try:
        return VehicleConfig.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format(err, source)) from None


def _layer(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` over ``base``: tables merge key by key, everything else (lists too) replaces."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = _layer(base[key], value)
        else:
            out[key] = value
    return out


def _read_toml(p: Path) -> dict[str, Any]:
    try:
        text = read_text(p, "configuration")
    except FileReadError as err:
        raise ConfigError(str(err)) from None
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, RecursionError, ValueError) as err:
        raise ConfigError(f"{p} is not valid TOML: {str(err)[:200]}") from None


def load_config(path: str | Path | None = None) -> VehicleConfig:
    """Load a vehicle configuration from TOML (default: the packaged QAV250).

    A user file is layered over the packaged default: it only needs the fields it changes
    (``[gear]`` / ``leg_m = 0.12`` is a whole valid file). Unknown keys are still errors.

    Parameters
    ----------
    path : str or Path, optional
        A TOML file with (some of) the sections of :class:`VehicleConfig`. ``None`` loads the
        default.

    Raises
    ------
    ConfigError
        If the file is missing, is not valid TOML, or any field is invalid.
    """
    data = _read_toml(default_config_path())
    if path is None:
        return from_dict(data, str(default_config_path()))
    return from_dict(_layer(data, _read_toml(Path(path))), str(path))


def override(cfg: VehicleConfig, **sections: dict[str, Any]) -> VehicleConfig:
    """A copy of ``cfg`` with some fields replaced, validated again.

    Examples
    --------
    >>> cfg2 = override(load_config(), gear={"leg_m": 0.12})
    """
    data = cfg.model_dump()
    for name, changes in sections.items():
        data[name] = {**data[name], **changes}
    return from_dict(data, "override")
