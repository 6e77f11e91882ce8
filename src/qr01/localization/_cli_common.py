"""Shared bits of the localization command modules (exit codes, errors, JSON)."""

from __future__ import annotations

import json
import sys
from typing import Any

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def error(command: str, msg: str) -> int:
    """Print ``qr01 COMMAND: error: MSG`` on stderr; returns the bad-input exit status."""
    print(f"qr01 {command}: error: {msg}", file=sys.stderr)
    return EXIT_BAD_INPUT


def dump_json(obj: Any) -> None:
    """One JSON object on stdout."""
    sys.stdout.write(json.dumps(obj, indent=2) + "\n")
