"""A LiPo pack that drains with rotor thrust: the input of the BATT_* monitor and failsafes.

Electrical current follows momentum theory (rotor power grows as thrust^1.5), scaled so that
hovering draws ``SIM_BATT_HOVER_A``; with 34 A from 8000 mAh the robot hovers for about 12
minutes, as the paper reports. Terminal voltage is the open-circuit voltage of the state of
charge (a typical LiPo discharge curve per cell) minus the internal-resistance sag.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

# Open-circuit voltage of one LiPo cell against state of charge (0..1)
_SOC = np.array([0.0, 0.05, 0.10, 0.20, 0.50, 0.80, 1.00])
_CELL_V = np.array([3.27, 3.50, 3.60, 3.70, 3.80, 3.95, 4.20])
_SOC_LIST, _CELL_V_LIST = _SOC.tolist(), _CELL_V.tolist()


def _interp(x: float, xp: list[float], fp: list[float]) -> float:
    """np.interp for one point on a short table (the same formula, without numpy's call cost)."""
    if x <= xp[0]:
        return fp[0]
    if x >= xp[-1]:
        return fp[-1]
    j = bisect.bisect_right(xp, x) - 1
    return (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]) * (x - xp[j]) + fp[j]


@dataclass(frozen=True)
class BatteryReading:
    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining_pct: float    # of the true capacity


class BatteryModel:
    """Pack state, stepped with the rotors' thrust.

    Args:
        capacity_ah: true capacity.
        full_voltage_v: voltage at 100 % with no load.
        cells: series cells.
        start_pct: charge at boot, 0..100.
        resistance_ohm: internal resistance.
        hover_current_a: current at hover (every rotor at ``hover_thrust_n``).
        idle_current_a: avionics and servos.
        hover_thrust_n: per-rotor thrust at hover.
        rotor_count: rotors sharing the hover load.

    Raises:
        ValueError: a non-positive capacity, thrust or cell count, or start_pct outside 0..100.
    """

    def __init__(self, capacity_ah: float, full_voltage_v: float, cells: int, start_pct: float,
                 resistance_ohm: float, hover_current_a: float, idle_current_a: float,
                 hover_thrust_n: float, rotor_count: int):
        if capacity_ah <= 0 or hover_thrust_n <= 0 or cells < 1 or rotor_count < 1:
            raise ValueError("capacity, hover thrust, cells and rotor count must be positive")
        if not 0.0 <= start_pct <= 100.0:
            raise ValueError(f"start_pct {start_pct} outside 0..100")
        self.capacity_ah = capacity_ah
        self.cells = cells
        self._cell_scale = full_voltage_v / cells / _CELL_V[-1]
        self.resistance_ohm = resistance_ohm
        self.idle_current_a = idle_current_a
        motor_hover_a = max(hover_current_a - idle_current_a, 0.0)
        self._k = motor_hover_a / (rotor_count * hover_thrust_n ** 1.5)
        self._soc = start_pct / 100.0
        self._consumed_ah = 0.0
        self._current_a = idle_current_a
        self._reading: BatteryReading | None = None      # until the state changes

    def open_circuit_range_v(self) -> tuple[float, float]:
        """Open-circuit voltage of this pack when empty and when full (V)."""
        k = self._cell_scale * self.cells
        return float(_CELL_V[0] * k), float(_CELL_V[-1] * k)

    def set_open_circuit_voltage(self, voltage_v: float) -> None:
        """Fault injection (``SIM_BATT_VOLTAGE`` set at run time, as in ArduPilot SITL): the
        charge jumps to the level whose open-circuit voltage is ``voltage_v``. What the pack has
        delivered so far (``consumed_mah``) is unchanged: the FC's monitor integrates current, so
        a sudden sag shows in the voltage, not in the remaining capacity.

        Raises:
            ValueError: a voltage outside the pack's empty..full open-circuit range.
        """
        lo, hi = self.open_circuit_range_v()
        if not lo <= voltage_v <= hi:
            raise ValueError(f"{voltage_v:g} V is outside this pack's {lo:.2f}..{hi:.2f} V")
        cell = voltage_v / (self._cell_scale * self.cells)
        self._soc = float(np.interp(cell, _CELL_V, _SOC))
        self._reading = None

    def current_for(self, thrust_n: np.ndarray) -> float:
        """Current drawn (A) for these per-rotor thrusts (N)."""
        total = 0.0
        for t in np.asarray(thrust_n, dtype=float).tolist():      # a handful of rotors: floats
            if t > 0.0:
                total += t ** 1.5
        return float(self.idle_current_a + self._k * total)

    def step(self, dt_s: float, thrust_n: np.ndarray) -> None:
        """Drain the pack for dt_s at the current these thrusts draw."""
        self._current_a = self.current_for(thrust_n)
        used = self._current_a * dt_s / 3600.0
        self._consumed_ah += used
        self._soc = max(self._soc - used / self.capacity_ah, 0.0)
        self._reading = None

    def reading(self) -> BatteryReading:
        """Voltage, current and charge now (the same object until the pack's state changes)."""
        if self._reading is not None:
            return self._reading
        ocv = _interp(self._soc, _SOC_LIST, _CELL_V_LIST) * self._cell_scale * self.cells
        v = max(ocv - self._current_a * self.resistance_ohm, 0.0)
        self._reading = BatteryReading(voltage_v=v, current_a=self._current_a,
                                       consumed_mah=self._consumed_ah * 1000.0,
                                       remaining_pct=100.0 * self._soc)
        return self._reading
