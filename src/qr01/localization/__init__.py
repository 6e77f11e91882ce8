"""AprilTag localization over a printed floor map (thesis 2.3.3, 2.4.3; docs/localization.md).

>>> from qr01.config import load_config
>>> from qr01.localization import PinholeCamera, generate_map, localize
>>> cam = PinholeCamera.from_config(load_config().camera)
>>> tag_map = generate_map(5.0, 7.0, seed=0)         # or load_tag_map("map.yaml")
>>> # result = localize(gray_uint8_frame, tag_map, cam); result.valid, result.position_m

Modules: ``tagmap`` (layout, map.yaml, map.png, PDF tiles), ``coverage`` (worst-case tags in
view), ``camera`` (pinhole + distortion, mount, ROS camera_info), ``calibrate`` (chessboard),
``pose`` (detection + PnP), ``render`` (synthetic frames), ``error_model`` (fast stand-in for
the whole path), ``cli_*`` (command modules for the main parser).
"""

from __future__ import annotations

from qr01.localization.camera import PinholeCamera, read_camera_info, write_camera_info
from qr01.localization.errors import (
    CalibrationError,
    CameraInfoError,
    ImageError,
    LocalizationError,
    TagMapError,
)
from qr01.localization.pose import PoseResult, TagDetector, localize
from qr01.localization.tagmap import Tag, TagMap, generate_map, load_tag_map

__all__ = [
    "CalibrationError",
    "CameraInfoError",
    "ImageError",
    "LocalizationError",
    "PinholeCamera",
    "PoseResult",
    "Tag",
    "TagDetector",
    "TagMap",
    "TagMapError",
    "generate_map",
    "load_tag_map",
    "localize",
    "read_camera_info",
    "write_camera_info",
]
