"""PX4 over uXRCE-DDS: the :class:`~qr01.ports.VehicleLink` of a ROS 2 companion.

A plain DDS participant (cyclonedds) with ROS 2's names is what a ROS 2 node is on the wire:
PX4's ``uxrce_dds_client`` and the Micro XRCE-DDS Agent put px4_msgs on the bus, and this
link reads and writes them (the types of :mod:`qr01.hw.dds.px4_msgs`, generated from PX4's
``.msg`` files).

- in (to PX4): ``OffboardControlMode`` (position + velocity) and ``TrajectorySetpoint`` at
  ``stream_hz`` (PX4 needs > 2 Hz), from the first time PX4 is heard; ``VehicleCommand`` for
  arming and the OFFBOARD mode;
- out (from PX4): ``VehicleOdometry`` (NED/FRD, converted in :mod:`qr01.hw.frames`),
  ``VehicleStatus`` (armed, nav_state, pre-flight checks), ``VehicleLandDetected``,
  ``VehicleCommandAck``.

PX4 creates a writer only when its uORB topic first publishes, so the first command's ack can
be lost while the ack topic is being discovered: a command without an answer is re-sent, and
a command whose effect shows in ``VehicleStatus`` counts as accepted (the effect is what the
ack would have said). Timestamps arrive on the agent's clock (PX4 time-syncs to it).
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from qr01.hw.frames import (
    enu_to_ned,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    yaw_enu_to_ned,
)
from qr01.hw.link_loss import LinkLossLatch
from qr01.ports import Odometry, PositionSetpoint
from qr01.px4 import PX4_MAIN_MODE_OFFBOARD

#: ROS 2's default domain; PX4 SITL's rcS sets UXRCE_DDS_DOM_ID from ROS_DOMAIN_ID
DEFAULT_DOMAIN = 0
COMPANION_SYSID = 1
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER, as on the MAVLink link
# MAVLink command ids (PX4's VehicleCommand uses the same numbers)
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
#: PX4's commander publishes vehicle_status at least this often (us of its clock)
STATUS_PERIOD_US = 500_000
#: PX4 SITL's rcS starts the client of instance N > 0 with ``-n px4_N``
SITL_NAMESPACE_PREFIX = "px4_"
_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class DdsLinkError(RuntimeError):
    """PX4 could not be reached on the DDS bus, or the link was lost."""


def cyclone_config(multicast: bool) -> str:
    """Cyclone DDS configuration that keeps the participant on the loopback interface.

    Parameters
    ----------
    multicast : bool
        True: discovery by multicast on ``lo`` (what Fast DDS in the agent uses by default;
        needs ``ip route add 224.0.0.0/4 dev lo`` in the namespace). False: unicast discovery
        of peers on 127.0.0.1 only (no root needed; for participants that are all Cyclone).
    """
    if multicast:
        general = '<Interfaces><NetworkInterface name="lo" multicast="true"/></Interfaces>'
        discovery = ""
    else:
        general = (
            '<Interfaces><NetworkInterface name="lo"/></Interfaces>'
            "<AllowMulticast>false</AllowMulticast>"
        )
        discovery = (
            '<Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer address="127.0.0.1"/>'
            "</Peers><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex></Discovery>"
        )
    return f"<CycloneDDS><Domain><General>{general}</General>{discovery}</Domain></CycloneDDS>"


def sitl_namespace(instance: int) -> str:
    """The namespace PX4 SITL's ``rcS`` gives its uXRCE-DDS client on ``instance`` when
    ``PX4_UXRCE_DDS_NS`` is not set: none for instance 0, ``px4_N`` for N > 0 (PX4 on a
    flight controller has none unless UXRCE_DDS_NS_IDX is set, then ``uav_N``)."""
    if not 0 <= instance <= 9999:
        raise ValueError(f"PX4 instance must be in [0, 9999], got {instance}")
    return f"{SITL_NAMESPACE_PREFIX}{instance}" if instance else ""


def check_namespace(namespace: str) -> str:
    """``namespace`` as PX4's client takes it (``-n``): ROS 2 name tokens (a letter or ``_``,
    then letters, digits, ``_``) joined by ``/``, without a leading or trailing ``/``; ""
    for none.

    Raises
    ------
    ValueError
        For any other text, naming it.
    """
    ns = namespace.strip("/")
    if ns and not all(_NAME_TOKEN.fullmatch(t) for t in ns.split("/")):
        raise ValueError(
            f"dds namespace must be ROS 2 name tokens (letter or _, then letters, digits, _) "
            f"joined by '/', got {namespace!r}"
        )
    return ns


def topic_name(topic: str, namespace: str = "") -> str:
    """The DDS name of a PX4 topic (``rt/fmu/out/...``, :data:`px4_msgs.TOPIC`) under
    ``namespace``: ``rt/NS/fmu/out/...``, PX4's ``generate_topic_name``."""
    return f"rt/{namespace}/{topic.removeprefix('rt/')}" if namespace else topic


def _nav_state_names() -> dict[int, str]:
    """PX4's nav_state number -> name, from the generated VehicleStatus constants."""
    from qr01.hw.dds.px4_msgs import VehicleStatusConstants as C

    prefix = "NAVIGATION_STATE_"
    return {v: k[len(prefix) :] for k, v in vars(C).items() if k.startswith(prefix)}


_DOMAINS: dict[int, tuple[Any, str]] = {}


@dataclass
class _State:
    status: Any = None  # latest VehicleStatus
    land: Any = None  # latest VehicleLandDetected
    odom: Any = None  # latest VehicleOdometry
    last_status: float = -math.inf  # monotonic time of arrival
    last_any: float = -math.inf  # of any sample from PX4
    last_odom: float | None = None


class Bus:
    """The DDS participant, topics, readers and writers of the px4_msgs QR01 uses.

    Parameters
    ----------
    domain_id : int
        DDS domain (ROS_DOMAIN_ID), 0..232.
    multicast : bool
        See :func:`cyclone_config`.
    namespace : str
        PX4 client's namespace (:func:`check_namespace`); "" for none.
    """

    def __init__(
        self, domain_id: int = DEFAULT_DOMAIN, *, multicast: bool = True, namespace: str = ""
    ):
        if not 0 <= domain_id <= 232:
            raise ValueError(f"dds domain id must be in [0, 232], got {domain_id}")
        self.namespace = check_namespace(namespace)
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant

        from qr01.hw.dds import px4_msgs as px

        self.domain_id = domain_id
        # Cyclone takes a domain's configuration once per process: every Bus of the process
        # on that domain shares it (and it lives as long as the process)
        config = cyclone_config(multicast)
        if domain_id not in _DOMAINS:
            _DOMAINS[domain_id] = (Domain(domain_id, config), config)
        elif _DOMAINS[domain_id][1] != config:
            raise ValueError(f"dds domain {domain_id} is already in use with other discovery")
        self.participant: Any = DomainParticipant(domain_id)
        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        # PX4's writers: best effort, transient local; its readers: best effort, volatile
        self.read_qos = Qos(
            Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(8)
        )
        self.write_qos = Qos(
            Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(1)
        )
        self.read_qos += Qos(xcdr1)
        self.write_qos += Qos(xcdr1)
        self.px = px
        self._topics: dict[Any, Any] = {}

    def topic(self, kind: Any) -> Any:
        """The DDS topic of a generated px4_msgs class (named by :data:`px4_msgs.TOPIC`,
        under the namespace)."""
        from cyclonedds.topic import Topic

        if kind not in self._topics:
            name = topic_name(self.px.TOPIC[kind], self.namespace)
            self._topics[kind] = Topic(self.participant, name, kind)
        return self._topics[kind]

    def reader(self, kind: Any) -> Any:
        """A best-effort, volatile reader (matches PX4's best-effort writers)."""
        from cyclonedds.sub import DataReader

        return DataReader(self.participant, self.topic(kind), qos=self.read_qos)

    def writer(self, kind: Any) -> Any:
        """A best-effort writer, as PX4's readers are."""
        from cyclonedds.pub import DataWriter

        return DataWriter(self.participant, self.topic(kind), qos=self.write_qos)

    def close(self) -> None:
        """Delete the participant and everything it made."""
        self.participant = None
        self._topics.clear()


class DdsVehicle(LinkLossLatch):
    """A PX4 autopilot over uXRCE-DDS, behind the same port as
    :class:`~qr01.hw.mavlink_link.MavlinkVehicle`.

    Parameters
    ----------
    domain_id : int
        DDS domain PX4's client was started with (UXRCE_DDS_DOM_ID = ROS_DOMAIN_ID).
    stream_hz : float
        Rate of OffboardControlMode + TrajectorySetpoint (>= 10 Hz, as on MAVLink).
    heartbeat_timeout_s : float
        No sample of any PX4 topic for this long (after the first) means the link is lost.
        Not VehicleStatus alone: PX4 sends it at 2 Hz of its own time, and a lockstep SITL on a
        loaded machine ran below a third of real time for seconds (seen), which a 1-2 Hz
        heartbeat with a 3 s timeout takes for a lost link.
    telemetry_timeout_s : float
        No VehicleOdometry for this long, after the first, means the link is lost too.
    multicast : bool
        Discovery on ``lo`` by multicast (the agent's Fast DDS needs it), see
        :func:`cyclone_config`.
    namespace : str
        The namespace of PX4's client (its ``-n``; :func:`sitl_namespace` for SITL's
        instances); "" for none.
    """

    def __init__(
        self,
        domain_id: int = DEFAULT_DOMAIN,
        *,
        stream_hz: float = 20.0,
        heartbeat_timeout_s: float = 3.0,
        telemetry_timeout_s: float = 0.5,
        multicast: bool = True,
        namespace: str = "",
    ):
        if stream_hz < 10.0:
            raise ValueError(f"stream_hz must be >= 10 (PX4 offboard rule), got {stream_hz}")
        self.bus = Bus(domain_id, multicast=multicast, namespace=namespace)
        px = self.bus.px
        self._px = px
        ns = self.bus.namespace
        self.url = f"dds domain {domain_id}" + (f", namespace {ns}" if ns else "")
        self.stream_hz = stream_hz
        self.heartbeat_timeout_s, self.telemetry_timeout_s = (
            heartbeat_timeout_s,
            telemetry_timeout_s,
        )
        self._readers = {
            kind: self.bus.reader(kind)
            for kind in (
                px.VehicleOdometry,
                px.VehicleStatus,
                px.VehicleLandDetected,
                px.VehicleCommandAck,
            )
        }
        self._cmd = self.bus.writer(px.VehicleCommand)
        self._ocm = self.bus.writer(px.OffboardControlMode)
        self._traj = self.bus.writer(px.TrajectorySetpoint)
        self._names = _nav_state_names()
        self.state = _State()
        self.samples: Counter[str] = Counter()
        self.resent = 0  # commands re-sent for want of an ack
        self.acked_by_state = 0  # commands whose ack never came but whose effect did
        self._lock = threading.Lock()
        # (received, command, result, PX4's timestamp in us)
        self._acks: list[tuple[float, int, int, int]] = []
        self._ack_us: int | None = None  # PX4's timestamp of the last accepting ack
        self._setpoint: PositionSetpoint | None = None
        self._assume: dict[str, tuple[bool, float, int | None]] = {}  # see _assumed
        self.sent_setpoints = 0
        self.refusal: str | None = None
        self.error: str | None = None
        self._lost_reason: str | None = None
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._guard, args=(self._read_forever,), daemon=True),
            threading.Thread(target=self._guard, args=(self._write_forever,), daemon=True),
        ]
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ threads
    def _guard(self, body: Any) -> None:
        try:
            body()
        except Exception as err:  # the link is gone for the mission: say so, do not hang
            self.error = f"{body.__name__} died: {type(err).__name__}: {err}"

    def _read_forever(self) -> None:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
        from cyclonedds.util import duration

        ws = WaitSet(self.bus.participant)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        for r in self._readers.values():
            ws.attach(ReadCondition(r, mask))
        while not self._stop.is_set():
            ws.wait(duration(milliseconds=100))
            for kind, r in self._readers.items():
                for sample in r.take(N=32):
                    self._take(kind, sample)

    def _take(self, kind: Any, msg: Any) -> None:
        px, s, now = self._px, self.state, time.monotonic()
        if not isinstance(msg, kind):  # an invalid sample (instance state change)
            return
        self.samples[kind.__name__] += 1
        s.last_any = now
        with self._lock:
            if kind is px.VehicleOdometry:
                s.odom, s.last_odom = msg, now
            elif kind is px.VehicleStatus:
                s.status, s.last_status = msg, now
            elif kind is px.VehicleLandDetected:
                s.land = msg
            elif kind is px.VehicleCommandAck and self._for_us(msg):
                ack = (now, int(msg.command), int(msg.result), int(msg.timestamp))
                self._acks = [*self._acks[-31:], ack]

    @staticmethod
    def _for_us(ack: Any) -> bool:
        return ack.target_system in (0, COMPANION_SYSID) and ack.target_component in (
            0,
            COMPANION_COMPID,
        )

    def _write_forever(self) -> None:
        px = self._px
        period = 1.0 / self.stream_hz
        while not self._stop.is_set():
            if self.state.status is not None:  # PX4 heard: keep offboard available
                self._ocm.write(px.OffboardControlMode(position=True, velocity=True))
                sp = self._setpoint
                if sp is not None:
                    self._write_setpoint(sp)
            self._stop.wait(period)

    def _write_setpoint(self, sp: PositionSetpoint) -> None:
        pos, vel = enu_to_ned(sp.position_m), enu_to_ned(sp.velocity_mps)
        nan3 = [math.nan] * 3
        self._traj.write(
            self._px.TrajectorySetpoint(
                timestamp=0,  # 0: PX4 stamps it on arrival, on its own clock
                position=[float(v) for v in pos],
                velocity=[float(v) for v in vel],
                acceleration=nan3,
                jerk=nan3,
                yaw=yaw_enu_to_ned(sp.yaw_rad),
                yawspeed=math.nan,
            )
        )
        self.sent_setpoints += 1

    # ------------------------------------------------------------------ state
    # lost / lost_reason (LinkLossLatch): PX4 silent for heartbeat_timeout_s, VehicleOdometry
    # stopped for telemetry_timeout_s (after the first of each), or a link thread died
    def _heard(self) -> bool:
        return self.state.last_any > -math.inf

    def _why_lost(self) -> str | None:
        now, s = time.monotonic(), self.state
        if self.error is not None:
            return f"link lost: {self.error}"
        if s.last_odom is not None and now - s.last_odom > self.telemetry_timeout_s:
            return f"link lost: no vehicle_odometry for {now - s.last_odom:.2f} s"
        if now - s.last_any > self.heartbeat_timeout_s:
            return f"link lost: nothing from PX4 for {now - s.last_any:.2f} s"
        return None

    @property
    def link_report(self) -> dict[str, Any]:
        """What crossed the bus, for the run's summary."""
        return {
            "transport": "uxrce-dds",
            "domain_id": self.bus.domain_id,
            "namespace": self.bus.namespace,
            "received": dict(self.samples),
            "setpoints_sent": self.sent_setpoints,
            "commands_resent": self.resent,
            "commands_acked_by_state": self.acked_by_state,
        }

    def _assumed(self, key: str) -> bool | None:
        """What an accepted command made of ``key`` until a VehicleStatus newer than its ack
        says so itself (acks and status come on different topics, in any order)."""
        value, since, ack_us = self._assume.get(key, (None, math.inf, None))
        if value is not None and key == "offboard" and self._before_mode_change(ack_us):
            return value
        return value if self.state.last_status <= since else None

    @property
    def armed(self) -> bool:
        assumed = self._assumed("armed")
        if assumed is not None:
            return assumed
        st = self.state.status
        return (
            st is not None and st.arming_state == self._px.VehicleStatusConstants.ARMING_STATE_ARMED
        )

    @property
    def landed(self) -> bool:
        """PX4's land detector says landed (False until the first VehicleLandDetected)."""
        return bool(self.state.land is not None and self.state.land.landed)

    @property
    def offboard(self) -> bool:
        assumed = self._assumed("offboard")
        if assumed is not None:
            return assumed
        st = self.state.status
        off = self._px.VehicleStatusConstants.NAVIGATION_STATE_OFFBOARD
        return st is not None and st.nav_state == off

    @property
    def mode(self) -> str:
        """PX4's nav_state name, e.g. ``OFFBOARD`` or ``AUTO_RTL``."""
        st = self.state.status
        if self._assumed("offboard"):
            return "OFFBOARD"
        if st is None:
            return "unknown"
        return self._names.get(int(st.nav_state), f"nav_state {st.nav_state}")

    def not_ready(self) -> str | None:
        """What PX4 has not yet told us for a flight (None: ready)."""
        s = self.state
        if s.status is None or self.lost:
            return "no vehicle_status"
        if s.odom is None or not math.isfinite(s.odom.position[0]):
            return "no local position (vehicle_odometry)"
        if s.land is None:
            return "no landed state (vehicle_land_detected)"
        if not s.status.pre_flight_checks_pass:
            return "pre-flight checks failing (vehicle_status)"
        return None

    def wait_for_autopilot(self, timeout_s: float = 30.0) -> None:
        """Block until PX4 is ready for a flight.

        Raises
        ------
        DdsLinkError
            Naming what is still missing after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.not_ready() is None:
                return
            time.sleep(0.05)
        raise DdsLinkError(
            f"PX4 on {self.url} not ready within {timeout_s:.0f} s: {self.not_ready()}"
        )

    def odometry(self) -> Odometry | None:
        """Latest state in ENU/FLU, or None before the first VehicleOdometry."""
        o = self.state.odom
        if o is None:
            return None
        vel = np.asarray(o.velocity, dtype=float)
        q = np.asarray(o.q, dtype=float)
        if o.velocity_frame == self._px.VehicleOdometryConstants.VELOCITY_FRAME_BODY_FRD:
            from qr01.geometry import quat_to_matrix

            vel = quat_to_matrix(q) @ vel  # body FRD -> local NED
        return Odometry(
            time_s=o.timestamp / 1e6,
            position_m=ned_to_enu(o.position),
            quat_wxyz=quat_ned_frd_to_enu_flu(q),
            velocity_mps=ned_to_enu(vel),
            angular_velocity_radps=frd_to_flu(o.angular_velocity),
            acceleration_mps2=np.zeros(3),
        )

    # ------------------------------------------------------------------ commands
    def send_setpoint(self, sp: PositionSetpoint, time_s: float) -> None:
        """Replace the streamed set-point (sent at once and then at ``stream_hz``)."""
        self._setpoint = sp
        if self.state.status is not None:
            self._write_setpoint(sp)

    def send_message(self, msg: Any) -> None:
        """MAVLink vision fixes have no px4_msgs path here."""
        raise DdsLinkError("vision fixes (--plane-fixes, --camera) need the MAVLink link")

    def _send_command(self, command: int, params: tuple[float, ...]) -> None:
        st = self.state.status
        p = list(params) + [0.0] * (7 - len(params))
        self._cmd.write(
            self._px.VehicleCommand(
                timestamp=0,
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                param5=p[4],
                param6=p[5],
                param7=p[6],
                command=command,
                target_system=st.system_id if st is not None else 1,
                target_component=st.component_id if st is not None else 1,
                source_system=COMPANION_SYSID,
                source_component=COMPANION_COMPID,
                confirmation=0,
                from_external=True,
            )
        )

    def _command(
        self, command: int, *params: float, done: Any, timeout_s: float = 1.5, tries: int = 3
    ) -> bool:
        """VehicleCommand to PX4; True once acked ACCEPTED, or once ``done()`` shows its effect.

        Re-sent up to ``tries`` times when neither an ack nor the effect comes. On a refusal
        :attr:`refusal` names PX4's result.
        """
        c = self._px.VehicleCommandAckConstants
        if self.state.status is None:
            self.refusal = "no autopilot heard yet"
            return False
        result = None
        for attempt in range(tries):
            sent = time.monotonic()
            if attempt:
                self.resent += 1
            self._send_command(command, params)
            deadline = sent + timeout_s
            while time.monotonic() < deadline and result is None:
                with self._lock:
                    fresh = [(r, us) for t, k, r, us in self._acks if t >= sent and k == command]
                final = [(r, us) for r, us in fresh if r != c.VEHICLE_CMD_RESULT_IN_PROGRESS]
                if final:
                    result, self._ack_us = final[0]
                elif done():
                    self.acked_by_state += 1
                    result, self._ack_us = c.VEHICLE_CMD_RESULT_ACCEPTED, None
                else:
                    time.sleep(0.01)
            if result is not None:
                break
        if result == c.VEHICLE_CMD_RESULT_ACCEPTED:
            self.refusal = None
            return True
        names = {v: k for k, v in vars(c).items() if k.startswith("VEHICLE_CMD_RESULT_")}
        self.refusal = "no answer" if result is None else names.get(result, str(result))
        return False

    def _before_mode_change(self, ack_us: int | None) -> bool:
        """Whether the latest VehicleStatus predates the mode change PX4 acked at ``ack_us``.

        PX4's commander applies a mode request one cycle after it acks it: the status it
        publishes in the ack's own cycle (timestamp at or after the ack's) still shows the
        old mode and the old ``nav_state_user_intention``, and may arrive after the ack. Seen
        with real PX4: that status read as "left offboard for AUTO_LOITER" ended a mission
        12 ms before PX4 reported OFFBOARD. A status that shows the request taken (the
        intention is OFFBOARD; nav_state then tells a failsafe) or that is a status period
        younger than the ack (someone else changed the mode since) is news.
        """
        st = self.state.status
        if ack_us is None or st is None:
            return False
        off = self._px.VehicleStatusConstants.NAVIGATION_STATE_OFFBOARD
        return st.nav_state_user_intention != off and st.timestamp <= ack_us + STATUS_PERIOD_US

    def _accepted(self, key: str, value: bool) -> bool:
        self._assume[key] = (value, time.monotonic(), self._ack_us)
        return True

    def set_offboard(self, time_s: float) -> bool:
        """VEHICLE_CMD_DO_SET_MODE to OFFBOARD (param1 1 = custom mode, param2 6 = offboard)."""
        ok = self._command(
            CMD_DO_SET_MODE, 1.0, float(PX4_MAIN_MODE_OFFBOARD), done=lambda: self.offboard
        )
        return ok and self._accepted("offboard", True)

    def arm(self) -> bool:
        """VEHICLE_CMD_COMPONENT_ARM_DISARM with param1 = 1."""
        ok = self._command(CMD_ARM_DISARM, 1.0, done=lambda: self.armed)
        return ok and self._accepted("armed", True)

    def disarm(self) -> bool:
        """VEHICLE_CMD_COMPONENT_ARM_DISARM with param1 = 0 (PX4 refuses it in the air)."""
        ok = self._command(CMD_ARM_DISARM, 0.0, done=lambda: not self.armed)
        return ok and self._accepted("armed", False)

    def close(self) -> None:
        """Stop the threads and leave the bus."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        self._readers.clear()
        self.bus.close()
