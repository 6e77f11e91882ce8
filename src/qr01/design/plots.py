"""Figures of the design study, written as PNG: the slope maps of the leg configurations
(thesis Figs 20-21) and the linkage study (Figs 26-30)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.gear.envelope import (
    case1_best_gamma,
    case1_slope_map,
    case2_eq9_slope_map,
    case2_max_slope,
    case2_slope_map,
    select_shortest_legs,
)
from qr01.gear.linkage import LinkageGeometry, family, forward, inverse, thesis_polyfits

if TYPE_CHECKING:
    from matplotlib.figure import Figure

DEG = 180.0 / math.pi


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_family(geom: LinkageGeometry, out: Path) -> Path:
    """Fig. 27: coupler y and lever z against crank x for the configured b and d."""
    x = np.linspace(0.005, 0.04, 400)
    y, z = family(geom.pivot_spacing_m, geom.pivot_height_m, x)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    for a, v, name in ((ax[0], y, "coupler y"), (ax[1], z, "lever z")):
        a.plot(x * 1e3, v * 1e3, label="eq 16 family")
        a.set_xlabel("crank x [mm]")
        a.set_ylabel(f"{name} [mm]")
        a.grid(alpha=0.3)
    ax[0].plot(geom.crank_m * 1e3, geom.coupler_m * 1e3, "o", color="C3", label="chosen")
    ax[1].plot(geom.crank_m * 1e3, geom.lever_m * 1e3, "o", color="C3", label="chosen")
    ax[0].plot(25.0, 51.4, "x", color="k", label="thesis (inconsistent)")
    ax[1].plot(25.0, 38.5, "x", color="k", label="thesis (inconsistent)")
    ax[0].legend(fontsize=8)
    fig.suptitle(
        f"Linkage family (eq 16), b = {geom.pivot_spacing_m * 1e3:.1f} mm, "
        f"d = {geom.pivot_height_m * 1e3:.2f} mm"
    )
    return _save(fig, out / "linkage_family.png")


def plot_forward(geom: LinkageGeometry, servo_limit_rad: float, out: Path) -> Path:
    """Fig. 29: leg angles and contact-line angle against servo angle, with the polyfits."""
    g = np.linspace(-servo_limit_rad, servo_limit_rad, 361)
    pose = forward(geom, g)
    fits = thesis_polyfits(geom, servo_limit_rad)
    rows = (
        ("contact line theta", pose.contact_rad, fits.contact, fits.contact_max_err, "linear"),
        ("left leg alpha", pose.left_leg_rad, fits.left_leg, fits.left_leg_max_err, "cubic"),
        ("right leg beta", pose.right_leg_rad, fits.right_leg, fits.right_leg_max_err, "cubic"),
    )
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for a, (name, exact, coef, err, kind) in zip(ax, rows, strict=True):
        a.plot(g * DEG, exact * DEG, label="exact")
        a.plot(g * DEG, np.polyval(coef, g) * DEG, "--", label=f"{kind} fit")
        a.set_title(f"{name}: fit max error {err * DEG:.2f} deg", fontsize=10)
        a.set_xlabel("servo angle gamma [deg]")
        a.set_ylabel("[deg]")
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    return _save(fig, out / "linkage_forward.png")


def plot_inverse(
    geom: LinkageGeometry, servo_limit_rad: float, design_slope_rad: float, out: Path
) -> Path:
    """Fig. 30: servo angle against contact-line angle, exact and the thesis's linear fit."""
    lo, hi = forward(geom, [-servo_limit_rad, servo_limit_rad]).contact_rad
    t = np.linspace(lo, hi, 361)
    g = inverse(geom, t, servo_limit_rad)
    fits = thesis_polyfits(geom, servo_limit_rad)
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(t * DEG, g * DEG, label="exact inverse")
    ax.plot(
        t * DEG,
        np.polyval(fits.servo_from_contact, t) * DEG,
        "--",
        label=f"linear fit (max err {fits.servo_from_contact_max_err * DEG:.2f} deg)",
    )
    if lo <= design_slope_rad <= hi:  # beyond the linkage's reach there is no servo angle
        g_design = float(inverse(geom, design_slope_rad, servo_limit_rad))
        ax.plot(
            design_slope_rad * DEG,
            g_design * DEG,
            "o",
            color="C3",
            label=f"design slope {design_slope_rad * DEG:.0f} deg -> servo {g_design * DEG:.1f}",
        )
    ax.set_xlabel("contact-line angle theta [deg]")
    ax.set_ylabel("servo angle gamma [deg]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out / "linkage_inverse.png")


def plot_mechanism(geom: LinkageGeometry, servo_deg: tuple[float, ...], out: Path) -> Path:
    """The mechanism drawn at a few servo angles (gear frame, seen from behind)."""
    fig, axes = plt.subplots(1, len(servo_deg), figsize=(3.2 * len(servo_deg), 3.4))
    D, E = geom.pivots
    for ax, s in zip(np.atleast_1d(axes), servo_deg, strict=True):
        p = forward(geom, math.radians(s))
        A = p.crank_pin
        ax.plot([0, A[0]], [0, A[1]], "-", color="C1", lw=3, label="crank")
        for pin in (p.left_pin, p.right_pin):
            ax.plot([A[0], pin[0]], [A[1], pin[1]], "-", color="C2", lw=2)
        for piv, pad in ((D, p.left_pad), (E, p.right_pad)):
            ax.plot([piv[0], pad[0]], [piv[1], pad[1]], "-", color="C0", lw=3)
            ax.plot(*pad, "o", color="k", ms=7)
        ax.plot([p.left_pad[0], p.right_pad[0]], [p.left_pad[1], p.right_pad[1]], ":", color="C3")
        ax.plot(0, 0, "s", color="k")
        ax.set_title(
            f"servo {s:+.0f} deg, theta {math.degrees(float(p.contact_rad)):+.1f} deg", fontsize=9
        )
        ax.set_aspect("equal")
        ax.set_xlim(-0.14, 0.14)
        ax.set_ylim(-0.13, 0.06)
        ax.grid(alpha=0.3)
        ax.set_xlabel("right [m]")
    return _save(fig, out / "linkage_poses.png")


def plot_slope_maps(cfg: VehicleConfig, out_dir: Path) -> list[Path]:
    """Write the slope maps of Figs 21-22 as PNG, with the design point and the target contour.

    ``envelope_l_b.png``: case 2 over (l, b) at the configured d (thesis Fig 22), with eq 9
    alone dashed and the line d = b + 2l below which collision binds.
    ``envelope_l_d.png``: case 1 at its best gamma and case 2 at the configured b, over (l, d).

    Parameters
    ----------
    cfg : VehicleConfig
    out_dir : Path
        Created if missing.

    Returns
    -------
    list of Path
        The two files written.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        _plot_envelope_l_b(cfg, out_dir / "envelope_l_b.png"),
        _plot_envelope_l_d(cfg, out_dir / "envelope_l_d.png"),
    ]


_SLOPE_LEVELS_DEG = np.arange(0.0, 47.5, 2.5)


def _leg_axis_m() -> NDArray[np.float64]:
    """The leg lengths l both maps span (m)."""
    return np.linspace(0.01, 0.20, 191)


def _mark_design(ax: Any, x_m: float, y_m: float, text: str) -> None:
    """The design point as a red star with its label (axes in mm)."""
    ax.plot(x_m * 1e3, y_m * 1e3, "r*", ms=14)
    ax.annotate(
        text,
        (x_m * 1e3, y_m * 1e3),
        (8, 8),
        textcoords="offset points",
        color="r",
        bbox={"fc": "w", "ec": "none", "alpha": 0.7},
    )


def _plot_envelope_l_b(cfg: VehicleConfig, path: Path) -> Path:
    """Fig 22: case 2's maximum slope over (l, b) at the configured footprint d."""
    leg, b, d = cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m
    target_deg = cfg.design.target_slope_deg
    slope_deg = case2_max_slope(leg, b, d).max_slope_deg
    l_ax, b_ax = _leg_axis_m(), np.linspace(0.0, 0.15, 151)
    L, B = np.meshgrid(l_ax, b_ax)
    fig, ax = plt.subplots(figsize=(7.0, 5.2), constrained_layout=True)
    m = case2_slope_map(L, B, d)
    cs = ax.contourf(L * 1e3, B * 1e3, np.degrees(m), levels=_SLOPE_LEVELS_DEG)
    fig.colorbar(cs, ax=ax, label="max slope (deg)")
    _target_contour(ax, L, B, m, target_deg, "k", "-")
    _target_contour(ax, L, B, case2_eq9_slope_map(L, B), target_deg, "w", "--")
    ax.plot(0.5 * (d - b_ax) * 1e3, b_ax * 1e3, "r:", lw=1.5)
    sel = select_shortest_legs(math.radians(target_deg), d, [b])
    ax.plot(sel.leg_m * 1e3, b * 1e3, "o", mfc="none", mec="k", ms=8)
    _mark_design(ax, leg, b, f"design l={leg * 1e3:.0f}, b={b * 1e3:.0f} mm: {slope_deg:.1f} deg")
    ax.set(
        xlim=(l_ax[0] * 1e3, l_ax[-1] * 1e3),
        ylim=(0.0, b_ax[-1] * 1e3),
        xlabel="leg length l (mm)",
        ylabel="pivot spacing b (mm)",
        title=f"Case 2 max slope, footprint d = {d * 1e3:.0f} mm\n"
        f"solid: {target_deg:.0f} deg; dashed: {target_deg:.0f} deg by eq 9 alone; "
        "dotted: d = b + 2l (collision binds left of it);\n"
        f"circle: shortest l for {target_deg:.0f} deg at b = {b * 1e3:.0f} mm",
    )
    ax.title.set_fontsize(9)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _plot_envelope_l_d(cfg: VehicleConfig, path: Path) -> Path:
    """Fig 21 as (l, d): case 1 at its best gamma beside case 2 at the configured b."""
    leg, b, d = cfg.gear.leg_m, cfg.gear.pivot_spacing_m, cfg.body.footprint_m
    target_deg = cfg.design.target_slope_deg
    l_ax, d_ax = _leg_axis_m(), np.linspace(0.10, 0.50, 161)
    L, D = np.meshgrid(l_ax, d_ax)
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.8), sharey=True, constrained_layout=True)
    panels = (
        (
            case1_slope_map(L, D),
            "Case 1 at the best leg angle\ndotted: l = d/2 (no collision above)",
            2.0 * l_ax,
            case1_best_gamma(leg, d)[1].max_slope_deg,
        ),
        (
            case2_slope_map(L, b, D),
            f"Case 2, b = {b * 1e3:.0f} mm\ndotted: d = b + 2l (collision binds above)",
            b + 2.0 * l_ax,
            case2_max_slope(leg, b, d).max_slope_deg,
        ),
    )
    for ax, (m, title, line, slope) in zip(axes, panels, strict=True):
        cs = ax.contourf(L * 1e3, D * 1e3, np.degrees(m), levels=_SLOPE_LEVELS_DEG)
        _target_contour(ax, L, D, m, target_deg, "k", "-")
        ax.plot(l_ax * 1e3, line * 1e3, "r:", lw=1.5)
        _mark_design(ax, leg, d, f"l={leg * 1e3:.0f}, d={d * 1e3:.0f} mm: {slope:.1f} deg")
        ax.set(
            xlim=(l_ax[0] * 1e3, l_ax[-1] * 1e3),
            ylim=(d_ax[0] * 1e3, d_ax[-1] * 1e3),
            xlabel="leg length l (mm)",
            title=title + f"; solid: {target_deg:.0f} deg",
        )
        ax.title.set_fontsize(9)
    axes[0].set_ylabel("footprint d (mm)")
    fig.colorbar(cs, ax=axes, label="max slope (deg)")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _target_contour(
    ax: Any,
    X: NDArray[np.float64],
    Y: NDArray[np.float64],
    slope_rad: NDArray[np.float64],
    target_deg: float,
    color: str,
    style: str,
) -> None:
    """Draw the target-slope contour of a map (axes in mm)."""
    ax.contour(
        X * 1e3,
        Y * 1e3,
        np.degrees(slope_rad),
        levels=[target_deg],
        colors=color,
        linestyles=style,
        linewidths=2.0,
    )
