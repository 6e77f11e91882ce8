"""Authentication of the loopback device channel (ToF frames, servo, mission record).

Anyone on the machine can send a UDP datagram to 127.0.0.1, so the channel between
``qr01 fly --devices sim`` and the simulator (``qr01 sim serve``, ``qr01 sim px4``) carries
an HMAC-SHA256 tag under a per-session key, and a counter against replays:

- the server makes a fresh 32-byte key when it starts and writes it to :func:`key_path`
  (a file only this user can read, in a folder only this user can enter); the client reads
  it there: the file system's permissions hand the key over;
- every datagram is ``tag (32 bytes) || body``, body the JSON ``{"s": session, "n": counter,
  "m": message}``; ``tag = HMAC-SHA256(key, body)``;
- a receiver drops datagrams whose tag is wrong, whose JSON is malformed or too deep, or
  whose counter does not increase within its session, and counts them.

What this does not cover: another process of the same user (it can read the key), and
anything beyond the loopback interface. docs/reliability.md has the threat model.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import tempfile
import time
from pathlib import Path
from typing import Any

from qr01.files import write_private

TAG_BYTES = 32
KEY_BYTES = 32


class DeviceKeyError(RuntimeError):
    """The session key cannot be written or found; the message says where it was looked for."""


def key_dir() -> Path:
    """A folder only this user can enter: ``$XDG_RUNTIME_DIR/qr01`` or ``/tmp/qr01-<uid>``."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = (
        Path(runtime) / "qr01" if runtime else Path(tempfile.gettempdir()) / f"qr01-{os.getuid()}"
    )
    return base


def key_path(port: int) -> Path:
    """Where the session key of the device channel on UDP ``port`` lives."""
    return key_dir() / f"devices-{port}.key"


def new_session_key(port: int) -> bytes:
    """Make a fresh key for the channel on ``port`` and write it for the client (mode 0600).

    Raises
    ------
    DeviceKeyError
        If the key folder is not this user's alone, or cannot be written.
    """
    d = key_dir()
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = d.stat()
        if st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise DeviceKeyError(f"{d} must belong to this user alone (mode 0700)")
        key = secrets.token_bytes(KEY_BYTES)
        write_private(key_path(port), key.hex().encode())
    except OSError as err:
        raise DeviceKeyError(f"cannot write the device key in {d}: {err.strerror}") from None
    return key


def read_session_key(port: int, timeout_s: float = 5.0) -> bytes:
    """The key the server wrote for ``port``, waiting up to ``timeout_s`` for it to appear.

    Raises
    ------
    DeviceKeyError
        If no key appears (is the simulator running on that port?).
    """
    path = key_path(port)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return bytes.fromhex(path.read_text())
        except (OSError, ValueError):
            if time.monotonic() >= deadline:
                raise DeviceKeyError(
                    f"no device key at {path}: is qr01 sim serve (or sim px4) running with "
                    f"--devices-port {port}?"
                ) from None
            time.sleep(0.05)


class DeviceChannel:
    """One end of the channel: seals what it sends, opens (or drops) what it receives.

    Parameters
    ----------
    key : bytes
        The session key.
    """

    def __init__(self, key: bytes):
        self.key = key
        self.session = secrets.token_hex(8)
        self.sent = 0
        self.rejected = 0
        self._seen: dict[str, int] = {}  # last counter per peer session (a few kept)

    def seal(self, message: Any) -> bytes:
        """The datagram for ``message`` (a JSON-able object)."""
        self.sent += 1
        body = json.dumps({"s": self.session, "n": self.sent, "m": message}).encode()
        return hmac.new(self.key, body, hashlib.sha256).digest() + body

    def open(self, datagram: bytes) -> Any | None:
        """The message in ``datagram``, or None (counted in :attr:`rejected`) if it is not
        authentic, not well-formed, or a replay."""
        tag, body = datagram[:TAG_BYTES], datagram[TAG_BYTES:]
        want = hmac.new(self.key, body, hashlib.sha256).digest()
        if len(tag) != TAG_BYTES or not hmac.compare_digest(tag, want):
            self.rejected += 1
            return None
        try:
            env = json.loads(body)
        except (ValueError, RecursionError):
            env = None
        if not (
            isinstance(env, dict)
            and isinstance(env.get("s"), str)
            and isinstance(env.get("n"), int)
            and env["n"] > self._seen.get(env["s"], 0)
        ):
            self.rejected += 1
            return None
        if env["s"] not in self._seen and len(self._seen) >= 8:
            self._seen.pop(next(iter(self._seen)))  # forget the oldest peer session
        self._seen[env["s"]] = env["n"]
        return env.get("m")
