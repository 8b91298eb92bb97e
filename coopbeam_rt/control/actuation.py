"""Joint torque -> motor voltage -> driver duty: the controller's model of a geared DC drive.

With the electrical time constant far below the control period, the motor is resistive:
V = R i + k_e N w and tau = N k_t i at the output, so the voltage that gives torque tau at output
speed w is V = R tau / (N k_t) + k_e N w (the back-EMF feed-forward keeps a moving joint's torque
from collapsing). Duty = V / V_supply, saturated to +-duty_limit (sign-magnitude drivers give
|V| <= V_supply).

Which speed to feed forward: the *reference* joint speed of the motion being tracked
(``CooperativeController.qd_des``), not the measured one. At the actual speed w the motor then
delivers tau - B (w - w_ref), B = k_t k_e N^2 / R (``back_emf_damping``, 3.86 N m s/rad per
joint with the rig's values): the back-EMF stays in the loop as a large damping of the tracking
error that needs no sensor, has no delay and no noise. Feeding the measured (filtered) speed
forward instead cancels that damping with a delayed, noisy copy of it; on the emulated rig the
loop then chatters into saturation (docs/rig-control.md).

``torque_per_duty`` (= ``stall_torque``, N k_t V_s / R = 16.68 N m) is also the factor between
the paper's hardware controller unit (a duty fraction) and N m: the rig's ``output_scale``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _saturate(v: float, lim: float) -> float:
    """Clip to [-lim, lim] keeping NaN a NaN, as np.clip does (min/max would turn a NaN into a
    full-scale duty; the safety monitor must see it instead)."""
    return lim if v > lim else (-lim if v < -lim else v)


@dataclass(frozen=True)
class DriveModel:
    resistance: float  # ohm
    torque_constant: float  # N m / A at the rotor
    back_emf_constant: float  # V s / rad at the rotor
    gear_ratio: float  # rotor turns per joint turn
    supply_voltage: float  # V
    duty_limit: float = 1.0

    def duty(self, torque: np.ndarray, speed: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Duty for joint torques (N m) at joint speeds (rad/s), elementwise, saturated.
        ``speed``: the reference joint speeds (see the module docstring)."""
        n = self.gear_ratio
        v = torque * (self.resistance / (n * self.torque_constant)) + speed * (self.back_emf_constant * n)
        out = np.divide(v, self.supply_voltage, out=out)
        return np.clip(out, -self.duty_limit, self.duty_limit, out=out)

    def duty_rows(self, torque: list, speed: list) -> list[list[float]]:
        """:meth:`duty` for the loop: rows of floats in (per arm 3 torques, 3 reference
        speeds), rows of floats out (no array operations on six values). The same law;
        tests/test_actuation.py holds the two equal."""
        n = self.gear_ratio
        a = self.resistance / (n * self.torque_constant * self.supply_voltage)
        b = self.back_emf_constant * n / self.supply_voltage
        lim = self.duty_limit
        return [[_saturate(a * t + b * w, lim) for t, w in zip(tr, wr)] for tr, wr in zip(torque, speed)]

    @property
    def back_emf_damping(self) -> float:
        """Output-side damping of a motor at a fixed voltage, k_t k_e N^2 / R (N m s/rad)."""
        return self.torque_constant * self.back_emf_constant * self.gear_ratio**2 / self.resistance

    @property
    def torque_per_duty(self) -> float:
        """Output torque per unit duty at the reference speed (N m): the stall torque."""
        return self.stall_torque

    @property
    def stall_torque(self) -> float:
        """Output torque at full supply and standstill."""
        return self.gear_ratio * self.torque_constant * self.supply_voltage / self.resistance
