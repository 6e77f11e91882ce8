"""The ROS 2 messages QR01 writes (MCAP) and publishes (the DDS bus): their ``.msg``
definitions, QoS profiles, topic table and the helpers that build the message dicts.

Schemas are ROS 2 ``.msg`` definitions written here (``ros2msg`` schema encoding, with their
dependencies appended as ``ros2 bag record`` does). :mod:`qr01.log.cdr` encodes the dicts;
:mod:`qr01.log.mcap_log` writes them; :mod:`qr01.hw.dds.ros_bus` publishes them.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np
from numpy.typing import NDArray

from qr01.geometry import QuatLike, quat_from_two_vectors

_SEP = "=" * 80

#: Each type's own fields (ROS 2 ``.msg``); :func:`msgdef` appends the dependencies.
MSG_FIELDS: dict[str, str] = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "std_msgs/Float64": "float64 data",
    "std_msgs/String": "string data",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "std_msgs/MultiArrayDimension": "string label\nuint32 size\nuint32 stride",
    "std_msgs/MultiArrayLayout": "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset",
    "std_msgs/Float32MultiArray": "std_msgs/MultiArrayLayout layout\nfloat32[] data",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Transform": (
        "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation"
    ),
    "geometry_msgs/TransformStamped": (
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform"
    ),
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms",
    "nav_msgs/Odometry": (
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist"
    ),
    "sensor_msgs/PointField": (
        "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
        "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
        "string name\nuint32 offset\nuint8 datatype\nuint32 count"
    ),
    "sensor_msgs/PointCloud2": (
        "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
        "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense"
    ),
    "sensor_msgs/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort"
    ),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
    "visualization_msgs/Marker": (
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n"
        "int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n"
        "int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n"
        "int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n"
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n"
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n"
        "std_msgs/ColorRGBA[] colors\nstring texture_resource\n"
        "sensor_msgs/CompressedImage texture\nvisualization_msgs/UVCoordinate[] uv_coordinates\n"
        "string text\nstring mesh_resource\nvisualization_msgs/MeshFile mesh_file\n"
        "bool mesh_use_embedded_materials"
    ),
    "visualization_msgs/MarkerArray": "visualization_msgs/Marker[] markers",
    "apriltag_msgs/Point": "float64 x\nfloat64 y",
    "apriltag_msgs/AprilTagDetection": (
        "string family\nint32 id\nint32 hamming\nfloat32 goodness\nfloat32 decision_margin\n"
        "apriltag_msgs/Point centre\napriltag_msgs/Point[4] corners\nfloat64[9] homography"
    ),
    "apriltag_msgs/AprilTagDetectionArray": (
        "std_msgs/Header header\napriltag_msgs/AprilTagDetection[] detections"
    ),
}

_TYPE_RE = re.compile(r"^([A-Za-z_]\w*/\w+)(\[\d*\])?\s")


def _deps(name: str) -> list[str]:
    """Complex field types of ``name``'s own definition, in order of appearance."""
    out = []
    for line in MSG_FIELDS[name].splitlines():
        m = _TYPE_RE.match(line)
        if m and m.group(1) not in out:
            out.append(m.group(1))
    return out


def msgdef(ros_type: str) -> str:
    """Full ``ros2msg`` text of a type: its fields, then every dependency once (depth first).

    Parameters
    ----------
    ros_type : str
        ``"pkg/msg/Type"`` or ``"pkg/Type"``.
    """
    name = ros_type.replace("/msg/", "/")
    order: list[str] = []

    def visit(n: str) -> None:
        for d in _deps(n):
            if d not in order:
                order.append(d)
                visit(d)

    visit(name)
    parts = [MSG_FIELDS[name]] + [f"{_SEP}\nMSG: {d}\n{MSG_FIELDS[d]}" for d in order]
    return "\n".join(parts) + "\n"


def _full(name: str) -> str:
    pkg, typ = name.split("/")
    return f"{pkg}/msg/{typ}"


# ------------------------------------------------------------------ QoS and topics

_INF = "    sec: 9223372036\n    nsec: 854775807"


def qos_yaml(transient_local: bool = False) -> str:
    """rosbag2's ``offered_qos_profiles`` (the numeric form of Humble, read by later releases).

    Volatile topics get rosbag2's "unknown history, depth 0" profile; latched ones keep-last 1,
    transient local, so that ``ros2 bag play`` republishes them to late subscribers.
    """
    history, depth, durability = (1, 1, 1) if transient_local else (3, 0, 2)
    return (
        f"- history: {history}\n  depth: {depth}\n  reliability: 1\n  durability: {durability}\n"
        f"  deadline:\n{_INF}\n  lifespan:\n{_INF}\n  liveliness: 1\n"
        f"  liveliness_lease_duration:\n{_INF}\n  avoid_ros_namespace_conventions: false"
    )


#: topic -> (type, latched)
TOPICS: dict[str, tuple[str, bool]] = {
    "/tf_static": ("tf2_msgs/msg/TFMessage", True),
    "/world/planes": ("visualization_msgs/msg/MarkerArray", True),
    "/vehicle/body": ("visualization_msgs/msg/MarkerArray", True),
    "/laser": ("sensor_msgs/msg/PointCloud2", False),
    "/laser/ranges": ("std_msgs/msg/Float32MultiArray", False),
    "/joint_command": ("std_msgs/msg/Float64", False),
    "/yaw_target": ("std_msgs/msg/Float64", False),
    "/pad_distance": ("std_msgs/msg/Float64", False),
    "/plane_marker": ("visualization_msgs/msg/Marker", False),
    "/odometry": ("nav_msgs/msg/Odometry", False),
    "/odometry/estimate": ("nav_msgs/msg/Odometry", False),
    "/tf": ("tf2_msgs/msg/TFMessage", False),
    "/servo_state": ("sensor_msgs/msg/JointState", False),
    "/mission/phase": ("std_msgs/msg/String", False),
    "/vehicle/legs": ("visualization_msgs/msg/Marker", False),
}

#: topic -> (type, latched) of topics only some runs have, registered at their first message
OPTIONAL_TOPICS: dict[str, tuple[str, bool]] = {
    "/camera/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", False),
    "/tag_detections": ("apriltag_msgs/msg/AprilTagDetectionArray", False),
}
JPEG_QUALITY = 85

WORLD, BASE, TOF, CAMERA = "world", "base_link", "tof", "camera"
JOINTS = ("servo", "leg_left", "leg_right")
#: /laser point layout: x, y, z, range (float32), status, used (uint8), 2 bytes padding
CLOUD_DTYPE = np.dtype(
    {
        "names": ["x", "y", "z", "range", "status", "used"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "u1", "u1"],
        "offsets": [0, 4, 8, 12, 16, 17],
        "itemsize": 20,
    }
)
_FLOAT32, _UINT8 = 7, 2  # sensor_msgs/PointField datatypes
CLOUD_FIELDS = [
    {"name": name, "offset": offset, "datatype": kind, "count": 1}
    for name, offset, kind in (
        ("x", 0, _FLOAT32),
        ("y", 4, _FLOAT32),
        ("z", 8, _FLOAT32),
        ("range", 12, _FLOAT32),
        ("status", 16, _UINT8),
        ("used", 17, _UINT8),
    )
]
PLANE_DISC_M = (0.44, 0.44, 0.004)  # marker scale: diameter, diameter, thickness


# ------------------------------------------------------------------ message helpers


def stamp(t: float) -> dict[str, int]:
    """builtin_interfaces/Time of a time in seconds."""
    ns = nanoseconds(t)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def nanoseconds(t: float) -> int:
    """Seconds to integer nanoseconds (non-negative)."""
    return max(0, round(t * 1e9))


def header(t: float, frame: str) -> dict[str, Any]:
    return {"stamp": stamp(t), "frame_id": frame}


def vec(v: NDArray[np.float64] | tuple[float, ...]) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def quat_wxyz(q: QuatLike) -> dict[str, float]:
    return {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}


def quat_z_to(normal: NDArray[np.float64]) -> tuple[float, float, float, float]:
    """(w, x, y, z) rotating +z onto the unit vector ``normal``."""
    n = np.asarray(normal, dtype=float)
    return quat_from_two_vectors((0.0, 0.0, 1.0), (float(n[0]), float(n[1]), float(n[2])))


def color(r: float, g: float, b: float, a: float) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def marker(t: float, frame: str, ns: str, mid: int, mtype: int, **kw: Any) -> dict[str, Any]:
    m = {"header": header(t, frame), "ns": ns, "id": mid, "type": mtype, "action": 0}
    m.update(kw)
    return m


def tag_detection_dict(d: Any) -> dict[str, Any]:
    """apriltag_msgs/AprilTagDetection of a :class:`qr01.localization.pose.Detection` (corners
    in OpenCV pixels, detector order): corners and centre back in AprilTag's pixel convention
    (+0.5), and the homography that maps the tag's square (-1..1, corner order (-1, 1),
    (1, 1), (1, -1), (-1, -1) as AprilTag's) to them."""
    import cv2

    px = np.asarray(d.corners_px, dtype=float) + 0.5
    src = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]], dtype=np.float32)
    H = cv2.getPerspectiveTransform(src, px.astype(np.float32))
    c = H @ [0.0, 0.0, 1.0]
    return {
        "family": "tag41h12",  # tagStandard41h12 as apriltag_ros names it
        "id": int(d.tag_id),
        "hamming": int(d.hamming),
        "goodness": 0.0,
        "decision_margin": float(d.decision_margin),
        "centre": {"x": float(c[0] / c[2]), "y": float(c[1] / c[2])},
        "corners": [{"x": float(x), "y": float(y)} for x, y in px],
        "homography": [float(v) for v in H.ravel()],
    }
