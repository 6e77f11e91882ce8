"""qr01.sim."""
