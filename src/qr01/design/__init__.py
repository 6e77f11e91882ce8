"""Offline design study of the gear (thesis ch. 3 and 4.1.2)."""
