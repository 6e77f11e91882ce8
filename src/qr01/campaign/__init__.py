"""qr01.campaign."""
