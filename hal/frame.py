"""What the HAL hands the loop each tick, and what it takes back. SI units only.

Both are preallocated once and filled in place every tick: the loop must not allocate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SensorFrame:
    """One calibrated read of both manipulators' sensors."""

    t: float = 0.0  # s, the HAL's clock at the read (RigIO.clock: monotonic unless the loop sets it)
    q: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))  # rad, joint angles
    deflection: float = 0.0  # m, beam deflection at the strain gauge
    limits: np.ndarray = field(default_factory=lambda: np.zeros((2, 3, 2), dtype=bool))  # [arm, joint, min/max] tripped
    estop: bool = False  # pressed (any button, or a broken e-stop wire)
    hall_fault: np.ndarray = field(default_factory=lambda: np.zeros((2, 3), dtype=bool))  # diagnostic zone
    strain_saturated: bool = False  # amplifier at a rail: deflection not trustworthy
    supply_v: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # sensors' rail per device
    raw_ai: list[np.ndarray] = field(default_factory=list)  # volts per device, task channel order
    raw_di: list[np.ndarray] = field(default_factory=list)  # line levels per device
    # one cheap check for the loop: any Hall sensor in its diagnostic zone, any limit tripped,
    # or the strain amplifier saturated (the e-stop is ``estop``)
    any_fault: bool = False

    @property
    def sensor_fault(self) -> bool:
        return bool(self.hall_fault.any())


@dataclass
class Command:
    """Per joint a signed duty in [-1, 1]: the fraction of the motor supply to apply,
    positive turning the joint in its positive direction (polarity is the HAL's business)."""

    duty: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))

    def clear(self) -> None:
        self.duty[:] = 0.0
