"""qr01.control."""
