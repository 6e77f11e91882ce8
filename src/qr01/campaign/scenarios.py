"""Campaign parameters, the scenario of each trial, and the command line that re-runs it.

Trial ``i`` of a campaign seeded ``S`` flies
``random_scenario(S, i, slope_deg=(A, B), wind_mps=W, tof_noise=...)``: it depends only on
those values, so ``qr01 simulate --trial S:I --slope-deg A:B --wind-mps W`` rebuilds it alone.
"""

from __future__ import annotations

import hashlib
import math
import shlex
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from qr01.config import VehicleConfig
from qr01.sim.navigation import LOCALIZATION_MODES
from qr01.world import Scenario, ScenarioError, random_scenario

if TYPE_CHECKING:  # qr01.sim.model imports MuJoCo
    from qr01.sim.model import GearMode

MAX_SLOPE_DEG = 80.0  # what Plane accepts
MAX_WIND_MPS = 30.0  # what Wind accepts
IN_PROCESS, PX4 = "in-process", "px4"  # who flies a campaign's trials (CampaignParams.autopilot)
#: what ``qr01 sim px4``'s bridge can give PX4's EKF2 (qr01.sim.px4_bridge.BRIDGE_LOCALIZATION)
PX4_LOCALIZATION = ("gps", "vision-model")


class CampaignError(ScenarioError):
    """Bad campaign input; the message names the flag. A :class:`ScenarioError` so that
    ``qr01 simulate --trial`` reports it as bad input too."""


def _num(x: float) -> str:
    """Shortest text that parses back to exactly ``x`` ("25", "2.5", "0.1")."""
    return str(int(x)) if float(x).is_integer() else repr(float(x))


def parse_slope_range(
    text: str | tuple[float, float], flag: str = "--slope-deg"
) -> tuple[float, float]:
    """``"A:B"`` (deg) -> ``(A, B)`` with 0 <= A <= B <= 80.

    Raises
    ------
    CampaignError
        Naming ``flag`` for a malformed, inverted or out-of-range range.
    """
    if isinstance(text, str):
        parts = text.split(":")
        try:
            lo, hi = (float(p) for p in parts)
        except ValueError:
            raise CampaignError(f"{flag} {text!r}: expected A:B in degrees, e.g. 0:25") from None
    else:
        lo, hi = (float(v) for v in text)
    if math.isnan(lo) or math.isnan(hi) or not (0.0 <= lo <= MAX_SLOPE_DEG):
        raise CampaignError(f"{flag}: A must be in [0, {MAX_SLOPE_DEG:g}] deg, got {lo:g}:{hi:g}")
    if not (hi <= MAX_SLOPE_DEG):
        raise CampaignError(f"{flag}: B must be in [0, {MAX_SLOPE_DEG:g}] deg, got {lo:g}:{hi:g}")
    if hi < lo:
        raise CampaignError(f"{flag}: range is inverted (A > B), got {lo:g}:{hi:g}")
    return lo, hi


def check_wind(wind_mps: float, flag: str = "--wind-mps") -> float:
    """The maximum wind speed (m/s), checked to lie in [0, 30].

    Raises
    ------
    CampaignError
        Naming ``flag`` for a negative, NaN or too large speed.
    """
    w = float(wind_mps)
    if math.isnan(w) or w < 0.0:
        raise CampaignError(f"{flag} must be >= 0 m/s, got {wind_mps}")
    if w > MAX_WIND_MPS:
        raise CampaignError(f"{flag} must be <= {MAX_WIND_MPS:g} m/s, got {wind_mps}")
    return w


def parse_trial(text: str, flag: str = "--trial") -> tuple[int, int]:
    """``"SEED:INDEX"`` -> ``(seed, index)``, both non-negative integers.

    Raises
    ------
    CampaignError
        Naming ``flag`` for anything else.
    """
    try:
        seed, index = (int(p) for p in text.split(":"))
    except ValueError:
        raise CampaignError(f"{flag} {text!r}: expected SEED:INDEX, e.g. 0:17") from None
    if seed < 0 or index < 0:
        raise CampaignError(f"{flag} {text!r}: SEED and INDEX must be >= 0")
    return seed, index


#: The most trials one campaign may have: its bookkeeping holds one entry per trial, and
#: 99999999999 was killed by the out-of-memory killer before the first one flew.
MAX_TRIALS = 1_000_000

#: configuration sections that say how a campaign runs or judges parts, not what its trials fly
NOT_DIGESTED = frozenset({"campaign", "structure"})


def config_digest(cfg: VehicleConfig) -> str:
    """SHA-256 of the validated configuration: a resumed campaign must fly the same vehicle.

    The ``campaign`` section is left out: it holds execution settings (the trial timeout),
    which a resume may change, and without it the digest of a configuration equals the one
    written before the section existed.
    """
    return hashlib.sha256(cfg.model_dump_json(exclude=set(NOT_DIGESTED)).encode()).hexdigest()


@dataclass(frozen=True)
class CampaignParams:
    """Everything that decides a campaign's trials (not how they are executed).

    Attributes
    ----------
    trials : int
        Number of trials N (indices 0 .. N-1).
    seed : int
        Campaign seed S (>= 0).
    slope_deg : tuple of 2 floats
        Uniform slope range [A, B] (deg).
    wind_mps : float
        Maximum wind speed W (m/s): each trial draws a speed uniform in [0, W], a uniform
        direction, and gusts of a quarter of that speed.
    noise : bool
        ToF noise, dropout and status model on.
    gear : {"linkage", "kinematic"}
        Gear fidelity (resolved: never None).
    config_sha256 : str
        :func:`config_digest` of the vehicle configuration.
    localization : {"truth", "gps", "vision-model", "vision-render"}
        What the autopilot flies on (:mod:`qr01.sim.navigation`). A ``campaign.json`` written
        before the estimator existed has no such key: those campaigns flew on the truth.
    autopilot : {"in-process", "px4"}
        Who flies: QR01's PX4-like autopilot in the simulation's loop (``qr01 simulate``),
        or a real PX4 SITL in lockstep with it (``qr01 sim px4``, ``--px4``). PX4 flies on
        ``gps`` or ``vision-model`` only. A ``campaign.json`` written before ``--px4``
        existed has no such key: those campaigns flew in process.
    """

    trials: int
    seed: int
    slope_deg: tuple[float, float]
    wind_mps: float
    noise: bool
    gear: GearMode
    config_sha256: str
    localization: str = "truth"
    autopilot: str = IN_PROCESS

    def __post_init__(self) -> None:
        if not 1 <= self.trials <= MAX_TRIALS:
            raise CampaignError(
                f"--trials must be in [1, {MAX_TRIALS}] (a million trials take weeks on a "
                f"workstation), got {self.trials}"
            )
        if self.seed < 0:
            raise CampaignError(f"--seed must be >= 0, got {self.seed}")
        parse_slope_range(self.slope_deg)
        check_wind(self.wind_mps)
        if self.gear not in ("linkage", "kinematic"):
            raise CampaignError(f"--gear must be linkage or kinematic, got {self.gear!r}")
        if self.localization not in LOCALIZATION_MODES:
            raise CampaignError(
                f"--localization must be one of {', '.join(LOCALIZATION_MODES)}, "
                f"got {self.localization!r}"
            )
        if self.autopilot not in (IN_PROCESS, PX4):
            raise CampaignError(f"autopilot must be {IN_PROCESS} or {PX4}, got {self.autopilot!r}")
        if self.autopilot == PX4 and self.localization not in PX4_LOCALIZATION:
            raise CampaignError(
                f"--localization with --px4 must be one of {', '.join(PX4_LOCALIZATION)} "
                f"(what the bridge gives PX4's EKF2), got {self.localization!r}"
            )

    def to_json(self) -> dict[str, Any]:
        """Plain JSON object (``campaign.json``)."""
        d = asdict(self)
        d["slope_deg"] = list(self.slope_deg)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CampaignParams:
        """Inverse of :meth:`to_json`."""
        return cls(**{**d, "slope_deg": tuple(float(v) for v in d["slope_deg"])})


def campaign_scenario(params: CampaignParams, index: int) -> Scenario:
    """The scenario of trial ``index`` (one plane, gusty wind)."""
    return random_scenario(
        params.seed,
        index,
        slope_deg=params.slope_deg,
        wind_mps=params.wind_mps,
        gusts=True,
        tof_noise=params.noise,
    )


def trial_scenario(
    trial: str,
    slope_deg: str | tuple[float, float] = "0:25",
    wind_mps: float = 0.0,
    tof_noise: bool = True,
) -> Scenario:
    """The scenario of one campaign trial, rebuilt from ``qr01 simulate --trial`` flags.

    Parameters
    ----------
    trial : str
        ``"SEED:INDEX"``.
    slope_deg : str or tuple of 2 floats
        The campaign's slope range, ``"A:B"`` (deg).
    wind_mps : float
        The campaign's maximum wind speed (m/s).
    tof_noise : bool
        The campaign's ``--noise``.

    Raises
    ------
    CampaignError
        Naming ``--trial``, ``--slope-deg`` or ``--wind-mps``.
    """
    seed, index = parse_trial(trial)
    return random_scenario(
        seed,
        index,
        slope_deg=parse_slope_range(slope_deg),
        wind_mps=check_wind(wind_mps),
        gusts=True,
        tof_noise=tof_noise,
    )


def reproduce_command(params: CampaignParams, index: int, config: Path | None = None) -> str:
    """The command line that re-runs trial ``index`` alone: ``qr01 simulate``, or ``qr01 sim
    px4`` for a campaign on PX4."""
    lo, hi = params.slope_deg
    argv = [
        "qr01",
        *(["sim", "px4"] if params.autopilot == PX4 else ["simulate"]),
        "--trial",
        f"{params.seed}:{index}",
        "--slope-deg",
        f"{_num(lo)}:{_num(hi)}",
        "--wind-mps",
        _num(params.wind_mps),
        "--gear",
        params.gear,
        "--localization",
        params.localization,
    ]
    if not params.noise:
        argv.append("--no-tof-noise")
    if config is not None:
        argv += ["--config", str(config)]
    return shlex.join(argv)
