"""The device channel is authenticated: a foreign process on the machine can neither drive the
servo, nor feed frames, nor write estimates into the summary (hardening issue, defect 1)."""

from __future__ import annotations

import json
import os
import stat
import time

import pytest
from conftest import loopback_udp

from qr01.hw.device_link import (
    DeviceChannel,
    key_path,
    network_namespace,
    new_session_key,
    parse_key,
    remove_session_key,
)
from qr01.hw.devices import HardwareError, SimDevices
from qr01.sim.device_server import DeviceServer


class _Servo:
    def __init__(self):
        self.got = []

    def command(self, rad):
        self.got.append(rad)


def _frame():
    from qr01.ports import ToFFrame

    return ToFFrame.from_arrays([1000.0] * 64, [5] * 64, 1.0)


@pytest.fixture
def channel():
    servo = _Servo()
    server = DeviceServer(servo, 0, n_planes=1)
    client = SimDevices(port=server.port)
    yield servo, server, client
    client.close()
    server.close()


def _attacker():
    return loopback_udp()


def test_the_key_is_this_users_alone(channel):
    _, server, _ = channel
    st = os.stat(key_path(server.port))
    assert stat.S_IMODE(st.st_mode) == 0o600 and st.st_uid == os.getuid()
    assert stat.S_IMODE(os.stat(key_path(server.port).parent).st_mode) == 0o700


def test_injected_servo_commands_and_estimates_change_nothing(channel, capsys):
    servo, server, client = channel
    evil = _attacker()
    try:
        for payload in (
            {"servo_rad": 1.2},
            {"attempts": [{"outcome": "landed", "est_slope_rad": 0.1}]},
        ):
            evil.sendto(json.dumps(payload).encode(), ("127.0.0.1", server.port))
        evil.sendto(
            b"\x00" * 32 + b'{"s":"x","n":1,"m":{"servo_rad":1.0}}', ("127.0.0.1", server.port)
        )
        client.command(0.25)
        time.sleep(0.1)
        server.poll()
        assert servo.got == [0.25]
        assert server.attempts == [None]
        assert server.rejected == 3
        assert server.channel.report()["refused"] == {
            "not authentic": 3,
            "malformed": 0,
            "replayed": 0,
        }
        assert "not authentic" in capsys.readouterr().err  # logged
        # the server answers the authenticated client, not the last sender
        evil.sendto(b"junk", ("127.0.0.1", server.port))
        server.poll()
        server.send_frame(_frame())
        time.sleep(0.05)
        assert client.poll() is not None
        evil.setblocking(False)
        with pytest.raises(BlockingIOError):
            evil.recv(8192)
    finally:
        evil.close()


def test_fake_frames_are_dropped_by_the_client(channel):
    _, _, client = channel
    evil = _attacker()
    try:
        frame = {"tof": {"distance_mm": [500] * 64, "target_status": [5] * 64}}
        evil.sendto(json.dumps(frame).encode(), client.sock.getsockname())
        time.sleep(0.05)
        assert client.poll() is None and client.channel.rejected == 1
    finally:
        evil.close()


def test_replayed_datagrams_are_dropped():
    a, b = DeviceChannel(b"k" * 32), DeviceChannel(b"k" * 32)
    d1, d2 = a.seal({"servo_rad": 0.1}), a.seal({"servo_rad": 0.2})
    assert b.open(d1) == {"servo_rad": 0.1} and b.open(d2) == {"servo_rad": 0.2}
    assert b.open(d1) is None and b.open(d2) is None  # replays
    other = DeviceChannel(b"x" * 32)
    assert other.open(d1) is None  # another key
    assert b.report()["refused"]["replayed"] == 2 and b.received == 2
    assert other.refusal_text() == "the device channel refused 1 datagram as not authentic"


def test_no_server_no_key_is_a_clear_error(tmp_path):
    port = 1  # nobody serves devices there
    key_path(port).unlink(missing_ok=True)
    with pytest.raises(HardwareError, match="no device key"):
        SimDevices(port=port, key_timeout_s=0.1)


def test_the_key_file_is_the_namespaces_and_ports():
    # two sessions on one port in two network namespaces have two files: neither replaces
    # the other's key (they once shared devices-PORT.key)
    assert key_path(14600, "net1") != key_path(14600, "net2")
    assert key_path(14600) == key_path(14600, network_namespace())
    assert key_path(14600).name.startswith(f"devices-{network_namespace()}-14600")


def test_a_second_server_on_the_port_cannot_take_the_session():
    first = DeviceServer(_Servo(), 0, n_planes=1)
    try:
        key = first.session_key.key
        with pytest.raises(OSError):
            DeviceServer(_Servo(), first.port, n_planes=1)
        assert parse_key(key_path(first.port).read_text()).key == key  # still the first's
        client = SimDevices(port=first.port)
        assert client.session_key.key == key and client.session_key.session
        client.close()
    finally:
        first.close()
    assert not key_path(first.port).exists()


def test_a_session_removes_only_its_own_key():
    sk = new_session_key(3)
    later = new_session_key(3)  # a later session on that port (the first one is gone)
    assert later.key != sk.key and parse_key(key_path(3).read_text()).key == later.key
    remove_session_key(sk)  # the old session closing late: not its file any more
    assert key_path(3).exists()
    remove_session_key(later)
    assert not key_path(3).exists()


def test_the_key_file_can_be_handed_over_explicitly(tmp_path):
    servo = _Servo()
    server = DeviceServer(servo, 0, n_planes=1)
    copy = tmp_path / "devices.key"
    copy.write_text(key_path(server.port).read_text())
    try:
        client = SimDevices(port=server.port, key_file=copy)
        client.command(0.1)
        time.sleep(0.05)
        server.poll()
        assert servo.got == [0.1] and client.channel_report()["key_file"] == str(copy)
        client.close()
    finally:
        server.close()


def test_a_client_with_another_sessions_key_is_told_why(tmp_path):
    servo = _Servo()
    server = DeviceServer(servo, 0, n_planes=1)
    wrong = tmp_path / "other.key"
    wrong.write_text(("ab" * 32) + "\n")
    try:
        client = SimDevices(port=server.port, key_file=wrong)
        client.command(0.3)
        time.sleep(0.05)
        server.poll()
        server.send_frame(_frame())  # the server never learnt the client: nothing is sent
        assert servo.got == [] and server.channel.refused["not authentic"] == 2
        assert client.poll() is None
        assert "no authentic datagram" in client.why_silent()
        assert server.channel_report()["refused"]["not authentic"] == 2
        client.close()
    finally:
        server.close()


def test_fly_with_another_sessions_key_ends_saying_why(cfg, tmp_path):
    """The mission used to wait in "arm" until its time limit; now it ends once no frame
    came for mission.no_frames_abort_s, with the device channel's own account."""
    from qr01.config import from_dict
    from qr01.hw.fly import fly
    from qr01.world import parse_planes

    quick = from_dict(cfg.model_dump() | {"mission": cfg.mission.model_dump() | {
        "no_frames_abort_s": 0.5}})  # fmt: skip
    server = DeviceServer(_Servo(), 0, n_planes=1)
    wrong = tmp_path / "other.key"
    wrong.write_text("cd" * 32)
    client = SimDevices(port=server.port, key_file=wrong)

    class _Grounded:
        armed, landed, offboard, lost, mode, refusal, link_report = (
            False, True, False, False, "POSCTL", "not arming", None,
        )  # fmt: skip

        def odometry(self):
            import numpy as np

            from qr01.ports import Odometry

            z = np.zeros(3)
            return Odometry(0.0, z, np.array([1.0, 0.0, 0.0, 0.0]), z, z, z)

        def send_setpoint(self, sp, t):
            server.poll()  # the server reads (and refuses) what the client sent

        def set_offboard(self, t):
            return False

        def arm(self):
            return False

        def disarm(self):
            return True

    try:
        res = fly(quick, _Grounded(), client, client, parse_planes("10:0"), max_time_s=30.0)
    finally:
        client.close()
        server.close()
    assert res.aborted.startswith("no ToF frame for")
    assert "no authentic datagram from the device channel" in res.aborted
    assert res.summary()["devices"]["received"] == 0 and res.wall_time_s < 30.0
    assert server.channel.refused["not authentic"] > 0  # and the server counted them
