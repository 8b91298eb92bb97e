"""Physics of the plant (sim_rig.plant.Plant), each test able to fail:

* energy of the unforced, undamped plant is conserved (gravity off, 10 s; gravity on, a short
  fall), with every energy store taking part;
* the beam's free oscillations in a locked frame have the analytic clamped-clamped frequencies;
* its static sag under gravity is the clamped-clamped beam's q L^4 / (384 E I);
* the static holding torques are the model's gravity terms G_cr (SlowSubsystem), whatever the
  internal squeeze, and the grasp wrenches carry the beam's weight;
* with no backlash and stiff gears the plant is the rigid model with armature J_m N^2
  (RK4 on SlowSubsystem), and stays stable at gear stiffness with omega h >> 2;
* the same seed gives the same run bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config, system_params
from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.beam_modes import analytic_frequencies
from coopbeam_rt.model.slow_subsystem import SlowSubsystem
from coopbeam_rt.simulation.integrators import rk4
from sim_rig.actuators import BacklashParams, MotorParams, motors_from_armature
from sim_rig.plant import Plant, task_forces

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"
DT = 1e-3
START = (0.58, 0.10, 0.1)  # Section 6: initial midpoint, theta 0.1 rad (Section 7)


@pytest.fixture(scope="module")
def rig():
    return system_params(load_config(RIG), "plant")


def _conservative(params, gravity: float):
    """The rig with every loss removed: no friction, no gear or beam damping, open motors."""
    p = dataclasses.replace(params, gravity=gravity, beam=dataclasses.replace(params.beam, damping_ratio=0.0))
    motors = motors_from_armature(p.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0))
    return p, motors, dataclasses.replace(BacklashParams(), damping=(0.0,) * 6)


OPEN = [True] * 6


def test_energy_conserved_unforced_undamped_gravity_off(rig):
    """10 s, 1 ms lockstep: |E(t) - E0| / E0 < 5e-4 (the issue's target is 1e-3; measured 2.9e-4).

    Reference scale E0: the initial total energy (kinetic of the slow drift, rotor kinetic, beam
    bending from a 1 mm deflection; gravity off, so no arbitrary potential offset). The motors
    start at random places in their dead bands, so the rotors rattle between the flanks.
    """
    p, motors, bl = _conservative(rig, 0.0)
    plant = Plant(p, motors, bl)
    a0 = [1e-3 / plant.modes.shape(0.0)[0], 0.0, 2e-4 / plant.modes.shape(0.0)[2]]
    plant.reset((0.58, 0.12, 0.1), velocity=(0.01, 0.008, 0.03), modes=a0, mode_rates=(0.0, 0.05, 0.0),
                motor_offsets="random", seed=1)
    e0 = plant.energies()
    dev, seen_gear, elastic = 0.0, 0.0, []
    for k in range(10_000):
        plant.step(DT, np.zeros(6), OPEN)
        if k % 20 == 19:
            e = plant.energies()
            dev = max(dev, abs(e.total - e0.total))
            seen_gear = max(seen_gear, e.gear)
            elastic.append(e.elastic)
    assert dev / e0.total < 5e-4, f"relative energy drift {dev / e0.total:.3e}"
    # every store took part: contacts were loaded, the bending energy went to the arms and back
    assert seen_gear > 1e-4 * e0.total
    assert min(elastic) < 0.5 * e0.elastic
    assert plant.unconverged_substeps == 0


def test_energy_conserved_in_a_free_fall_with_gravity(rig):
    """Unpowered arms under gravity fall; over 0.25 s the total energy (with gravity potential)
    stays within 1e-3 of the kinetic energy the fall produces (the reference scale)."""
    p, motors, bl = _conservative(rig, 9.81)
    plant = Plant(p, motors, bl)
    plant.reset((0.58, 0.15, 0.1), modes=(2e-4, 0.0, 0.0), motor_offsets="random", seed=4)
    e0 = plant.energies().total
    dev, kin = 0.0, 0.0
    for _ in range(250):
        plant.step(DT, np.zeros(6), OPEN)
        e = plant.energies()
        dev = max(dev, abs(e.total - e0))
        kin = max(kin, e.kinetic + e.motor_kinetic)
    assert plant.midpoint()[1] < 0.15 - 0.02  # it really fell
    assert dev / kin < 1e-3, f"energy error {dev:.3e} J against {kin:.3e} J of kinetic energy"


def _zero_crossing_frequency(y: np.ndarray, dt: float) -> float:
    """Mean angular frequency from the first to the last zero crossing (linear interpolation)."""
    y = y - y.mean()
    i = np.where(np.sign(y[:-1]) * np.sign(y[1:]) < 0)[0]
    tz = (i + y[i] / (y[i] - y[i + 1])) * dt
    return math.pi * (len(tz) - 1) / (tz[-1] - tz[0])


@pytest.mark.parametrize("mode", [0, 1, 2])
def test_locked_frame_beam_frequencies_are_analytic(rig, mode):
    """Rigid motion held (lock_frame), undamped beam excited in one mode, 1 kHz samples of the
    deflection at x = 0.1 m for 2 s: the frequency is the clamped-clamped omega_n within 1 %
    (measured: 4e-6, 4e-4, 6e-4 -- the zero-crossing estimate's own error at 5.6 samples per
    period for mode 3; a plain midpoint rule would be 2.6 % and 8.9 % low for modes 2 and 3)."""
    p = dataclasses.replace(rig, beam=dataclasses.replace(rig.beam, damping_ratio=0.0))
    plant = Plant(p, lock_frame=True)
    a = [0.0, 0.0, 0.0]
    a[mode] = 1e-4
    plant.reset(START, modes=a)
    y = np.empty(2000)
    for k in range(2000):
        plant.step(DT, np.zeros(6))
        y[k] = plant.deflection(0.1)
    w = _zero_crossing_frequency(y, DT)
    w_ref = analytic_frequencies(p.beam, 3)[mode]
    assert abs(w / w_ref - 1.0) < 0.01, f"mode {mode + 1}: {w:.2f} rad/s vs analytic {w_ref:.2f}"


def test_static_sag_is_the_clamped_clamped_beam_under_its_weight(rig):
    """Locked frame, gravity on, damped beam settles at delta(0) = -q L^4 / (384 E I) with
    q = rho A g cos(theta) (three modes: within 1 %); the sign: it sags downwards."""
    p = dataclasses.replace(rig, beam=dataclasses.replace(rig.beam, damping_ratio=0.2))
    plant = Plant(p, lock_frame=True)
    plant.reset(START)
    for _ in range(500):
        plant.step(DT, np.zeros(6))
    b = p.beam
    q = b.mass_per_length * p.gravity * math.cos(START[2])
    ref = q * b.length**4 / (384.0 * b.youngs_modulus * b.second_moment)
    assert plant.deflection(0.0) == pytest.approx(-ref, rel=0.01)
    assert abs(plant.modal_velocities()).max() < 1e-6


def _holding(rig, x):
    sub = SlowSubsystem(rig)  # G_cr does not depend on the armature
    _, _, g = sub.matrices(x, np.zeros(3))
    return sub, g


def test_static_holding_torques_equal_the_model_gravity_terms(rig):
    """Hold the rig at a pose on its circle with constant voltages for the joint torques that
    SlowSubsystem says balance gravity: the plant stays put (1 s), the gears transmit exactly
    those torques, their generalized force R_r^T J^-T tau is G_cr (plus the 2e-5 N m of the
    beam's sag), and the grasps carry the beam's weight."""
    plant = Plant(rig)
    x = np.array([0.58, 0.20, 0.1])
    sub, g = _holding(rig, x)
    c, s = math.cos(x[2]), math.sin(x[2])
    modes = plant.modes
    a_sag = -rig.gravity * c * modes.gamma_uniform / modes.omega**2  # static modal sag
    u = g + np.array([0.0, 0.0, -rig.gravity * s * float(modes.gamma_uniform @ a_sag)])
    tau = np.concatenate(sub.task_to_joint_torques(x, u))
    volts = [m.voltage_for_torque(t) for m, t in zip(plant.motor_params, tau)]
    plant.reset(x, modes=a_sag, preload=tau)
    drift = 0.0
    for _ in range(1000):
        plant.step(DT, volts)
        drift = max(drift, float(np.abs(plant.midpoint() - x).max()))
    assert drift < 1e-8
    assert np.allclose(plant.gear_torques().ravel(), tau, atol=1e-6)
    assert np.allclose(task_forces(plant.chain, x, plant.gear_torques()), g + (u - g), atol=1e-6)
    assert np.abs(u - g).max() < 1e-4  # the sag's share is tiny but present
    # grasp wrenches on the beam: forces sum to its weight, moments about the midpoint to zero
    f = plant.grasp_wrenches()
    assert f[:, 0].sum() == pytest.approx(0.0, abs=1e-8)
    assert f[:, 1].sum() == pytest.approx(rig.beam.mass * rig.gravity, rel=1e-8)
    h = 0.5 * rig.beam.length
    r = [(-h * c, -h * s), (h * c, h * s)]
    moment = sum(r[i][0] * f[i, 1] - r[i][1] * f[i, 0] + f[i, 2] for i in range(2))
    # ... balancing the moment of the weight of the sagged beam (its centre of mass is off the chord)
    assert moment == pytest.approx(u[2] - g[2], abs=1e-9)


def test_internal_squeeze_does_not_move_the_beam(rig):
    """Adding joint torques J^T f with f an internal wrench (R_r^T f = 0) changes the gear
    torques but not the static pose: the plant maps torques to X through R_r^T J^-T only."""
    plant = Plant(rig)
    x = np.array([0.55, 0.18, 0.05])
    sub, g = _holding(rig, x)
    r1, r2 = beam_rigid.grasp_map(float(x[2]), rig.beam.length)
    null = np.linalg.svd(np.vstack([r1, r2]).T)[2][3:]  # 3 internal wrenches
    f_int = 2.0 * null[0] + 1.0 * null[1] - 0.5 * null[2]
    qs = sub.joint_angles(x)
    squeeze = np.concatenate([kinematics.jacobian(sub.lengths[i], qs[i]).T @ f_int[3 * i:3 * i + 3] for i in range(2)])
    assert np.abs(squeeze).max() > 0.5
    modes = plant.modes
    a_sag = -rig.gravity * math.cos(x[2]) * modes.gamma_uniform / modes.omega**2
    u = g + np.array([0.0, 0.0, -rig.gravity * math.sin(x[2]) * float(modes.gamma_uniform @ a_sag)])
    tau = np.concatenate(sub.task_to_joint_torques(x, u)) + squeeze
    plant.reset(x, modes=a_sag, preload=tau)
    volts = [m.voltage_for_torque(t) for m, t in zip(plant.motor_params, tau)]
    for _ in range(500):
        plant.step(DT, volts)
    assert np.abs(plant.midpoint() - x).max() < 1e-8
    assert np.allclose(plant.gear_torques().ravel(), tau, atol=1e-6)


def test_rigid_limit_is_the_slow_subsystem_with_motor_armature(rig):
    """No backlash, gears 1e6 N m/rad (contact mode omega h ~ 14: stiff), rigid beam: driven by
    constant voltages for 0.3 s, the plant follows RK4 on SlowSubsystem(true params) whose
    armature is the rotors' J_m N^2 and whose joint torques are the motors' torque-speed law,
    to 1e-6 m over a 2.5 cm motion."""
    motors = motors_from_armature(rig.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.02))
    plant = Plant(rig, motors, BacklashParams.uniform(0.0, stiffness=1e6, damping=0.0), n_modes=0)
    sub = SlowSubsystem(rig)  # armature_kg_m2 of the config = J_m N^2 of the motors
    x0 = np.array([0.58, 0.15, 0.1])
    _, _, g = sub.matrices(x0, np.zeros(3))
    tau0 = np.concatenate(sub.task_to_joint_torques(x0, g))
    volts = np.array([m.voltage_for_torque(t) for m, t in zip(motors, tau0)]) + [1.5, -1.0, 0.5, -0.8, 1.2, -0.5]
    kn = np.array([m.gear_ratio * m.torque_constant for m in motors])
    ken = np.array([m.gear_ratio * m.back_emf_constant for m in motors])
    res = np.array([m.resistance for m in motors])
    bv = np.array([m.viscous_friction for m in motors])

    def accel(x, xd):
        qs = sub.joint_angles(x)
        rs = beam_rigid.grasp_map(float(x[2]), rig.beam.length)
        u = np.zeros(3)
        for i in range(2):
            a = np.linalg.solve(kinematics.jacobian(sub.lengths[i], qs[i]), rs[i])
            qd = a @ xd
            sl = slice(3 * i, 3 * i + 3)
            u += a.T @ (kn[sl] * (volts[sl] - ken[sl] * qd) / res[sl] - bv[sl] * qd)
        return sub.acceleration(x, xd, u)

    plant.reset(x0, preload=tau0)
    x, xd, err = x0.copy(), np.zeros(3), 0.0
    for _ in range(300):
        x, xd = rk4(accel, x, xd, DT)
        plant.step(DT, volts)
        err = max(err, float(np.abs(plant.midpoint() - x).max()))
    assert np.abs(x - x0).max() > 0.02
    assert err < 1e-6, f"plant vs rigid model: {err:.3e} m"


def test_stable_with_very_stiff_gears_and_backlash(rig):
    """Gear stiffness 1e8 N m/rad (contact frequency ~1.4e5 rad/s, 140 per 1 ms step) with
    backlash, gravity, a wobbling joint PD: energies stay bounded and the pose held."""
    plant = Plant(rig, backlash=BacklashParams(stiffness=(1e8,) * 6))
    x0 = np.array([0.58, 0.15, 0.1])
    sub, g = _holding(rig, x0)
    tau0 = np.concatenate(sub.task_to_joint_torques(x0, g))
    v0 = np.array([m.voltage_for_torque(t) for m, t in zip(plant.motor_params, tau0)])
    plant.reset(x0, preload=tau0)
    q_ref = plant.joint_angles().ravel().copy()
    for k in range(1500):
        q = plant.joint_angles().ravel()
        v = v0 + 30.0 * (q_ref - q) + 3.0 * np.sin(2 * math.pi * 7 * k * DT + np.arange(6))
        plant.step(DT, v)
        e = plant.energies()
        assert abs(e.total) < 5.0 and e.kinetic < 0.05
    assert np.abs(plant.midpoint() - x0).max() < 0.01


def _run(seed, n=400):
    plant = Plant(system_params(load_config(RIG), "plant"))
    plant.reset(START, seed=seed, motor_offsets="random", modes=(1e-4, 0.0, 0.0))
    for k in range(n):
        plant.step(DT, 2.0 * np.sin(0.01 * k + np.arange(6)))
    return plant


def test_same_seed_same_run_bit_for_bit():
    a, b, c = _run(7), _run(7), _run(8)
    sa, sb, sc = a.state(), b.state(), c.state()
    assert sa == sb  # exact float equality, every field
    assert sa.motor_angles != sc.motor_angles  # the seed matters (random start in the dead band)
    # a restored state continues identically
    a2 = Plant(system_params(load_config(RIG), "plant"))
    a2.reset(sa)
    for plant in (a, a2):
        for k in range(100):
            plant.step(DT, np.full(6, 1.5))
    assert a.state() == a2.state()
