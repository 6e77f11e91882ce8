"""Fuzz: random, truncated and corrupted MAVLink frames and random JSON datagrams at a flying
stand-in. It keeps flying, answers afterwards, and writes its summary (seeded, bounded)."""

from __future__ import annotations

import json
import math
import os
import random
import time

from conftest import loopback_udp
from mav_client import M, served, take_off

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import all as dialect

from qr01.log.store import write_json
from qr01.world import parse_planes

N_MAVLINK = 10_000
N_JSON = 3_000
NASTY = [math.nan, math.inf, -math.inf, 1e38, -1e38, 0.0, -0.0, 1e-45]


def _value(rng: random.Random, kind: str, n: int) -> object:
    if n > 1:
        if kind == "char":
            return bytes(rng.randrange(256) for _ in range(rng.randrange(n + 1)))
        return [_value(rng, kind, 1) for _ in range(n)]
    if kind in ("float", "double"):
        return rng.choice(NASTY) if rng.random() < 0.5 else rng.uniform(-1e4, 1e4)
    if kind == "char":
        return bytes([rng.randrange(256)])
    bits = int("".join(c for c in kind if c.isdigit()) or 8)
    if kind.startswith("u"):
        return rng.randrange(2**bits)
    return rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))


def _random_message(rng: random.Random, mav: dialect.MAVLink) -> bytes:
    """A well-formed frame of a random message type with random (often non-finite) fields;
    never addressed to this vehicle for types that could legitimately move it."""
    cls = rng.choice(list(dialect.mavlink_map.values()))
    args = [
        _value(rng, t, n)
        for t, n in zip(
            cls.fieldtypes, cls.array_lengths or [0] * len(cls.fieldtypes), strict=False
        )
    ]
    msg = cls(*args)
    if hasattr(msg, "target_system") and msg.get_type() not in (
        "PARAM_REQUEST_READ",
        "FILE_TRANSFER_PROTOCOL",
        "MISSION_REQUEST_LIST",
    ):
        msg.target_system = rng.choice([2, 42, 255])  # another system's business
    try:
        return bytes(msg.pack(mav))
    except Exception:  # a value that does not fit the field: skip it
        return b""


def _frame(rng: random.Random, mav: dialect.MAVLink) -> bytes:
    r = rng.random()
    if r < 0.2:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    frame = _random_message(rng, mav)
    if r < 0.5:  # truncated
        return frame[: rng.randrange(1, max(2, len(frame)))]
    if r < 0.7 and frame:  # one bit flipped
        b = bytearray(frame)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        return bytes(b)
    if r < 0.8:  # ours, all non-finite: ignored, never flown
        return bytes(
            dialect.MAVLink_set_position_target_local_ned_message(
                0,
                1,
                1,
                rng.choice([1, 7, 8, 9, 0, 255]),
                rng.randrange(65536),
                *[rng.choice(NASTY[:3]) for _ in range(11)],
            ).pack(mav)
        )
    return frame


def _json(rng: random.Random) -> bytes:
    r = rng.random()
    if r < 0.2:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    candidates = [
        {"servo_rad": rng.choice([*NASTY, "x", None, [1], {"a": 1}])},
        {
            "attempts": [
                rng.choice([{}, {"landed": "maybe"}, 3, None, {"t": math.nan}])
                for _ in range(rng.randrange(5))
            ]
        },
        {"attempts": rng.choice([None, 1, "x", {"a": []}])},
        rng.choice([[], 1, "s", None, True, 1e308]),
        {"servo_rad": rng.uniform(-1e6, 1e6), "attempts": [{"x": [1] * rng.randrange(50)}]},
    ]
    text = json.dumps(rng.choice(candidates), allow_nan=True)
    if r < 0.4:
        text = text[: rng.randrange(1, max(2, len(text)))]
    return text.encode()


def test_fuzz_the_flying_stand_in(cfg, tmp_path):
    rng = random.Random(14)
    mav = dialect.MAVLink(None, srcSystem=77, srcComponent=1)
    with served(cfg, planes=parse_planes("15:200")) as (server, c):
        take_off(c, -3.0)
        # A truncated frame swallows the start of the next datagram (pymavlink, like PX4,
        # parses UDP as one byte stream), so the flood costs the client some of its own
        # set-points; at COM_OF_LOSS_T = 1 s that is PX4's offboard-loss failsafe. This test
        # is about surviving the bytes, so the client widens COM_OF_LOSS_T first.
        c.send("param_set_send", 1, 1, b"COM_OF_LOSS_T", 20.0, M.MAV_PARAM_TYPE_REAL32)
        assert c.wait(lambda: server.autopilot.cfg.offboard_loss_timeout_s == 20.0, 2)
        assert server.conn.port.getsockname()[1] > 0
        mav_addr = ("127.0.0.1", server.conn.port.getsockname()[1])
        dev_addr = ("127.0.0.1", server.devices.port)
        sock = loopback_udp()
        start = time.monotonic()
        sent = n_json = 0
        i = 0
        while sent < N_MAVLINK:
            i += 1
            data = _frame(rng, mav)
            if data:
                sock.sendto(data, mav_addr)
                sent += 1
            if i % 3 == 0:
                sock.sendto(_json(rng), dev_addr)
                n_json += 1
            if i % 200 == 0:
                time.sleep(0.01)  # let the kernel buffers drain: measured, not dropped
        sock.close()
        fuzz_s = time.monotonic() - start
        assert sent >= N_MAVLINK and n_json >= N_JSON and fuzz_s < 30.0
        time.sleep(0.5)
        assert server.thread.is_alive(), "the server died"
        # they arrived: pymavlink reads UDP as one byte stream, so a truncated frame and the
        # next datagram decode as one BAD_DATA; half as many messages as frames is plenty
        assert server.messages_in > N_MAVLINK // 2
        # none of the random datagrams is authentic (qr01.hw.device_link): all were dropped
        # and counted, none reached the servo
        server_devices = server.devices
        assert server_devices.servo_commands == 0 and server_devices.rejected >= n_json // 2
        n_hb = c.counts["HEARTBEAT"]
        assert c.wait(lambda: c.counts["HEARTBEAT"] > n_hb, 3), "no heartbeat after the fuzz"
        ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ap = server.autopilot
        assert ap.armed and ap.mode == "offboard", (ap.mode, ap.events)
        assert abs(c.ned()[2] + 3.0) < 0.3, c.ned()
        server._stop = True
        server.thread.join(timeout=10)
        summary = server.result["summary"]
    write_json(summary, tmp_path / "summary.json")
    assert json.loads((tmp_path / "summary.json").read_text())["source"] == "sim serve"
