"""Typed errors of the localization package.

Every error names the file or field at fault in one line, so the command modules can print
it on stderr and exit 2 without a traceback.
"""

from __future__ import annotations

__all__ = [
    "CalibrationError",
    "CameraInfoError",
    "ImageError",
    "LocalizationError",
    "TagMapError",
]


class LocalizationError(ValueError):
    """Base class: bad input to the localization package."""


class TagMapError(LocalizationError):
    """A tag map (map.yaml) that is missing a field, has duplicate ids or a wrong family."""


class CameraInfoError(LocalizationError):
    """A camera_info YAML file that cannot be read or has a malformed field."""


class CalibrationError(LocalizationError):
    """Calibration input that cannot give a camera model (e.g. too few board views)."""


class ImageError(LocalizationError):
    """A file that is not a readable image."""
