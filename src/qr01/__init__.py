"""QR01: design, simulate and fly an actuated two-leg landing gear for a quadrotor.

Roles, one sub-package each: :mod:`qr01.config` (validated parameters), :mod:`qr01.design`
(envelope, linkage, mass properties), :mod:`qr01.perception` (ToF frames to a landing plane),
:mod:`qr01.control`, :mod:`qr01.sim` (MuJoCo), :mod:`qr01.hw` (Raspberry Pi and PX4).
"""

__version__ = "0.1.0"
