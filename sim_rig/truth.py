"""The emulator's truth: the rig it emulates, drawn from a seed around its own hardware.

An emulator whose sensors are exactly the shipped calibration and whose motors are exactly what
the controller's ``actuation`` section believes says little about a rig: a controller that
passes on it may still fail on hardware it has never seen. So the emulator does not build its
rig from what the HAL and the controller believe. It starts from its own *anchor*:

- the config's ``plant`` section (true arm and beam parameters) and ``geometry.bases_m``;
- ``wiring.emulation.hardware``: the motors, Hall sensors and strain gauge as built;

and moves every quantity below away from it by ``sign * U(min, max) * scale`` (the bands of
``wiring.emulation.perturbation``; the sign drawn too, so the truth is never the anchor unless
``scale`` is 0), from ``numpy.random.default_rng(seed)``:

====================================  ==========================  ==========================
quantity                              key (``to_dict``)           default band
====================================  ==========================  ==========================
motor R, k_t, k_e (each joint)        ``motor[i].resistance_ohm``  10-20 % (relative)
every friction field of MotorParams   ``motor[i].*friction*``      10-30 % (relative)
Hall offset (each joint)              ``hall[i].offset_rad``       0.5-1.5 degrees
Hall gain (output slope)              ``hall[i].gain``             1-3 % (relative)
link lengths                          ``arm[a].link[j].length_m``  0.5-1.5 mm
base positions (x and y)              ``base[a].x_m``              0.5-1.5 mm
strain gauge gain (jig terms)         ``strain.gain_v_per_m``      2.5-7.5 % (relative)
strain gauge offset                   ``strain.offset_v``          2.5-7.5 % (relative)
====================================  ==========================  ==========================

(i = 0..5 is arm 1 joints 1-3, then arm 2; the gear ratio and the Hall linearity error are
carried as built.) ``wiring.emulation.truth`` replaces drawn values by key. The draw uses one
fixed table of random numbers per seed, laid out independently of which fields exist, so the
sensors' truth is the same whether built from a whole config or from its wiring alone, and a
friction field added to MotorParams later (``static_friction``) does not reshuffle the rest.

One seed per emulator: the same seed selects this truth and the emulator's noise streams and
fault jitter (``Harness``), so a seed names one reproducible rig and run.

``wiring.calibration`` is never read here: writing a calibration changes what the HAL believes,
never the rig.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from coopbeam_rt.configuration.wiring import EmulationConfig, TruthPerturbation, WiringConfig
from coopbeam_rt.model.params import SystemParams
from sim_rig.actuators.motor import MotorParams, default_motors, motors_from_armature
from sim_rig.devices.hall import HallParams
from sim_rig.devices.strain import jig_deflection_per_curvature

if TYPE_CHECKING:
    from coopbeam_rt.configuration.schema import RigConfig

__all__ = ["FRICTION_FIELDS", "HallTruth", "RigTruth", "TruthError"]

#: MotorParams fields perturbed as friction, by name; the ones MotorParams lacks are skipped
FRICTION_FIELDS = ("coulomb_friction", "viscous_friction", "static_friction")
_CONSTANT_FIELDS = ("resistance", "torque_constant", "back_emf_constant")
#: MotorParams field -> key suffix (units in the key): of the truth's keys, and of the emulator's
#: hardware anchor (wiring.emulation.hardware.motors), which use the same names
MOTOR_KEYS = {
    "resistance": "resistance_ohm",
    "torque_constant": "torque_constant_n_m_per_a",
    "back_emf_constant": "back_emf_v_s_per_rad",
    "gear_ratio": "gear_ratio",
    "coulomb_friction": "coulomb_friction_n_m",
    "viscous_friction": "viscous_friction_n_m_s_per_rad",
    "static_friction": "static_friction_n_m",
}

# the fixed table of draws: slot -> row of rng.random((N_SLOTS, 2)) = (sign draw, magnitude draw)
_MOTOR_SLOTS = _CONSTANT_FIELDS + FRICTION_FIELDS  # 6 per joint
_SLOT_MOTOR = 0
_SLOT_HALL = _SLOT_MOTOR + 6 * len(_MOTOR_SLOTS)  # 2 per sensor: offset, gain
_SLOT_LINK = _SLOT_HALL + 12  # 6
_SLOT_BASE = _SLOT_LINK + 6  # 4: arm a x, y
_SLOT_STRAIN = _SLOT_BASE + 4  # 2: gain, offset
N_SLOTS = _SLOT_STRAIN + 2


class TruthError(ValueError):
    """The config cannot give the emulator a truth (no anchor, a bad override)."""


def _motor_fields() -> set[str]:
    """The MotorParams fields this emulator's motor model has (friction fields come and go)."""
    return {f.name for f in dataclasses.fields(MotorParams)}


@dataclass(frozen=True)
class HallTruth:
    """One mounted Hall sensor as it really is."""

    offset_rad: float  # joint angle at mid-span output
    gain: float  # output slope / nominal slope (a calibration decodes exactly with gain 1/gain)
    direction: int
    linearity_fraction: float  # peak, of the supply


class _Draw:
    """Signed magnitudes from the fixed table: ``sign * U(lo, hi) * scale``."""

    def __init__(self, seed: int, scale: float) -> None:
        self.table = np.random.default_rng(seed).random((N_SLOTS, 2))
        self.scale = float(scale)

    def __call__(self, slot: int, band: tuple[float, float]) -> float:
        s, u = self.table[slot]
        lo, hi = band
        return (1.0 if s < 0.5 else -1.0) * (lo + float(u) * (hi - lo)) * self.scale


@dataclass(frozen=True)
class RigTruth:
    """Everything the emulated rig really is where it differs from what is believed.

    ``motors`` and ``params`` are None for a truth built from a wiring section alone
    (:meth:`from_wiring`: the sensors only, e.g. for a bare Harness).
    """

    seed: int
    scale: float
    hall: tuple[HallTruth, ...]  # 6: arm 1 joints 1-3, arm 2 joints 1-3
    electrical_angle_rad: float
    low_fraction: float
    high_fraction: float
    strain_gain_v_per_m: float  # jig terms: V per m of midpoint deflection, midpoint load
    strain_offset_v: float  # V at zero deflection
    motors: Optional[tuple[MotorParams, ...]] = None
    params: Optional[SystemParams] = None  # true arms (link lengths), beam, bases

    # -- construction -----------------------------------------------------------------------------

    @classmethod
    def from_config(cls, cfg: "RigConfig", seed: Optional[int] = None, *,
                    scale: Optional[float] = None) -> "RigTruth":
        """The truth of the emulator of ``cfg``: ``seed`` None takes ``wiring.emulation.seed``;
        ``scale`` (None: ``wiring.emulation.perturbation.scale``) 0 gives the exact emulator."""
        from coopbeam_rt.configuration import system_params

        if cfg.wiring is None:
            raise TruthError("the config has no wiring section: the emulator's hardware is in "
                             "wiring.emulation.hardware")
        sensors = cls.from_wiring(cfg.wiring, seed, scale=scale)
        emu = _emulation(cfg.wiring)
        draw = _Draw(sensors.seed, sensors.scale)
        pert = emu.perturbation
        have = _motor_fields()

        # geometry: link lengths of the plant's arms, the bases
        plant = system_params(cfg, "plant")
        arms = []
        for a, arm in enumerate(plant.arms):
            links = tuple(
                replace(link, length=link.length + draw(_SLOT_LINK + 3 * a + j, pert.link_length_m))
                for j, link in enumerate(arm.links))
            arms.append(replace(arm, links=links))
        bases = tuple(
            (float(b[0]) + draw(_SLOT_BASE + 2 * a, pert.base_m),
             float(b[1]) + draw(_SLOT_BASE + 2 * a + 1, pert.base_m))
            for a, b in enumerate(plant.geometry.bases))
        params = replace(plant, arms=tuple(arms), geometry=replace(plant.geometry, bases=bases))

        # motors: the hardware's gearmotors (per-joint friction) with the rotor inertia of each
        # joint's armature
        hw = emu.hardware.motors  # type: ignore[union-attr]
        bases = []
        for i, m in enumerate(default_motors()):
            kw: dict[str, float] = {}
            for f, k in MOTOR_KEYS.items():
                v = getattr(hw, k)
                if f in have and v is not None:
                    kw[f] = float(v[i % 3]) if isinstance(v, tuple) else float(v)
            bases.append(replace(m, **kw))
        motors = []
        for i, m in enumerate(motors_from_armature(params.arms, bases)):
            changes = {}
            for k, f in enumerate(_MOTOR_SLOTS):
                if f not in have:
                    continue
                band = pert.motor_constants_fraction if f in _CONSTANT_FIELDS else pert.friction_fraction
                changes[f] = getattr(m, f) * (1.0 + draw(_SLOT_MOTOR + len(_MOTOR_SLOTS) * i + k, band))
            if "static_friction" in changes and "coulomb_friction" in changes:
                # drawn apart, the breakaway could fall below the slipping friction (a motor model
                # that refuses it): it never does on a gear train, so it is kept at least that
                changes["static_friction"] = max(changes["static_friction"], changes["coulomb_friction"])
            motors.append(replace(m, **changes))

        truth = replace(sensors, motors=tuple(motors), params=params)
        return truth._with_overrides(emu.truth_overrides(), have)

    @classmethod
    def from_wiring(cls, wiring: WiringConfig, seed: Optional[int] = None, *,
                    scale: Optional[float] = None) -> "RigTruth":
        """The sensors' truth only (Hall sensors, strain gauge): what a Harness needs."""
        emu = _emulation(wiring)
        seed = int(emu.seed if seed is None else seed)
        if seed < 0:
            raise TruthError(f"the emulator seed must be a non-negative integer, got {seed}")
        scale = float(emu.perturbation.scale if scale is None else scale)
        draw = _Draw(seed, scale)
        pert: TruthPerturbation = emu.perturbation
        hw = emu.hardware
        assert hw is not None
        hall = []
        for m in range(2):
            for j in range(3):
                i = 3 * m + j
                s = hw.hall.sensors[m][j]
                hall.append(HallTruth(
                    offset_rad=float(s.offset_rad) + draw(_SLOT_HALL + 2 * i, pert.hall_offset_rad),
                    gain=float(s.gain) * (1.0 + draw(_SLOT_HALL + 2 * i + 1, pert.hall_gain_fraction)),
                    direction=int(s.direction),
                    linearity_fraction=float(emu.hall_linearity_fraction),
                ))
        sg = hw.strain_gauge
        truth = cls(
            seed=seed, scale=scale, hall=tuple(hall),
            electrical_angle_rad=float(hw.hall.electrical_angle_rad),
            low_fraction=float(hw.hall.low_fraction), high_fraction=float(hw.hall.high_fraction),
            strain_gain_v_per_m=float(sg.gain_v_per_m) * (1.0 + draw(_SLOT_STRAIN, pert.strain_gain_fraction)),
            strain_offset_v=float(sg.offset_v) * (1.0 + draw(_SLOT_STRAIN + 1, pert.strain_offset_fraction)),
        )
        return truth._with_overrides({k: v for k, v in emu.truth_overrides().items()
                                      if k.startswith(("hall[", "strain."))}, _motor_fields())

    def _with_overrides(self, overrides: Mapping[str, float], have: set[str]) -> "RigTruth":
        """``wiring.emulation.truth``: explicit values by key replace the drawn ones."""
        if not overrides:
            return self
        hall = list(self.hall)
        motors = list(self.motors) if self.motors is not None else None
        params = self.params
        strain_gain, strain_offset = self.strain_gain_v_per_m, self.strain_offset_v
        by_key = {v: f for f, v in MOTOR_KEYS.items()}
        for key, value in overrides.items():
            value = float(value)
            head, _, field = key.partition(".")
            where = f"wiring.emulation.truth[{key!r}]"
            if head.startswith("hall["):
                i = int(head[5:-1])
                if field == "gain" and not value > 0:
                    raise TruthError(f"{where}: expected a gain > 0, got {value!r}")
                hall[i] = replace(hall[i], **{field: value})
            elif head == "strain":
                if field == "gain_v_per_m":
                    if value == 0:
                        raise TruthError(f"{where}: expected a non-zero gain, got 0")
                    strain_gain = value
                else:
                    strain_offset = value
            elif motors is None or params is None:
                continue  # a sensors-only truth: motors and geometry are not built
            elif head.startswith("motor["):
                i, f = int(head[6:-1]), by_key[field]
                if f not in have:
                    raise TruthError(f"{where}: this emulator's motor model has no {f!r} "
                                     f"(expected one of {', '.join(MOTOR_KEYS[g] for g in MOTOR_KEYS if g in have)})")
                try:
                    motors[i] = replace(motors[i], **{f: value})
                except ValueError as exc:
                    raise TruthError(f"{where}: {exc}") from None
            elif head.startswith("arm["):
                a, j = int(head[4]), int(key.split("link[")[1][0])
                if not value > 0:
                    raise TruthError(f"{where}: expected a length > 0 m, got {value!r}")
                arm = params.arms[a]
                links = list(arm.links)
                links[j] = replace(links[j], length=value)
                arms = list(params.arms)
                arms[a] = replace(arm, links=tuple(links))
                params = replace(params, arms=tuple(arms))
            elif head.startswith("base["):
                a = int(head[5])
                bases = [list(b) for b in params.geometry.bases]
                bases[a][0 if field == "x_m" else 1] = value
                params = replace(params, geometry=replace(
                    params.geometry, bases=tuple(tuple(b) for b in bases)))
        return replace(self, hall=tuple(hall), motors=None if motors is None else tuple(motors),
                       params=params, strain_gain_v_per_m=strain_gain, strain_offset_v=strain_offset)

    # -- what the devices are built from ----------------------------------------------------------

    def hall_params(self, i: int, noise_v: float) -> HallParams:
        """The true HallParams of sensor i (0..5)."""
        h = self.hall[i]
        return HallParams(center_angle_rad=h.offset_rad, direction=h.direction,
                          electrical_angle_rad=self.electrical_angle_rad, gain=h.gain,
                          low_fraction=self.low_fraction, high_fraction=self.high_fraction,
                          linearity_fraction=h.linearity_fraction, noise_v=noise_v)

    def strain_sensitivity_v_m(self, beam_length_m: float, position_m: float) -> float:
        """The gauge's V per (1/m) of curvature at ``position_m``: the jig gain times the jig
        shape's midpoint deflection per curvature at the gauge."""
        return self.strain_gain_v_per_m * jig_deflection_per_curvature(beam_length_m, position_m)

    # -- the record -------------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Flat ``{key: value}`` (SI, units in the keys; the keys ``wiring.emulation.truth``
        accepts), plus ``seed`` and ``perturbation.scale``."""
        out: dict[str, Any] = {"seed": self.seed, "perturbation.scale": self.scale}
        if self.motors is not None:
            have = _motor_fields()
            for i, m in enumerate(self.motors):
                for f, k in MOTOR_KEYS.items():
                    if f in have:
                        out[f"motor[{i}].{k}"] = float(getattr(m, f))
        for i, h in enumerate(self.hall):
            out[f"hall[{i}].offset_rad"] = h.offset_rad
            out[f"hall[{i}].gain"] = h.gain
            out[f"hall[{i}].linearity_fraction"] = h.linearity_fraction
        if self.params is not None:
            for a, arm in enumerate(self.params.arms):
                for j, link in enumerate(arm.links):
                    out[f"arm[{a}].link[{j}].length_m"] = float(link.length)
            for a, b in enumerate(self.params.geometry.bases):
                out[f"base[{a}].x_m"] = float(b[0])
                out[f"base[{a}].y_m"] = float(b[1])
        out["strain.gain_v_per_m"] = self.strain_gain_v_per_m
        out["strain.offset_v"] = self.strain_offset_v
        return out


def _emulation(wiring: WiringConfig) -> EmulationConfig:
    emu = wiring.emulation
    if emu is None or emu.hardware is None:
        raise TruthError("wiring.emulation.hardware: missing; the emulator builds its rig from its "
                         "own hardware (motors, hall, strain_gauge), never from the calibration "
                         "(see config/rig.yaml)")
    return emu
