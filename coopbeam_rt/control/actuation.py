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

Gear-train friction: a 139:1 gearhead with a chain drive holds several N m of dry friction (the
rig's arms stay put unpowered because of it), which a torque loop alone would leave as a dead
zone of tau_c / K at every reversal. The drive model therefore adds the *nominal* friction to the
commanded torque, from the same reference speed (no sensor noise, no delay):

    tau_motor = tau + [tau_c + (tau_s - tau_c) exp(-(w_ref / w_s)^2)] tanh(w_ref / w_0) + b w_ref

with w_0 = ``friction_speed`` (0.05 rad/s) and w_s = ``breakaway_speed`` (0.05 rad/s). The tanh
makes the feed-forward a smooth function of the reference: it ramps through a reversal over
~2 w_0 of reference speed (a few ms of the rig's circle, whose joint speeds peak near
1.5-2 rad/s), instead of jumping by 2 tau_c in one tick, and it is zero at a standstill of the
reference, where the static friction holds the arm anyway and a feed-forward would only decide
for the controller which way to break away. The Gaussian bump (a Stribeck-shaped belief) adds
part of the breakaway excess tau_s - tau_c just around a reversal, where the joint sticks and
must break away again in the new direction: without it the feedback has to build that torque
from tracking error (on the emulated rig: a 20 Hz stick-slip oscillation that grew into
saturation with the Section 6 gains, docs/sim-rig-plant.md). With tau_s = tau_c (or 0) the bump
vanishes: plain Coulomb + viscous.

Saturation (``saturation``): ``"scale"`` (default) divides an arm's whole duty row by its
largest |duty| / duty_limit when one joint would exceed the limit, so the arm's command keeps
its direction (per-joint clipping bends the wrench J^T u the FATAC asked for, and the
adaptation then learns from a wrench that was never applied); ``"clip"`` clips each joint.
``saturated`` reports, per arm, whether the last ``duty_rows`` call had to limit it (the
daemon freezes that arm's adaptation on the next tick: anti-windup).

``torque_per_duty`` (= ``stall_torque``, N k_t V_s / R = 16.68 N m) is also the factor between
the paper's hardware controller unit (a duty fraction) and N m: the rig's ``output_scale``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

FRICTION_SPEED = 0.05  # rad/s: w_0 of the tanh friction feed-forward (module docstring)


def _saturate(v: float, lim: float) -> float:
    """Clip to [-lim, lim] keeping NaN a NaN, as np.clip does (min/max would turn a NaN into a
    full-scale duty; the safety monitor must see it instead)."""
    return lim if v > lim else (-lim if v < -lim else v)


SATURATION_MODES = ("scale", "clip")


def _limit_row(row: list[float], lim: float, scale: bool) -> tuple[list[float], bool]:
    """(the row within +-lim, whether it had to be limited). ``scale``: the whole row by one
    factor (its direction kept); else per joint. NaN stays NaN (the monitor must see it)."""
    m = 0.0
    for v in row:
        a = v if v >= 0.0 else -v
        if a > m:
            m = a
    if not m > lim:  # also a NaN row: nothing to limit, NaN passes through
        return row, False
    if scale and m == m and m != math.inf:
        k = lim / m
        return [v * k for v in row], True
    return [_saturate(v, lim) for v in row], True


@dataclass(frozen=True)
class DriveModel:
    resistance: float  # ohm
    torque_constant: float  # N m / A at the rotor
    back_emf_constant: float  # V s / rad at the rotor
    gear_ratio: float  # rotor turns per joint turn
    supply_voltage: float  # V
    duty_limit: float = 1.0
    coulomb_friction: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m at the joint, joints 1-3
    viscous_friction: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m s/rad at the joint
    friction_speed: float = FRICTION_SPEED  # rad/s, w_0 of tanh(w_ref / w_0)
    breakaway_friction: tuple[float, float, float] = (0.0, 0.0, 0.0)  # N m, tau_s; <= tau_c: no bump
    breakaway_speed: float = FRICTION_SPEED  # rad/s, w_s of the bump exp(-(w_ref / w_s)^2)
    saturation: str = "scale"  # "scale": an arm's row by one factor (direction kept); "clip": per joint

    def __post_init__(self) -> None:
        if self.saturation not in SATURATION_MODES:
            raise ValueError(f"DriveModel.saturation must be one of {SATURATION_MODES}, got {self.saturation!r}")
        object.__setattr__(self, "_sat", [False, False])  # per arm, the last duty_rows call
        for name in ("coulomb_friction", "viscous_friction", "breakaway_friction"):
            vals = tuple(float(v) for v in getattr(self, name))
            if len(vals) != 3 or min(vals) < 0.0:
                raise ValueError(f"DriveModel.{name} needs 3 values >= 0 (joints 1-3), got {vals!r}")
            object.__setattr__(self, name, vals)
        for name in ("friction_speed", "breakaway_speed"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"DriveModel.{name} must be > 0, got {getattr(self, name)!r}")
        # the bump's height per joint: the breakaway's excess over Coulomb (never negative)
        object.__setattr__(self, "_excess", tuple(max(s - c, 0.0) for s, c in
                                                  zip(self.breakaway_friction, self.coulomb_friction)))

    @property
    def has_friction(self) -> bool:
        return any(self.coulomb_friction) or any(self.viscous_friction)

    def friction_torque(self, speed: np.ndarray) -> np.ndarray:
        """The friction feed-forward (N m) at reference joint speeds ``speed`` (..., 3)."""
        w = np.asarray(speed, dtype=float)
        level = np.asarray(self.coulomb_friction) + np.asarray(self._excess) * np.exp(-(w / self.breakaway_speed) ** 2)
        return level * np.tanh(w / self.friction_speed) + np.asarray(self.viscous_friction) * w

    def duty(self, torque: np.ndarray, speed: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Duty for joint torques (N m) at joint speeds (rad/s), elementwise, saturated.
        ``speed``: the reference joint speeds (see the module docstring); with friction set,
        the arrays' last axis is the joint (3)."""
        n = self.gear_ratio
        if self.has_friction:
            torque = torque + self.friction_torque(speed)
        v = torque * (self.resistance / (n * self.torque_constant)) + speed * (self.back_emf_constant * n)
        out = np.divide(v, self.supply_voltage, out=out)
        if self.saturation == "scale" and out.ndim:
            # per row (the last axis is an arm's joints): one factor where the largest exceeds
            peak = np.max(np.abs(out), axis=-1, keepdims=True)
            with np.errstate(invalid="ignore", divide="ignore"):
                k = np.where(peak > self.duty_limit, self.duty_limit / peak, 1.0)
            np.multiply(out, np.where(np.isfinite(k), k, 1.0), out=out)
        return np.clip(out, -self.duty_limit, self.duty_limit, out=out)

    @property
    def saturated(self) -> list[bool]:
        """Per arm: did the last :meth:`duty_rows` call have to limit its command? (The model's
        own list, updated in place by every call: the daemon reads it each tick; copy to keep.)"""
        return self._sat

    def duty_rows(self, torque: list, speed: list) -> list[list[float]]:
        """:meth:`duty` for the loop: rows of floats in (per arm 3 torques, 3 reference
        speeds), rows of floats out (no array operations on six values). The same law;
        tests/test_actuation.py holds the two equal."""
        n = self.gear_ratio
        a = self.resistance / (n * self.torque_constant * self.supply_voltage)
        b = self.back_emf_constant * n / self.supply_voltage
        lim = self.duty_limit
        if not self.has_friction:
            raw = [[a * t + b * w for t, w in zip(tr, wr)] for tr, wr in zip(torque, speed)]
        else:
            tc, bv, ex = self.coulomb_friction, self.viscous_friction, self._excess
            iw0, iws = 1.0 / self.friction_speed, 1.0 / self.breakaway_speed
            tanh, exp = math.tanh, math.exp
            raw = [[a * (t + (c + x * exp(-(w * iws) ** 2)) * tanh(w * iw0) + d * w) + b * w
                    for t, w, c, d, x in zip(tr, wr, tc, bv, ex)] for tr, wr in zip(torque, speed)]
        scale = self.saturation == "scale"
        out = []
        sat = self._sat
        for i, row in enumerate(raw):
            r, hit = _limit_row(row, lim, scale)
            out.append(r)
            if i < 2:
                sat[i] = hit
        return out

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
