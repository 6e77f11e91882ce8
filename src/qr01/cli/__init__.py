"""The ``qr01`` command line: :func:`main` and one module per sub-command."""

from qr01.cli.common import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK
from qr01.cli.main import main

__all__ = ["EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_OK", "main"]
