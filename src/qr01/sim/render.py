"""Offscreen rendering of a run: a chase-camera video and a snapshot of each landing phase.

The pictures are MuJoCo's, rendered offscreen (:mod:`qr01.sim.gl`) on a private ``MjData``
with the scene aids of :mod:`qr01.sim.scene` (the ToF points perception used and rejected, the
estimated plane) and written by :mod:`qr01.sim.video_files`. Nothing here is imported by a run
that does not ask for video (``qr01 simulate --video``).

Frames: world ENU, body FLU. Rendering uses a private ``MjData`` whose ``qpos`` is copied from
the simulation, so a run with a recorder equals one without.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.perception.frame import ToFFrame
from qr01.ports import LegOutput, MissionRecord, RunInfo
from qr01.sim.gl import SNAPSHOT_SIZE, VIDEO_SIZE, OffscreenRenderer
from qr01.sim.scene import (
    LEGEND,
    ChaseCamera,
    ZonePoints,
    decorate_tof,
    ground_below,
    plane_disc,
    status_lines,
    zone_points,
)
from qr01.sim.sim_world import SimObserver
from qr01.sim.simulator import Simulator
from qr01.sim.video_files import save_png, video_writer

#: snapshot name -> the mission phase whose start it shows ("rest" is taken at its end)
SNAPSHOT_PHASES = {"hover": "align", "legs_set": "descend", "touchdown": "touchdown"}
REST_SNAPSHOT = "rest"
SNAPSHOT_ORDER = ("hover", "legs_set", "touchdown", "rest")
LANDING_PHASES = ("approach", "align", "descend", "touchdown", "rest")
#: snapshot -> (elevation, azimuth offset from the heading) of its camera (deg): the hover
#: picture looks down on the ToF footprint, the others look along the pads (body x), the
#: view in which the two legs' different lengths match the slope
SNAPSHOT_VIEWS = {
    "hover": (-30.0, 35.0),
    "legs_set": (-12.0, 0.0),
    "touchdown": (-12.0, 0.0),
    "rest": (-12.0, 0.0),
}


def passed_snapshots(before: str, now: str) -> list[str]:
    """Snapshots whose phase started between two records (phase ``before`` to ``now``).

    Phases shorter than a record (40 ms) are seen only as a jump over them, e.g. approach to
    descend when the legs were already set on arrival: the skipped phase's snapshot is taken
    at the same moment.
    """
    if now not in LANDING_PHASES:
        return []
    lo = LANDING_PHASES.index(before) if before in LANDING_PHASES else -1
    hi = LANDING_PHASES.index(now)
    return [
        name for name, start in SNAPSHOT_PHASES.items() if lo < LANDING_PHASES.index(start) <= hi
    ]


@dataclass
class _Moment:
    """What a picture needs: the state and the latest sensor frame and controller output."""

    t: float
    qpos: NDArray[np.float64]
    frame: ToFFrame | None
    leg: LegOutput | None
    phase: str
    plane: int


class VideoRecorder(SimObserver):
    """Run observer that renders ``landing.mp4`` (or ``landing.gif``) and phase snapshots.

    Parameters
    ----------
    cfg : VehicleConfig
    out : Path
        Run folder.
    fps : float
        Video frames per second of simulated time; a frame is taken at the first ToF frame
        after each interval (the ToF runs at ``cfg.tof.rate_hz``).
    speed : float
        Playback speed: the file plays at ``fps * speed`` frames per second.
    size : tuple of 2 int
        Video (width, height) in px; snapshots are ``SNAPSHOT_SIZE``.
    video, snapshots : bool
        What to write.
    fmt : {"auto", "mp4", "gif"}
        Video container; "auto" is MP4 when imageio-ffmpeg is installed.

    Snapshots are ``snap_plane{N}_{hover,legs_set,touchdown,rest}.png``: the start of the align
    phase (hovering over the plane), the start of the descent (legs set), the touchdown, and
    the end of the rest with the motors off.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        out: Path,
        *,
        fps: float = 15.0,
        speed: float = 1.0,
        size: tuple[int, int] = VIDEO_SIZE,
        video: bool = True,
        snapshots: bool = True,
        fmt: str = "auto",
    ):
        self.cfg, self.out = cfg, Path(out)
        self.fps, self.speed, self.size = fps, speed, size
        self.video, self.snapshots, self.fmt = video, snapshots, fmt
        self.frames_written = 0
        self.snapshot_paths: list[Path] = []
        self.render_time_s = 0.0
        self.video_path: Path | None = None
        self._writer: Any = None
        self._renderer: OffscreenRenderer | None = None
        self._next_t = 0.0
        self._phase, self._plane = "", 0
        self._frame: ToFFrame | None = None
        self._leg: LegOutput | None = None
        self._rest: _Moment | None = None
        self._ground = 0.0
        self._sim: Simulator | None = None

    # ---------------------------------------------------------------- callbacks
    def on_simulator(self, sim: Simulator) -> None:
        self._sim = sim

    def on_start(self, info: RunInfo) -> None:
        """Create the GL context and the video file."""
        t0 = time.perf_counter()
        self.out.mkdir(parents=True, exist_ok=True)
        sim = self._sim
        if sim is None:
            raise RuntimeError("the video records a simulation: no on_simulator came")
        self._zones = sim.tof.zones
        self._n_planes = len(info.planes)
        self._renderer = OffscreenRenderer(sim.model, SNAPSHOT_SIZE)
        self._camera = ChaseCamera()
        if self.video:
            self._writer = video_writer(self.out, self.size, self.fps * self.speed, self.fmt)
            self.video_path = self._writer.path
        self.render_time_s += time.perf_counter() - t0

    def on_frame(self, t: float, frame: ToFFrame, leg: LegOutput) -> None:
        """Keep the frame for the scene aids; add a video frame when one is due."""
        self._frame, self._leg = frame, leg
        if self._writer is not None and t >= self._next_t - 1e-9:
            self._next_t = max(self._next_t + 1.0 / self.fps, t)
            rgb = self._picture(self._moment(t), self.size)
            self._writer.add(rgb)
            self.frames_written += 1

    def on_record(self, rec: MissionRecord) -> None:
        """Watch the mission phase and take the snapshots at its transitions."""
        t, phase, plane = rec.time_s, rec.status.phase, rec.status.target_index
        before, self._phase, self._plane = self._phase, phase, plane
        if phase == before:
            if phase == "rest":
                self._rest = self._moment(t)
            return
        if self._rest is not None:
            self._snapshot(REST_SNAPSHOT, self._rest)
            self._rest = None
        for name in passed_snapshots(before, phase):
            self._snapshot(name, self._moment(t))
        if phase == "rest":
            self._rest = self._moment(t)

    def on_finish(self, result: Any) -> None:
        """Close the video, take a pending rest snapshot and free the GL context."""
        if self._rest is not None:
            self._snapshot(REST_SNAPSHOT, self._rest)
            self._rest = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------------- pictures
    def _moment(self, t: float) -> _Moment:
        assert self._sim is not None  # on_start refused to start without it
        qpos = self._sim.data.qpos.copy()
        return _Moment(t, qpos, self._frame, self._leg, self._phase, self._plane)

    def _snapshot(self, name: str, m: _Moment) -> None:
        if not self.snapshots or self._renderer is None:
            return
        elevation, azimuth = SNAPSHOT_VIEWS[name]
        cam = ChaseCamera(time_constant_s=0.0, elevation_deg=elevation, azimuth_offset_deg=azimuth)
        rgb = self._picture(m, SNAPSHOT_SIZE, camera=cam)
        path = save_png(rgb, self.out / f"snap_plane{m.plane + 1}_{name}.png")
        self.snapshot_paths.append(path)

    def _picture(
        self,
        m: _Moment,
        size: tuple[int, int],
        camera: ChaseCamera | None = None,
    ) -> NDArray[np.uint8]:
        """Render a moment with the chase camera (or ``camera``), the aids and the text."""
        t0 = time.perf_counter()
        assert self._renderer is not None
        pos, quat = m.qpos[:3], m.qpos[3:7]
        rot_flat = np.zeros(9)
        mujoco.mju_quat2Mat(rot_flat, quat)
        rot = rot_flat.reshape(3, 3)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        z = self._zones
        points = zone_points(m.leg, z.origin_body_m, pos, rot) if m.frame is not None else None
        self._ground = ground_below(points, self._ground)
        cam = (camera or self._camera).follow(m.t, pos, yaw, self._ground)
        draw = decorate_tof(points, plane_disc(m.leg, pos, rot))
        rgb = self._renderer.render(m.qpos, cam, size, draw, _overlay(m, self._n_planes, points))
        self.render_time_s += time.perf_counter() - t0
        return rgb


def _overlay(m: _Moment, n_planes: int, points: ZonePoints | None) -> tuple[str, str, str]:
    """Text drawn on a picture: status top left, legend bottom left."""
    return status_lines(m.t, m.phase, m.plane, n_planes, m.leg, points), "", LEGEND
