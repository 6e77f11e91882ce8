"""qr01.log."""
