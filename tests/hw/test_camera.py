"""The camera port: picamera2 (through a fake with its API) and OpenCV, newest frame only."""

from __future__ import annotations

import time
from typing import ClassVar

import numpy as np
import pytest

from qr01.hw.camera import IMX219_BINNED_RAW, OpenCVSource, Picamera2Source, open_camera
from qr01.hw.devices import HardwareError


class FakeRequest:
    def __init__(self, cam: FakePicamera2):
        self.cam = cam
        self.released = False

    def make_array(self, name: str) -> np.ndarray:
        assert name == "main"
        w, h = self.cam.config["main"]["size"]
        y = np.full((h, w), self.cam.captured % 256, np.uint8)
        uv = np.full((h // 2, w), 128, np.uint8)
        return np.vstack([y, uv])  # YUV420: the Y plane on top, chroma below

    def get_metadata(self) -> dict:
        return {"SensorTimestamp": 1_000_000 * self.cam.captured}

    def release(self) -> None:
        self.released = True
        self.cam.released += 1


class FakePicamera2:
    """The part of picamera2.Picamera2 that the source uses, at a frame rate."""

    instances: ClassVar[list[FakePicamera2]] = []

    def __init__(self) -> None:
        self.config: dict = {}
        self.started = self.closed = False
        self.captured = self.released = 0
        FakePicamera2.instances.append(self)

    def create_video_configuration(self, main, raw=None, controls=None, buffer_count=4):
        return {"main": main, "raw": raw, "controls": controls, "buffer_count": buffer_count}

    def configure(self, config) -> None:
        self.config = config

    def start(self) -> None:
        self.started = True

    def capture_request(self) -> FakeRequest:
        period_us = self.config["controls"]["FrameDurationLimits"][0]
        time.sleep(period_us * 1e-6)
        self.captured += 1
        return FakeRequest(self)

    def stop(self) -> None:
        self.started = False

    def close(self) -> None:
        self.closed = True


def _wait(source, timeout_s: float = 2.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        f = source.poll()
        if f is not None:
            return f
        time.sleep(0.005)
    raise AssertionError("no frame")


def test_picamera2_is_set_to_the_full_field_binned_mode(cfg):
    src = Picamera2Source(cfg.camera, picamera2_cls=FakePicamera2)
    try:
        cam = FakePicamera2.instances[-1]
        assert cam.started
        assert cam.config["main"] == {"size": (640, 480), "format": "YUV420"}
        assert cam.config["raw"] == {"size": IMX219_BINNED_RAW}
        assert cam.config["controls"]["FrameDurationLimits"] == (33333, 33333)
        f = _wait(src)
        assert f.gray.shape == (480, 640) and f.gray.dtype == np.uint8  # the Y plane only
        assert f.sensor_timestamp_ns is not None
    finally:
        src.close()
    assert cam.closed and cam.released == cam.captured  # every request went back


def test_poll_gives_the_newest_frame_once(cfg):
    src = Picamera2Source(cfg.camera, picamera2_cls=FakePicamera2)
    try:
        _wait(src)
        time.sleep(0.2)  # about 6 frames at 30 Hz
        f = src.poll()
        assert f is not None and f.sequence >= 4  # the older ones were dropped
        assert src.poll() is None or src.poll().sequence > f.sequence  # never the same twice
    finally:
        src.close()


def test_a_capture_error_reaches_the_loop(cfg):
    class Broken(FakePicamera2):
        def capture_request(self):
            raise RuntimeError("camera unplugged")

    src = Picamera2Source(cfg.camera, picamera2_cls=Broken)
    try:
        time.sleep(0.05)
        with pytest.raises(HardwareError, match="unplugged"):
            src.poll()
    finally:
        src.close()


def test_without_picamera2_the_error_says_what_to_install(cfg, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_picamera2(name, *a, **kw):
        if name == "picamera2":
            raise ImportError("No module named 'picamera2'")
        return real(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", no_picamera2)
    with pytest.raises(HardwareError, match="python3-picamera2"):
        Picamera2Source(cfg.camera)
    with pytest.raises(HardwareError, match="backend"):
        open_camera(cfg.camera, "webcam")


class FakeCapture:
    """cv2.VideoCapture's API, colour frames at 100 Hz."""

    def __init__(self) -> None:
        self.props: dict = {}
        self.n = 0

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop, value) -> bool:
        self.props[prop] = value
        return True

    def read(self):
        time.sleep(0.01)
        self.n += 1
        img = np.zeros((480, 640, 3), np.uint8)
        img[..., 2] = 200  # red in BGR
        return True, img

    def release(self) -> None:
        pass


def test_opencv_frames_are_grey(cfg):
    import cv2

    cap = FakeCapture()
    src = OpenCVSource(cfg.camera, capture=cap)
    try:
        f = _wait(src)
        assert f.gray.shape == (480, 640) and f.gray.dtype == np.uint8
        assert int(f.gray[0, 0]) == round(0.299 * 200)
        assert cap.props[cv2.CAP_PROP_FRAME_WIDTH] == 640 and cap.props[cv2.CAP_PROP_FPS] == 30
    finally:
        src.close()
