"""The design study as one run: numbers, figures and a Markdown summary (``qr01 design``)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from qr01.config import VehicleConfig
from qr01.design import plots
from qr01.gear import envelope, mass
from qr01.gear.linkage import LinkageGeometry, contact_range, forward, inverse, thesis_polyfits

SAMPLE_SERVO_DEG = tuple(range(-90, 91, 15))


def linkage_summary(cfg: VehicleConfig) -> dict[str, Any]:
    """Linkage numbers for ``qr01 design --json`` (angles in degrees)."""
    geom = LinkageGeometry.from_gear(cfg.gear)
    limit = math.radians(cfg.servo.range_deg)
    fits = thesis_polyfits(geom, limit)
    pose = forward(geom, np.radians(SAMPLE_SERVO_DEG))
    design = math.radians(cfg.design.target_slope_deg)
    lo, hi = contact_range(geom, limit)
    reachable = lo <= -design and design <= hi
    servo_design = math.degrees(float(inverse(geom, design, limit))) if reachable else None
    return {
        "geometry": geom.as_dict(),
        "theta_at_servo_limits_deg": [math.degrees(lo), math.degrees(hi)],
        "theta_linear_fit_max_error_deg": math.degrees(fits.contact_max_err),
        "servo_linear_fit_max_error_deg": math.degrees(fits.servo_from_contact_max_err),
        "left_leg_cubic_fit_max_error_deg": math.degrees(fits.left_leg_max_err),
        "right_leg_cubic_fit_max_error_deg": math.degrees(fits.right_leg_max_err),
        "design_slope_deg": cfg.design.target_slope_deg,
        "servo_deg_for_design_slope": servo_design,
        "samples": [
            {
                "servo_deg": float(s),
                "alpha_deg": math.degrees(float(a)),
                "beta_deg": math.degrees(float(b)),
                "theta_deg": math.degrees(float(t)),
            }
            for s, a, b, t in zip(
                SAMPLE_SERVO_DEG,
                pose.left_leg_rad,
                pose.right_leg_rad,
                pose.contact_rad,
                strict=True,
            )
        ],
    }


def design_summary(cfg: VehicleConfig) -> dict[str, Any]:
    """Every number of the design study, JSON-ready."""
    return {
        "vehicle": cfg.name,
        "mass_properties": mass.summary_dict(cfg),
        "envelope": envelope.envelope_summary(cfg),
        "linkage": linkage_summary(cfg),
    }


def write_figures(cfg: VehicleConfig, out: Path) -> list[Path]:
    """All design figures as PNG in ``out``."""
    geom = LinkageGeometry.from_gear(cfg.gear)
    limit = math.radians(cfg.servo.range_deg)
    paths = list(plots.plot_slope_maps(cfg, out))
    paths += [
        plots.plot_family(geom, out),
        plots.plot_forward(geom, limit, out),
        plots.plot_inverse(geom, limit, math.radians(cfg.design.target_slope_deg), out),
        plots.plot_mechanism(geom, (-90.0, -45.0, 0.0, 45.0, 90.0), out),
    ]
    return paths


def _matrix_md(m: list[list[float]]) -> str:
    rows = ["| | x | y | z |", "|---|---:|---:|---:|"]
    for axis, row in zip("xyz", m, strict=True):
        rows.append(f"| {axis} | " + " | ".join(f"{v:,.0f}" for v in row) + " |")
    return "\n".join(rows)


def write_markdown(summary: dict[str, Any], figures: list[Path], out: Path) -> Path:
    """``design.md``: the tables of the design study with links to its figures."""
    mp, env, lk = summary["mass_properties"], summary["envelope"], summary["linkage"]
    geo = lk["geometry"]
    lines = [
        f"# QR01 design study: {summary['vehicle']}",
        "",
        "## Landing envelope (thesis 3.1)",
        f"- case 2 max slope for l = {geo['leg_m'] * 1e3:.1f} mm, "
        f"b = {geo['pivot_spacing_m'] * 1e3:.1f} mm: **{env['case2_max_slope_deg']:.2f} deg**, "
        f"binding limit: {env['binding_limit']}",
        "",
        "## Linkage (thesis 3.2-3.3)",
        "| parameter | value |",
        "|---|---:|",
        *[f"| {k} | {v if isinstance(v, str) else f'{v * 1e3:.3f} mm'} |" for k, v in geo.items()],
        "",
        f"- contact-line angle at the servo limits: {lk['theta_at_servo_limits_deg'][0]:.2f} / "
        f"{lk['theta_at_servo_limits_deg'][1]:.2f} deg",
        f"- thesis's linear fit theta(gamma): max error "
        f"{lk['theta_linear_fit_max_error_deg']:.2f} deg; inverse gamma(theta): "
        f"{lk['servo_linear_fit_max_error_deg']:.2f} deg (QR01 uses the exact inverse)",
        f"- design slope {lk['design_slope_deg']:.0f} deg needs servo angle "
        + (
            "(beyond the linkage's reach)"
            if lk["servo_deg_for_design_slope"] is None
            else f"{lk['servo_deg_for_design_slope']:.2f} deg"
        ),
        "",
        "| servo [deg] | alpha [deg] | beta [deg] | theta [deg] |",
        "|---:|---:|---:|---:|",
        *[
            f"| {s['servo_deg']:.0f} | {s['alpha_deg']:.2f} | {s['beta_deg']:.2f} | "
            f"{s['theta_deg']:.2f} |"
            for s in lk["samples"]
        ],
        "",
        "## Mass properties (thesis 4.1.2, Table 1)",
        f"- Table 1 total: **{mp['table1_total_mass_g']:.2f} g**; the thesis reports "
        f"{mp['thesis_total_mass_g']:.0f} g (eq 36), which rows 1-14 of Table 1 reproduce "
        "(483.24 g, every inertia element within rounding; see docs/design.md)",
        f"- centre of mass (CAD frame): {', '.join(f'{v:.2f}' for v in mp['com_mm'])} mm",
        "",
        "Inertia about the CAD origin [g mm^2]:",
        "",
        _matrix_md(mp["inertia_origin_gmm2"]),
        "",
        "Inertia about the centre of mass [g mm^2]:",
        "",
        _matrix_md(mp["inertia_com_gmm2"]),
        "",
        "## Figures",
        *[f"![{p.stem}]({p.name})" for p in figures],
        "",
    ]
    path = out / "design.md"
    path.write_text("\n".join(lines))
    return path


def run(cfg: VehicleConfig, out: Path) -> dict[str, Any]:
    """Compute, plot and write the design study into ``out``; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    summary = design_summary(cfg)
    figures = write_figures(cfg, out)
    write_markdown(summary, figures, out)
    return summary
