"""Landing verdicts and the one builder of ``summary.json``.

Every loop writes its summary here: ``qr01 simulate`` (physics from MuJoCo), ``qr01 sim
serve`` (the same physics, the mission in another process) and ``qr01 fly`` (no physics: the
vehicle's own odometry and land detector). What differs is only what feeds the
:class:`LandingJudge`: MuJoCo's contacts (:class:`qr01.sim.judge.PhysicsJudge`) or the
vehicle's belief (:meth:`LandingJudge.observe_belief`).

A landing on plane j is a period with the motors disarmed and the pads on plane j (the
"rest"). It succeeded if, at the end of the rest, both pads touch plane j, the tilt is below
``judge.max_tilt_at_rest_deg`` and the pads slid less than ``judge.max_slide_m`` during the
rest, and nothing but the pads touched anything while the vehicle was over plane j.

A real vehicle has no contacts to ask, and its estimator's position drifts once landed (EKF2
on PX4 SITL: 7-27 cm over a 3 s rest on vision, while MuJoCo saw the pads still to 0.03 mm),
so :class:`OnboardJudge` decides from what the vehicle can know at rest: PX4's land detector,
the ToF plane fit (each pad's distance to the plane, and whether the plane moved or turned
under the sensor), and the IMU attitude (tilt, and turning during the rest). A slide that
neither turns the body nor moves the plane under the sensor (a rigid glide along a uniform
plane) is invisible to it; ``slide_m`` is then None. The simulation runs it beside the
physics (``onboard_landed`` in each landing of ``summary.json``), so that the two verdicts
are compared on every simulated run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.control.leg_controller import max_landing_slope_deg
from qr01.ports import Attempt, AttemptOutcome


@dataclass(frozen=True)
class Verdict:
    """What the judge says about one plane."""

    came_to_rest: bool
    landed: bool
    failure: str | None
    pads_in_contact: tuple[bool, bool]
    tilt_at_rest_deg: float | None
    touchdown_speed_mps: float | None
    slide_m: float | None
    rest_s: float | None
    #: the vehicle touched the plane at all (a contact, a rest)
    touched: bool = True


@dataclass
class _PlaneWatch:
    crash: set[str] = field(default_factory=set)
    first_contact_speed: float | None = None
    rest_start_t: float | None = None
    rest_end_t: float | None = None
    rest_start_pads: NDArray[np.float64] | None = None
    rest_end_pads: NDArray[np.float64] | None = None
    rest_pads_on: tuple[bool, bool] = (False, False)
    rest_tilt_deg: float = math.nan


class LandingJudge:
    """Watch a run; call an ``observe`` method at a steady rate (the mission's).

    Parameters
    ----------
    cfg : VehicleConfig
        Uses ``judge`` (limits) and ``mission.rest_s``.
    plane_centres_m : array_like, shape (n_planes, 2 or 3)
        Plane centres, world ENU (m); planes are named ``plane1``, ``plane2``, ...
    """

    def __init__(self, cfg: VehicleConfig, plane_centres_m: Any):
        j = cfg.judge
        self.max_tilt_deg, self.max_slide_m = j.max_tilt_at_rest_deg, j.max_slide_m
        self.min_rest_s = j.min_rest_frac * cfg.mission.rest_s
        centres = np.asarray(plane_centres_m, dtype=float)
        # plain floats: a handful of planes, looked up at every tick
        self._centres = [(float(c[0]), float(c[1])) for c in centres] if centres.size else []
        self.names = [f"plane{i + 1}" for i in range(len(self._centres))]
        self.watches = [_PlaneWatch() for _ in self.names]
        self._resting_on: int | None = None
        self._was_armed = False

    def nearest_plane(self, xy_m: Any) -> int | None:
        """Index of the plane whose centre is nearest to ``xy_m`` (world ENU), or None."""
        if not self._centres:
            return None
        x, y = float(xy_m[0]), float(xy_m[1])
        d2 = [(cx - x) ** 2 + (cy - y) ** 2 for cx, cy in self._centres]
        return d2.index(min(d2))

    def observe(
        self,
        time_s: float,
        armed: bool,
        xy_m: Any,
        speed_mps: float,
        pads_on: tuple[str | None, str | None],
        rest_pose: Callable[[], tuple[NDArray[np.float64], float]],
        crash_geoms: Sequence[str] = (),
    ) -> None:
        """Record contacts, touchdowns and rests at this instant.

        Parameters
        ----------
        time_s : float
        armed : bool
            The autopilot's armed state.
        xy_m : array_like, shape (2,) or (3,)
            Vehicle position, world ENU (m).
        speed_mps : float
            Vehicle speed (m/s), kept at the first pad contact with each plane.
        pads_on : tuple of 2 (str or None)
            Name of the plane each pad (left, right) touches, or None.
        rest_pose : callable
            Returns (mean of the two pad positions, world ENU (m), whose travel during the
            rest is the slide; body tilt from the vertical (deg)). Called only while resting,
            so that the judge costs little in flight.
        crash_geoms : sequence of str
            Vehicle parts other than the pads touching the world.
        """
        near = self.nearest_plane(xy_m)
        if near is not None and crash_geoms:
            self.watches[near].crash.update(crash_geoms)
        for j, name in enumerate(self.names):
            w = self.watches[j]
            if w.first_contact_speed is None and name in pads_on:
                w.first_contact_speed = float(speed_mps)
        if self._was_armed and not armed:
            on = [j for j, n in enumerate(self.names) if n in pads_on]
            if on:
                self._resting_on = on[0]
                w = self.watches[on[0]]
                w.rest_start_t, w.rest_start_pads = time_s, np.array(rest_pose()[0], dtype=float)
        if armed:
            self._resting_on = None
        elif self._resting_on is not None:
            w = self.watches[self._resting_on]
            name = self.names[self._resting_on]
            pads, tilt = rest_pose()
            w.rest_end_t, w.rest_end_pads = time_s, np.array(pads, dtype=float)
            w.rest_pads_on = (pads_on[0] == name, pads_on[1] == name)
            w.rest_tilt_deg = tilt
        self._was_armed = armed

    def verdict(self, j: int) -> Verdict:
        """The outcome for plane ``j`` (0-based)."""
        w = self.watches[j]
        # a rest's time and pads are set together; all four are checked for the type checker
        if (
            w.rest_start_t is None
            or w.rest_end_t is None
            or w.rest_start_pads is None
            or w.rest_end_pads is None
        ):
            crash = sorted(w.crash)
            why = (
                ("body or propeller contact: " + ", ".join(crash))
                if crash
                else "never came to rest on the plane"
            )
            speed = w.first_contact_speed
            touched = bool(crash) or speed is not None
            return Verdict(False, False, why, (False, False), None, speed, None, None, touched)
        slide = float(np.linalg.norm(w.rest_end_pads - w.rest_start_pads))
        rest = w.rest_end_t - w.rest_start_t
        failures = []
        if not all(w.rest_pads_on):
            failures.append("pads not both on the target plane")
        if w.crash:
            failures.append("body or propeller contact: " + ", ".join(sorted(w.crash)))
        if not w.rest_tilt_deg < self.max_tilt_deg:
            failures.append(f"tilt at rest {w.rest_tilt_deg:.1f} deg")
        if not slide < self.max_slide_m:
            failures.append(f"slide {slide * 100:.1f} cm")
        if rest < self.min_rest_s:
            failures.append(f"rest {rest:.1f} s shorter than {self.min_rest_s:.1f} s")
        return Verdict(
            True,
            not failures,
            "; ".join(failures) or None,
            w.rest_pads_on,
            w.rest_tilt_deg,
            w.first_contact_speed,
            slide,
            rest,
        )

    def outcomes(
        self,
        cfg: VehicleConfig,
        planes: Sequence[Any],
        attempts: Sequence[Attempt | None],
        onboard: OnboardJudge | None = None,
        *,
        interrupted: bool = False,
        judge_untouched: bool = True,
    ) -> list[LandingOutcome]:
        """Every plane's verdict joined with the mission's record (see :func:`landing_outcome`)
        and, if given, the onboard verdict beside it; ``interrupted``: the run was stopped by a
        signal, so its unfinished planes are not landings that failed."""
        return [
            landing_outcome(
                cfg,
                plane,
                self.verdict(i),
                attempts[i],
                onboard.verdict(i) if onboard is not None else None,
                interrupted=interrupted,
                judge_untouched=judge_untouched,
            )
            for i, plane in enumerate(planes)
        ]


@dataclass
class _RestWatch:
    """What the onboard judge keeps of one plane."""

    touchdown_speed: float | None = None
    start_t: float | None = None
    end_t: float | None = None
    samples: int = 0
    not_landed: int = 0
    quat0: NDArray[np.float64] | None = None  # attitude once settled (w, x, y, z)
    quat1: NDArray[np.float64] | None = None  # attitude at the end
    settled: int = 0  # samples after onboard_settle_s
    pads: list[tuple[float, float]] = field(default_factory=list)  # settled, per sample (m)
    plane_m: list[float] = field(default_factory=list)  # settled ToF plane distances (m)
    tilt_deg: float = math.nan


def _angle_deg(q0: NDArray[np.float64], q1: NDArray[np.float64]) -> float:
    """Rotation angle between two attitudes, quaternions (w, x, y, z) (deg)."""
    c = min(1.0, abs(float(np.dot(q0, q1))))
    return math.degrees(2.0 * math.acos(c))


class OnboardJudge:
    """The vehicle's own verdict on each landing, from what it can know at rest.

    Call :meth:`observe` at the mission rate. A rest on target j starts when the vehicle
    disarms while the land detector says landed (during target j) and lasts until it arms
    again. Failures, with the thresholds of ``cfg.judge``:

    - the land detector left "landed" during the rest;
    - from ``onboard_settle_s`` after the disarm to the end of the rest (the "settled"
      rest): a ToF plane in less than half of the samples, or a pad whose median height over
      the fitted plane is farther than ``onboard_pad_contact_m`` from it (pad heights by the
      gear's kinematics at the commanded servo angle,
      :func:`qr01.control.leg_controller.pad_heights`);
    - tilt at the end of the rest (IMU attitude) not below ``max_tilt_at_rest_deg``;
    - over the settled rest: the attitude turned by more than ``onboard_max_turn_deg``, or
      the median ToF plane distance of its second half differs from that of its first half
      by more than ``onboard_max_plane_shift_m`` (sank, lifted, slid off);
    - a rest shorter than ``min_rest_frac`` of ``mission.rest_s``.

    Single ToF fits are noisy at rest (their normal scatters by ~5 deg, the pads by
    ~1-3 cm; the plane distance by ~2 mm), hence medians; the attitude is an IMU's
    (~0.01 deg), and a tip shows there rather than in the fitted normal.

    Parameters
    ----------
    cfg : VehicleConfig
    n_planes : int
    """

    def __init__(self, cfg: VehicleConfig, n_planes: int):
        from qr01.gear.linkage import LinkageGeometry

        self.cfg, j = cfg, cfg.judge
        self.geometry = LinkageGeometry.from_gear(cfg.gear)
        self.min_rest_s = j.min_rest_frac * cfg.mission.rest_s
        self.watches = [_RestWatch() for _ in range(n_planes)]
        self._resting_on: int | None = None
        self._flew_on: int | None = None

    def observe(
        self,
        time_s: float,
        target: int,
        armed: bool,
        landed: bool,
        odom: Any,
        leg: Any | None,
    ) -> None:
        """One instant.

        Parameters
        ----------
        time_s : float
        target : int
            The mission's current target (0-based).
        armed, landed : bool
            The autopilot's armed state and land detector.
        odom : Odometry
            The vehicle's estimate (only its attitude and, at touchdown, its speed are used).
        leg : LegOutput or None
            The newest leg-controller output (its plane estimate, body frame).
        """
        if armed:
            self._resting_on = None
            if 0 <= target < len(self.watches):
                self._flew_on = target  # a rest after this flight belongs to this target
                self._touchdown(self.watches[target], odom, leg)
        elif self._flew_on is not None and landed:
            self._resting_on, self._flew_on = self._flew_on, None
            self.watches[self._resting_on] = replace_watch(self.watches[self._resting_on], time_s)
        if self._resting_on is not None and not armed:
            self._rest_sample(self.watches[self._resting_on], time_s, landed, odom, leg)

    def _touchdown(self, w: _RestWatch, odom: Any, leg: Any | None) -> None:
        """The speed when the ToF first puts a pad on the plane."""
        d = leg.pad_distance_m if leg is not None else None
        if w.touchdown_speed is None and d is not None and d < self._contact_m:
            w.touchdown_speed = float(np.linalg.norm(odom.velocity_mps))

    @property
    def _contact_m(self) -> float:
        return self.cfg.judge.onboard_pad_contact_m

    def _rest_sample(
        self, w: _RestWatch, t: float, landed: bool, odom: Any, leg: Any | None
    ) -> None:
        w.end_t, w.samples = t, w.samples + 1
        w.not_landed += not landed
        q = np.asarray(odom.quat_wxyz, dtype=float)
        w.tilt_deg = math.degrees(odom.tilt_rad)
        if w.start_t is None or t - w.start_t < self.cfg.judge.onboard_settle_s:
            return
        w.settled += 1
        if w.quat0 is None:
            w.quat0 = q
        w.quat1 = q
        if leg is None or not leg.estimate.valid:
            return
        est = leg.estimate
        from qr01.control.leg_controller import pad_heights

        w.plane_m.append(float(est.distance_m))
        w.pads.append(
            pad_heights(self.geometry, self.cfg, leg.servo_target_rad, est.normal, est.point)
        )

    def verdict(self, j: int) -> Verdict:
        """The onboard outcome for plane ``j`` (0-based); ``slide_m`` is None (not observable)."""
        w = self.watches[j]
        if w.start_t is None or w.end_t is None:
            return Verdict(
                False, False, "never came to rest on the plane", (False, False), None,
                w.touchdown_speed, None, None,
            )  # fmt: skip
        jc = self.cfg.judge
        fails = []
        if w.not_landed:
            fails.append(f"land detector: not landed in {w.not_landed} of {w.samples} samples")
        on = (False, False)
        if 2 * len(w.pads) < max(1, w.settled):
            fails.append(f"a ToF plane in only {len(w.pads)} of {w.settled} samples at rest")
        else:
            left, right = (float(v) for v in np.median(np.asarray(w.pads), axis=0))
            on = (abs(left) < self._contact_m, abs(right) < self._contact_m)
            if not all(on):
                off = max(abs(left), abs(right))
                fails.append(f"a pad {off * 100:.1f} cm off the plane (ToF)")
            half = len(w.plane_m) // 2
            if half >= 2:
                shift = abs(np.median(w.plane_m[half:]) - np.median(w.plane_m[:half]))
                if shift > jc.onboard_max_plane_shift_m:
                    fails.append(f"the plane moved {shift * 100:.1f} cm under the ToF at rest")
        if not w.tilt_deg < jc.max_tilt_at_rest_deg:
            fails.append(f"tilt at rest {w.tilt_deg:.1f} deg")
        if w.quat0 is not None and w.quat1 is not None:
            turn = _angle_deg(w.quat0, w.quat1)
            if turn > jc.onboard_max_turn_deg:
                fails.append(f"turned {turn:.1f} deg at rest (IMU)")
        rest = w.end_t - w.start_t
        if rest < self.min_rest_s:
            fails.append(f"rest {rest:.1f} s shorter than {self.min_rest_s:.1f} s")
        return Verdict(
            True, not fails, "; ".join(fails) or None, on, w.tilt_deg, w.touchdown_speed,
            None, rest,
        )  # fmt: skip

    def outcomes(
        self,
        cfg: VehicleConfig,
        planes: Sequence[Any],
        attempts: Sequence[Attempt | None],
        *,
        interrupted: bool = False,
    ) -> list[LandingOutcome]:
        """Every plane's onboard verdict joined with the mission's record: a real flight's
        landings (the onboard verdict is the only one there is); ``interrupted`` as in
        :meth:`PhysicsJudge.outcomes`."""
        out = []
        for i, plane in enumerate(planes):
            v = self.verdict(i)
            out.append(landing_outcome(cfg, plane, v, attempts[i], v, interrupted=interrupted))
        return out


def replace_watch(w: _RestWatch, time_s: float) -> _RestWatch:
    """A fresh rest record that keeps the touchdown speed (a new rest on the same target)."""
    return _RestWatch(touchdown_speed=w.touchdown_speed, start_t=time_s)


@dataclass
class LandingOutcome:
    """One plane's result, as ``summary.json`` reports it (degrees: this is an edge)."""

    slope_deg: float
    aspect_deg: float
    est_slope_deg: float | None
    est_aspect_deg: float | None
    attempted: bool
    landed: bool
    failure: str | None
    pads_in_contact: tuple[bool, bool]
    tilt_at_rest_deg: float | None
    touchdown_speed_mps: float | None
    slide_m: float | None
    descent_time_s: float | None
    correctly_refused: bool | None = None
    interrupted: bool = False
    onboard_landed: bool | None = None
    onboard_failure: str | None = None


def _deg(v: float | None) -> float | None:
    return None if v is None else math.degrees(v)


def landing_outcome(
    cfg: VehicleConfig,
    plane: Any,
    verdict: Verdict,
    attempt: Attempt | None,
    onboard: Verdict | None = None,
    *,
    interrupted: bool = False,
    judge_untouched: bool = True,
) -> LandingOutcome:
    """The judge's verdict joined with what the mission did.

    Parameters
    ----------
    cfg : VehicleConfig
    plane : Plane
        The true plane (``slope_deg``, ``aspect_deg``).
    verdict : Verdict
    attempt : Attempt or None
        The mission's record (:class:`qr01.ports.Attempt`; over the device channel
        :meth:`~qr01.ports.Attempt.from_json` reads it), or None when the mission ran somewhere
        this process cannot see (a third-party client of ``qr01 sim serve``): then a plane the
        vehicle never rested on and that is beyond the gear's limit counts as refused.
    interrupted : bool
        The run was stopped by a signal: a plane whose attempt had not ended (still
        ``pending``), or with no record one the physics did not see landed (a PX4 session
        stopped before its mission reported), is ``attempted: false, interrupted: true``,
        not a failed landing.
    judge_untouched : bool
        False: with no record, a plane the vehicle never touched is not flown and not
        judged (``qr01 sim serve``: the client may have flown something else entirely).
    """
    a = attempt
    limit = max_landing_slope_deg(cfg)
    if interrupted and (
        a.outcome == AttemptOutcome.PENDING if a is not None else not verdict.landed
    ):
        return _unfinished(plane, verdict, a)
    if a is None and not verdict.touched and not judge_untouched:
        return _not_flown(plane)
    if a is None:
        refused = not verdict.came_to_rest and plane.slope_deg > limit
        outcome, reason = ("refused" if refused else "pending"), None
    else:
        refused, outcome, reason = a.outcome == AttemptOutcome.REFUSED, a.outcome.value, a.reason
    failure: str | None
    if a is not None and (refused or outcome == "aborted" or not verdict.came_to_rest):
        failure = f"{outcome}: {reason}" if reason else (verdict.failure or outcome)
    else:
        failure = verdict.failure
    descent = None
    if a is not None and a.touchdown_s is not None and a.descent_start_s is not None:
        descent = a.touchdown_s - a.descent_start_s
    return LandingOutcome(
        slope_deg=plane.slope_deg,
        aspect_deg=plane.aspect_deg % 360.0,
        est_slope_deg=_deg(a.est_slope_rad) if a is not None else None,
        est_aspect_deg=_deg(a.est_aspect_rad) if a is not None else None,
        attempted=not refused,
        landed=verdict.landed and not refused,
        failure=failure,
        pads_in_contact=verdict.pads_in_contact,
        tilt_at_rest_deg=verdict.tilt_at_rest_deg,
        touchdown_speed_mps=verdict.touchdown_speed_mps,
        slide_m=verdict.slide_m,
        descent_time_s=descent,
        correctly_refused=(plane.slope_deg > limit) if refused else None,
        onboard_landed=(onboard.landed and not refused) if onboard is not None else None,
        onboard_failure=onboard.failure if onboard is not None else None,
    )


def _unfinished(plane: Any, verdict: Verdict, a: Attempt | None) -> LandingOutcome:
    """A plane the run was stopped before finishing: no verdict on the landing."""
    return LandingOutcome(
        slope_deg=plane.slope_deg,
        aspect_deg=plane.aspect_deg % 360.0,
        est_slope_deg=_deg(a.est_slope_rad) if a is not None else None,
        est_aspect_deg=_deg(a.est_aspect_rad) if a is not None else None,
        attempted=False,
        landed=False,
        failure="interrupted before this plane's landing ended",
        pads_in_contact=verdict.pads_in_contact,
        tilt_at_rest_deg=None,
        touchdown_speed_mps=verdict.touchdown_speed_mps,
        slide_m=None,
        descent_time_s=None,
        interrupted=True,
    )


def _not_flown(plane: Any) -> LandingOutcome:
    """A plane neither the mission's record nor the physics says anything about: not
    attempted, and no refusal to judge (``correctly_refused`` None)."""
    return LandingOutcome(
        slope_deg=plane.slope_deg,
        aspect_deg=plane.aspect_deg % 360.0,
        est_slope_deg=None,
        est_aspect_deg=None,
        attempted=False,
        landed=False,
        failure=None,
        pads_in_contact=(False, False),
        tilt_at_rest_deg=None,
        touchdown_speed_mps=None,
        slide_m=None,
        descent_time_s=None,
    )


def verdict_agreement(
    physics: Sequence[dict[str, Any]], onboard: Sequence[dict[str, Any]]
) -> dict[str, Any]:
    """Whether the onboard verdict says what the physics says, plane by plane.

    Parameters
    ----------
    physics, onboard : sequence of dict
        ``landings`` of two summaries (or the same one's ``landed`` and ``onboard_landed``
        read as two): ``landed``, ``attempted`` and ``failure`` of each plane.

    Returns
    -------
    dict
        ``planes`` compared (attempted by both), ``agree``, and ``disagreements``: plane
        number, both verdicts and both failures.
    """
    n, agree, diff = 0, 0, []
    for i, (p, o) in enumerate(zip(physics, onboard, strict=False), start=1):
        if not (p.get("attempted") and o.get("attempted")) or o.get("landed") is None:
            continue
        n += 1
        if bool(p["landed"]) == bool(o["landed"]):
            agree += 1
            continue
        diff.append(
            {
                "plane": i,
                "physics_landed": bool(p["landed"]),
                "onboard_landed": bool(o["landed"]),
                "physics_failure": p.get("failure"),
                "onboard_failure": o.get("failure"),
            }
        )
    return {"planes": n, "agree": agree, "disagreements": diff}


def _onboard_view(landings: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [
        {
            "attempted": o["attempted"],
            "landed": o.get("onboard_landed"),
            "failure": o.get("onboard_failure"),
        }
        for o in landings
    ]


def run_success(landings: Sequence[LandingOutcome]) -> bool:
    """Every attempted landing landed, every refusal was correct, and no plane was left
    unfinished by an interrupt (a plane ``qr01 sim serve``'s client never flew,
    ``correctly_refused`` None and not interrupted, is not judged)."""
    return all(
        (o.landed if o.attempted else o.correctly_refused is not False) and not o.interrupted
        for o in landings
    )


def build_summary(
    landings: Sequence[LandingOutcome],
    *,
    source: str,
    gear: str,
    seed: int,
    sim_time_s: float,
    wall_time_s: float,
    time_split_s: dict[str, float] | None = None,
    interrupted: bool = False,
    aborted: str | None = None,
    events: Sequence[dict[str, Any]] = (),
    localization: dict[str, Any] | None = None,
    link: dict[str, Any] | None = None,
    devices: dict[str, Any] | None = None,
    onboard: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` / ``--json`` object of every run.

    Parameters
    ----------
    landings : sequence of LandingOutcome
    source : str
        What flew and what judged: ``"simulate"``, ``"sim serve"``, ``"fly"``.
    gear : str
        Gear model (``linkage``, ``kinematic``) or ``hardware``.
    seed : int
    sim_time_s, wall_time_s : float
        Mission clock and wall clock (s); equal within pacing on a real vehicle.
    time_split_s : dict, optional
        Where the wall time went (simulation only).
    interrupted : bool
        Stopped by a signal before the mission ended.
    aborted : str or None
        Why the run ended early (a lost link, a time limit), None if it ran to the end.
    events : sequence of dict
        What happened to the run itself, in order: ``t_s`` (the run's clock), ``unix_s``
        (wall clock) and ``what`` (e.g. the link loss and the gear's reaction).
    localization : dict, optional
        What the vehicle flew on when it was not the truth (simulation's estimator: mode,
        camera frames and poses, fused and rejected samples); the key is left out otherwise.
    link : dict, optional
        What the MAVLink link refused or ignored (``qr01 fly``: signing counts, messages from
        other systems); left out when there is no link.
    devices : dict, optional
        The loopback device channel's counts (datagrams sent, received, refused by reason;
        :meth:`qr01.hw.device_link.DeviceChannel.report`); left out without one.
    onboard : dict, optional
        The real-time loop's own account (``qr01 fly``): tick intervals, ToF frame ages and
        what the reader and log writer threads dropped; left out elsewhere.
    """
    rtf = sim_time_s / wall_time_s if wall_time_s > 0 else None
    extra = {} if localization is None else {"localization": localization}
    if link is not None:
        extra["link"] = link
    if devices is not None:
        extra["devices"] = devices
    if onboard is not None:
        extra["onboard"] = onboard
    rows = [asdict(o) for o in landings]
    if source != "fly" and any(o.onboard_landed is not None for o in landings):
        extra["onboard_verdict"] = verdict_agreement(rows, _onboard_view(rows))
    return {
        "landings": rows,
        "success": run_success(landings) and aborted is None,
        "source": source,
        "gear": gear,
        "seed": seed,
        "sim_time_s": sim_time_s,
        "wall_time_s": wall_time_s,
        "real_time_factor": rtf,
        "time_split_s": time_split_s or {},
        "interrupted": interrupted,
        "aborted": aborted,
        "events": list(events),
        **extra,
    }


@dataclass
class RunResult:
    """A whole mission run, simulated or flown: what the run folder is written from."""

    landings: list[LandingOutcome]
    sim_time_s: float
    wall_time_s: float
    series: dict[str, np.ndarray]
    gear: str
    seed: int
    time_split_s: dict[str, float]
    interrupted: bool = False
    source: str = "simulate"
    aborted: str | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    localization: dict[str, Any] | None = None
    link: dict[str, Any] | None = None
    devices: dict[str, Any] | None = None
    onboard: dict[str, Any] | None = None

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf

    @property
    def success(self) -> bool:
        """Every attempted landing landed and every refusal was correct."""
        return run_success(self.landings) and self.aborted is None

    def summary(self) -> dict[str, Any]:
        """The ``summary.json`` / ``--json`` object."""
        return build_summary(
            self.landings,
            source=self.source,
            gear=self.gear,
            seed=self.seed,
            sim_time_s=self.sim_time_s,
            wall_time_s=self.wall_time_s,
            time_split_s=self.time_split_s,
            interrupted=self.interrupted,
            aborted=self.aborted,
            events=self.events,
            localization=self.localization,
            link=self.link,
            devices=self.devices,
            onboard=self.onboard,
        )
