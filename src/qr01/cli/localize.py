"""``qr01 localize``: one camera frame to the camera and body pose in the map frame.

::

    qr01 localize IMAGE --map map.yaml [--camera camera.yaml] [--min-tags 1] [--json]

Without ``--camera`` the intrinsics come from the vehicle config's ``[camera]``; with it,
from a ROS camera_info file (the mount still from the config). Exit 0 with a pose, 1 when
the frame gives none (``"valid": false`` and a ``reason``), 2 on bad input (unreadable image,
invalid map or camera file, an image whose size differs from the camera's).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from qr01.cli.common import EXIT_FAILED, EXIT_OK, dump_json, error
from qr01.localization.errors import LocalizationError

if TYPE_CHECKING:
    from qr01.config.schema import VehicleConfig
    from qr01.localization.pose import PoseResult

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``localize`` options to ``parser``."""
    parser.add_argument(
        "image", type=Path, metavar="IMAGE", help="camera frame (any OpenCV format)"
    )
    parser.add_argument("--map", type=Path, required=True, help="map.yaml from qr01 tagmap")
    parser.add_argument("--camera", type=Path, default=None, help="ROS camera_info YAML")
    parser.add_argument("--min-tags", type=int, default=1, help="fewest map tags for a pose")


def _table(res: PoseResult) -> object:
    from rich.table import Table

    t = Table(
        title=f"pose from {res.n_tags} tags, reprojection RMS {res.reprojection_rms_px:.3f} px"
    )
    t.add_column("quantity")
    t.add_column("value", justify="right")
    sd = res.covariance.diagonal() ** 0.5
    t.add_row("camera position (m)", ", ".join(f"{v:.4f}" for v in res.position_m))
    t.add_row("camera position sd (mm)", ", ".join(f"{v * 1e3:.2f}" for v in sd[:3]))
    t.add_row("camera quaternion wxyz", ", ".join(f"{v:.5f}" for v in res.quaternion_wxyz))
    t.add_row("body position (m)", ", ".join(f"{v:.4f}" for v in res.body_position_m))
    t.add_row("body quaternion wxyz", ", ".join(f"{v:.5f}" for v in res.body_quaternion_wxyz))
    t.add_row("body yaw (deg)", f"{res.yaw_deg:.2f}")
    t.add_row("tag ids", ", ".join(str(i) for i in res.tag_ids))
    if res.rejected_ids:
        t.add_row("rejected ids", ", ".join(str(i) for i in res.rejected_ids))
    return t


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """Run ``qr01 localize``; returns the exit status."""
    from qr01.localization.calibrate import load_gray
    from qr01.localization.camera import PinholeCamera, read_camera_info
    from qr01.localization.pose import localize
    from qr01.localization.tagmap import load_tag_map

    if args.min_tags < 1:
        return error(f"--min-tags must be >= 1, got {args.min_tags}")
    try:
        tag_map = load_tag_map(args.map)
        cam = PinholeCamera.from_config(cfg.camera)
        if args.camera is not None:
            cam = read_camera_info(args.camera, base=cam)
        gray = load_gray(args.image)
    except LocalizationError as err:
        return error(str(err))
    if gray.shape != (cam.height_px, cam.width_px):
        return error(
            f"{args.image} is {gray.shape[1]}x{gray.shape[0]}, the camera model is "
            f"{cam.width_px}x{cam.height_px}",
        )
    res = localize(gray, tag_map, cam, min_tags=args.min_tags)
    if args.json:
        dump_json(res.to_dict())
    elif res.valid:
        from rich.console import Console

        Console().print(_table(res))
    else:
        print(f"no pose: {res.reason}")
    return EXIT_OK if res.valid else EXIT_FAILED
