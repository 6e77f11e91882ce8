"""qr01.perception."""
