"""Vishay 981HE Hall-effect rotary position sensor, as its output pin sees it.

Transfer function (healthy sensor, supply ``Vs`` inside its operating range)::

    phi   = direction * (theta - center_angle) + E / 2          shaft angle from the range start
    phi_w = wrap(phi) into [-(2 pi - E) / 2, E + (2 pi - E) / 2)  (one turn; dead zone split)
    s     = clip(1/2 + gain * (phi_w / E - 1/2), 0, 1)          position in the electrical range
    r     = low + (high - low) * s + lin * sin(2 pi s)          output ratio (fraction of Vs)
    V     = clip(r * Vs + noise_v * n, 0, Vs)                   n ~ N(0, 1), seeded

- ``E`` is the sensor's (true) electrical angle. With E = 2 pi the output is a sawtooth over one
  turn; with E < 2 pi it clamps at ``low``/``high`` outside the range, switching between them in
  the middle of the dead zone (the programmable 981HE's clamped output).
- ``gain`` is the sensor's true output slope relative to the nominal ``(high - low) / E``
  (a gain error, ~2 % on a real part), about mid-span, which it leaves in place. A HAL that
  decodes with ``angle = offset + direction * g_cal * E (r - mid) / (high - low)`` is exact when
  ``g_cal = 1 / gain``.
- ``lin`` is the independent linearity error: 0 at both ends and at mid-range, +-lin at the
  quarter points. Mid-range (50 %) is therefore exact, which is where the calibration's
  ``offset_rad`` is taken.
- Ratiometric: ``V`` scales with the supply. Valid outputs stay in [low, high] x Vs.

Failure signatures (all land in the diagnostic zones below ``low`` or above ``high``):

- ``open_wire = "signal"``: the DAQ input sees only the load/pull-down: 0 V;
- ``open_wire = "supply"``, or ``Vs`` below ``supply_min_v``: the sensor is unpowered: 0 V;
- ``open_wire = "ground"``: the sensor's ground floats up, the output follows its supply: Vs;
- ``Vs`` above ``supply_max_v``: the sensor's over-voltage diagnostic, ``diag_high`` x Vs.

Other faults: ``stuck_v`` (the output frozen at a voltage) and ``extra_noise_v`` (a noisy
sensor or connector: extra rms noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

from sim_rig.devices.signals import NoiseStream

__all__ = ["HallParams", "HallSensor981HE", "OpenWire"]

OpenWire = Literal["signal", "ground", "supply"]
TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class HallParams:
    """The true properties of one mounted sensor."""

    center_angle_rad: float = 0.0  # joint angle at which the output is mid-span
    direction: int = 1  # +1: output rises with the joint angle
    electrical_angle_rad: float = TWO_PI
    gain: float = 1.0  # true output slope / nominal slope, about mid-span
    low_fraction: float = 0.10
    high_fraction: float = 0.90
    linearity_fraction: float = 0.005  # of the supply, peak
    noise_v: float = 0.0005  # rms
    supply_min_v: float = 4.5
    supply_max_v: float = 5.5
    diag_high_fraction: float = 0.97  # output on an over-voltage supply

    def __post_init__(self) -> None:
        if self.direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {self.direction!r}")
        if not 0 < self.electrical_angle_rad <= TWO_PI + 1e-12:
            raise ValueError("electrical_angle_rad must be in (0, 2 pi]")
        if not self.gain > 0.0:
            raise ValueError(f"gain must be > 0, got {self.gain!r}")
        if not 0 < self.low_fraction < self.high_fraction < 1:
            raise ValueError("expected 0 < low_fraction < high_fraction < 1")


class HallSensor981HE:
    """One sensor: joint angle (rad) and supply (V) in, output pin voltage out."""

    __slots__ = ("_params", "_noise", "open_wire", "stuck_v", "extra_noise_v", "last_v",
                 "_dir", "_off", "_hd", "_inv_e", "_lo", "_span", "_lin", "_s0")

    def __init__(self, params: HallParams, noise: NoiseStream | None = None) -> None:
        self.params = params
        self._noise = noise if noise is not None else NoiseStream(0)
        self.open_wire: Optional[OpenWire] = None
        self.stuck_v: Optional[float] = None
        self.extra_noise_v = 0.0
        self.last_v = 0.0

    @property
    def params(self) -> HallParams:
        return self._params

    @params.setter
    def params(self, p: HallParams) -> None:
        # phi_w + dead/2 = (direction * theta + off) mod 2 pi, with the constants folded in
        self._params = p
        e = p.electrical_angle_rad
        dead = TWO_PI - e
        self._dir = float(p.direction)
        self._off = -p.direction * p.center_angle_rad + 0.5 * e + 0.5 * dead
        self._hd = 0.5 * dead
        self._inv_e = p.gain / e
        self._s0 = 0.5 * (1.0 - p.gain)
        self._lo = p.low_fraction
        self._span = p.high_fraction - p.low_fraction
        self._lin = p.linearity_fraction

    def ratio(self, angle_rad: float) -> float:
        """Noise-free output as a fraction of the supply (healthy sensor)."""
        s = ((self._dir * angle_rad + self._off) % TWO_PI - self._hd) * self._inv_e + self._s0
        if s < 0.0:
            s = 0.0
        elif s > 1.0:
            s = 1.0
        return self._lo + self._span * s + self._lin * math.sin(TWO_PI * s)

    def output_v(self, angle_rad: float, supply_v: float = 5.0) -> float:
        """The voltage at the sensor's output pin (one sample: draws noise)."""
        p = self._params
        if self.stuck_v is not None:
            v = self.stuck_v
        elif self.open_wire is not None:
            v = supply_v if self.open_wire == "ground" else 0.0
        elif supply_v < p.supply_min_v:
            v = 0.0
        elif supply_v > p.supply_max_v:
            v = p.diag_high_fraction * supply_v
        else:
            sigma = p.noise_v if self.extra_noise_v == 0.0 else math.hypot(p.noise_v, self.extra_noise_v)
            v = self.ratio(angle_rad) * supply_v
            if sigma > 0.0:
                v += sigma * self._noise.normal()
            if v < 0.0:
                v = 0.0
            elif v > supply_v:
                v = supply_v
        self.last_v = v
        return v

    def clear_faults(self) -> None:
        self.open_wire = None
        self.stuck_v = None
        self.extra_noise_v = 0.0
