"""Signed duty per joint -> the pin levels the Cytron drivers want, and their safe levels.

Conventions of the drivers (sim_rig/devices/drivers.py models the same hardware):

* MDDS10 analog mode: 2.5 V stop, 5 V full positive, 0 V full negative, with a stop band of
  +-``stop_band_v`` around 2.5 V in which the driver outputs nothing. We encode outside the band
  so that the driver's output is exactly the commanded duty:
  V = 2.5 + sign(d) (band + |d| (2.5 - band)). **Safe = 2.5 V, never 0 V** (0 V is full speed).
* MDDS10 sign-magnitude: magnitude m in [0, 1] as 0..5 V on an AO or as a PWM duty, direction
  line high = positive; m = b + |d| (1 - b), b = band / 5. Safe = magnitude 0, direction low.
* MD10C: PWM duty = |d|, DIR high = positive. Safe = duty 0 (PWM low brakes), DIR low.

``polarity`` (per channel, from the wiring) flips the sign when a motor's leads are swapped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopbeam_rt.configuration.wiring import DeviceWiring

STOP_V = 2.5
FULL_V = 5.0


@dataclass(frozen=True)
class Output:
    """One physical output: an AO voltage, a counter duty, or a DO line."""

    kind: str  # "ao" | "pwm" | "do"
    pin: str  # ao0 / ctr0 / PFI6
    joint: int  # 0-based joint index the output belongs to
    role: str  # "analog" | "magnitude" | "dir"
    polarity: int


class DriverEncoder:
    """One device's driver outputs (which pin drives what) and their safe levels; the per-tick
    encoding of both devices is :class:`RigEncoder`'s."""

    def __init__(self, wiring: DeviceWiring, stop_band_v: float) -> None:
        self.band = stop_band_v
        self.mband = stop_band_v / FULL_V
        mdds = wiring.drivers.mdds10
        self.analog_mode = mdds.mode == "analog"
        outs: list[Output] = []
        for ch in mdds.channels:
            j = ch.joint - 1
            if self.analog_mode:
                outs.append(Output("ao", ch.ao, j, "analog", ch.polarity))
            else:
                if ch.ao is not None:
                    outs.append(Output("ao", ch.ao, j, "magnitude", ch.polarity))
                else:
                    outs.append(Output("pwm", ch.pwm.counter, j, "magnitude", ch.polarity))
                outs.append(Output("do", ch.dir, j, "dir", ch.polarity))
        md = wiring.drivers.md10c
        outs.append(Output("pwm", md.pwm.counter, md.joint - 1, "pwm_md10c", md.polarity))
        outs.append(Output("do", md.dir, md.joint - 1, "dir", md.polarity))
        self.outputs = tuple(outs)
        self.ao = tuple(o for o in outs if o.kind == "ao")
        self.pwm = tuple(o for o in outs if o.kind == "pwm")
        self.do = tuple(o for o in outs if o.kind == "do")
        self._safe_ao = [STOP_V if o.role == "analog" else 0.0 for o in self.ao]

    def safe(self, ao_out, pwm_out, do_out) -> None:
        """The levels that give zero motor voltage for this wiring (2.5 V in analog mode)."""
        ao_out[:] = self._safe_ao
        pwm_out[:] = 0.0
        do_out[:] = False



class RigEncoder:
    """Every device's duties -> levels in one pass (the per-tick path), into flat buffers
    (all devices' AO, then counters, then DO lines, each in device order and within a device
    in the order of its :class:`DriverEncoder`'s ``ao`` / ``pwm`` / ``do``).

    Per output ``m = scale (band + |d| gain)``: an analog-mode MDDS10 level is ``2.5 +- m``
    (2.5 V at d = 0), a magnitude (AO volts or PWM duty) is ``m`` (0 at d = 0), an MD10C duty is
    ``|d|``; a direction line is ``d > 0``. d is the clipped duty times the channel's polarity.
    """

    def __init__(self, encoders: Sequence[DriverEncoder], ao: np.ndarray, pwm: np.ndarray, do: np.ndarray) -> None:
        self._ao, self._pwm, self._do = memoryview(ao), memoryview(pwm), do
        ao_plan, pwm_plan, do_plan = [], [], []
        for i, e in enumerate(encoders):
            for o in e.ao:
                if o.role == "analog":  # (flat joint, polarity, level at 0, signed, scale, band, gain)
                    ao_plan.append((3 * i + o.joint, float(o.polarity), STOP_V, True, 1.0, e.band, STOP_V - e.band))
                else:
                    ao_plan.append((3 * i + o.joint, float(o.polarity), 0.0, False, FULL_V, e.mband, 1.0 - e.mband))
            for o in e.pwm:
                if o.role == "pwm_md10c":
                    pwm_plan.append((3 * i + o.joint, float(o.polarity), 0.0, False, 1.0, 0.0, 1.0))
                else:
                    pwm_plan.append((3 * i + o.joint, float(o.polarity), 0.0, False, 1.0, e.mband, 1.0 - e.mband))
            do_plan.extend((3 * i + o.joint, float(o.polarity)) for o in e.do)
        self._plan = ((self._ao, tuple(ao_plan)), (self._pwm, tuple(pwm_plan)))
        self._do_plan = tuple(do_plan)

    def encode(self, duty: Sequence[float]) -> None:
        """duty: every device's 3 signed duties, flat (clipped to [-1, 1]; NaN is 0: never
        drive on garbage)."""
        d = [(1.0 if x > 1.0 else (-1.0 if x < -1.0 else float(x))) if x == x else 0.0 for x in duty]
        for out, plan in self._plan:
            k = 0
            for j, pol, zero, signed, scale, band, gain in plan:
                x = d[j] * pol
                if x == 0.0:
                    out[k] = zero
                else:
                    m = scale * (band + abs(x) * gain)
                    out[k] = (zero + m if x > 0 else zero - m) if signed else m
                k += 1
        self._do[:] = [d[j] * pol > 0.0 for j, pol in self._do_plan]
