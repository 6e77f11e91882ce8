"""``qr01 fly``: the landing mission on PX4 over MAVLink (or over uXRCE-DDS with
``--link dds``), with the Pi's devices or the simulator's. Imports neither MuJoCo nor
matplotlib until it writes the figures at the end."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from qr01.cli.common import (
    EXIT_BAD_INPUT,
    EXIT_FAILED,
    EXIT_OK,
    add_planes_flags,
    console,
    dds_domain,
    dds_namespace,
    error,
    finish_run,
    folder,
    mavlink_url,
    planes_from_args,
    port,
    seconds,
)
from qr01.config import VehicleConfig
from qr01.hw.devices import DEVICES_PORT
from qr01.hw.mavlink_link import FLY_URL
from qr01.log.run_folder import (
    RunFolderError,
    check_run_folder,
    default_run_folder,
    prepare_run_folder,
)
from qr01.ports import RunObserver, signals_deferred


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``qr01 fly``."""
    parser.add_argument(
        "--connect",
        type=mavlink_url,
        default=FLY_URL,
        help=f"pymavlink URL of PX4 (default {FLY_URL}, SITL's "
        "offboard port; on the Pi e.g. /dev/serial0,921600)",
    )
    parser.add_argument(
        "--link",
        choices=("mavlink", "dds"),
        default="mavlink",
        help="mavlink: pymavlink on --connect; dds: px4_msgs on the DDS bus of PX4's "
        "uxrce_dds_client and the Micro XRCE-DDS Agent (the [dds] extra)",
    )
    parser.add_argument(
        "--dds-domain",
        type=dds_domain,
        default=None,
        help="dds: DDS domain id, as PX4's UXRCE_DDS_DOM_ID / ROS_DOMAIN_ID (default 0)",
    )
    parser.add_argument(
        "--dds-namespace",
        type=dds_namespace,
        default=None,
        help="dds: namespace of PX4's topics, as its client's -n (default none, as PX4 on a "
        "flight controller and SITL instance 0; SITL instance N > 0: px4_N)",
    )
    parser.add_argument(
        "--devices",
        choices=("pi", "sim"),
        default="pi",
        help="pi: VL53L5CX + PWM servo; sim: the devices of qr01 sim serve",
    )
    parser.add_argument("--devices-port", type=port, default=DEVICES_PORT)
    parser.add_argument(
        "--devices-key",
        type=Path,
        default=None,
        help="sim: the session key file qr01 sim serve printed (default: the one of "
        "--devices-port in this network namespace)",
    )
    parser.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="MAVLink 2 signing key shared with PX4 (64 hex characters, mode 0600); "
        "unsigned messages are then refused",
    )
    parser.add_argument(
        "--camera",
        choices=("auto", "picamera2", "opencv"),
        default=None,
        help="localize on AprilTags with this camera and send the poses to PX4 as ODOMETRY "
        "(needs --tag-map; the [camera] extra on the Pi)",
    )
    parser.add_argument("--tag-map", type=Path, default=None, help="map.yaml of qr01 tagmap")
    parser.add_argument(
        "--plane-fixes",
        action="store_true",
        help="while standing on a plane it landed on, send its known position to PX4 as a "
        "vision fix (PX4 on AprilTags only has no position there; on with --camera)",
    )
    parser.add_argument(
        "--camera-info",
        type=Path,
        default=None,
        help="camera.yaml of qr01 calibrate-camera (default: the config's intrinsics)",
    )
    add_planes_flags(parser)
    parser.add_argument("--connect-timeout-s", type=seconds, default=30.0)
    parser.add_argument("--max-time-s", type=seconds, default=1800.0)
    parser.add_argument(
        "--out", type=folder, default=None, help="run folder (default runs/fly-<timestamp>/)"
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    bench = parser.add_argument_group(
        "bench (no PX4, motors never armed): servo steps and ToF frames for the calibrations"
    )
    bench.add_argument("--bench", action="store_true", help="record on the bench, no autopilot")
    bench.add_argument(
        "--bench-steps-deg", default="0,40,-40,70,0", help="servo targets (deg), comma-separated"
    )
    bench.add_argument("--bench-hold-s", type=seconds, default=1.0, help="time at each target")
    bench.add_argument("--bench-frames", type=int, default=30, help="ToF frames to record")
    bench.add_argument(
        "--bench-distance-m", type=float, default=None, help="sensor to surface (m), manifest"
    )
    bench.add_argument("--bench-tilt-deg", type=float, default=0.0, help="surface tilt (deg)")
    bench.add_argument(
        "--bench-azimuth-deg", type=float, default=0.0, help="surface descends toward (deg)"
    )


def _devices(args: argparse.Namespace, cfg: VehicleConfig) -> tuple[Any, Any]:
    from qr01.hw.devices import PwmServo, SimDevices, VL53L5CXSource

    if args.devices == "sim":
        # The simulator may still be building its model: wait as long as for the autopilot.
        sim = SimDevices(
            port=args.devices_port,
            n_zones=cfg.tof.zones_per_side**2,
            key_file=args.devices_key,
            key_timeout_s=args.connect_timeout_s,
        )
        return sim, sim
    if args.devices_key is not None:
        raise ValueError("--devices-key is for --devices sim")
    return VL53L5CXSource(cfg.tof), PwmServo(cfg.servo)


def _vision(args: argparse.Namespace, cfg: VehicleConfig) -> Any:
    """The camera localization, ready to start once the link exists (a callable taking the
    link's ``send_message``), or None without ``--camera``.

    Raises
    ------
    LocalizationError, HardwareError
        A missing or bad map or camera_info, or no camera.
    """
    if args.camera is None:
        if args.tag_map is not None or args.camera_info is not None:
            raise ValueError("--tag-map and --camera-info need --camera")
        return None
    if args.tag_map is None:
        raise ValueError("--camera needs --tag-map (the map.yaml of qr01 tagmap)")
    from qr01.hw.camera import open_camera
    from qr01.hw.vision_link import CameraVision
    from qr01.localization.camera import PinholeCamera, read_camera_info
    from qr01.localization.tagmap import load_tag_map

    tag_map = load_tag_map(args.tag_map)
    camera = PinholeCamera.from_config(cfg.camera)
    if args.camera_info is not None:
        camera = read_camera_info(args.camera_info, base=camera)
    source = open_camera(cfg.camera, args.camera)
    return lambda send: CameraVision(source, tag_map, camera, send)


def _check_link_flags(args: argparse.Namespace) -> None:
    """What only the MAVLink link can do.

    Raises
    ------
    ValueError
        Naming the flag that does not go with the chosen link.
    """
    if args.link == "mavlink":
        for flag, value in (
            ("--dds-domain", args.dds_domain),
            ("--dds-namespace", args.dds_namespace),
        ):
            if value is not None:
                raise ValueError(f"{flag} needs --link dds")
    if args.link == "dds":
        for flag, value in (
            ("--signing-key", args.signing_key),
            ("--camera", args.camera),
            ("--plane-fixes", args.plane_fixes or None),
        ):
            if value is not None:
                raise ValueError(f"{flag} needs --link mavlink (no px4_msgs path for it here)")


def open_link(args: argparse.Namespace, cfg: VehicleConfig, key: bytes | None) -> Any:
    """The vehicle link the flags ask for: :class:`~qr01.hw.mavlink_link.MavlinkVehicle` or
    :class:`~qr01.hw.dds.link.DdsVehicle`."""
    timeout = cfg.mission.link_loss_timeout_s
    if args.link == "dds":
        from qr01.hw.dds.link import DEFAULT_DOMAIN, DdsVehicle

        domain = DEFAULT_DOMAIN if args.dds_domain is None else args.dds_domain
        return DdsVehicle(domain, telemetry_timeout_s=timeout, namespace=args.dds_namespace or "")
    from qr01.hw.mavlink_link import MavlinkVehicle
    from qr01.hw.signing import TimestampFile

    return MavlinkVehicle(
        args.connect,
        telemetry_timeout_s=timeout,
        heartbeat_timeout_s=cfg.mission.heartbeat_timeout_s,
        signing_key=key,
        signing_timestamps=None if key is None else TimestampFile.beside(args.signing_key),
    )


def run(args: argparse.Namespace, cfg: VehicleConfig) -> int:
    """``qr01 fly``: 0 if every target was landed on or rightly refused, 1 on failure or lost
    link, 2 on bad input or missing hardware, 130 if interrupted (the run folder is written).

    The run folder is only prepared once PX4 answered: a start that fails (no link, a busy
    port, a missing device) leaves an earlier run in ``--out`` as it was.
    """
    from qr01.hw.devices import DeviceLinkError, HardwareError
    from qr01.hw.mavlink_link import open_error
    from qr01.hw.signing import SigningKeyError, read_key
    from qr01.localization.errors import LocalizationError
    from qr01.world import ScenarioError

    out = args.out or default_run_folder("bench-" if args.bench else "fly-")
    try:
        check_run_folder(out)
        _check_link_flags(args)
        planes = planes_from_args(args)
        key = None if args.signing_key is None else read_key(args.signing_key)
        vision = _vision(args, cfg)
        plan = _bench_plan(args) if args.bench else None  # bad flags before any hardware
    except (ScenarioError, SigningKeyError, LocalizationError, ValueError) as err:
        return error(str(err))
    except (HardwareError, RunFolderError) as err:
        return error(str(err))
    try:
        tof, servo = _devices(args, cfg)
    except HardwareError as err:  # a DeviceLinkError (no simulator's channel) is a link failure
        return error(str(err), EXIT_FAILED if isinstance(err, DeviceLinkError) else EXIT_BAD_INPUT)
    if plan is not None:  # no autopilot link: the folder is the bench's at once
        try:
            out = prepare_run_folder(out)
        except RunFolderError as err:
            _close(tof, servo)
            return error(str(err))
        return _bench(args, cfg, tof, servo, out, plan)
    try:
        link = open_link(args, cfg, key)
    except SigningKeyError as err:  # the key's timestamp file is unusable
        _close(tof, servo)
        return error(str(err))
    except (OSError, ImportError) as err:  # pyserial's SerialException is an OSError
        _close(tof, servo)
        if args.link == "dds" and isinstance(err, ImportError):
            return error(f"--link dds needs the [dds] extra (pip install 'qr01[dds]'): {err}")
        return error(open_error(args.connect, err))
    return _fly(args, cfg, link, tof, servo, vision, planes, out)


def _close(*devices: Any) -> None:
    for dev in {id(d): d for d in devices}.values():
        getattr(dev, "close", lambda: None)()


def _fly(
    args: argparse.Namespace,
    cfg: VehicleConfig,
    link: Any,
    tof: Any,
    servo: Any,
    vision: Any,
    planes: tuple[Any, ...],
    out: Path,
) -> int:
    """Wait for PX4, prepare the run folder, fly, write the folder; closes every device."""
    from qr01.hw.dds.link import DdsLinkError  # plain Python: no DDS library is imported
    from qr01.hw.fly import fly
    from qr01.hw.mavlink_link import LinkError
    from qr01.log.mcap_log import McapRecorder

    camera = None
    # signals are held from the start of the flight to the written folder: one that came
    # while the links and devices close (threads joined) would otherwise lose the folder
    with contextlib.ExitStack() as hold:
        came: list[int] = []
        try:
            camera = vision(link.send_message).start() if vision is not None else None
            link.wait_for_autopilot(args.connect_timeout_s)
            console.print(f"PX4 found on {link.url}; flying {len(planes)} target(s)")
            out = prepare_run_folder(out)
            recorder = McapRecorder(cfg, out / "run.mcap")
            observers: list[RunObserver] = [recorder]
            if args.link == "dds":  # QR01's own topics beside PX4's, for ros2 topic echo
                from qr01.hw.dds.ros_bus import RosBusPublisher

                observers.append(RosBusPublisher(cfg, link.bus))
            came = hold.enter_context(signals_deferred())
            result = fly(
                cfg,
                link,
                tof,
                servo,
                planes,
                seed=args.seed,
                max_time_s=args.max_time_s,
                observers=observers,
                plane_fixes=args.plane_fixes or camera is not None,
            )
        except (LinkError, DdsLinkError) as err:
            return error(str(err), EXIT_FAILED)
        except RunFolderError as err:
            return error(str(err))
        finally:
            if camera is not None:
                camera.close()
            link.close()
            _close(tof, servo)
        if camera is not None:
            result.localization = {"mode": "camera"} | camera.summary()
        return finish_run(args, result, out, came)


def _bench_plan(args: argparse.Namespace) -> Any:
    """The :class:`~qr01.hw.bench.BenchPlan` the ``--bench-*`` flags describe.

    Raises
    ------
    ValueError
        Naming the flag that is out of range.
    """
    import math

    from qr01.hw.bench import BenchPlan

    try:
        steps = [float(v) for v in args.bench_steps_deg.split(",") if v.strip()]
    except ValueError:
        raise ValueError(
            "--bench-steps-deg must be angles in deg, comma-separated, "
            f"got {args.bench_steps_deg!r}"
        ) from None
    if not steps or not all(math.isfinite(v) and abs(v) <= 90.0 for v in steps):
        raise ValueError(
            f"--bench-steps-deg must be angles in [-90, 90], got {args.bench_steps_deg}"
        )
    if not 0 <= args.bench_frames <= 100000:
        raise ValueError(f"--bench-frames must be in [0, 100000], got {args.bench_frames}")
    d = args.bench_distance_m
    if d is not None and not (math.isfinite(d) and 0.01 <= d <= 10.0):
        raise ValueError(f"--bench-distance-m must be in [0.01, 10] m, got {d}")
    if not (math.isfinite(args.bench_tilt_deg) and 0.0 <= args.bench_tilt_deg <= 80.0):
        raise ValueError(f"--bench-tilt-deg must be in [0, 80] deg, got {args.bench_tilt_deg}")
    return BenchPlan(
        steps,
        args.bench_hold_s,
        args.bench_frames,
        d,
        args.bench_tilt_deg,
        args.bench_azimuth_deg,
    )


def _bench(
    args: argparse.Namespace, cfg: VehicleConfig, tof: Any, servo: Any, out: Path, plan: Any
) -> int:
    """``qr01 fly --bench``: 0 when recorded; the motors are never armed (no autopilot link)."""
    from qr01.cli.common import dump_json
    from qr01.hw.bench import record_bench

    try:
        summary = record_bench(cfg, tof, servo, out, plan)
    finally:
        for dev in {id(tof): tof, id(servo): servo}.values():
            getattr(dev, "close", lambda: None)()
    if args.json:
        dump_json(summary)
    else:
        console.print(
            f"bench: {summary['servo_rows']} servo rows ({summary['servo_measured']} measured), "
            f"{summary['frames']} frames ({summary['frames_in_manifest']} in the manifest) "
            f"in {out}/"
        )
    return EXIT_OK
