"""Offscreen rendering: video frames, phase snapshots, scene aids, and ``qr01 view``."""

from __future__ import annotations

import contextlib
import math
import os

import mujoco
import numpy as np
import pytest
from PIL import Image

from qr01.cli import main
from qr01.sim import gl, render, scene, video_files
from qr01.sim.run import run_mission
from qr01.sim.simulator import Simulator
from qr01.world import Plane, Scenario

SCENARIO = Scenario(planes=(Plane(15.0, 60.0, (3.0, 0.0, 0.4)),), seed=0)
FPS = 3.0


@pytest.fixture(scope="module")
def video_run(cfg, tmp_path_factory):
    """One landing recorded at a low frame rate, and the same landing without a recorder."""
    out = tmp_path_factory.mktemp("video")
    rec = render.VideoRecorder(cfg, out, fps=FPS)
    result = run_mission(cfg, SCENARIO, "kinematic", observers=[rec])
    plain = run_mission(cfg, SCENARIO, "kinematic")
    return out, rec, result, plain


def _busy(rgb: np.ndarray) -> float:
    """Standard deviation of the grey levels: about 0 for a blank picture."""
    return float(rgb.astype(float).mean(axis=2).std())


def test_recorder_does_not_change_the_run(video_run):
    _, _, result, plain = video_run
    for col in ("x", "y", "z", "servo_actual", "pad_distance_est"):
        np.testing.assert_array_equal(result.series[col], plain.series[col])
    assert result.landings == plain.landings


def test_video_has_the_frames(video_run):
    _, rec, result, _ = video_run
    assert rec.video_path is not None and rec.video_path.exists()
    assert abs(rec.frames_written - result.sim_time_s * FPS) <= 2
    if rec.video_path.suffix == ".mp4":
        import imageio_ffmpeg

        reader = imageio_ffmpeg.read_frames(str(rec.video_path))
        meta = next(reader)
        assert tuple(meta["size"]) == gl.VIDEO_SIZE
        w, h = gl.VIDEO_SIZE
        frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
        assert len(frames) == rec.frames_written
        assert all(_busy(f) > 10 for f in frames[:: max(1, len(frames) // 8)])
        assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 5


def test_snapshot_of_every_phase(video_run):
    out, rec, _, _ = video_run
    names = sorted(p.name for p in out.glob("snap_*.png"))
    assert names == sorted(f"snap_plane1_{n}.png" for n in render.SNAPSHOT_ORDER)
    for name in names:
        img = np.asarray(Image.open(out / name).convert("RGB"))
        assert img.shape == (gl.SNAPSHOT_SIZE[1], gl.SNAPSHOT_SIZE[0], 3)
        assert _busy(img) > 10, name
    assert rec.render_time_s > 0


@pytest.fixture(scope="module")
def renderer(cfg):
    sim = Simulator(cfg, SCENARIO, "kinematic")
    r = gl.OffscreenRenderer(sim.model, gl.VIDEO_SIZE)
    yield sim, r
    r.close()


def test_vehicle_pixels_differ_from_background(renderer):
    sim, r = renderer
    qpos = sim.data.qpos.copy()
    qpos[:3] = (0.0, 0.0, 1.0)
    cam = scene.ChaseCamera(time_constant_s=0.0).follow(0.0, qpos[:3], 0.0, 0.0)
    with_vehicle = r.render(qpos, cam)
    away = qpos.copy()
    away[:3] = (0.0, 0.0, 500.0)  # far above the camera's view
    background = r.render(away, cam)
    diff = np.abs(with_vehicle.astype(int) - background.astype(int)).sum(axis=2) > 30
    assert 0.01 < diff.mean() < 0.5
    h, w = diff.shape
    ys, xs = np.nonzero(diff)
    assert abs(xs.mean() - w / 2) < w / 4 and abs(ys.mean() - h / 2) < h / 3  # in the middle


def test_tof_points_and_plane_are_drawn(renderer, cfg):
    sim, r = renderer
    qpos = sim.data.qpos.copy()
    qpos[:3] = (3.0, 0.0, 1.4)
    sim.data.qpos[:] = qpos
    mujoco.mj_forward(sim.model, sim.data)
    frame = sim.read_tof()
    from qr01.control.leg_controller import LegController

    leg = LegController(cfg).update(frame, sim.odometry())
    rot = sim.odometry().rotation
    z = sim.tof.zones
    pts = scene.zone_points(leg, z.origin_body_m, qpos[:3], rot)
    assert pts is not None and len(pts.used) + len(pts.rejected) > 30
    # the points lie on the plane below (top face 0.4 m at its centre, 15 deg slope)
    assert np.all(np.abs(pts.used[:, 2] - 0.4) < 0.3)
    disc = scene.plane_disc(leg, qpos[:3], rot)
    assert disc is not None and disc[1][2] > 0.9
    cam = scene.ChaseCamera(time_constant_s=0.0).follow(0.0, qpos[:3], 0.0, 0.4)
    plain = r.render(qpos, cam)
    aided = r.render(qpos, cam, decorate=scene.decorate_tof(pts, disc))
    green = (aided[..., 1].astype(int) - aided[..., 0] > 80) & (aided[..., 1] > 150)
    assert green.sum() > 50 and ((plain[..., 1].astype(int) - plain[..., 0] > 80).sum() < 10)
    assert (np.abs(aided.astype(int) - plain).sum(axis=2) > 30).mean() > 0.02


def test_chase_camera_follows_yaw(renderer):
    cam = scene.ChaseCamera(time_constant_s=0.0)
    c = cam.follow(0.0, np.array([1.0, 2.0, 3.0]), math.radians(90.0), 2.0)
    assert c.azimuth == pytest.approx(90.0 + cam.azimuth_offset_deg)
    assert c.lookat[2] < 3.0 and c.elevation < 0
    smooth = scene.ChaseCamera(time_constant_s=1.0)
    smooth.follow(0.0, np.zeros(3), 0.0)
    c = smooth.follow(0.1, np.zeros(3), math.radians(90.0))
    assert smooth.azimuth_offset_deg < c.azimuth < 90.0 + smooth.azimuth_offset_deg


def test_gif_when_no_encoder(tmp_path):
    w = video_files._GifWriter(tmp_path / video_files.GIF_NAME, (64, 36), fps=15.0)
    for k in range(9):
        w.add(np.full((36, 64, 3), 20 * k, dtype=np.uint8))
    w.close()
    gif = Image.open(tmp_path / video_files.GIF_NAME)
    assert gif.format == "GIF" and gif.n_frames == 3 and gif.size == (32, 18)


def test_view_needs_a_display(monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", "--planes", "10:0"]) == 2
    assert "display" in capsys.readouterr().err


class _FakeViewer:
    """Stands in for mujoco.viewer's Handle: records what the follower does."""

    def __init__(self, model, data, **kw):
        self.m, self.d, self.kw = model, data, kw
        self.cam, self.opt = mujoco.MjvCamera(), mujoco.MjvOption()
        self.user_scn = mujoco.MjvScene(model, maxgeom=400)
        self.syncs, self.texts, self.closed, self.max_user = 0, [], False, 0

    @contextlib.contextmanager
    def lock(self):
        yield

    def is_running(self):
        return not self.closed and self.syncs < 40

    def set_texts(self, texts):
        self.texts = texts

    def sync(self):
        self.syncs += 1
        self.max_user = max(self.max_user, self.user_scn.ngeom)

    def close(self):
        self.closed = True


def test_viewer_follows_the_run_and_stops_when_closed(cfg, monkeypatch):
    from qr01.sim import view

    monkeypatch.setattr(view, "MAX_FRAME_GAP_S", 0.0)  # never drop a frame

    box: dict[str, _FakeViewer] = {}

    def launch(model, data, **kw):
        box["h"] = _FakeViewer(model, data, **kw)
        return box["h"]

    follower = view.ViewerFollower(cfg, speed=1e6, launch=launch)
    result = run_mission(cfg, SCENARIO, "kinematic", observers=[follower])
    h = box["h"]
    assert result.interrupted and h.closed  # the "window" closed after 40 frames
    assert h.syncs == 40 and h.max_user > 30  # ToF points drawn
    assert h.cam.type == mujoco.mjtCamera.mjCAMERA_TRACKING
    assert "plane 1 of 1" in h.texts[0][2]
    assert h.d.time > 1.0  # its own state, following the run


def test_gl_backend_from_environment(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert gl.gl_backend() == "osmesa"
    monkeypatch.setenv("MUJOCO_GL", "glx")
    assert gl.gl_backend() == "egl"
    monkeypatch.delenv("MUJOCO_GL")
    assert gl.gl_backend() == "egl"


def test_rendering_is_not_imported_without_video():
    import subprocess
    import sys

    code = (
        "import sys; from qr01.cli import simulate; from qr01.sim import run; "
        "import qr01.log.mcap_log, qr01.log.report; "
        "bad = [m for m in ('qr01.sim.render', 'qr01.sim.gl', 'qr01.sim.scene', 'OpenGL', "
        "'mujoco.egl', 'mujoco.osmesa') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_short_phases_still_get_their_snapshot():
    assert render.passed_snapshots("transit", "approach") == []
    assert render.passed_snapshots("approach", "align") == ["hover"]
    assert render.passed_snapshots("approach", "descend") == ["hover", "legs_set"]
    assert render.passed_snapshots("descend", "touchdown") == ["touchdown"]
    assert render.passed_snapshots("align", "climb_back") == []  # a refusal


def test_viewer_that_cannot_open_is_a_clear_error(cfg, monkeypatch, capsys):
    from qr01.sim import view

    def broken(model, data, **kw):
        raise RuntimeError("GLFW: no display")

    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(view, "ViewerFollower", _with_launch(view.ViewerFollower, broken))
    assert main(["view", "--planes", "10:0", "--gear", "kinematic"]) == 2
    assert "could not open" in capsys.readouterr().err


def _with_launch(cls, launch):
    def make(*args, **kw):
        return cls(*args, launch=launch, **kw)

    return make
