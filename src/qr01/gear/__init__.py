"""The runtime gear model: linkage kinematics (thesis ch. 3), slope limits of the leg
configurations (eq 1-9) and mass properties (Table 1, eq 31-36).

Used at run time by the leg controller, perception (leg shadows) and the MuJoCo model, and
offline by :mod:`qr01.design`. It takes plain numbers and config sections and imports nothing
of QR01 at run time, so that the config can validate geometry with it.
"""
