"""Offline design study of the gear (thesis ch. 3 and 4.1.2): the report, figures and maps.

The runtime gear model it studies lives in :mod:`qr01.gear`.
"""
