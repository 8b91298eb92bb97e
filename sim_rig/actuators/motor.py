"""Geared DC motor: armature circuit, torque constant, back-EMF, gear ratio, rotor, friction.

Per joint the plant integrates the gearbox *output* angle psi (rad, at the joint side of the
gearbox, before the backlash) as its own degree of freedom, with the rotor inertia reflected
through the gearbox, ``J_r = J_m N^2``. Torques below are all output-side (N m):

    V_t = clip(V_cmd, -V_supply, +V_supply)                 driver output, terminal voltage
    i   = clip((V_t - k_e N psi') / R, -i_max, +i_max)       armature current (L/R neglected)
    tau_em = N k_t i                                          (0 when the terminals float)
    slipping (psi' != 0):  tau_fr = -tau_c sgn(psi') - b psi'          Coulomb + viscous
    stuck    (psi'  = 0):  tau_fr = whatever holds psi, |tau_fr| <= tau_s (breakaway)

The dry friction is a true stick-slip law, not a regularised one: a regularised Coulomb law
(linear below a small speed) lets any load below tau_c *creep* at load / slope, and an unpowered
arm under gravity would drift down over minutes. The plant treats "stuck" as a regime of its
implicit step (``Plant._substep``): while stuck the output does not move and the friction takes
the holding torque; when that exceeds tau_s the motor slips, with the lower Coulomb torque
tau_c; it sticks again when its speed would pass through zero with the holding torque at most
tau_s. ``tau_s >= tau_c`` is required (breakaway above running friction, as in any greased gear
train; it also makes the stick/slip choice of each step well posed).

The electrical dynamics are instantaneous: with the assumed L = 0.3 mH and R = 2 ohm,
L/R = 0.15 ms, well below the 1 ms control step (and the drivers' PWM is averaged by the winding
anyway). Gear losses are represented by the friction terms, not by an efficiency factor (an
efficiency applied to the motor torque is not energy consistent when the load back-drives it).

Assumed data (the paper names the motor, Ningbo Twirl 1403190008 planetary gearmotor, 12 V,
but gives no data; the values below are those of a typical 12 V 36 mm planetary gearmotor with
a 555-size can and a 1:139 gearhead): R = 2.0 ohm, k_t = k_e = 0.02 N m/A (no-load speed
~5700 rpm at the rotor, ~41 rpm at the output), stall torque at the output N k_t V/R = 16.7 N m,
viscous friction 0.05 N m s/rad at the output.

Dry friction at the gearbox output, per joint (assumed; the paper gives none). Section 7: joints
1 and 2 are chain-driven from gearmotors at the base, joint 3 has its gearmotor on the joint.

* rotor (brushes, commutator, two ball bearings of a 555 can): no-load current ~0.2 A, of which
  about 0.1 A is speed-independent, k_t 0.1 A = 2 mN m at the rotor, x N = 139: **0.3 N m**;
* 3-stage planetary head: no-load drag ~0.2 N m at the output plus the load-dependent mesh loss,
  which a constant law can only represent at a typical load: a 3-stage head is ~73 % efficient
  (0.9 per stage), so ~25 % of the 1-4 N m the joints carry: about **1.0 N m** for joints 1, 2
  (2-4 N m of gravity) and **0.4 N m** for joint 3 (<= 1.4 N m);
* roller chain (~98 % efficient), two sprockets, tensioner and the joint's bearings (joints 1,
  2): **0.3 N m**; joint 3 has only its bearings: **0.1 N m**.

Coulomb (running): joints 1, 2 ``0.3 + 1.0 + 0.3 = 1.6 N m``; joint 3 ``0.3 + 0.4 + 0.1 =
0.8 N m``. Breakaway (static), **5.5 N m** for joints 1, 2 and **2.0 N m** for joint 3 (3.4x and
2.5x the running values): what holds an unpowered arm is the gear train *back-driven from rest*
by the load. Back-driving, the rotor's static friction (brushes, ~1.5x running) reaches the output
multiplied by N and divided by the back-drive efficiency of three stages (~0.6-0.7: 0.7 N m),
every mesh and the chain start from static (mu_s ~ 1.5-2 mu_k) and the load-dependent mesh loss
is that of the full holding load, not of the running average: a 139:1 3-stage head with a chain
is in practice not back-drivable by its arm's weight, which is what the paper's rig relies on
between runs. The constraint that fixes the breakaway from below: the unpowered rig must hold
every pose it sits at. The static holding torques (gravity of the arms and the beam in its sag, shared between
the grasps as ``SlowSubsystem.task_to_joint_torques`` does; ``sim_rig.rig.holding_torques``)
reach, over the start pose and the whole Section 6 circle (centre (0.58, 0.20) m, radius
0.10 m, theta 0.1 rad), at most 3.98 / 3.86 / 1.43 N m on joints 1 / 2 / 3 (arm 1; arm 2:
2.52 / 0.91 / 0.52): the breakaway exceeds them by a margin of at least 1.38x (joint 1 of arm
1; 1.42x joint 2, 1.40x joint 3), so a +-25 % error in the assumed values still holds the rig.
``tests/sim_rig/test_friction.py`` recomputes that maximum from the config.

The rotor inertia is taken from the configured joint armature by default
(:func:`motors_from_armature`), so the emulated reflected inertia is exactly the
``armature_kg_m2`` of the rig's ``plant`` section.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from coopbeam_rt.model.params import ArmParams

__all__ = ["MotorParams", "MotorBank", "default_motors", "motors_from_armature", "motor_torque",
           "CHAIN_DRIVEN_MOTOR", "JOINT3_MOTOR"]


@dataclass(frozen=True)
class MotorParams:
    """One geared DC motor and its driver channel (SI units; torques at the gearbox output)."""

    resistance: float = 2.0  # ohm, armature resistance (assumed)
    torque_constant: float = 0.02  # N m / A at the rotor (assumed)
    back_emf_constant: float = 0.02  # V s / rad at the rotor (= k_t in SI for an ideal motor)
    gear_ratio: float = 139.0  # rotor turns per output turn (assumed 1:139 planetary head)
    rotor_inertia: float = 2.6e-6  # kg m^2 at the rotor; J_m N^2 = 0.05 kg m^2 at the output
    supply_voltage: float = 12.0  # V, driver supply (12 V class motor)
    current_limit: float = 10.0  # A, driver current limit (MDDS10 / MD10C continuous rating)
    coulomb_friction: float = 1.6  # N m at the output, slipping (rotor + gearhead + chain, assumed)
    static_friction: float = 5.5  # N m at the output, breakaway (>= coulomb_friction, assumed)
    viscous_friction: float = 0.05  # N m s / rad at the output (assumed)
    inductance: float = 3.0e-4  # H, only to document L/R << 1 ms; not integrated

    def __post_init__(self) -> None:
        for name in ("resistance", "torque_constant", "back_emf_constant", "gear_ratio"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"MotorParams.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("rotor_inertia", "supply_voltage", "current_limit", "coulomb_friction",
                     "static_friction", "viscous_friction", "inductance"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"MotorParams.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.static_friction >= self.coulomb_friction:
            raise ValueError(f"MotorParams.static_friction (breakaway, {self.static_friction!r} N m) must be "
                             f">= coulomb_friction ({self.coulomb_friction!r} N m)")

    @property
    def reflected_inertia(self) -> float:
        """J_m N^2, kg m^2 at the output."""
        return self.rotor_inertia * self.gear_ratio**2

    @property
    def back_emf_damping(self) -> float:
        """N m s/rad at the output when the terminals are held at a fixed voltage: k_t k_e N^2 / R."""
        return self.torque_constant * self.back_emf_constant * self.gear_ratio**2 / self.resistance

    @property
    def stall_torque(self) -> float:
        """Output torque at standstill and full supply (current limit respected), N m."""
        i = min(self.supply_voltage / self.resistance, self.current_limit)
        return self.gear_ratio * self.torque_constant * i

    @property
    def no_load_speed(self) -> float:
        """Output speed (rad/s) at full supply without friction or load."""
        return self.supply_voltage / (self.back_emf_constant * self.gear_ratio)

    @property
    def electrical_time_constant(self) -> float:
        return self.inductance / self.resistance

    def voltage_for_torque(self, torque: float, speed: float = 0.0) -> float:
        """Terminal voltage giving electromagnetic output torque ``torque`` at output speed ``speed``."""
        return (torque * self.resistance / (self.gear_ratio * self.torque_constant)
                + self.back_emf_constant * self.gear_ratio * speed)


CHAIN_DRIVEN_MOTOR = MotorParams()
"""Joints 1 and 2: the gearmotor at the base and a chain to the joint (Coulomb 1.6, breakaway 5.5 N m)."""
JOINT3_MOTOR = MotorParams(coulomb_friction=0.8, static_friction=2.0)
"""Joint 3: the gearmotor on the joint, no chain (Coulomb 0.8, breakaway 2.0 N m)."""


def default_motors() -> tuple[MotorParams, ...]:
    """The six motors (arm 1 joints 1-3, arm 2 joints 1-3): same gearmotor, the chain-driven
    joints 1 and 2 with the chain's friction (module docstring)."""
    return (CHAIN_DRIVEN_MOTOR, CHAIN_DRIVEN_MOTOR, JOINT3_MOTOR) * 2


def motors_from_armature(arms: Sequence[ArmParams], base: MotorParams | Sequence[MotorParams] | None = None
                         ) -> tuple[MotorParams, ...]:
    """Six motors whose reflected rotor inertia J_m N^2 equals each joint's configured armature.

    The model's ``ArmParams.armature`` is the reflected rotor inertia of a rigid drive; the
    emulator moves it onto the motor side of the backlash (the plant's arms get armature 0).
    A joint with armature 0 keeps the base motor's rotor inertia. ``base``: one motor for all
    joints, six, or None for :func:`default_motors` (per-joint friction).
    """
    if base is None:
        base = default_motors()
    bases = (base,) * 6 if isinstance(base, MotorParams) else tuple(base)
    if len(bases) != 6:
        raise ValueError(f"need 6 base motors, got {len(bases)}")
    out = []
    for i, arm in enumerate(arms):
        for j in range(3):
            m = bases[3 * i + j]
            arm_j = float(arm.armature[j])
            out.append(replace(m, rotor_inertia=arm_j / m.gear_ratio**2) if arm_j > 0.0 else m)
    return tuple(out)


def motor_torque(p: MotorParams, voltage: float, speed: float, open_circuit: bool = False,
                 supply: float | None = None) -> tuple[float, float]:
    """(electromagnetic output torque, current) at output speed ``speed`` (reference law, tests)."""
    if open_circuit:
        return 0.0, 0.0
    vs = p.supply_voltage if supply is None else supply
    v = min(max(voltage, -vs), vs)
    i = (v - p.back_emf_constant * p.gear_ratio * speed) / p.resistance
    i = min(max(i, -p.current_limit), p.current_limit)
    return p.gear_ratio * p.torque_constant * i, i


class MotorBank:
    """The six motors as plain floats, with the piecewise-linear torque law the plant's implicit
    step needs: around a guess of the (step-midpoint) output speed w,

        tau_em(w) + tau_fr(w) = e - d w        exactly, within the guessed regime

    where the regime is (current below/at the limit) x (slipping forwards, backwards, or stuck).
    Stuck, the law gives the electromagnetic part only: the speed is then fixed (0) and the
    friction is the unknown holding torque. The plant iterates until the regime of its
    solution equals the guess (``Plant._substep`` inlines this law).
    """

    def __init__(self, motors: Sequence[MotorParams]) -> None:
        motors = tuple(motors)
        if len(motors) != 6:
            raise ValueError(f"need 6 motors, got {len(motors)}")
        self.params = motors
        self.kn = [m.gear_ratio * m.torque_constant for m in motors]  # N m / A at the output
        self.ken = [m.gear_ratio * m.back_emf_constant for m in motors]  # V s / rad at the output
        self.r = [m.resistance for m in motors]
        self.imax = [m.current_limit for m in motors]
        self.tc = [m.coulomb_friction for m in motors]
        self.ts = [m.static_friction for m in motors]
        self.bv = [m.viscous_friction for m in motors]
        self.jr = [m.reflected_inertia for m in motors]
        self.supply = [m.supply_voltage for m in motors]
        if min(self.jr) <= 0.0:
            raise ValueError("every motor needs a rotor inertia > 0 (the rotor is its own DOF)")

    def law(self, j: int, v: float, w: float, open_circuit: bool, slip: int | None = None
            ) -> tuple[float, float, int]:
        """(e, d, regime) of motor j at terminal voltage v (already clipped), speed guess w.

        ``slip``: the friction regime, +1 / -1 slipping, 0 stuck (no dry friction term: the
        holding torque is the plant's unknown); None takes it from the sign of w.
        regime = current regime (0, 3 at +limit, 6 at -limit) + friction (0 stuck, 1, 2)."""
        e = 0.0
        d = self.bv[j]
        reg = 0
        if not open_circuit:
            kn, ken, r, imax = self.kn[j], self.ken[j], self.r[j], self.imax[j]
            i = (v - ken * w) / r
            if i > imax:
                e += kn * imax
                reg = 3
            elif i < -imax:
                e -= kn * imax
                reg = 6
            else:
                e += kn * v / r
                d += kn * ken / r
        if slip is None:
            slip = 1 if w > 0.0 else (-1 if w < 0.0 else 0)
        tc = self.tc[j]
        if slip > 0:
            e -= tc
            reg += 1
        elif slip < 0:
            e += tc
            reg += 2
        return e, d, reg

    def current(self, j: int, v: float, w: float, open_circuit: bool) -> float:
        if open_circuit:
            return 0.0
        i = (v - self.ken[j] * w) / self.r[j]
        return min(max(i, -self.imax[j]), self.imax[j])

    def friction(self, j: int, w: float) -> float:
        """Slipping friction torque at output speed w (N m); at w = 0 the friction is whatever
        holds the motor (up to ``ts``) and this returns 0."""
        tc = self.tc[j]
        return -(tc if w > 0.0 else (-tc if w < 0.0 else 0.0)) - self.bv[j] * w
