"""The fitted vision error model against MuJoCo-rendered frames, at a few heights.

    PYTHONPATH=src .venv/bin/python bench/bench_render_vs_model.py [--frames 60] [--seed 0]
        [--out docs/bench/render_vs_model.json]

The simulation's two vision sources (:mod:`qr01.sim.vision`) at the same poses:

- ``vision-render``: the vehicle placed in MuJoCo over the floor textured with the scenario's
  tag map (default layout, seed 0), the ``downcam`` frame rendered offscreen (EGL/OSMesa),
  then ``localize`` (pupil-apriltags, PnP). The vehicle's legs and pads
  are in the picture (servo at 0: legs straight down) and hide part of the floor; Gaussian
  blur 1 px and noise 3 DN on MuJoCo's sharp frame (``VisionRenderSource.frame``).
- ``vision-model``: :class:`~qr01.sim.vision.VisionModelSource` (the error model fitted on
  warped synthetic frames, with ray-cast coverage), sampled ``--draws`` times per pose.

Poses: camera height h above the floor (the body 0.04 m higher), x, y uniform over a 2.5 m
square of the map away from the scenario's one plane (the floor only), yaw uniform, the body
tilted U(0, 15) deg toward a uniform direction. Errors: camera position estimate minus truth
(3-D norm) and the yaw error. Also the wall time of one rendered frame, its detection and its
pose.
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
from qr01.geometry import matrix_to_rotvec, quat_from_rotvec, quat_mul, quat_to_matrix
from qr01.localization.pose import localize
from qr01.sim.simulator import Simulator
from qr01.sim.vision import VisionModelSource, VisionRenderSource, floor_map
from qr01.world import Plane, Scenario

HEIGHTS_M = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0)
TILT_MAX_DEG = 15.0
SCENARIO = Scenario(planes=(Plane(10.0, 0.0, (3.5, 3.5, 0.4), (1.0, 1.0)),), seed=0)
AREA_M = ((-0.5, 2.0), (-0.5, 2.0))  # camera x, y range: floor, away from the plane


def _pose(rng: np.random.Generator, h_cam: float, t_cam_body: np.ndarray):
    yaw = rng.uniform(-math.pi, math.pi)
    tilt = math.radians(rng.uniform(0.0, TILT_MAX_DEG))
    d = rng.uniform(0.0, 2 * math.pi)
    q = quat_mul(
        quat_from_rotvec((-math.sin(d) * tilt, math.cos(d) * tilt, 0.0)),
        (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)),
    )
    R = quat_to_matrix(q)
    x, y = rng.uniform(*AREA_M[0]), rng.uniform(*AREA_M[1])
    cam = np.array([x, y, h_cam])
    return cam - R @ t_cam_body, np.array(q), math.degrees(tilt)


def _errors(fix, t_cam_body: np.ndarray, cam_true: np.ndarray, R_true: np.ndarray):
    R = quat_to_matrix(fix.quat_wxyz)
    cam = fix.position_m + R @ t_cam_body
    return float(np.linalg.norm(cam - cam_true)), float(matrix_to_rotvec(R @ R_true.T)[2])


def _summ(errs: list[float], yaws: list[float], n: int, tags: list[int]) -> dict:
    e, y = np.array(errs), np.abs(np.array(yaws))
    ok = len(errs)
    return {
        "no_pose": 1.0 - ok / n,
        "pos_err_median_mm": float(np.median(e) * 1e3) if ok else None,
        "pos_err_p95_mm": float(np.percentile(e, 95) * 1e3) if ok else None,
        "yaw_err_p95_deg": float(np.degrees(np.percentile(y, 95))) if ok else None,
        "tags_median": float(np.median(tags)) if tags else 0.0,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60, help="poses per height")
    ap.add_argument("--draws", type=int, default=20, help="model samples per pose")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/bench/render_vs_model.json"))
    args = ap.parse_args()
    cfg = load_config()
    rng = np.random.default_rng(args.seed)
    tag_map, placement, texture = floor_map(SCENARIO)
    sim = Simulator(cfg, SCENARIO, "kinematic", floor_texture=texture)
    render = VisionRenderSource(cfg, sim, tag_map, placement, np.random.default_rng(args.seed))
    model = VisionModelSource(cfg, SCENARIO, placement, np.random.default_rng(args.seed + 1))
    t_cb = render.camera.t_body_cam_m
    rows, timing = [], {"render_ms": [], "detect_ms": [], "pose_ms": []}
    for h in HEIGHTS_M:
        r_err, r_yaw, r_tags, m_err, m_yaw, m_tags = [], [], [], [], [], []
        for _ in range(args.frames):
            p, q, _ = _pose(rng, h, t_cb)
            sim.data.qpos[:3], sim.data.qpos[3:7] = p, q
            R_true = quat_to_matrix(q) @ render.camera.R_body_cam
            cam_true = p + quat_to_matrix(q) @ t_cb
            t0 = time.perf_counter()
            img = render.frame()  # blur 1 px, noise 3 DN
            t1 = time.perf_counter()
            dets = render.detector.detect(img)
            t2 = time.perf_counter()
            res = localize(img, tag_map, render.camera, detections=dets)
            t3 = time.perf_counter()
            timing["render_ms"].append(1e3 * (t1 - t0))
            timing["detect_ms"].append(1e3 * (t2 - t1))
            timing["pose_ms"].append(1e3 * (t3 - t2))
            if res.valid:
                cam = np.asarray(res.position_m) + placement.offset_m
                r_err.append(float(np.linalg.norm(cam - cam_true)))
                R_cam_est = quat_to_matrix(res.quaternion_wxyz)
                r_yaw.append(float(matrix_to_rotvec(R_cam_est @ R_true.T)[2]))
                r_tags.append(res.n_tags)
            for _ in range(args.draws):
                fix = model.measure(0.0, list(p), list(q))
                if fix.valid:
                    e, y = _errors(fix, t_cb, cam_true, quat_to_matrix(q))
                    m_err.append(e)
                    m_yaw.append(y)
                    m_tags.append(fix.n_tags)
        row = {
            "height_m": h,
            "render": _summ(r_err, r_yaw, args.frames, r_tags),
            "model": _summ(m_err, m_yaw, args.frames * args.draws, m_tags),
        }
        rows.append(row)
        print(json.dumps(row))
    render.close()
    out = {
        "machine": {"python": platform.python_version(), "cpu": platform.processor()},
        "frames_per_height": args.frames,
        "draws_per_pose": args.draws,
        "rows": rows,
        "time_per_frame_ms": {k: float(np.median(v)) for k, v in timing.items()},
        "time_per_frame_p95_ms": {k: float(np.percentile(v, 95)) for k, v in timing.items()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out["time_per_frame_ms"]))


if __name__ == "__main__":
    main()
