"""``qr01 view``: MuJoCo's interactive viewer following a live mission run.

The run is the same as ``qr01 simulate`` (same scenario flags, same observer API); the viewer
watches it through :class:`ViewerFollower`, paced to wall-clock time (``--speed``). The viewer
shows a private copy of the model and state, so dragging bodies in the window does not change
the run. Needs a display (X11 or Wayland); on a headless machine use ``qr01 simulate --video``
or run under ``xvfb-run``. On macOS the viewer needs ``mjpython`` instead of ``python``.
"""

from __future__ import annotations

import copy
import os
import time
from typing import Any

from qr01.config import VehicleConfig
from qr01.perception.frame import ToFFrame
from qr01.ports import LegOutput, MissionRecord, RunInfo
from qr01.sim.sim_world import SimObserver
from qr01.sim.simulator import Simulator

MAX_FRAME_GAP_S = 0.5  # when the viewer cannot keep up, still show a frame this often


class ViewerError(RuntimeError):
    """The viewer window could not be opened."""


def display_available() -> bool:
    """Whether a window system is reachable (``DISPLAY`` or ``WAYLAND_DISPLAY`` is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class ViewerFollower(SimObserver):
    """Run observer that mirrors the simulation into MuJoCo's passive viewer.

    Parameters
    ----------
    cfg : VehicleConfig
    speed : float
        Simulated seconds per wall second; the run sleeps to keep this pace.
    keep_open : bool
        After the run, wait until the user closes the window.
    launch : callable, optional
        ``mujoco.viewer.launch_passive`` or a stand-in with its signature (tests).

    Closing the window stops the run as Ctrl-C does (the result is marked interrupted). When
    drawing is slower than the pace (software OpenGL), viewer frames are dropped, at most
    ``MAX_FRAME_GAP_S`` apart, so that the run keeps its speed.
    """

    def __init__(
        self,
        cfg: VehicleConfig,
        speed: float = 1.0,
        keep_open: bool = False,
        launch: Any = None,
    ):
        self.cfg, self.speed, self.keep_open = cfg, max(speed, 1e-3), keep_open
        self._launch = launch
        self._frame: ToFFrame | None = None
        self._leg: LegOutput | None = None
        self.handle: Any = None
        self._sim: Simulator | None = None

    def on_simulator(self, sim: Simulator) -> None:
        self._sim = sim

    def on_start(self, info: RunInfo) -> None:
        """Open the viewer on a copy of the model, camera tracking the vehicle."""
        import mujoco

        if self._launch is None:
            import mujoco.viewer

            self._launch = mujoco.viewer.launch_passive
        sim = self._sim
        if sim is None:
            raise RuntimeError("the viewer follows a simulation: no on_simulator came")
        self._zones = sim.tof.zones
        self._n_planes = len(info.planes)
        self.model = copy.copy(sim.model)
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = sim.data.qpos
        mujoco.mj_forward(self.model, self.data)
        try:
            self.handle = self._launch(
                self.model, self.data, show_left_ui=False, show_right_ui=False
            )
        except Exception as err:  # GLFW or OpenGL failing to open a window
            raise ViewerError(f"could not open MuJoCo's viewer: {err}") from err
        with self.handle.lock():
            cam = self.handle.cam
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = self.model.body("base").id
            cam.distance, cam.elevation, cam.azimuth = 1.8, -25.0, 210.0
            self.handle.opt.geomgroup[3] = 1
        self._wall0, self._t0 = time.perf_counter(), sim.time_s
        self._last_sync = self._wall0

    def on_frame(self, t: float, frame: ToFFrame, leg: LegOutput) -> None:
        """Keep the latest frame and controller output for the scene aids."""
        self._frame, self._leg = frame, leg

    def on_record(self, rec: MissionRecord) -> None:
        """Copy the state into the viewer, draw the aids, keep pace; stop if it was closed."""
        import mujoco

        t, odom, status = rec.time_s, rec.odom, rec.status

        from qr01.sim.scene import LEGEND, decorate_tof, plane_disc, status_lines, zone_points

        h = self.handle
        if h is None:
            return
        if not h.is_running():
            raise KeyboardInterrupt  # run_mission ends cleanly, marked interrupted
        now = time.perf_counter()
        lag = self._wall0 + (t - self._t0) / self.speed - now
        if lag < 0 and now - self._last_sync < MAX_FRAME_GAP_S:
            return  # behind the wall clock: drop this viewer frame, not simulated time
        pos, rot = odom.position_m, odom.rotation
        points = None
        if self._frame is not None:
            points = zone_points(self._leg, self._zones.origin_body_m, pos, rot)
        text = status_lines(
            t,
            status.phase,
            status.target_index,
            self._n_planes,
            self._leg,
            points,
        )
        assert self._sim is not None  # on_start refused to start without it
        with h.lock():
            self.data.qpos[:] = self._sim.data.qpos
            self.data.time = t
            mujoco.mj_forward(self.model, self.data)
            h.user_scn.ngeom = 0
            decorate_tof(points, plane_disc(self._leg, pos, rot))(h.user_scn)
        if hasattr(h, "set_texts"):  # MuJoCo >= 3.3
            h.set_texts(
                [
                    (None, mujoco.mjtGridPos.mjGRID_TOPLEFT, text, None),
                    (None, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, LEGEND, None),
                ]
            )
        h.sync()
        self._last_sync = time.perf_counter()
        lag = self._wall0 + (t - self._t0) / self.speed - self._last_sync
        if lag > 0:
            time.sleep(lag)

    def on_finish(self, result: Any) -> None:
        """Optionally wait for the window to be closed, then close the viewer."""
        h, self.handle = self.handle, None
        if h is None:
            return
        try:
            while self.keep_open and h.is_running():
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
        h.close()
