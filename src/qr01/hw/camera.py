"""The downward camera on the Raspberry Pi as a port: ``poll() -> CameraFrame | None``.

Like :class:`qr01.hw.devices.VL53L5CXSource` for the ToF, a source hands the loop the newest
frame, or None when nothing new arrived since the last call; it never blocks. A capture thread
takes frames at the camera's rate and keeps only the newest, so a slow loop drops frames
instead of falling behind. Frames are 8-bit grey, the input of
:func:`qr01.localization.pose.localize`.

Backends (the ``[camera]`` extra documents what to install):

- :class:`Picamera2Source`: libcamera through ``picamera2`` (Raspberry Pi OS ships it as
  ``python3-picamera2``; it is not on PyPI for other systems). The Camera Module v2 is set to
  its full-field 2x2-binned mode (raw 1640 x 1232) scaled to ``cfg.camera``'s size, the mode
  docs/localization.md's intrinsics assume (a cropped mode would see a quarter of the field),
  YUV420, whose Y plane is the grey image;
- :class:`OpenCVSource`: any V4L2/UVC camera through ``cv2.VideoCapture`` (core dependency).

:func:`open_camera` picks one. Frames: ``gray`` (rows, cols) uint8 with row 0 at the image
top, OpenCV's pixel convention; ``timestamp_s`` on the source's clock (default
``time.monotonic``) when the frame arrived, and ``sensor_timestamp_ns`` when the driver gives
one (libcamera's start of exposure).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from qr01.config.schema import CameraConfig
from qr01.hw.devices import HardwareError

__all__ = [
    "IMX219_BINNED_RAW",
    "CameraFrame",
    "CameraSource",
    "OpenCVSource",
    "Picamera2Source",
    "open_camera",
]

#: The Camera Module v2's full-field 2x2-binned sensor mode (px).
IMX219_BINNED_RAW = (1640, 1232)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One grey frame.

    Attributes
    ----------
    gray : ndarray of uint8, shape (rows, cols)
    timestamp_s : float
        When the capture thread got it, on the source's clock (s).
    sequence : int
        Frames captured before this one (gaps: frames the loop never saw).
    sensor_timestamp_ns : int or None
        The driver's own stamp (libcamera: start of exposure), if any.
    """

    gray: NDArray[np.uint8]
    timestamp_s: float
    sequence: int
    sensor_timestamp_ns: int | None = None


class CameraSource(Protocol):
    """Where camera frames come from: ``poll()`` gives the newest frame or None; ``close()``."""

    def poll(self) -> CameraFrame | None: ...

    def close(self) -> None: ...


class _Latest:
    """A capture thread around ``grab() -> (gray, sensor_ns) | None`` keeping the newest frame."""

    def __init__(self, grab: Callable[[], tuple[NDArray, int | None] | None], clock: Callable):
        self._grab, self._clock = grab, clock
        self._lock = threading.Lock()
        self._frame: CameraFrame | None = None
        self._seq = 0
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                got = self._grab()
            except Exception as err:  # the loop sees it through poll(), not as a dead thread
                self.error = err
                return
            if got is None:
                continue
            gray, sensor_ns = got
            frame = CameraFrame(np.ascontiguousarray(gray), self._clock(), self._seq, sensor_ns)
            self._seq += 1
            with self._lock:
                self._frame = frame

    def take(self) -> CameraFrame | None:
        if self.error is not None:
            raise HardwareError(f"camera capture failed: {self.error}")
        with self._lock:
            frame, self._frame = self._frame, None
        return frame

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)


class Picamera2Source:
    """The Pi camera through picamera2, in the full-field binned mode at ``cfg.camera``'s size.

    Parameters
    ----------
    camera : CameraConfig
        ``image_width_px``, ``image_height_px`` and ``rate_hz`` are used.
    picamera2_cls : type, optional
        ``picamera2.Picamera2`` or an object with its API (``create_video_configuration``,
        ``configure``, ``start``, ``capture_request`` -> request with ``make_array``,
        ``get_metadata``, ``release``; ``stop``, ``close``); default: import picamera2.
    clock : callable
        Frame timestamps (s).

    Raises
    ------
    HardwareError
        Without picamera2 or a camera.
    """

    def __init__(
        self, camera: CameraConfig, picamera2_cls: Any | None = None, clock=time.monotonic
    ):
        cls = picamera2_cls or self._import()
        self.size = (camera.image_width_px, camera.image_height_px)
        period_us = round(1e6 / camera.rate_hz)
        try:
            self.cam = cls()
            config = self.cam.create_video_configuration(
                main={"size": self.size, "format": "YUV420"},
                raw={"size": IMX219_BINNED_RAW},
                controls={"FrameDurationLimits": (period_us, period_us)},
                buffer_count=4,
            )
            self.cam.configure(config)
            self.cam.start()
        except (RuntimeError, OSError, IndexError) as err:  # no camera, busy, wrong mode
            raise HardwareError(f"cannot start the Pi camera: {err}") from None
        self._latest = _Latest(self._grab, clock)

    @staticmethod
    def _import() -> Any:
        try:
            from picamera2 import Picamera2
        except ImportError as err:
            raise HardwareError(
                "picamera2 is not installed: on Raspberry Pi OS `sudo apt install "
                f"python3-picamera2` (see the [camera] extra), or use OpenCVSource ({err})"
            ) from None
        return Picamera2

    def _grab(self) -> tuple[NDArray, int | None]:
        request = self.cam.capture_request()
        try:
            yuv = request.make_array("main")
            meta = request.get_metadata() or {}
        finally:
            request.release()
        w, h = self.size
        return np.asarray(yuv)[:h, :w], meta.get("SensorTimestamp")

    def poll(self) -> CameraFrame | None:
        """The newest frame since the last call, or None."""
        return self._latest.take()

    def close(self) -> None:
        """Stop capturing and release the camera."""
        self._latest.stop()
        for fn in ("stop", "close"):
            try:
                getattr(self.cam, fn)()
            except Exception:  # closing a camera that failed must not raise
                pass


class OpenCVSource:
    """A V4L2/UVC camera through ``cv2.VideoCapture``, converted to grey.

    Parameters
    ----------
    camera : CameraConfig
        Size and rate requested from the driver (it may pick others; frames are checked).
    device : int or str
        ``/dev/videoN`` index or path, or a GStreamer/file URL OpenCV understands.
    capture : object, optional
        An object with ``cv2.VideoCapture``'s ``isOpened``, ``set``, ``read``, ``release``.
    clock : callable
    """

    def __init__(
        self,
        camera: CameraConfig,
        device: int | str = 0,
        capture: Any | None = None,
        clock=time.monotonic,
    ):
        import cv2

        self._cv2 = cv2
        self.cap = capture if capture is not None else cv2.VideoCapture(device)
        if not self.cap.isOpened():
            raise HardwareError(f"cannot open camera {device!r} with OpenCV")
        self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, camera.image_width_px)
        self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, camera.image_height_px)
        self.cap.set(cv2.CAP_PROP_FPS, camera.rate_hz)
        self.size = (camera.image_width_px, camera.image_height_px)
        self._latest = _Latest(self._grab, clock)

    def _grab(self) -> tuple[NDArray, None] | None:
        ok, img = self.cap.read()
        if not ok or img is None:
            time.sleep(0.005)  # no frame now: do not spin
            return None
        if img.ndim == 3:
            img = self._cv2.cvtColor(img, self._cv2.COLOR_BGR2GRAY)
        return img, None

    def poll(self) -> CameraFrame | None:
        """The newest frame since the last call, or None."""
        return self._latest.take()

    def close(self) -> None:
        self._latest.stop()
        self.cap.release()


def open_camera(camera: CameraConfig, backend: str = "auto", device: int | str = 0) -> Any:
    """A camera source: ``picamera2``, ``opencv``, or ``auto`` (picamera2 if it imports).

    Raises
    ------
    HardwareError
        If the backend is unknown or cannot open a camera.
    """
    if backend not in ("auto", "picamera2", "opencv"):
        raise HardwareError(f"camera backend must be auto, picamera2 or opencv, got {backend!r}")
    if backend in ("auto", "picamera2"):
        try:
            return Picamera2Source(camera)
        except HardwareError:
            if backend == "picamera2":
                raise
    return OpenCVSource(camera, device)
