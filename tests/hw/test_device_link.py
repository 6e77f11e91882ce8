"""The device channel is authenticated: a foreign process on the machine can neither drive the
servo, nor feed frames, nor write estimates into the summary (hardening issue, defect 1)."""

from __future__ import annotations

import json
import os
import socket
import stat
import time

import pytest

from qr01.hw.device_link import DeviceChannel, key_path, new_session_key
from qr01.hw.devices import HardwareError, SimDevices
from qr01.sim.device_server import DeviceServer


class _Servo:
    def __init__(self):
        self.got = []

    def command(self, rad):
        self.got.append(rad)

    def read_tof(self):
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
    return socket.socket(socket.AF_INET, socket.SOCK_DGRAM)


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
        assert "not authentic" in capsys.readouterr().err  # logged
        # the server answers the authenticated client, not the last sender
        evil.sendto(b"junk", ("127.0.0.1", server.port))
        server.poll()
        server.send_frame()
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
    assert DeviceChannel(b"x" * 32).open(d1) is None  # another key


def test_no_server_no_key_is_a_clear_error(tmp_path):
    port = 1  # nobody serves devices there
    key_path(port).unlink(missing_ok=True)
    with pytest.raises(HardwareError, match="no device key"):
        SimDevices(port=port, key_timeout_s=0.1)


def test_a_new_session_replaces_the_key():
    k1, k2 = new_session_key(2), new_session_key(2)
    assert k1 != k2 and bytes.fromhex(key_path(2).read_text()) == k2
    key_path(2).unlink()
