"""Strain gauge bridge + instrumentation amplifier on the beam, as the DAQ pin sees it.

Transfer function::

    V = clip(offset_v + drift_v_per_s * t + sensitivity_v_m * kappa(x_g) + noise_v * n,
             rail_low_v, rail_high_v)

``kappa(x_g)`` is the beam's curvature (1/m, d^2 w / dx^2 in the midpoint frame) at the gauge
position ``x_g``: a gauge bonded on the surface sees the strain ``eps = (t/2) kappa``; a quarter
bridge with gauge factor GF and excitation Vex gives ``Vex GF eps / 4``, amplified by ``A``.
Hence (:func:`bridge_sensitivity`)::

    sensitivity_v_m = A * Vex * GF * (t / 2) * n_active / 4        [V per 1/m]

The calibration the HAL uses maps volts to *deflection* (the paper calibrates the gauge in mm).
The emulator's truth states the gauge in the calibration jig's terms (``sim_rig.truth``): V per m
of *midpoint* deflection of the clamped-clamped beam under a static midpoint point load;
:func:`jig_deflection_per_curvature` is that shape's ``w(0) / w''(x_g)`` (= -L^2/24 at the
midpoint), which turns the jig gain into this device's V per 1/m (docs/sim-rig-devices.md).
Older helpers below convert on mode 1's shape instead. Deflection and curvature at one point are proportional only for one mode shape;
:func:`sensitivity_from_calibration` converts a calibration gain (V/m of deflection) to this
device's sensitivity for mode 1 of the clamped-clamped beam, ``w_1(x_g) / w_1''(x_g)``, so a pure
first-mode vibration reads back exactly; higher modes read with their own (different) ratio,
as on the real beam.

Faults: ``saturated`` ("high" / "low") pins the output at a rail (amplifier saturation, e.g. a
bridge resistor failing), ``extra_noise_v`` adds noise. The amplifier's reference can sit at
``common_mode_v`` above the DAQ's AI GND (a ground offset): a DIFF channel rejects it, an RSE
channel reads it as an offset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Optional

from sim_rig.devices.signals import NoiseStream

__all__ = [
    "StrainParams",
    "StrainGaugeAmplifier",
    "bridge_sensitivity",
    "deflection_per_curvature",
    "jig_deflection_per_curvature",
    "sensitivity_from_calibration",
]


def bridge_sensitivity(
    amplifier_gain: float,
    excitation_v: float,
    gauge_factor: float,
    thickness_m: float,
    active_gauges: int = 1,
) -> float:
    """V per (1/m) of curvature of a bonded Wheatstone bridge (1 = quarter, 2 = half, 4 = full)."""
    return amplifier_gain * excitation_v * gauge_factor * (0.5 * thickness_m) * active_gauges / 4.0


def deflection_per_curvature(modes: object, position_m: float, mode: int = 0) -> float:
    """``w_n(x) / w_n''(x)`` (m^2) of a :class:`coopbeam_rt.model.beam_modes.BeamModes` mode."""
    w = float(modes.shape(position_m)[mode])  # type: ignore[attr-defined]
    k = float(modes.curvature(position_m)[mode])  # type: ignore[attr-defined]
    half = 0.5 * float(modes.beam.length)  # type: ignore[attr-defined]
    xs = [half * (i / 50.0 - 1.0) for i in range(101)]
    scale = max(abs(float(modes.curvature(x)[mode])) for x in xs)  # type: ignore[attr-defined]
    if abs(k) < 1e-3 * scale:
        raise ValueError(
            f"mode {mode + 1} has (almost) no curvature at x = {position_m} m: a gauge there cannot "
            "be calibrated in deflection for this mode"
        )
    return w / k


def jig_deflection_per_curvature(length_m: float, position_m: float) -> float:
    """``w(0) / w''(x_g)`` (m^2) of a clamped-clamped beam of length L under a point load at its
    midpoint (the calibration jig): ``w(0) = P L^3 / (192 EI)``, ``w''(x) = P (4|x| - L) / (8 EI)``
    (x from the midpoint), hence ``L^3 / (24 (4 |x_g| - L))``; EI and P cancel.

    The jig's curvature changes sign at ``|x| = L/4`` (the inflection points): a gauge there
    reads nothing in the jig and cannot be calibrated in it.
    """
    half = 0.5 * length_m
    if not length_m > 0.0 or abs(position_m) > half:
        raise ValueError(f"gauge position {position_m} m is not on a beam of length {length_m} m "
                         "(expected |x| <= L/2, 0 = midpoint)")
    d = 4.0 * abs(position_m) - length_m
    if abs(d) < 0.02 * length_m:
        raise ValueError(f"gauge position {position_m} m is (almost) at the jig shape's inflection "
                         f"point |x| = L/4 = {length_m / 4:g} m: it cannot be calibrated there")
    return length_m**3 / (24.0 * d)


def sensitivity_from_calibration(gain_v_per_m: float, deflection_per_curvature_m2: float) -> float:
    """Device sensitivity (V per 1/m) that makes ``V = offset + gain_v_per_m * w`` hold for mode 1."""
    return gain_v_per_m * deflection_per_curvature_m2


@dataclass(frozen=True)
class StrainParams:
    position_m: float  # gauge position on the beam (midpoint frame, 0 = midpoint)
    sensitivity_v_m: float  # V per (1/m) of curvature
    offset_v: float = 0.0
    drift_v_per_s: float = 0.0  # slow linear drift of the offset (thermal)
    noise_v: float = 0.002  # rms
    rail_low_v: float = -9.5
    rail_high_v: float = 9.5
    common_mode_v: float = 0.0  # amplifier reference above the DAQ's AI GND

    def __post_init__(self) -> None:
        if not self.rail_low_v < self.rail_high_v:
            raise ValueError("expected rail_low_v < rail_high_v")


class StrainGaugeAmplifier:
    """Curvature at the gauge (1/m) and time (s) in, amplifier output (V) out."""

    __slots__ = ("params", "_noise", "saturated", "extra_noise_v", "last_v")

    def __init__(self, params: StrainParams, noise: NoiseStream | None = None) -> None:
        self.params = params
        self._noise = noise if noise is not None else NoiseStream(0)
        self.saturated: Optional[Literal["high", "low"]] = None
        self.extra_noise_v = 0.0
        self.last_v = 0.0

    def ideal_v(self, curvature_per_m: float, t_s: float = 0.0) -> float:
        """Noise-free output, before saturation."""
        p = self.params
        return p.offset_v + p.drift_v_per_s * t_s + p.sensitivity_v_m * curvature_per_m

    def output_v(self, curvature_per_m: float, t_s: float = 0.0) -> float:
        """Amplifier output relative to its own reference (one sample: draws noise)."""
        p = self.params
        if self.saturated == "high":
            v = p.rail_high_v
        elif self.saturated == "low":
            v = p.rail_low_v
        else:
            v = self.ideal_v(curvature_per_m, t_s)
            sigma = p.noise_v if self.extra_noise_v == 0.0 else math.hypot(p.noise_v, self.extra_noise_v)
            if sigma > 0.0:
                v += sigma * self._noise.normal()
            v = min(max(v, p.rail_low_v), p.rail_high_v)
        self.last_v = v
        return v

    def clear_faults(self) -> None:
        self.saturated = None
        self.extra_noise_v = 0.0
