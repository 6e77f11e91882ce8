"""AprilTag localization: speed, accuracy vs height, and the fitted fast error model.

    .venv/bin/python bench/bench_localization.py [--quick] [--frames 60] [--seed 0]
        [--write-model] [--out docs/bench/localization.json]

Frames: the default 5 x 7 m map (``generate_map(seed=0)``, map.png at 1 mm/px) seen by the
default camera (Pi Camera v2 pinhole, 640 x 480, fx 529.6 px) through
:class:`qr01.localization.render.MapRenderer`: print contrast black 25 / white 225 DN, the
camera at a uniform random position over the map inset 0.25 m, uniform yaw, optical axis
tilted from straight down by U(0, 15) deg toward a uniform direction (a hovering or drifting
quadrotor), Gaussian blur sigma U(0.5, 1.5) px (focus and motion) and Gaussian noise sigma
3 DN. Heights: 0.3 to 5 m. Each frame goes through the whole path, ``localize`` (detection
with pupil-apriltags, quad_decimate 1, 2 threads, then PnP).

Errors: camera position estimate minus truth (map frame); attitude error as the rotation
vector of R_est R_true^T (about map axes); yaw = its z part. The error model
(:mod:`qr01.localization.error_model`) is fitted on one seeded set of frames and compared with
a second set drawn with another seed (same distributions).

Detection limit: a single tag rendered at a given printed side in pixels (random rotation
and sub-pixel shift, blur 0.8 px, noise 3 DN), 40 draws per size: the share found, for
quad_decimate 1 and 2. It is the basis of the 24 px ``min_tag_px`` of the coverage check.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from qr01.config import load_config
from qr01.localization.camera import PinholeCamera
from qr01.localization.error_model import VisionErrorModel, default_model_path
from qr01.localization.pose import TagDetector, localize
from qr01.localization.render import MapRenderer, degrade, look_down_pose
from qr01.localization.tagmap import family_image, generate_map, render_png

HEIGHTS_M = (0.3, 0.4, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
TILT_MAX_DEG = 15.0


def random_frame(rng: np.random.Generator, tag_map, h: float) -> dict:
    x = rng.uniform(0.25, tag_map.width_m - 0.25)
    y = rng.uniform(0.25, tag_map.height_m - 0.25)
    tilt = rng.uniform(0.0, TILT_MAX_DEG)
    R, t = look_down_pose(x, y, h, rng.uniform(0, 360), tilt, rng.uniform(0, 360))
    return {"R": R, "t": t, "h": h, "tilt": tilt, "blur": rng.uniform(0.5, 1.5)}


def rot_err(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    # scipy, not cv2.Rodrigues: the latter rounds rotations below ~1e-5 rad to zero
    return Rotation.from_matrix(R_est @ R_true.T).as_rotvec()


def run_set(renderer, tag_map, cam, det, rng, frames: int) -> list[dict]:
    rows = []
    for h in HEIGHTS_M:
        for _ in range(frames):
            f = random_frame(rng, tag_map, h)
            img = renderer.render(f["R"], f["t"], blur_px=f["blur"], noise_dn=3.0, rng=rng)
            res = localize(img, tag_map, cam, det)
            row = {
                "h": h,
                "tilt": f["tilt"],
                "valid": res.valid,
                "n_tags": res.n_tags,
                "R": f["R"],
                "t": f["t"],
            }
            if res.valid:
                row["dp"] = res.position_m - f["t"]
                row["dr"] = rot_err(res.rotation_map_cam, f["R"])
                row["sd_pred"] = np.sqrt(np.diag(res.covariance))
            rows.append(row)
    return rows


def fit_model(rows: list[dict]) -> VisionErrorModel:
    ok = [r for r in rows if r["valid"]]

    # Tilt gain: RMS error normalised by its height bin's RMS, against tilt.
    def bin_rms(key: str) -> dict[float, np.ndarray]:
        return {
            h: np.sqrt(np.mean([r[key] ** 2 for r in ok if r["h"] == h], axis=0))
            for h in HEIGHTS_M
            if any(r["h"] == h for r in ok)
        }

    gains = []
    for key in ("dp", "dr"):
        rms = bin_rms(key)
        t = np.array([r["tilt"] / 10 for r in ok])
        z = np.array([np.sqrt(np.mean((r[key] / rms[r["h"]]) ** 2)) for r in ok])
        A = np.column_stack([np.ones_like(t), t])
        a, b = np.linalg.lstsq(A, z, rcond=None)[0]
        gains.append(max(b / a, 0.0))
    gains = np.array(gains)
    hs, drop, pb, ps, rb, rs, nt = [], [], [], [], [], [], []
    tf, pts, rts = [], [], []
    for h in HEIGHTS_M:
        allh = [r for r in rows if r["h"] == h]
        okh = [r for r in allh if r["valid"]]
        hs.append(h)
        drop.append(1 - len(okh) / len(allh))
        if len(okh) < 5:  # too few poses: carry the previous bin (or a wide default)
            for lst, default in (
                (pb, [0.0] * 3),
                (ps, [0.1] * 3),
                (rb, [0.0] * 3),
                (rs, [0.05] * 3),
                (pts, [0.3] * 3),
                (rts, [0.1] * 3),
            ):
                lst.append(lst[-1] if lst else default)
            tf.append(tf[-1] if tf else 0.0)
            nt.append(0.0)
            continue
        w_p = np.array([1 + gains[0] * r["tilt"] / 10 for r in okh])[:, None]
        w_r = np.array([1 + gains[1] * r["tilt"] / 10 for r in okh])[:, None]
        dp = np.array([r["dp"] for r in okh])
        dr = np.array([r["dr"] for r in okh])
        bp, br = np.median(dp, 0), np.median(dr, 0)
        zp, zr = (dp - bp) / w_p, (dr - br) / w_r
        core_p = 1.4826 * np.median(np.abs(zp), 0)
        core_r = 1.4826 * np.median(np.abs(zr), 0)
        tail = np.any(np.abs(zp) > 3 * core_p, axis=1) | np.any(np.abs(zr) > 3 * core_r, axis=1)
        pb.append(bp.tolist())
        rb.append(br.tolist())
        ps.append(core_p.tolist())
        rs.append(core_r.tolist())
        tf.append(float(tail.mean()))
        if tail.sum() >= 2:
            pts.append(np.sqrt(np.mean(zp[tail] ** 2, 0)).tolist())
            rts.append(np.sqrt(np.mean(zr[tail] ** 2, 0)).tolist())
        else:
            pts.append((3 * core_p).tolist())
            rts.append((3 * core_r).tolist())
        nt.append(float(np.median([r["n_tags"] for r in okh])))
    inval = np.array([0.0 if r["valid"] else 1.0 for r in rows])
    pbin = {h: d for h, d in zip(hs, drop, strict=True)}
    t = np.array([r["tilt"] / 10 for r in rows])
    resid = inval - np.array([pbin[r["h"]] for r in rows])
    slope = float(np.sum(resid * (t - t.mean())) / np.sum((t - t.mean()) ** 2))
    slope = max(slope, 0.0)  # more tilt never helps; a negative slope is sampling noise
    drop0 = np.clip(np.array(drop) - slope * t.mean(), 0, 1)
    return VisionErrorModel(
        heights_m=np.array(hs),
        dropout=drop0,
        pos_bias_m=np.array(pb),
        pos_sd_m=np.array(ps),
        rot_bias_rad=np.array(rb),
        rot_sd_rad=np.array(rs),
        tail_fraction=np.array(tf),
        pos_tail_sd_m=np.array(pts),
        rot_tail_sd_rad=np.array(rts),
        n_tags_median=np.array(nt),
        tilt_gain=gains,
        dropout_per_10deg=slope,
    )


def summarize(rows: list[dict], model: VisionErrorModel, rng: np.random.Generator) -> list[dict]:
    out = []
    for h in HEIGHTS_M:
        allh = [r for r in rows if r["h"] == h]
        okh = [r for r in allh if r["valid"]]
        s: dict = {"height_m": h, "frames": len(allh), "dropout": 1 - len(okh) / len(allh)}
        if okh:
            dp = np.array([r["dp"] for r in okh])
            dr = np.array([r["dr"] for r in okh])
            e3 = np.linalg.norm(dp, axis=1)
            exy = np.linalg.norm(dp[:, :2], axis=1)
            yaw = np.degrees(np.abs(dr[:, 2]))
            sdp = np.array([r["sd_pred"][:3] for r in okh])
            s.update(
                {
                    "n_tags_median": float(np.median([r["n_tags"] for r in okh])),
                    "pos_err_mm_median": 1e3 * float(np.median(e3)),
                    "pos_err_mm_p95": 1e3 * float(np.percentile(e3, 95)),
                    "xy_err_mm_median": 1e3 * float(np.median(exy)),
                    "z_err_mm_median": 1e3 * float(np.median(np.abs(dp[:, 2]))),
                    "yaw_err_deg_median": float(np.median(yaw)),
                    "yaw_err_deg_p95": float(np.percentile(yaw, 95)),
                    "tilt_err_deg_median": float(
                        np.degrees(np.median(np.linalg.norm(dr[:, :2], axis=1)))
                    ),
                    # covariance check: RMS of the error / predicted sd (1 = calibrated)
                    "pos_err_over_pred_sd_rms": float(np.sqrt(np.mean((dp / sdp) ** 2))),
                }
            )
        # The fast model on the same true poses (20 draws each).
        m3, myaw, mdrop = [], [], 0
        for r in allh:
            for _ in range(20):
                smp = model.sample(rng, (r["t"], r["R"]), r["h"], r["tilt"])
                if smp is None:
                    mdrop += 1
                    continue
                m3.append(np.linalg.norm(smp[0] - r["t"]))
                myaw.append(abs(math.degrees(rot_err(smp[1], r["R"])[2])))
        s["model_dropout"] = mdrop / (20 * len(allh))
        if m3:
            s["model_pos_err_mm_median"] = 1e3 * float(np.median(m3))
            s["model_pos_err_mm_p95"] = 1e3 * float(np.percentile(m3, 95))
            s["model_yaw_err_deg_median"] = float(np.median(myaw))
            s["model_yaw_err_deg_p95"] = float(np.percentile(myaw, 95))
        out.append(s)
    return out


def timing(renderer, tag_map, cam, rng, n: int) -> dict:
    out = {}
    for h in (1.0, 3.0):
        frames = []
        for _ in range(n):
            f = random_frame(rng, tag_map, h)
            frames.append(renderer.render(f["R"], f["t"], blur_px=0.8, noise_dn=3.0, rng=rng))
        for dec, threads in ((1.0, 2), (1.0, 1), (2.0, 2)):
            det = TagDetector(quad_decimate=dec, nthreads=threads)
            t_det, t_pose, ntags = [], [], []
            for img in frames:
                t0 = time.perf_counter()
                d = det.detect(img)
                t1 = time.perf_counter()
                res = localize(img, tag_map, cam, detections=d)
                t2 = time.perf_counter()
                t_det.append(t1 - t0)
                t_pose.append(t2 - t1)
                ntags.append(res.n_tags)
            out[f"h{h:g}_dec{dec:g}_thr{threads}"] = {
                "detect_ms_median": 1e3 * float(np.median(t_det)),
                "pose_ms_median": 1e3 * float(np.median(t_pose)),
                "total_ms_p95": 1e3 * float(np.percentile(np.add(t_det, t_pose), 95)),
                "n_tags_median": float(np.median(ntags)),
            }
    t0 = time.perf_counter()
    for _ in range(n):
        f = random_frame(rng, tag_map, 1.0)
        renderer.render(f["R"], f["t"], blur_px=0.8, noise_dn=3.0, rng=rng)
    out["render_ms_mean"] = 1e3 * (time.perf_counter() - t0) / n
    return out


def detection_limit(rng: np.random.Generator, draws: int = 40) -> dict:
    out = {}
    for dec in (1.0, 2.0):
        det = TagDetector(quad_decimate=dec, min_decision_margin=0.0)
        rates = {}
        for px in (16, 18, 20, 22, 24, 26, 28, 32):
            found = 0
            for _ in range(draws):
                tid = int(rng.integers(0, 2115))
                big = np.full((220, 220), 255, np.uint8)
                big[20:200, 20:200] = np.repeat(np.repeat(family_image(tid), 20, 0), 20, 1)
                M = cv2.getRotationMatrix2D((109.5, 109.5), rng.uniform(0, 360), px / 180)
                M[:, 2] += np.array([10.0, 0.0]) + rng.uniform(-0.5, 0.5, 2)
                img = cv2.warpAffine(
                    cv2.GaussianBlur(big, (0, 0), 0.5 * 180 / px),
                    M,
                    (240, 220),
                    flags=cv2.INTER_LINEAR,
                    borderValue=255,
                )
                img = degrade(img, 0.8, 3.0, rng)
                found += any(d.tag_id == tid for d in det.detect(img))
            rates[px] = found / draws
        out[f"quad_decimate_{dec:g}"] = rates
    return out


def _fmt(s: dict, key: str, spec: str = ".1f") -> str:
    return format(s[key], spec) if key in s else "-"


def markdown_table(rows: list[dict]) -> str:
    """Rendered path vs fast model per height, as in docs/localization.md."""
    head = (
        "| h (m) | no pose (render / model) | tags | pos err median (mm) | p95 | model median "
        "| model p95 | yaw err median (deg) | p95 | model p95 | err / predicted sd |"
    )
    lines = [head, "|" + "---|" * 11]
    for s in rows:
        lines.append(
            f"| {s['height_m']} | {s['dropout']:.2f} / {s['model_dropout']:.2f} "
            f"| {_fmt(s, 'n_tags_median', '.0f')} | {_fmt(s, 'pos_err_mm_median')} "
            f"| {_fmt(s, 'pos_err_mm_p95')} | {_fmt(s, 'model_pos_err_mm_median')} "
            f"| {_fmt(s, 'model_pos_err_mm_p95')} | {_fmt(s, 'yaw_err_deg_median', '.3f')} "
            f"| {_fmt(s, 'yaw_err_deg_p95', '.3f')} | {_fmt(s, 'model_yaw_err_deg_p95', '.3f')} "
            f"| {_fmt(s, 'pos_err_over_pred_sd_rms', '.2f')} |"
        )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="15 frames per height, short timing")
    ap.add_argument("--frames", type=int, default=60, help="frames per height and set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--write-model", action="store_true", help="update the packaged model")
    ap.add_argument("--out", type=Path, default=Path("docs/bench/localization.json"))
    a = ap.parse_args()
    frames = 15 if a.quick else a.frames
    cam = PinholeCamera.from_config(load_config().camera)
    tag_map = generate_map(5.0, 7.0, seed=0)
    renderer = MapRenderer(tag_map, render_png(tag_map), cam)
    det = TagDetector()
    rng = np.random.default_rng(a.seed)
    t0 = time.perf_counter()
    fit_rows = run_set(renderer, tag_map, cam, det, rng, frames)
    model = fit_model(fit_rows)
    eval_rows = run_set(renderer, tag_map, cam, det, np.random.default_rng(a.seed + 1), frames)
    result = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "opencv": cv2.__version__,
        },
        "frames_per_height": frames,
        "accuracy": summarize(eval_rows, model, np.random.default_rng(a.seed + 2)),
        "accuracy_fit_set": summarize(fit_rows, model, np.random.default_rng(a.seed + 3)),
        "timing": timing(renderer, tag_map, cam, rng, 20 if a.quick else 60),
        "detection_limit": detection_limit(rng, 20 if a.quick else 40),
        "model": model.to_dict(),
        "wall_s": None,
    }
    result["wall_s"] = time.perf_counter() - t0
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2) + "\n")
    if a.write_model:
        default_model_path().write_text(json.dumps(model.to_dict(), indent=2) + "\n")
    print(markdown_table(result["accuracy"]))
    print(json.dumps(result["timing"], indent=1))
    print(json.dumps(result["detection_limit"], indent=1))
    print(f"wall {result['wall_s']:.0f} s -> {a.out}")


if __name__ == "__main__":
    main()
