"""MAVLink 2 message signing (HMAC-SHA256, 48-bit tag) for the link to PX4.

A signed link refuses every message that is not signed with the shared 32-byte key, so a
process that can reach the UDP port (or the serial line) cannot command the vehicle, spoof its
heartbeats or feed it telemetry. PX4 signs from the moment a key is provisioned (the SD card's
``mavlink/mavlink-signing-key.bin``, or a SETUP_SIGNING message); ``qr01 fly --signing-key
FILE`` and ``qr01 sim serve --signing-key FILE`` read the same key. Setup and threat model:
``docs/reliability.md``.

Key files hold either 64 hexadecimal characters (one line, as ``openssl rand -hex 32``
writes) or PX4's binary layout (the 32-byte key, optionally followed by its 8-byte little-endian
timestamp), and must be readable by their owner only, as ssh keys are.
"""

from __future__ import annotations

import logging
import stat
import struct
import time
from collections import Counter
from pathlib import Path
from typing import Any

from qr01.files import write_private

KEY_BYTES = 32
#: Messages PX4 accepts unsigned even with a key (``mavlink_sign_control.cpp``, PX4 main
#: 2026-04 on; checked with the SITL build here): heartbeats, and radio and traffic reports
#: from devices that cannot sign.
PX4_UNSIGNED_OK = frozenset({0, 109, 246, 247})  # HEARTBEAT, RADIO_STATUS, ADSB, COLLISION
#: What ``qr01 fly`` accepts unsigned: PX4's list without HEARTBEAT. PX4 signs its own
#: heartbeats, and an unsigned one claiming to be the autopilot could fake its armed state or
#: mode (a spoofed mode change ends the mission).
COMPANION_UNSIGNED_OK = PX4_UNSIGNED_OK - {0}
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01 UTC
_MAX_KEY_FILE_BYTES = 4096

log = logging.getLogger("qr01.link")


class SigningKeyError(ValueError):
    """A key file that is missing, malformed or readable by others; the message names it."""


def read_key(path: str | Path) -> bytes:
    """The 32-byte key in ``path``.

    Parameters
    ----------
    path : str or Path
        64 hex characters, or PX4's binary file (32 key bytes, then an optional 8-byte
        timestamp).

    Raises
    ------
    SigningKeyError
        If the file is missing, not a regular file, readable by group or others, of another
        size, or all zeros (PX4's "no key").
    """
    p = Path(path)
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):
            raise SigningKeyError(f"--signing-key {p}: not a regular file")
        if st.st_mode & 0o077:
            raise SigningKeyError(
                f"--signing-key {p}: readable by others (mode {stat.S_IMODE(st.st_mode):o}); "
                f"chmod 600 {p}"
            )
        with p.open("rb") as f:
            raw = f.read(_MAX_KEY_FILE_BYTES + 1)
    except OSError as err:
        raise SigningKeyError(f"--signing-key {p}: {err.strerror}") from None
    key = _parse_key(raw)
    if key is None:
        raise SigningKeyError(
            f"--signing-key {p}: expected 64 hex characters or PX4's 32/40-byte key file, "
            f"got {len(raw)} bytes"
        )
    if not any(key):
        raise SigningKeyError(f"--signing-key {p}: an all-zero key means 'no signing' to PX4")
    return key


def _parse_key(raw: bytes) -> bytes | None:
    if len(raw) in (KEY_BYTES, KEY_BYTES + 8):
        return raw[:KEY_BYTES]
    try:
        text = raw.decode("ascii").strip()
        key = bytes.fromhex(text)
    except (UnicodeDecodeError, ValueError):
        return None
    return key if len(key) == KEY_BYTES else None


def write_key(path: str | Path, key: bytes) -> Path:
    """Write ``key`` as hex to ``path`` with mode 0600 (atomically).

    Parameters
    ----------
    path : str or Path
    key : bytes
        32 bytes.
    """
    if len(key) != KEY_BYTES:
        raise ValueError(f"a MAVLink signing key has {KEY_BYTES} bytes, got {len(key)}")
    return write_private(path, (key.hex() + "\n").encode())


def signing_timestamp(unix_s: float | None = None) -> int:
    """MAVLink's signing clock: 10 us units since 2015-01-01 UTC."""
    now = time.time() if unix_s is None else unix_s
    return int(max(now - _EPOCH_2015, 0.0) * 1e5)


def px4_key_file(key: bytes, unix_s: float | None = None) -> bytes:
    """PX4's stored form of a key (``mavlink/mavlink-signing-key.bin`` under SITL's working
    folder, or on a Pixhawk's SD card): the key, then the timestamp as a little-endian
    uint64."""
    return key + struct.pack("<Q", signing_timestamp(unix_s))


class SignedLink:
    """Sign a pymavlink connection and count what it refuses.

    Parameters
    ----------
    conn : pymavlink connection
        Its parser is switched to robust parsing: a refused message becomes BAD_DATA instead
        of an exception in the reading thread.
    key : bytes
        The shared 32-byte key.
    accept_unsigned : frozenset of int
        Message ids let through unsigned (PX4's list by default; the companion's is
        :data:`COMPANION_UNSIGNED_OK`).
    link_id : int
        The signature's link id (0-255), distinguishing the streams of one system.
    """

    def __init__(
        self,
        conn: Any,
        key: bytes,
        accept_unsigned: frozenset[int] = PX4_UNSIGNED_OK,
        link_id: int = 0,
    ):
        self.accept_unsigned = accept_unsigned
        self.refused: Counter[str] = Counter()  # message name -> refused count
        conn.mav.robust_parsing = True
        conn.setup_signing(
            key,
            sign_outgoing=True,
            allow_unsigned_callback=self._allow_unsigned,
            initial_timestamp=signing_timestamp(),
            link_id=link_id,
        )
        self._signing = conn.mav.signing

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        if msg_id in self.accept_unsigned:
            return True
        name = _message_name(msg_id)
        if not self.refused:
            log.warning("refusing an unsigned or wrongly signed MAVLink %s", name)
        self.refused[name] += 1
        return False

    @property
    def counts(self) -> dict[str, Any]:
        """What the link saw: good and bad signatures, refusals by message name."""
        s = self._signing
        return {
            "signed_ok": int(s.goodsig_count),
            "bad_signature": int(s.badsig_count),
            "refused": dict(self.refused),
        }


def signing_report(signed: SignedLink | None) -> dict[str, Any]:
    """The ``signed`` flag and, on a signed link, its counts: the summary's ``link`` section
    starts with it on both ends of a link."""
    return {"signed": False} if signed is None else {"signed": True, **signed.counts}


def _message_name(msg_id: int) -> str:
    from pymavlink.dialects.v20 import common

    cls = common.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else f"#{msg_id}"
