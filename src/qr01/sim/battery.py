"""A simple 3S LiPo for ``qr01 sim serve``'s BATTERY_STATUS and SYS_STATUS.

The QAV250's pack (thesis 2.1.8) is a 3S LiPo: 12.6 V full, 9.6 V empty. The open-circuit
voltage falls with the charge drawn (a piecewise-linear LiPo curve per cell), and the terminal
voltage sags by the current through the internal resistance; the current follows the total
rotor thrust (about linear in the QAV250's hover range) plus an idle draw.
"""

from __future__ import annotations

import numpy as np

#: state of charge -> open-circuit cell voltage (V): 3.2 V empty, 4.2 V full
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.5, 0.8, 0.95, 1.0])
_CELL_V = np.array([3.2, 3.45, 3.6, 3.7, 3.8, 3.95, 4.1, 4.2])


class Battery:
    """A LiPo pack discharged by rotor thrust.

    Parameters
    ----------
    cells : int
        Cells in series (3 for the QAV250).
    capacity_mah : float
        Rated capacity (mAh).
    amps_per_newton : float
        Current per newton of total rotor thrust (A/N).
    idle_a : float
        Draw of the electronics (A).
    resistance_ohm : float
        Internal resistance of the pack (ohm).
    """

    def __init__(
        self,
        cells: int = 3,
        capacity_mah: float = 1500.0,
        amps_per_newton: float = 1.6,
        idle_a: float = 0.3,
        resistance_ohm: float = 0.03,
    ):
        self.cells, self.capacity_mah = cells, capacity_mah
        self.amps_per_newton, self.idle_a, self.resistance_ohm = (
            amps_per_newton,
            idle_a,
            resistance_ohm,
        )
        self.consumed_mah = 0.0
        self.current_a = idle_a

    def step(self, total_thrust_n: float, dt_s: float) -> None:
        """Draw the current for ``total_thrust_n`` (N) over ``dt_s`` (s)."""
        thrust = max(0.0, float(total_thrust_n)) if total_thrust_n == total_thrust_n else 0.0
        self.current_a = self.idle_a + self.amps_per_newton * thrust
        self.consumed_mah += self.current_a * dt_s / 3.6

    @property
    def remaining(self) -> float:
        """State of charge, [0, 1]."""
        return float(min(max(1.0 - self.consumed_mah / self.capacity_mah, 0.0), 1.0))

    @property
    def cell_voltage_v(self) -> float:
        """Terminal voltage of one cell (V), under the present load."""
        ocv = float(np.interp(self.remaining, _SOC, _CELL_V))
        return max(ocv - self.current_a * self.resistance_ohm / self.cells, 3.2)

    @property
    def voltage_v(self) -> float:
        """Terminal voltage of the pack (V): 12.6 full at rest, 9.6 empty."""
        return self.cells * self.cell_voltage_v
