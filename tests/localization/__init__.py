"""Tests of qr01.localization (a package so its conftest does not shadow tests/conftest)."""
