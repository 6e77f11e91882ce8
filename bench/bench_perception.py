"""Plane-fit accuracy and speed on seeded synthetic VL53L5CX frames.

    .venv/bin/python bench/bench_perception.py [--quick] [--out docs/img] [--seed 0]

Frames: the default QAV250 sensor (45 deg, 8x8, radial ranges, mount from the config) over a
plane at a vertical height H below the sensor, slope uniform in [5, 30] deg (the design target
is 25 deg), aspect uniform in [0, 360). Each zone's reported range is its ray-plane distance
plus the noise model below, rounded to whole mm (the driver's int16), status 5.

Noise model (assumed; ST DS13754, the VL53L5CX datasheet): ranging accuracy of about +-15 mm
from 20 to 200 mm and +-5 % from 200 mm to 4 m (8x8, typical conditions), read here as a 2-sigma
envelope of independent zone errors: sigma(r) = max(7.5 mm, 2.5 % r), Gaussian, no bias. The
figures are as we recall them from the datasheet's accuracy table; this session could not
fetch the PDF to re-check them, so treat them as the assumption they are (a
``--sigma-floor-mm`` / ``--sigma-rel`` override is provided).

Outliers (status still 5, as the sensor reports them): a fraction f of the zones, half of them
a contiguous block beyond the plane's edge seeing level floor 0.2-0.8 m further down, half
scattered zones with multipath or leg returns, range x U(0.3, 0.85).

Methods: ``svd`` (the thesis's centroid + SVD, this package), ``robust`` (LMedS + least-squares
refit, this package), ``open3d`` (``PointCloud.segment_plane``, RANSAC, threshold 3 sigma(H),
200 iterations, seeded) when ``import open3d`` works. The reference line is the first-order
bound of SPEC 9 from the true geometry: sigma_perp^2 sum_k (g . v_k)^2 / S_k^2 with
sigma_perp the mean perpendicular noise of the valid zones.

Timing: the whole frame-to-estimate path (``ToFFrame.from_arrays`` from driver-like integer
arrays, validity, cached leg shadows, points, fit, slope/aspect/covariance) per frame, against
the seed's plain path measured in the same run: the thesis's point formula
(r sin a, r sin b, -r cos a cos b) on the zones under the 3.5 m gate and numpy's SVD of the
centred points.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import numpy as np

from qr01.config import load_config
from qr01.perception import ToFFrame, ZoneGeometry, estimate_plane
from qr01.perception.shadows import shadow_model

HEIGHTS_M = (0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5)
OUTLIER_FRACTIONS = (0.0, 0.1, 0.2, 0.3)


# ---------------------------------------------------------------- synthetic frames


def upward_normal(slope_rad: float, aspect_rad: float) -> np.ndarray:
    return np.array(
        [
            math.sin(slope_rad) * math.cos(aspect_rad),
            math.sin(slope_rad) * math.sin(aspect_rad),
            math.cos(slope_rad),
        ]
    )


def true_ranges(geom: ZoneGeometry, n: np.ndarray, height_m: float) -> np.ndarray:
    """Radial ray-plane distances (m) for the plane through the point H below the sensor."""
    denom = geom.rays_body @ n
    t = np.full(geom.n_zones, np.inf)
    hit = denom < 0
    t[hit] = -height_m * n[2] / denom[hit]
    return t


def sigma_model(r: np.ndarray, floor_m: float, rel: float) -> np.ndarray:
    return np.maximum(floor_m, rel * r)


def make_frame(geom, rng, height_m, frac, floor_m, rel):
    """One noisy frame: (distance_mm int array, status array, truth dict)."""
    slope = math.radians(rng.uniform(5.0, 30.0))
    aspect = rng.uniform(0.0, 2.0 * math.pi)
    n = upward_normal(slope, aspect)
    r_true = true_ranges(geom, n, height_m)
    sig = sigma_model(np.where(np.isfinite(r_true), r_true, 0.0), floor_m, rel)
    r = r_true + rng.normal(0.0, 1.0, geom.n_zones) * sig
    outliers = np.zeros(geom.n_zones, bool)
    k = round(frac * geom.n_zones)
    if k:
        k_edge = k // 2
        # contiguous block beyond the plane's edge: the zones furthest along a random direction
        u = rng.normal(size=2)
        score = geom.alpha_rad * u[0] + geom.beta_rad * u[1]
        edge = np.argsort(score)[geom.n_zones - k_edge :]
        depth = height_m + rng.uniform(0.2, 0.8)
        r[edge] = depth / -geom.rays_body[edge, 2] * (1 + rng.normal(0, rel, len(edge)))
        rest = np.setdiff1d(np.arange(geom.n_zones), edge)
        scattered = rng.choice(rest, k - k_edge, replace=False)
        r[scattered] = r_true[scattered] * rng.uniform(0.3, 0.85, len(scattered))
        outliers[edge] = outliers[scattered] = True
    mm = np.where(np.isfinite(r) & (r < 30.0), np.round(r * 1000.0), 0).astype(np.int16)
    status = np.where(np.isfinite(r_true), 5, 255).astype(np.uint8)
    truth = {
        "slope": slope,
        "aspect": aspect,
        "normal": n,
        "r_true": r_true,
        "sigma": sig,
        "outliers": outliers,
    }
    return mm, status, truth


def first_order_slope_aspect_std(geom, truth, gate_m):
    """SPEC 9 bound from the true geometry of the zones that pass the gate (rad)."""
    r = truth["r_true"]
    use = np.isfinite(r) & (r <= gate_m) & ~truth["outliers"]
    if use.sum() < 3:
        return math.nan, math.nan
    n = truth["normal"]
    pts = geom.origin_body_m + r[use, None] * geom.rays_body[use]
    _, s, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
    sig_perp2 = float(np.mean((truth["sigma"][use] * (geom.rays_body[use] @ n)) ** 2))
    # gradients of slope and aspect w.r.t. the normal (same algebra as the estimator's)
    c = n[2]
    d = c * n - np.array([0.0, 0.0, 1.0])
    gs = d / np.linalg.norm(d)
    rho2 = d[0] ** 2 + d[1] ** 2
    J = np.array([-d[1], d[0], 0.0]) / rho2
    ga = (J @ n) * np.array([0.0, 0.0, 1.0]) + c * J
    w = sig_perp2 / s[:2] ** 2
    v = vt[:2]
    return math.sqrt(np.sum(w * (v @ gs) ** 2)), math.sqrt(np.sum(w * (v @ ga) ** 2))


# ---------------------------------------------------------------- methods


class SeedPlainSVD:
    """The seed's path (thesis 4.2.5.1-2), vectorised: gate, thesis point formula, SVD."""

    def __init__(self, geom: ZoneGeometry, gate_m: float, valid_status=(5, 9)):
        n = geom.zones_per_side
        leftlim, stepang = geom.left_limit_rad, geom.step_rad
        rows, cols = np.divmod(np.arange(n * n), n)
        a, b = leftlim + stepang * rows, leftlim + stepang * cols
        self.unit = np.stack([np.sin(a), np.sin(b), -np.cos(a) * np.cos(b)], axis=1)
        self.gate = gate_m
        self.status_ok = np.zeros(256, bool)
        self.status_ok[list(valid_status)] = True

    def __call__(self, distance_mm, status):
        r = np.asarray(distance_mm, dtype=float) * 1e-3
        keep = self.status_ok[np.asarray(status)] & (r > 0) & (r <= self.gate)
        if keep.sum() < 3:
            return None
        pts = r[keep, None] * self.unit[keep]
        _, _, vt = np.linalg.svd(pts - pts.mean(axis=0))
        n = vt[2] if vt[2, 2] > 0 else -vt[2]
        return slope_aspect(n)


def slope_aspect(n):
    return math.atan2(math.hypot(n[0], n[1]), n[2]), math.atan2(n[1], n[0]) % (2 * math.pi)


def try_open3d():
    try:
        import open3d as o3d
    except Exception as err:  # ImportError, or a missing shared library (libusb)
        return None, f"{type(err).__name__}: {err}"
    return o3d, None


class Open3DPlane:
    def __init__(self, o3d, geom: ZoneGeometry, gate_m: float, seed: int):
        self.o3d, self.geom, self.gate = o3d, geom, gate_m
        o3d.utility.random.seed(seed)

    def __call__(self, distance_mm, status, threshold_m):
        r = np.asarray(distance_mm, dtype=float) * 1e-3
        keep = (np.asarray(status) == 5) & (r > 0) & (r <= self.gate)
        if keep.sum() < 3:
            return None
        pts = self.geom.origin_body_m + r[keep, None] * self.geom.rays_body[keep]
        pc = self.o3d.geometry.PointCloud()
        pc.points = self.o3d.utility.Vector3dVector(pts)
        model, _ = pc.segment_plane(distance_threshold=threshold_m, ransac_n=3, num_iterations=200)
        n = np.asarray(model[:3], dtype=float)
        n /= np.linalg.norm(n)
        return slope_aspect(n if n[2] > 0 else -n)


# ---------------------------------------------------------------- accuracy


def angle_err(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def run_accuracy(cfg, geom, trials, seed, floor_m, rel, o3d):
    methods = ["svd", "robust"] + (["open3d"] if o3d else [])
    shadows = shadow_model(cfg)
    peer = Open3DPlane(o3d, geom, cfg.tof.gate_m, seed) if o3d else None
    rows = []
    for fi, frac in enumerate(OUTLIER_FRACTIONS):
        for hi, h in enumerate(HEIGHTS_M):
            rng = np.random.default_rng([seed, fi, hi])
            err = {m: {"slope": [], "aspect": [], "none": 0} for m in methods}
            bound_s, bound_a = [], []
            for _ in range(trials):
                mm, status, truth = make_frame(geom, rng, h, frac, floor_m, rel)
                bs, ba = first_order_slope_aspect_std(geom, truth, cfg.tof.gate_m)
                bound_s.append(bs)
                bound_a.append(ba)
                frame = ToFFrame.from_arrays(mm, status)
                for m in methods:
                    if m == "open3d":
                        thr = 3.0 * float(sigma_model(np.array([h]), floor_m, rel)[0])
                        res = peer(mm, status, thr)
                    else:
                        est = estimate_plane(
                            frame, geom, cfg, servo_rad=0.0, method=m, shadows=shadows
                        )
                        res = (
                            (math.radians(est.slope_deg), math.radians(est.aspect_deg))
                            if est.valid
                            else None
                        )
                    if res is None:
                        err[m]["none"] += 1
                        continue
                    err[m]["slope"].append(abs(res[0] - truth["slope"]))
                    err[m]["aspect"].append(angle_err(res[1], truth["aspect"]))
            for m in methods:
                s, a = np.degrees(err[m]["slope"]), np.degrees(err[m]["aspect"])
                rows.append(
                    {
                        "outliers": frac,
                        "height_m": h,
                        "method": m,
                        "slope_rms_deg": float(np.sqrt(np.mean(s**2))) if len(s) else None,
                        "slope_median_deg": float(np.median(s)) if len(s) else None,
                        "aspect_rms_deg": float(np.sqrt(np.mean(a**2))) if len(a) else None,
                        "no_estimate": err[m]["none"] / trials,
                        "bound_slope_deg": float(
                            np.degrees(np.sqrt(np.nanmean(np.square(bound_s))))
                        ),
                        "bound_aspect_deg": float(
                            np.degrees(np.sqrt(np.nanmean(np.square(bound_a))))
                        ),
                    }
                )
    return rows


# ---------------------------------------------------------------- speed


def run_timing(cfg, geom, n_frames, seed, floor_m, rel, o3d, repeats=5):
    rng = np.random.default_rng([seed, 99])
    frames = [
        make_frame(geom, rng, HEIGHTS_M[i % len(HEIGHTS_M)], 0.2 * (i % 2), floor_m, rel)[:2]
        for i in range(n_frames)
    ]
    seed_fn = SeedPlainSVD(geom, cfg.tof.gate_m)
    shadows = shadow_model(cfg)  # as the leg controller keeps it
    estimate_plane(ToFFrame.from_arrays(*frames[0]), geom, cfg, 0.0, shadows=shadows)  # warm

    def ours(method):
        def go():
            for mm, st in frames:
                frame = ToFFrame.from_arrays(mm, st)
                estimate_plane(frame, geom, cfg, 0.0, method, shadows=shadows)

        return go

    def seed_path():
        for mm, st in frames:
            seed_fn(mm, st)

    cases = {"seed plain SVD": seed_path, "svd": ours("svd"), "robust": ours("robust")}
    if o3d:
        peer = Open3DPlane(o3d, geom, cfg.tof.gate_m, seed)

        def o3d_path():
            for mm, st in frames:
                peer(mm, st, 0.05)

        cases["open3d"] = o3d_path
    out = {}
    for name, fn in cases.items():
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        out[name] = best / n_frames * 1e6
    return out


def seed_formula_bias(geom, slope_deg=25.0):
    """Slope error (deg) of the seed's point formula on noise-free frames of our ray model."""
    fn = SeedPlainSVD(geom, 3.5)
    errs = []
    for aspect in np.linspace(0, 2 * math.pi, 16, endpoint=False):
        n = upward_normal(math.radians(slope_deg), aspect)
        r = true_ranges(geom, n, 1.0)
        res = fn(np.round(r * 1e6) / 1e3, np.full(64, 5))
        errs.append(abs(math.degrees(res[0]) - slope_deg))
    return float(np.max(errs))


# ---------------------------------------------------------------- report


def plot(rows, bound_ref, out_dir: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    styles = {"svd": ("C0", "o"), "robust": ("C1", "s"), "open3d": ("C2", "^")}
    methods = [m for m in styles if any(r["method"] == m for r in rows)]
    paths = []
    for key, label, fname in (
        ("slope", "slope error, RMS (deg)", "perception_slope_error.png"),
        ("aspect", "aspect error, RMS (deg)", "perception_aspect_error.png"),
    ):
        fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
        for ax, frac in zip(axes, (0.0, 0.2), strict=True):
            sel = [r for r in rows if r["outliers"] == frac]
            for m in methods:
                pts = [(r["height_m"], r[f"{key}_rms_deg"]) for r in sel if r["method"] == m]
                c, mk = styles[m]
                ax.plot(*zip(*pts, strict=True), color=c, marker=mk, label=m)
            b = [(r["height_m"], r[f"bound_{key}_deg"]) for r in sel if r["method"] == "svd"]
            ax.plot(*zip(*b, strict=True), "k--", label="first-order bound (SPEC 9)")
            ax.set_yscale("log")
            ax.set_xlabel("height of the sensor above the plane (m)")
            ax.set_title(f"{'clean frames' if frac == 0 else f'{frac:.0%} outlier zones'}")
            ax.grid(True, which="both", alpha=0.3)
        axes[0].set_ylabel(label)
        axes[0].legend()
        fig.suptitle(f"VL53L5CX 8x8, 45 deg, slope 5-30 deg: {key} error vs height")
        fig.tight_layout()
        p = out_dir / fname
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # error vs outlier fraction at one height
    fig, ax = plt.subplots(figsize=(5.5, 4))
    h0 = 1.5
    for m in methods:
        pts = [
            (100 * r["outliers"], r["slope_rms_deg"])
            for r in rows
            if r["method"] == m and r["height_m"] == h0
        ]
        c, mk = styles[m]
        ax.plot(*zip(*pts, strict=True), color=c, marker=mk, label=m)
    ax.axhline(bound_ref, color="k", ls="--", label="first-order bound, clean")
    ax.set_yscale("log")
    ax.set_xlabel("outlier zones (%)")
    ax.set_ylabel("slope error, RMS (deg)")
    ax.set_title(f"slope error vs outliers at {h0} m")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    p = out_dir / "perception_outliers.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def markdown(rows, timing, meta):
    methods = sorted({r["method"] for r in rows}, key=["svd", "robust", "open3d"].index)
    lines = [
        "| outliers | height (m) | bound | "
        + " | ".join(f"{m} slope" for m in methods)
        + " | "
        + " | ".join(f"{m} aspect" for m in methods)
        + " | no estimate (svd/robust) |",
        "|" + "---|" * (3 + 2 * len(methods) + 1),
    ]
    key = {(r["outliers"], r["height_m"], r["method"]): r for r in rows}
    for frac in OUTLIER_FRACTIONS:
        for h in HEIGHTS_M:
            base = key[(frac, h, "svd")]

            def f(v):
                return "-" if v is None else f"{v:.2f}"

            cells = [f"{frac:.0%}", f"{h:g}", f"{base['bound_slope_deg']:.2f}"]
            cells += [f(key[(frac, h, m)]["slope_rms_deg"]) for m in methods]
            cells += [f(key[(frac, h, m)]["aspect_rms_deg"]) for m in methods]
            cells.append(
                f"{key[(frac, h, 'svd')]['no_estimate']:.0%}/"
                f"{key[(frac, h, 'robust')]['no_estimate']:.0%}"
            )
            lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("| path | us / frame | vs seed |")
    lines.append("|---|---|---|")
    base = timing["seed plain SVD"]
    for name, us in timing.items():
        lines.append(f"| {name} | {us:.1f} | {us / base:.2f}x |")
    lines.append("")
    lines.append(f"Run: {json.dumps(meta)}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="40 trials per cell instead of 300")
    ap.add_argument("--out", default="docs/img", help="folder for the PNGs and results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sigma-floor-mm", type=float, default=7.5)
    ap.add_argument("--sigma-rel", type=float, default=0.025)
    args = ap.parse_args()
    cfg = load_config()
    geom = ZoneGeometry.from_config(cfg.tof)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    o3d, why = try_open3d()
    if o3d is None:
        print(f"open3d not available, peer skipped ({why})")
    trials = 40 if args.quick else 300
    floor_m, rel = args.sigma_floor_mm / 1000.0, args.sigma_rel
    t0 = time.perf_counter()
    rows = run_accuracy(cfg, geom, trials, args.seed, floor_m, rel, o3d)
    timing = run_timing(cfg, geom, 500 if args.quick else 2000, args.seed, floor_m, rel, o3d)
    meta = {
        "trials_per_cell": trials,
        "seed": args.seed,
        "sigma_floor_mm": args.sigma_floor_mm,
        "sigma_rel": rel,
        "open3d": getattr(o3d, "__version__", None),
        "numpy": np.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "seed_formula_max_bias_deg_at_25": seed_formula_bias(geom),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    bound_ref = next(
        r["bound_slope_deg"]
        for r in rows
        if r["method"] == "svd" and r["outliers"] == 0.0 and r["height_m"] == 1.5
    )
    paths = plot(rows, bound_ref, out)
    md = markdown(rows, timing, meta)
    (out / "perception_bench.md").write_text(md + "\n")
    (out / "perception_bench.json").write_text(
        json.dumps({"rows": rows, "timing_us": timing, "meta": meta}, indent=1)
    )
    print(md)
    print("wrote", ", ".join(str(p) for p in paths))


if __name__ == "__main__":
    main()
