"""MCAP log of a run with ROS 2 message schemas: opens in Foxglove, plays with ``ros2 bag play``.

Schemas are the ROS 2 ``.msg`` definitions of :mod:`qr01.log.ros_msgs`; messages are CDR
encoded by :mod:`qr01.log.cdr` (the writer needs only ``mcap``; ``mcap-ros2-support`` reads
them back). Every channel carries the
``offered_qos_profiles`` metadata that rosbag2 reads, and a rosbag2 ``metadata.yaml`` is written
next to the file so that the run folder itself is a bag (``ros2 bag play runs/<run>``); the
``.mcap`` alone also plays (``ros2 bag play -s mcap runs/<run>/run.mcap``). Timestamps (log,
publish and header stamps) are simulated time since the start of the run.

Topics (thesis names where it names them, 4.2)
----------------------------------------------
Per ToF frame (``cfg.tof.rate_hz``):

- ``/laser`` sensor_msgs/PointCloud2: the 8 x 8 zones as an organised cloud in frame ``tof``
  (fields x, y, z, range [m], status, used): the points perception placed
  (``PlaneEstimate.points_body``, range error undone), NaN for zones without a measurement,
  ``used`` the zones the plane fit used.
- ``/laser/ranges`` std_msgs/Float32MultiArray: the 64 reported ranges (m), driver order.
- ``/joint_command`` std_msgs/Float64: servo target (rad) from the leg controller.
- ``/yaw_target``, ``/pad_distance`` std_msgs/Float64 (rad, m): only when the controller has
  an estimate.
- ``/plane_marker`` visualization_msgs/Marker: the estimated plane as a thin disc in
  ``base_link`` (action DELETE while there is no estimate).

At the time-series rate (25 Hz):

- ``/odometry`` nav_msgs/Odometry: pose in ``world``, twist in ``base_link``: the truth when
  the loop knows it (the record's ``RecordTruth.pose``: a simulation flying on an estimate),
  else the vehicle's odometry.
- ``/odometry/estimate`` nav_msgs/Odometry: what the landing node flew on (the estimator's
  output; the truth itself with ``--localization truth``), with the position covariance
  when the record has the estimate's ``position_sd_m``.
- ``/tf`` tf2_msgs/TFMessage: world -> base_link, from ``/odometry``.
- ``/servo_state`` sensor_msgs/JointState: servo, leg_left, leg_right (actual position and
  velocity, rad, rad/s) and ``servo_target`` (the commanded angle, so that one message holds
  target and actual as the thesis's Fig. 44).
- ``/mission/phase`` std_msgs/String.
- ``/vehicle/legs`` visualization_msgs/Marker: legs and pads as lines in ``base_link``.

Once at the start (transient-local QoS): ``/tf_static`` (base_link -> tof),
``/world/planes`` and ``/vehicle/body`` (visualization_msgs/MarkerArray).

Only in runs that render the camera (``--localization vision-render``), at most one per record
(:data:`OPTIONAL_TOPICS`, registered at their first message):

- ``/camera/image_raw/compressed`` sensor_msgs/CompressedImage: the grey frame as JPEG
  (image_transport's name for the compressed ``/camera/image_raw``), frame ``camera``, at most
  5 Hz (a frame is about 60 kB);
- ``/tag_detections`` apriltag_msgs/AprilTagDetectionArray (the ROS 2 ``apriltag_ros``
  message): id, corners and centre (AprilTag's pixel convention, centres at +0.5), decision
  margin and the homography of each detected tag. Playing it with ``ros2 bag play`` needs the
  ``apriltag_msgs`` package.

Frames: ``world`` is ENU, ``base_link`` FLU, ``tof`` the sensor frame of
:mod:`qr01.perception.zones` (looks along -z).
"""

from __future__ import annotations

import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from qr01.config import VehicleConfig
from qr01.gear.linkage import LinkageGeometry, leg_segments_body
from qr01.geometry import quat_from_matrix, quat_to_matrix
from qr01.log.cdr import ENCODERS, ZERO_COVARIANCE
from qr01.log.ros_msgs import (
    BASE,
    CAMERA,
    CLOUD_DTYPE,
    CLOUD_FIELDS,
    JOINTS,
    JPEG_QUALITY,
    OPTIONAL_TOPICS,
    PLANE_DISC_M,
    TOF,
    TOPICS,
    WORLD,
    color,
    header,
    marker,
    msgdef,
    nanoseconds,
    qos_yaml,
    quat_wxyz,
    quat_z_to,
    tag_detection_dict,
    vec,
)
from qr01.perception.zones import ZoneGeometry
from qr01.ports import (
    LegOutput,
    MissionRecord,
    RunObserver,
    ToFFrame,
    VisionRecord,
)
from qr01.world import PLANE_THICKNESS_M

# ------------------------------------------------------------------ the recorder


#: the attachment that holds the run's time series (numpy's .npz of float columns)
SERIES_ATTACHMENT = "timeseries.npz"


def series_npz(series: dict[str, Any]) -> bytes:
    """The time-series columns as one compressed ``.npz``."""
    buf = io.BytesIO()
    columns: dict[str, Any] = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    np.savez_compressed(buf, **columns)
    return buf.getvalue()


class McapReadError(ValueError):
    """An MCAP file without the run's summary or time series; the message says which."""


def read_run(path: Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The summary and the time series a :class:`McapRecorder` stored at the end of a run.

    Raises
    ------
    McapReadError
        If the file cannot be read, or the run did not finish writing it (no summary).
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    summary, series = None, None
    try:
        with Path(path).open("rb") as f:
            reader = make_reader(f)
            for meta in reader.iter_metadata():
                if meta.name == "qr01_result":
                    summary = json.loads(meta.metadata["summary"])
            for att in reader.iter_attachments():
                if att.name == SERIES_ATTACHMENT:
                    with np.load(io.BytesIO(att.data)) as z:
                        series = {k: z[k] for k in z.files}
    except (OSError, McapError, ValueError, KeyError) as err:
        raise McapReadError(f"{path}: cannot read the run from it ({err})") from None
    if summary is None or series is None:
        missing = "the summary" if summary is None else "the time series"
        raise McapReadError(f"{path}: {missing} is not in it (the run did not finish writing)")
    return summary, series


def _or(value: float | None, default: float) -> float:
    return default if value is None else float(value)


class McapRecorder(RunObserver):
    """Run observer that writes the MCAP log (and rosbag2 ``metadata.yaml`` next to it).

    Parameters
    ----------
    cfg : VehicleConfig
    path : Path
        The ``.mcap`` file; its folder gets ``metadata.yaml`` when ``bag_metadata``.
    bag_metadata : bool
        Write rosbag2's ``metadata.yaml`` so that the folder plays as a bag.
    """

    def __init__(self, cfg: VehicleConfig, path: Path, *, bag_metadata: bool = True):
        self.cfg, self.path, self.bag_metadata = cfg, Path(path), bag_metadata
        self.counts: dict[str, int] = {}
        self._writer: Any = None
        self._t0 = self._t1 = 0.0

    # ---------------------------------------------------------------- setup
    def on_start(self, info: Any) -> None:
        """Open the file, register schemas and channels, write the static topics.

        ``info`` is a :class:`qr01.sim.run.RunInfo` (or anything with its fields): time,
        gear, seed, planes and vehicle parts; the simulator itself is never used.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="qr01")
        self._schemas: dict[str, int] = {}
        self._chan: dict[str, int] = {}
        for topic in TOPICS:
            self._register(topic)
        self._writer.add_metadata(
            "qr01",
            {
                "gear": str(info.gear),
                "seed": str(info.seed),
                "planes": json.dumps(
                    [[p.slope_deg, p.aspect_deg, *p.centre_m] for p in info.planes]
                ),
                "time": "seconds of the run's clock (simulated time, or the vehicle's clock)",
            },
        )
        self._bind()
        t = info.time_s
        self._t0 = t
        self._static(t, info)

    def _register(self, topic: str) -> None:
        rtype, latched = TOPICS.get(topic) or OPTIONAL_TOPICS[topic]
        if rtype not in self._schemas:
            text = msgdef(rtype)
            self._schemas[rtype] = self._writer.register_schema(rtype, "ros2msg", text.encode())
        self._chan[topic] = self._writer.register_channel(
            topic, "cdr", self._schemas[rtype], {"offered_qos_profiles": qos_yaml(latched)}
        )
        self.counts[topic] = 0

    def _bind(self) -> None:
        z = ZoneGeometry.from_config(self.cfg.tof)
        self._tof_pose = (np.asarray(z.origin_body_m), np.asarray(z.rotation_body_from_sensor))
        self._n_side = int(z.zones_per_side)
        self._geometry = LinkageGeometry.from_gear(self.cfg.gear)
        self._pad_half = 0.5 * self.cfg.gear.pad_length_m

    def _static(self, t: float, info: Any) -> None:
        origin, rot = self._tof_pose
        tf = {
            "header": header(t, BASE),
            "child_frame_id": TOF,
            "transform": {
                "translation": vec(origin),
                "rotation": quat_wxyz(quat_from_matrix(rot)),
            },
        }
        self._write("/tf_static", t, {"transforms": [tf]})
        planes = []
        for i, p in enumerate(info.planes, start=1):
            r = p.rotation
            centre = np.asarray(p.centre_m) - r[:, 2] * PLANE_THICKNESS_M / 2.0
            planes.append(
                marker(
                    t,
                    WORLD,
                    "planes",
                    i,
                    1,
                    pose={"position": vec(centre), "orientation": quat_wxyz(quat_from_matrix(r))},
                    scale=vec((p.size_m[0], p.size_m[1], PLANE_THICKNESS_M)),
                    color=color(0.75, 0.62, 0.45, 1.0),
                )
            )
        self._write("/world/planes", t, {"markers": planes})
        parts = [
            marker(
                t,
                BASE,
                str(part["name"]).rstrip("0123456789"),
                i,
                1 if part["shape"] == "box" else 3,
                frame_locked=True,
                pose={"position": vec(part["pos"]), "orientation": {"w": 1.0}},
                scale=vec(part["size"]),
                color=color(*(float(c) for c in part["rgba"])),
            )
            for i, part in enumerate(info.vehicle_parts)
        ]
        self._write("/vehicle/body", t, {"markers": parts})

    # ---------------------------------------------------------------- per frame
    def on_frame(self, t: float, frame: ToFFrame, leg: LegOutput) -> None:
        """ToF cloud and ranges, and the leg controller's outputs."""
        r = np.asarray(frame.distance_mm, dtype=float) / 1000.0
        self._write("/laser", t, self._cloud(t, frame, leg, r))
        n = self._n_side
        self._write(
            "/laser/ranges",
            t,
            {
                "layout": {
                    "dim": [
                        {"label": "rows", "size": n, "stride": n * n},
                        {"label": "columns", "size": n, "stride": n},
                    ],
                    "data_offset": 0,
                },
                "data": r.astype(np.float32).tolist(),
            },
        )
        self._write("/joint_command", t, {"data": float(leg.servo_target_rad)})
        if leg.yaw_target_rad is not None:
            self._write("/yaw_target", t, {"data": float(leg.yaw_target_rad)})
        if leg.pad_distance_m is not None:
            self._write("/pad_distance", t, {"data": float(leg.pad_distance_m)})
        self._write("/plane_marker", t, self._plane_marker(t, leg))

    def _cloud(
        self, t: float, frame: ToFFrame, leg: LegOutput, r: NDArray[np.float64]
    ) -> dict[str, Any]:
        status = np.asarray(frame.target_status)
        pts = np.zeros(r.shape[0], dtype=CLOUD_DTYPE)
        body, used = leg.estimate.points_body, leg.estimate.used_zones()
        if body is not None and used is not None and body.shape == (r.shape[0], 3):
            # perception's points (NaN where a zone has no measurement), in the sensor frame
            origin, rot = self._tof_pose
            pts["x"], pts["y"], pts["z"] = ((body - origin) @ rot).T
            pts["used"] = used
        else:
            pts["x"] = pts["y"] = pts["z"] = np.nan
        pts["range"] = r
        pts["status"] = status
        n = self._n_side
        return {
            "header": header(t, TOF),
            "height": n,
            "width": n,
            "fields": CLOUD_FIELDS,
            "is_bigendian": False,
            "point_step": CLOUD_DTYPE.itemsize,
            "row_step": CLOUD_DTYPE.itemsize * n,
            "data": pts.tobytes(),
            "is_dense": False,
        }

    def _plane_marker(self, t: float, leg: LegOutput) -> dict[str, Any]:
        e = leg.estimate
        if not e.valid:
            return marker(t, BASE, "plane_estimate", 0, 3, action=2)
        return marker(
            t,
            BASE,
            "plane_estimate",
            0,
            3,
            pose={"position": vec(e.point), "orientation": quat_wxyz(quat_z_to(e.normal))},
            scale=vec(PLANE_DISC_M),
            color=color(0.15, 0.5, 1.0, 0.45),
        )

    # ---------------------------------------------------------------- per record
    def on_record(self, rec: MissionRecord) -> None:
        """Odometry, TF, servo state, mission phase and the legs, at the mission rate.

        Without the simulator's servo and leg angles (a real vehicle) the commanded servo
        angle stands in and the leg angles are NaN.
        """
        t, odom, leg, truth = rec.time_s, rec.odom, rec.leg, rec.truth
        w = odom.angular_velocity_radps
        sd = truth.position_sd_m
        est = self._odometry_msg(t, odom.position_m, odom.quat_wxyz, odom.velocity_mps, w, sd)
        if truth.pose is not None:
            p = truth.pose
            true = self._odometry_msg(t, p.position_m, p.quat_wxyz, p.velocity_mps, w, None)
        else:
            true = est
        self._write("/odometry", t, true)
        self._write("/odometry/estimate", t, est)
        pose = true["pose"]["pose"]
        tf = {
            "header": header(t, WORLD),
            "child_frame_id": BASE,
            "transform": {"translation": pose["position"], "rotation": pose["orientation"]},
        }
        self._write("/tf", t, {"transforms": [tf]})
        if truth.vision is not None and truth.vision.detections is not None:
            self._camera(truth.vision)
        command = leg.servo_target_rad if leg is not None else 0.0
        target = _or(truth.servo_target_rad, command)
        servo = _or(truth.servo_actual_rad, target)
        pos = [servo, _or(truth.leg_left_rad, math.nan), _or(truth.leg_right_rad, math.nan)]
        self._write(
            "/servo_state",
            t,
            {
                "header": header(t, BASE),
                "name": [*JOINTS, "servo_target"],
                "position": [*pos, target],
                "velocity": [math.nan] * 4,
                "effort": [],
            },
        )
        self._write("/mission/phase", t, {"data": rec.status.phase})
        self._write("/vehicle/legs", t, self._legs(t, servo))

    def _odometry_msg(
        self,
        t: float,
        p: Any,
        q: Any,
        v: Any,
        w: Any,
        position_sd_m: tuple[float, float, float] | None,
    ) -> dict[str, Any]:
        """nav_msgs/Odometry: pose in ``world``, twist in ``base_link``; the position
        covariance from the estimate's sds (m) when given."""
        rot = quat_to_matrix(q)
        cov = list(ZERO_COVARIANCE)
        if position_sd_m is not None:
            for k, sd in enumerate(position_sd_m):
                cov[7 * k] = float(sd) ** 2
        return {
            "header": header(t, WORLD),
            "child_frame_id": BASE,
            "pose": {
                "pose": {"position": vec(p), "orientation": quat_wxyz(q)},
                "covariance": cov,
            },
            "twist": {
                "twist": {
                    "linear": vec(rot.T @ np.asarray(v, dtype=float)),
                    "angular": vec(w),
                }
            },
        }

    def _camera(self, vision: VisionRecord) -> None:
        """The rendered frame as JPEG (when the record carries it) and its tag detections."""
        import cv2

        t = vision.time_s
        if vision.image is not None:
            quality = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY]
            ok, jpg = cv2.imencode(".jpg", np.asarray(vision.image, np.uint8), quality)
            if ok:
                msg = {
                    "header": header(t, CAMERA),
                    "format": "mono8; jpeg compressed mono8",
                    "data": jpg.tobytes(),
                }
                self._write("/camera/image_raw/compressed", t, msg)
        dets = [tag_detection_dict(d) for d in vision.detections or ()]
        self._write("/tag_detections", t, {"header": header(t, CAMERA), "detections": dets})

    def _legs(self, t: float, servo_rad: float) -> dict[str, Any]:
        """Both legs from the gear's forward kinematics at ``servo_rad``, body FLU: pivot to
        pad centre, then the pad as a segment across the gear plane (along body x)."""
        seg = leg_segments_body(self._geometry, self.cfg.gear.servo_axis_body_m, servo_rad)
        along = np.array([self._pad_half, 0.0, 0.0])
        pts = []
        for pivot, pad in zip(seg.pivots, seg.pads, strict=True):
            pts += [vec(pivot), vec(pad), vec(pad - along), vec(pad + along)]
        return marker(
            t,
            BASE,
            "legs",
            0,
            5,
            scale={"x": 0.012},
            color=color(0.1, 0.1, 0.12, 1.0),
            points=pts,
        )

    # ---------------------------------------------------------------- output
    def _write(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        if topic not in self._chan:
            self._register(topic)
        rtype = (TOPICS.get(topic) or OPTIONAL_TOPICS[topic])[0]
        ns = nanoseconds(t)
        seq = self.counts[topic]
        self._writer.add_message(self._chan[topic], ns, ENCODERS[rtype](msg), ns, seq)
        self.counts[topic] = seq + 1
        self._t1 = max(self._t1, t)

    def on_finish(self, result: Any) -> None:
        """Summary as MCAP metadata, the file's index, and rosbag2's ``metadata.yaml``."""
        if self._writer is None:
            return
        summary = result.summary()
        self._writer.add_metadata(
            "qr01_result",
            {"success": str(summary["success"]).lower(), "summary": json.dumps(summary)},
        )
        # the run's time series, so that `qr01 report` can make the figures, the Parquet
        # table and report.html from this file alone (the Pi writes no Parquet)
        ns = nanoseconds(self._t1)
        self._writer.add_attachment(
            ns, ns, SERIES_ATTACHMENT, "application/x-npz", series_npz(result.series)
        )
        self._writer.finish()
        self._file.close()
        self._writer = None
        if self.bag_metadata:
            (self.path.parent / "metadata.yaml").write_text(self.bag_yaml())

    def bag_yaml(self) -> str:
        """rosbag2 ``metadata.yaml`` (format version 5, Humble) for this file."""
        start, dur = nanoseconds(self._t0), nanoseconds(self._t1) - nanoseconds(self._t0)
        total = sum(self.counts.values())
        topics = []
        for topic in self._chan:
            rtype, latched = TOPICS.get(topic) or OPTIONAL_TOPICS[topic]
            topics.append(
                "    - topic_metadata:\n"
                f"        name: {topic}\n"
                f"        type: {rtype}\n"
                "        serialization_format: cdr\n"
                f"        offered_qos_profiles: {json.dumps(qos_yaml(latched))}\n"
                f"      message_count: {self.counts[topic]}"
            )
        name = self.path.name
        return (
            "rosbag2_bagfile_information:\n"
            "  version: 5\n"
            "  storage_identifier: mcap\n"
            f"  duration:\n    nanoseconds: {dur}\n"
            f"  starting_time:\n    nanoseconds_since_epoch: {start}\n"
            f"  message_count: {total}\n"
            "  topics_with_message_count:\n" + "\n".join(topics) + "\n"
            '  compression_format: ""\n'
            '  compression_mode: ""\n'
            f"  relative_file_paths:\n    - {name}\n"
            f"  files:\n    - path: {name}\n"
            f"      starting_time:\n        nanoseconds_since_epoch: {start}\n"
            f"      duration:\n        nanoseconds: {dur}\n"
            f"      message_count: {total}\n"
        )
