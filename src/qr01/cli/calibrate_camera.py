"""``qr01 calibrate-camera``: chessboard images to a ROS camera_info YAML.

::

    qr01 calibrate-camera IMAGES... [--board 7x10] [--square-m 0.05] --out camera.yaml
                          [--k-coefficients 2] [--name NAME] [--json]

``--board`` counts inner corners, as ROS camera_calibration's ``--size`` does. Exit 0 when
written, 2 on bad input (unreadable images, fewer than 5 views showing the board).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from qr01.cli.common import EXIT_OK, dump_json, error
from qr01.localization.errors import LocalizationError

if TYPE_CHECKING:
    from qr01.config.schema import VehicleConfig

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``calibrate-camera`` options to ``parser``."""
    parser.add_argument("images", nargs="+", type=Path, metavar="IMAGES", help="board views")
    parser.add_argument("--board", default="7x10", help="inner corners COLSxROWS (ROS --size)")
    parser.add_argument("--square-m", type=float, default=0.05, help="square side (m)")
    parser.add_argument("--out", type=Path, required=True, help="camera_info YAML to write")
    parser.add_argument("--k-coefficients", type=int, choices=(2, 3), default=2)
    parser.add_argument("--name", default=None, help="camera_name (default: the config's model)")


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """Run ``qr01 calibrate-camera``; returns the exit status."""
    from qr01.localization.calibrate import calibrate, parse_board
    from qr01.localization.camera import PinholeCamera, write_camera_info

    try:
        board = parse_board(args.board)
        res = calibrate(
            args.images,
            board,
            args.square_m,
            k_coefficients=args.k_coefficients,
            base=PinholeCamera.from_config(cfg.camera),
            name=args.name or cfg.camera.model,
        )
        write_camera_info(args.out, res.camera)
    except LocalizationError as err:
        return error(str(err))
    except OSError as err:
        return error(f"cannot write {args.out}: {err.strerror}")
    cam = res.camera
    summary = {
        "out": str(args.out),
        "views_used": res.n_views,
        "views_given": len(args.images),
        "rms_px": res.rms_px,
        "fx_px": cam.fx,
        "fy_px": cam.fy,
        "cx_px": float(cam.K[0, 2]),
        "cy_px": float(cam.K[1, 2]),
        "distortion": cam.dist.tolist(),
        "unused_images": [str(p) for k, p in enumerate(args.images) if k not in res.used],
    }
    if args.json:
        dump_json(summary)
    else:
        from rich.console import Console
        from rich.table import Table

        t = Table(title=f"calibration: {res.n_views} of {len(args.images)} views")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        for k in ("fx_px", "fy_px", "cx_px", "cy_px", "rms_px"):
            t.add_row(k, f"{summary[k]:.3f}")
        t.add_row("k1, k2, p1, p2, k3", ", ".join(f"{v:.4f}" for v in cam.dist))
        Console().print(t)
        Console().print(f"camera_info written to {args.out}")
    return EXIT_OK
