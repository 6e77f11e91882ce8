"""Reading the small text files users give on the command line (configs, ToF frames, maps),
without hanging or crashing on the wrong kind of file, and writing key files that only their
owner may read. Imports nothing of QR01."""

from __future__ import annotations

import os
import stat
from pathlib import Path

#: Larger than any file QR01 reads by a wide margin (a frame is ~1 kB, a config ~10 kB).
MAX_TEXT_BYTES = 4 * 1024 * 1024


class FileReadError(ValueError):
    """The file cannot be read as text; the message names the file and the problem."""


def read_text(path: str | Path, what: str, max_bytes: int = MAX_TEXT_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``.

    A FIFO or a device (``/dev/zero``) would block or never end, so only regular files are
    read; ``what`` names the file in the message ("frame file", "configuration").

    Raises
    ------
    FileReadError
        If the file is missing, not a regular file, too large, unreadable or not UTF-8.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except OSError as err:
        raise FileReadError(f"cannot read {what} {p}: {err.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileReadError(f"{what} {p} is not a regular file")
    if st.st_size > max_bytes:
        raise FileReadError(f"{what} {p} is {st.st_size} bytes, more than {max_bytes}")
    try:
        with p.open("rb") as f:
            data = f.read(max_bytes + 1)
    except OSError as err:
        raise FileReadError(f"cannot read {what} {p}: {err.strerror}") from None
    if len(data) > max_bytes:
        raise FileReadError(f"{what} {p} is more than {max_bytes} bytes")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise FileReadError(f"{what} {p} is not UTF-8 text (byte {err.start})") from None


def write_atomic(
    path: str | Path, data: bytes, *, tmp: str | Path | None = None, mode: int = 0o666
) -> Path:
    """Write ``data`` to ``path`` whole or not at all: into ``tmp`` (default
    ``.NAME.PID.tmp`` beside it), then a rename; on any failure the temporary file is removed
    and the error raised. ``mode`` is the new file's permission before the umask.

    Raises
    ------
    OSError
        If the folder cannot be written (a full disk, no permission).
    """
    p = Path(path)
    t = Path(tmp) if tmp is not None else p.with_name(f".{p.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(t, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(t, p)
    except BaseException:
        t.unlink(missing_ok=True)
        raise
    return p


def write_private(path: str | Path, data: bytes) -> Path:
    """:func:`write_atomic` for a key: readable by its owner only (mode 0600 from the start,
    so a key never exists on disk with wider permissions, even for an instant)."""
    return write_atomic(path, data, mode=0o600)
