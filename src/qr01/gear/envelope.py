"""Landing envelope of the two-leg gear: the planar slope study of thesis 3.1 (eq 1-9).

Model (thesis 3.1): the drone is a level plate of full width d (worst-case footprint, props
included) with its centre of mass at the plate's centre. The ground is a plane rising to the
left at angle alpha; alpha is the unknown limit. Three conditions must hold together:

``"interference"``
    no leg rises above (into) the body;
``"tip_over"``
    the vertical through the centre of mass falls between the two pads;
``"collision"``
    the plate does not reach below the ground.

Frame: planar, x to the right along the plate, y up, origin at the plate centre. Units are SI
(m, rad) everywhere; only names ending in ``_deg`` hold degrees.

Case 1 (one pivot under the centre, legs at +-gamma about the slope normal) gives eq 3 and 6
and the tip-over limit alpha <= gamma. The best leg angle has a closed form (see
:func:`case1_best_gamma`): gamma* = atan(min(2l/d, 1)), alpha* = gamma*.

Case 2 (pivots b apart on the plate; each leg swings between straight down and horizontal
outward, which is the range of the thesis's mechanism, 3.2.2) is the thesis's eq 9 plus a
collision limit that the thesis names but does not derive. Derivation: with upward unit normal
n = (sin a, cos a) the ground is {p : n.p = c}. The right pad lies on the quarter-arc
E + l (sin phi, -cos phi), phi in [0, pi/2], whose lowest value of n.p is n.E - l cos a (the
vertical leg); the plate is above the ground iff c <= n.C with C = (-d/2, 0) its uphill corner.
Both together need (b/2) sin a - l cos a <= -(d/2) sin a, i.e.

    tan(alpha) <= 2 l / (b + d)                                   (collision)

the ground through the pad of the vertical leg and the plate's uphill corner; the left leg then
touches the ground short of horizontal. The other pairs of bounds give eq 9,
tan(alpha) <= l / (b + l), or are implied by these two. Hence

    alpha_max = min(atan(l / (b + l)), atan(2 l / (b + d)))

and collision binds exactly when d > b + 2 l, the thesis's condition, which it calls "always
verified in practice". It is not verified for QR01: with l = 0.107 m, b = 0.050 m and the
configured footprint d = 0.314 m, b + 2 l = 0.264 m < d, so **collision binds**: 30.45 deg
instead of eq 9's 34.28 deg (still above the 25 deg target). Tip-over cannot bind in case 2:
the pads never come inside the pivots.

Case 3 (pivots moved by a knee offset, outward dx and down dy) is case 2 with b' = b + 2 dx and
the plate dy above the pivots; the same derivation gives tan(alpha) <= 2 (l + dy) / (b' + d)
for collision and eq 9 with b' for interference.

Consequence the thesis does not draw: since atan(2l/(b+d)) <= atan(2l/d), case 2 never reaches a
steeper slope than case 1 at its best gamma for the same l and d. The thesis's conclusion that
case 2 meets 25 deg with shorter legs holds only with case 2's collision limit dropped. Case 2
keeps the advantage of a tip-over margin of b/2 (case 1 at its optimum has the centre of mass
exactly over the downhill pad) and a single actuator (3.1.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from qr01.config.schema import VehicleConfig

LimitName = Literal["interference", "tip_over", "collision"]
#: Order of the limits in every array of limits, and priority when two limits tie.
LIMIT_NAMES: tuple[LimitName, ...] = ("interference", "tip_over", "collision")
#: Two limits closer than this (rad) both count as binding.
TIE_TOL_RAD = 1e-9
#: Value reported for a limit that cannot bind in a configuration (rad): the slope is < 90 deg.
VACUOUS_RAD = 0.5 * math.pi

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SlopeLimit:
    """Maximum landing slope of one configuration and what limits it.

    Attributes
    ----------
    max_slope_rad : float
        Largest slope satisfying all three limits (rad).
    binding_limit : {"interference", "tip_over", "collision"}
        The limit that sets ``max_slope_rad``; on a tie, the first in :data:`LIMIT_NAMES`.
    binding_limits : tuple of str
        Every limit within :data:`TIE_TOL_RAD` of ``max_slope_rad``.
    limits_rad : dict of str to float
        Each limit's own bound on the slope (rad); :data:`VACUOUS_RAD` if it cannot bind.
    """

    max_slope_rad: float
    binding_limit: LimitName
    binding_limits: tuple[LimitName, ...]
    limits_rad: dict[str, float]

    @property
    def max_slope_deg(self) -> float:
        """``max_slope_rad`` in degrees."""
        return math.degrees(self.max_slope_rad)

    def limits_deg(self) -> dict[str, float]:
        """``limits_rad`` in degrees."""
        return {k: math.degrees(v) for k, v in self.limits_rad.items()}


# ----------------------------------------------------------------------------- validation


def _arr(name: str, value: ArrayLike, lo: float, hi: float, *, open_lo: bool = False) -> FloatArray:
    """``value`` as a float array, or ValueError naming ``name`` and the allowed range."""
    a = np.asarray(value, dtype=float)
    bad = ~np.isfinite(a) | (a > hi) | ((a <= lo) if open_lo else (a < lo))
    if np.any(bad):
        bracket = "(" if open_lo else "["
        raise ValueError(f"{name} must be in {bracket}{lo:g}, {hi:g}], got {a[bad].flat[0]!r}")
    return a


def _leg(l_m: ArrayLike) -> FloatArray:
    return _arr("l_m (leg length)", l_m, 0.0, math.inf, open_lo=True)


def _footprint(d_m: ArrayLike) -> FloatArray:
    return _arr("d_m (footprint)", d_m, 0.0, math.inf, open_lo=True)


def _pick(limits: FloatArray) -> SlopeLimit:
    """SlopeLimit from one row of limits, shape (3,), ordered as LIMIT_NAMES."""
    lim = [float(v) for v in limits]
    best = min(lim)
    binding = tuple(n for n, v in zip(LIMIT_NAMES, lim, strict=True) if v <= best + TIE_TOL_RAD)
    return SlopeLimit(best, binding[0], binding, dict(zip(LIMIT_NAMES, lim, strict=True)))


def _scalar(name: str, a: FloatArray) -> None:
    if a.ndim != 0:
        raise ValueError(f"{name} must be a scalar here, got shape {a.shape}; use the *_map API")


# --------------------------------------------------------------------------------- case 1


def case1_limits(l_m: ArrayLike, d_m: ArrayLike, gamma_rad: ArrayLike) -> FloatArray:
    """The three slope limits of case 1 (one pivot), eq 3, tip-over and eq 6.

    Parameters
    ----------
    l_m : array_like
        Leg length l (m), > 0.
    d_m : array_like
        Footprint d (m), > 0.
    gamma_rad : array_like
        Leg angle gamma from the slope normal (rad), in [0, pi/2].

    Returns
    -------
    ndarray, shape (..., 3)
        Bounds on the slope (rad) in the order of :data:`LIMIT_NAMES`, broadcast over the
        inputs: interference pi/2 - gamma (eq 3), tip-over gamma, collision
        asin(min(1, (2l/d) cos gamma)) (eq 6).

    Notes
    -----
    Eq 6 is applied for every l: for l >= d/2 it is never below eq 3 (sin(alpha) <= cos(gamma)
    then gives (d/2) sin(alpha) <= l cos(gamma)), which is the thesis's "no impact for
    l >= d/2" as a consequence rather than a special case.
    """
    leg, d = _leg(l_m), _footprint(d_m)
    g = _arr("gamma_rad", gamma_rad, 0.0, 0.5 * math.pi)
    # clip: for long legs the collision condition holds on the whole [0, pi/2]
    collision = np.arcsin(np.minimum(2.0 * leg / d * np.cos(g), 1.0))
    interference, tip_over, collision = np.broadcast_arrays(0.5 * np.pi - g, g, collision)
    return np.stack([interference, tip_over, collision], axis=-1)


def case1_max_slope(l_m: float, d_m: float, gamma_rad: float) -> SlopeLimit:
    """Maximum slope of case 1 at a given leg angle, and the binding limit.

    Parameters
    ----------
    l_m, d_m : float
        Leg length and footprint (m), > 0.
    gamma_rad : float
        Leg angle from the slope normal (rad), in [0, pi/2].
    """
    lim = case1_limits(l_m, d_m, gamma_rad)
    _scalar("gamma_rad", lim[..., 0])
    return _pick(lim)


def case1_best_gamma(l_m: float, d_m: float) -> tuple[float, SlopeLimit]:
    """Leg angle maximising the case-1 slope, in closed form.

    Tip-over (gamma) rises with gamma while interference (pi/2 - gamma) and collision fall, so
    the optimum is where gamma meets the lower of the two: for l >= d/2 interference,
    gamma* = pi/4; for l < d/2 collision, sin(gamma) = (2l/d) cos(gamma), gamma* = atan(2l/d)
    (eq 6 is then below eq 3 for every gamma). Both read gamma* = atan(min(2l/d, 1)).

    Parameters
    ----------
    l_m, d_m : float
        Leg length and footprint (m), > 0.

    Returns
    -------
    gamma_rad : float
        Best leg angle from the slope normal (rad).
    limit : SlopeLimit
        The slope reached, alpha* = gamma*; tip-over binds together with the other limit.
    """
    leg, d = _leg(l_m), _footprint(d_m)
    _scalar("l_m", leg)
    _scalar("d_m", d)
    gamma = math.atan(min(2.0 * float(leg) / float(d), 1.0))
    return gamma, case1_max_slope(float(leg), float(d), gamma)


def case1_slope_map(l_m: ArrayLike, d_m: ArrayLike) -> FloatArray:
    """Case-1 maximum slope at the best gamma over a grid (rad), atan(min(2l/d, 1)).

    Parameters
    ----------
    l_m, d_m : array_like
        Leg length and footprint (m), > 0; broadcast together (e.g. ``np.meshgrid``).

    Returns
    -------
    ndarray, broadcast shape of the inputs
    """
    leg, d = _leg(l_m), _footprint(d_m)
    return np.arctan(np.minimum(2.0 * leg / d, 1.0))


# ----------------------------------------------------------------------------- case 2 / 3


def case3_limits(
    l_m: ArrayLike,
    b_m: ArrayLike,
    d_m: ArrayLike,
    knee_dx_m: ArrayLike = 0.0,
    knee_dy_m: ArrayLike = 0.0,
) -> FloatArray:
    """Slope limits with two pivots, optionally moved by a knee offset (cases 2 and 3).

    The pivots sit at (+-(b/2 + dx), -dy) below the level plate of width d; each leg swings
    from straight down to horizontal outward (the mechanism's range).

    Parameters
    ----------
    l_m : array_like
        Leg length l (m), > 0.
    b_m : array_like
        Pivot spacing b on the plate (m), >= 0.
    d_m : array_like
        Footprint d (m), > 0.
    knee_dx_m : array_like, optional
        Outward shift of each pivot (m); b + 2 dx must stay >= 0. Default 0.
    knee_dy_m : array_like, optional
        Downward shift of the pivots below the plate (m), >= 0. Default 0 (case 2).

    Returns
    -------
    ndarray, shape (..., 3)
        Bounds on the slope (rad) in the order of :data:`LIMIT_NAMES`: interference
        atan(l / (b' + l)) (eq 9 with b' = b + 2 dx), tip-over :data:`VACUOUS_RAD`, collision
        atan(2 (l + dy) / (b' + d)) (derived in the module docstring).
    """
    leg, d = _leg(l_m), _footprint(d_m)
    b = _arr("b_m (pivot spacing)", b_m, 0.0, math.inf)
    dx = _arr("knee_dx_m", knee_dx_m, -math.inf, math.inf)
    dy = _arr("knee_dy_m", knee_dy_m, 0.0, math.inf)
    b_eff = _arr("b_m + 2 knee_dx_m (effective pivot spacing)", b + 2.0 * dx, 0.0, math.inf)
    interference = np.arctan(leg / (b_eff + leg))
    collision = np.arctan(2.0 * (leg + dy) / (b_eff + d))
    interference, collision = np.broadcast_arrays(interference, collision)
    tip_over = np.full_like(interference, VACUOUS_RAD)
    return np.stack([interference, tip_over, collision], axis=-1)


def case2_limits(l_m: ArrayLike, b_m: ArrayLike, d_m: ArrayLike) -> FloatArray:
    """Slope limits of case 2 (pivots b apart on the plate), shape (..., 3), rad.

    See :func:`case3_limits` with zero knee offset.
    """
    return case3_limits(l_m, b_m, d_m)


def case2_max_slope(l_m: float, b_m: float, d_m: float) -> SlopeLimit:
    """Maximum slope of case 2 and the binding limit.

    alpha_max = min(atan(l/(b+l)), atan(2l/(b+d))); collision binds iff d > b + 2l.

    Parameters
    ----------
    l_m : float
        Leg length (m), > 0.
    b_m : float
        Pivot spacing (m), >= 0.
    d_m : float
        Footprint (m), > 0.

    Examples
    --------
    >>> round(case2_max_slope(0.107, 0.050, 0.200).max_slope_deg, 2)  # eq 9 binds
    34.28
    >>> r = case2_max_slope(0.107, 0.050, 0.314)  # the QR01 footprint
    >>> round(r.max_slope_deg, 2), r.binding_limit
    (30.45, 'collision')
    """
    lim = case2_limits(l_m, b_m, d_m)
    _scalar("l_m, b_m, d_m", lim[..., 0])
    return _pick(lim)


def case3_max_slope(
    l_m: float, b_m: float, d_m: float, knee_dx_m: float, knee_dy_m: float
) -> SlopeLimit:
    """Maximum slope of case 3 (knees) and the binding limit; see :func:`case3_limits`."""
    lim = case3_limits(l_m, b_m, d_m, knee_dx_m, knee_dy_m)
    _scalar("case-3 arguments", lim[..., 0])
    return _pick(lim)


def case2_slope_map(l_m: ArrayLike, b_m: ArrayLike, d_m: ArrayLike) -> FloatArray:
    """Case-2 maximum slope over a grid (rad), for the maps over (l, b) or (l, d).

    Parameters
    ----------
    l_m, b_m, d_m : array_like
        Leg length (> 0), pivot spacing (>= 0), footprint (> 0), m; broadcast together.

    Returns
    -------
    ndarray, broadcast shape of the inputs
    """
    return np.min(case2_limits(l_m, b_m, d_m), axis=-1)


def case2_eq9_slope_map(l_m: ArrayLike, b_m: ArrayLike) -> FloatArray:
    """The thesis's eq 9 alone, atan(l / (b + l)) (rad): case 2 without the collision limit."""
    leg = _leg(l_m)
    b = _arr("b_m (pivot spacing)", b_m, 0.0, math.inf)
    return np.arctan(leg / (b + leg))


# ------------------------------------------------------------------------------ selection


@dataclass(frozen=True)
class LegSelection:
    """Result of :func:`select_shortest_legs` (lengths in m, angles in rad).

    Attributes
    ----------
    leg_m, pivot_spacing_m : float
        The chosen l and b.
    footprint_m : float
        The d used.
    target_slope_rad : float
        The slope asked for.
    max_slope_rad : float
        Case-2 slope of the choice with *all* limits, whatever ``include_collision`` was.
    binding_limit : str
        Binding limit of the choice with all limits.
    include_collision : bool
        Whether the selection itself used the collision limit.
    """

    leg_m: float
    pivot_spacing_m: float
    footprint_m: float
    target_slope_rad: float
    max_slope_rad: float
    binding_limit: LimitName
    include_collision: bool

    @property
    def max_slope_deg(self) -> float:
        """``max_slope_rad`` in degrees."""
        return math.degrees(self.max_slope_rad)

    @property
    def reaches_target(self) -> bool:
        """Whether the choice reaches the target with all limits."""
        return self.max_slope_rad >= self.target_slope_rad


def _target(target_slope_rad: float) -> float:
    t = _arr("target_slope_rad", target_slope_rad, 0.0, 0.25 * math.pi, open_lo=True)
    _scalar("target_slope_rad", t)
    if float(t) >= 0.25 * math.pi:
        # eq 9 stays below 45 deg for every l when b > 0, so 45 deg is never reached
        raise ValueError(f"target_slope_rad must be in (0, pi/4), got {float(t)!r}")
    return float(t)


def case2_min_leg(
    target_slope_rad: float, b_m: ArrayLike, d_m: ArrayLike, *, include_collision: bool = True
) -> FloatArray:
    """Shortest leg for which case 2 reaches a slope, in closed form (m).

    Both case-2 limits rise with l, so the shortest leg is the larger of the two thresholds:
    eq 9 needs l >= b t / (1 - t) and collision needs l >= t (b + d) / 2, t = tan(target).
    The result is raised by 1e-12 (relative) so that the floating-point slope is >= target.

    Parameters
    ----------
    target_slope_rad : float
        Slope to reach (rad), in (0, pi/4).
    b_m : array_like
        Pivot spacing (m), >= 0.
    d_m : array_like
        Footprint (m), > 0; unused without the collision limit.
    include_collision : bool, optional
        False reproduces the thesis's rule on eq 9 alone.

    Returns
    -------
    ndarray, broadcast shape of ``b_m`` and ``d_m``
    """
    t = math.tan(_target(target_slope_rad))
    b = _arr("b_m (pivot spacing)", b_m, 0.0, math.inf)
    d = _footprint(d_m)
    l_eq9 = b * t / (1.0 - t)
    l_min = np.maximum(l_eq9, 0.5 * t * (b + d)) if include_collision else l_eq9 + 0.0 * d
    # b = 0 without collision: eq 9 gives 45 deg for any l > 0; report the smallest float leg
    return np.maximum(l_min * (1.0 + 1e-12), np.finfo(float).tiny)


def select_shortest_legs(
    target_slope_rad: float,
    d_m: float,
    b_candidates_m: ArrayLike,
    *,
    include_collision: bool = True,
    resolution_m: float = 0.0,
) -> LegSelection:
    """The thesis's rule (3.1.4): the shortest legs with which case 2 reaches the target.

    Rule: for every candidate b, take the least l with case-2 slope >= target (closed form,
    :func:`case2_min_leg`; rounded up to a multiple of ``resolution_m`` if > 0), then choose the
    candidate with the least l; ties go to the larger slope, then the smaller b.

    Both thresholds of :func:`case2_min_leg` grow with b, so the rule always picks the smallest
    candidate b: b has to be bounded below by packaging (the thesis fixes b = 0.050 m in 3.2;
    the servo sits between the pivots). For 25 deg, d = 0.314 m and b = 0.050 m the rule gives
    l = 84.9 mm (collision binds), or 43.7 mm on eq 9 alone, where the thesis's l = 107 mm
    gives 34.28 deg (eq 9) / 30.45 deg (with collision). So the thesis's choice is not the
    minimum of its own rule under either reading; it does not say why (a larger d in its
    Octave study, l = 107 mm is exactly the collision minimum at d = 0.409 m, or ground
    clearance for parts below the plate, which the planar model does not see).

    Parameters
    ----------
    target_slope_rad : float
        Slope to reach (rad), in (0, pi/4).
    d_m : float
        Footprint (m), > 0.
    b_candidates_m : array_like, shape (n,)
        Pivot spacings to choose from (m), each >= 0; a grid over the allowed bounds.
    include_collision : bool, optional
        False applies eq 9 alone, as the thesis did.
    resolution_m : float, optional
        Round l up to this step (m), e.g. 1e-3; 0 keeps the exact value.

    Returns
    -------
    LegSelection
    """
    b = np.atleast_1d(_arr("b_candidates_m", b_candidates_m, 0.0, math.inf))
    if b.ndim != 1 or b.size == 0:
        raise ValueError(f"b_candidates_m must be a non-empty 1-D array, got shape {b.shape}")
    res = float(_arr("resolution_m", resolution_m, 0.0, 1.0))
    l_min = case2_min_leg(target_slope_rad, b, d_m, include_collision=include_collision)
    if res > 0.0:
        l_up = np.ceil(l_min / res) * res
        # ceil of a rounded quotient can land one ulp short of l_min: go one step further
        l_min = np.where(l_up >= l_min, l_up, l_up + res)
    slope = case2_slope_map(l_min, b, d_m)
    if not include_collision:
        slope_used = case2_eq9_slope_map(l_min, b)
    else:
        slope_used = slope
    i = int(np.lexsort((b, -slope_used, l_min))[0])
    full = case2_max_slope(float(l_min[i]), float(b[i]), float(d_m))
    return LegSelection(
        leg_m=float(l_min[i]),
        pivot_spacing_m=float(b[i]),
        footprint_m=float(d_m),
        target_slope_rad=float(target_slope_rad),
        max_slope_rad=full.max_slope_rad,
        binding_limit=full.binding_limit,
        include_collision=include_collision,
    )


# -------------------------------------------------------------------------------- summary


def pivot_depth_m(cfg: VehicleConfig) -> float:
    """Depth of the leg pivots below the rotor plane (m), >= 0: case 3's knee dy for QR01.

    The footprint d is set by the props, which turn in the rotor plane; the config puts the
    pivots ``pivot_height_m`` above the servo axis, itself below the rotor plane.
    """
    rotor_z = float(np.mean([r.position_body_m[2] for r in cfg.propulsion.rotors]))
    pivot_z = cfg.gear.servo_axis_body_m[2] + cfg.gear.pivot_height_m
    return max(rotor_z - pivot_z, 0.0)


def envelope_summary(cfg: VehicleConfig) -> dict[str, Any]:
    """Numbers of the envelope study for the configured vehicle, JSON-ready.

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``gear.leg_m`` (l), ``gear.pivot_spacing_m`` (b), ``body.footprint_m`` (d) and
        ``design.target_slope_deg``.

    Returns
    -------
    dict
        ``case2_max_slope_deg`` and ``binding_limit`` for the configured (l, b, d), each limit
        of case 2, eq 9 alone, the footprint below which eq 9 holds (b + 2l), case 1 at its best
        gamma and its shortest leg for the target, case 3 with the configured pivot depth below
        the rotor plane, and the selection rule at b >= the configured b (with and without the
        collision limit). Keys end in their unit.
    """
    leg, b, d = cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m
    target = math.radians(cfg.design.target_slope_deg)
    c2 = case2_max_slope(leg, b, d)
    gamma, c1 = case1_best_gamma(leg, d)
    dy = pivot_depth_m(cfg)
    c3 = case3_max_slope(leg, b, d, 0.0, dy)
    # b below the configured spacing is ruled out by packaging (servo between the pivots)
    b_grid = b + np.arange(101) * 1e-3
    sel = select_shortest_legs(target, d, b_grid)
    sel9 = select_shortest_legs(target, d, b_grid, include_collision=False)
    return {
        "leg_m": leg,
        "pivot_spacing_m": b,
        "footprint_m": d,
        "target_slope_deg": cfg.design.target_slope_deg,
        "case2_max_slope_deg": c2.max_slope_deg,
        "binding_limit": c2.binding_limit,
        "case2_binding_limits": list(c2.binding_limits),
        "case2_limits_deg": c2.limits_deg(),
        "case2_eq9_slope_deg": c2.limits_deg()["interference"],
        "case2_margin_deg": c2.max_slope_deg - cfg.design.target_slope_deg,
        "case2_collision_free_footprint_below_m": b + 2.0 * leg,
        "case1_best_gamma_deg": math.degrees(gamma),
        "case1_max_slope_deg": c1.max_slope_deg,
        "case1_binding_limits": list(c1.binding_limits),
        "case1_min_leg_m": 0.5 * d * math.tan(target),
        "case3_pivot_depth_m": dy,
        "case3_max_slope_deg": c3.max_slope_deg,
        "case3_binding_limit": c3.binding_limit,
        "selected_leg_m": sel.leg_m,
        "selected_pivot_spacing_m": sel.pivot_spacing_m,
        "selected_max_slope_deg": sel.max_slope_deg,
        "selected_binding_limit": sel.binding_limit,
        "selected_eq9_only_leg_m": sel9.leg_m,
        "selected_eq9_only_true_slope_deg": sel9.max_slope_deg,
    }


# ---------------------------------------------------------------------------------- plots
