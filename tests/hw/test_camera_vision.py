"""``qr01 fly --camera``: the companion's camera frames through the AprilTag detector to PX4 as
ODOMETRY (localization issue: "the same holds on the Pi with a real camera").

The camera is a fake that follows :class:`qr01.hw.camera.CameraSource` (poll / close): the
hardware cannot run here. Its frames are the map warped through the configured camera at a
known pose; the message is decoded by pymavlink and checked against that pose in NED."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from qr01.config import load_config
from qr01.hw.camera import CameraFrame
from qr01.hw.vision_link import CameraVision
from qr01.localization.camera import PinholeCamera
from qr01.localization.render import MapRenderer, look_down_pose
from qr01.localization.tagmap import generate_map, render_png


class FakeCamera:
    """Hands out the given frames once each, then None (as a source whose loop is faster
    than the camera)."""

    def __init__(self, images):
        self.images, self.closed = list(images), False

    def poll(self):
        if not self.images:
            return None
        return CameraFrame(self.images.pop(0), time.monotonic(), 0)

    def close(self):
        self.closed = True


@pytest.fixture(scope="module")
def scene():
    tag_map = generate_map(2.0, 2.0, seed=7)
    camera = PinholeCamera.from_config(load_config().camera)
    return tag_map, camera, MapRenderer(tag_map, render_png(tag_map), camera)


def _wire(msg) -> object:
    """Encode and decode with pymavlink, as PX4's receiver would see it."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    return mav.parse_char(bytearray(msg.pack(mav)))


def test_a_frame_becomes_odometry_at_the_body_pose(scene):
    tag_map, camera, renderer = scene
    R, t = look_down_pose(1.05, 0.95, 1.0, 30.0)
    sent = []
    vision = CameraVision(FakeCamera([]), tag_map, camera, sent.append)
    img = renderer.render(R, t, blur_px=0.7)
    msg = vision.step(CameraFrame(img, 12.5, 0))
    assert msg is not None and sent == [msg]
    got = _wire(msg)
    assert got.get_type() == "ODOMETRY" and got.time_usec == 12_500_000
    assert got.frame_id == mavlink.MAV_FRAME_LOCAL_NED
    assert got.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_VISION
    body = t - R @ camera.R_body_cam.T @ camera.t_body_cam_m  # the body origin, map ENU
    # NED by hand: north = map y, east = map x, down = -z
    assert [got.x, got.y, got.z] == pytest.approx([body[1], body[0], -body[2]], abs=5e-3)
    assert 0 < got.pose_covariance[0] < 1e-3  # a few mm, in m^2


def test_frames_without_tags_send_nothing_and_say_why(scene):
    tag_map, camera, _ = scene
    sent = []
    vision = CameraVision(FakeCamera([]), tag_map, camera, sent.append)
    blank = np.full((camera.height_px, camera.width_px), 128, np.uint8)
    assert vision.step(CameraFrame(blank, 0.0, 0)) is None
    assert sent == [] and vision.summary()["frames"] == 1
    assert sum(vision.summary()["no_pose"].values()) == 1


def test_the_thread_sends_each_new_frame_and_survives_a_bad_one(scene):
    tag_map, camera, renderer = scene
    img = renderer.render(*look_down_pose(1.0, 1.0, 0.9, 0.0), blur_px=0.7)
    bad = np.zeros((3, 3, 3, 3))  # not an image: localize says "no pose", never raises
    source = FakeCamera([img, bad, img])
    sent = []
    vision = CameraVision(source, tag_map, camera, sent.append).start()
    deadline = time.monotonic() + 10.0
    while vision.frames < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    vision.close()
    s = vision.summary()
    assert s["frames"] == 3 and s["poses"] == 2 and len(sent) == 2 and s["error"] is None
    assert source.closed


def test_fly_camera_flags_are_checked_before_anything_starts(tmp_path):
    import subprocess
    import sys

    bad_map = tmp_path / "map.yaml"
    bad_map.write_text("family: tag36h11\ntags: []\n")
    res = subprocess.run(
        [sys.executable, "-m", "qr01.cli", "fly", "--camera", "opencv", "--tag-map", str(bad_map)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert "map.yaml" in res.stderr or "family" in res.stderr
