"""Figures of the linkage study (thesis Figs 26-30), written as PNG."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from qr01.gear.linkage import LinkageGeometry, family, forward, inverse, thesis_polyfits

DEG = 180.0 / math.pi


def _save(fig: plt.Figure, path: Path) -> Path:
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
    g_design = float(inverse(geom, design_slope_rad, servo_limit_rad))
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.plot(t * DEG, g * DEG, label="exact inverse")
    ax.plot(
        t * DEG,
        np.polyval(fits.servo_from_contact, t) * DEG,
        "--",
        label=f"linear fit (max err {fits.servo_from_contact_max_err * DEG:.2f} deg)",
    )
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
