"""Geared DC motors and gearbox backlash (sim_rig.actuators) as integrated by the plant.

The rig's arms are held (``Plant(lock_frame=True)``: the beam clamped in a fixed frame), so each
motor works against a fixed joint through its backlash; a dead band of 100 rad makes a motor
free (no contact within a test).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config, system_params
from sim_rig.actuators import BacklashParams, MotorParams, default_motors, motor_torque, motors_from_armature
from sim_rig.plant import Plant

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"
DT = 1e-3
START = (0.58, 0.10, 0.1)
FREE = BacklashParams.uniform(100.0)  # no contact: free rotors


@pytest.fixture(scope="module")
def rig():
    return system_params(load_config(RIG), "plant")


def test_defaults_are_the_documented_rig_assumptions(rig):
    b = BacklashParams()
    deg = math.pi / 180
    assert b.dead_band == pytest.approx((0.5 * deg, 0.5 * deg, 0.5 * deg, 0.5 * deg, 2.0 * deg, 0.5 * deg))
    m = MotorParams()
    assert m.supply_voltage == 12.0
    assert m.stall_torque == pytest.approx(139 * 0.02 * 6.0)
    assert m.electrical_time_constant < 0.2e-3  # L/R << 1 ms: electrical dynamics instantaneous
    # reflected rotor inertia J_m N^2 is the config's armature, joint by joint
    motors = motors_from_armature(rig.arms)
    arm = [a for arm in rig.arms for a in arm.armature]
    assert [mm.reflected_inertia for mm in motors] == pytest.approx(arm, rel=1e-12)
    # and the plant's arms then carry none (no double counting)
    plant = Plant(rig)
    assert all(a == 0.0 for arm in plant.rigid_params.arms for a in arm.armature)


def test_measured_reversal_dead_band_equals_the_configured_backlash(rig):
    """Drive every motor slowly back and forth (a P loop on the motor angle, reference a
    triangle of +-2 dead bands at 0.02 rad/s) against its held joint and measure the motor
    travel between losing torque on one flank and gaining it on the other. Measured within
    0.1 % of the configured play (joint 2 of manipulator 2: 2 deg, the others 0.5 deg).
    The gear trains' dry friction is removed: it is not what this measures, and with it the slow
    P loop turns into stick-slip hops that sample the flanks coarsely."""
    motors = motors_from_armature(rig.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0))
    plant = Plant(rig, motors, lock_frame=True)
    plant.reset(START)
    band = np.array(plant.backlash.dead_band)
    psi0 = plant.motor_angles().ravel().copy()
    speed, amp = 0.02, 2.0 * band
    steps = int(4 * amp.max() / speed / DT) + 1
    psi = np.empty((steps, 6))
    tau = np.empty((steps, 6))
    for k in range(steps):
        ph = (k * DT * speed / amp) % 4.0
        tri = np.where(ph < 1, ph, np.where(ph < 3, 2 - ph, ph - 4))
        v = np.clip(40.0 * (psi0 + amp * tri - plant.motor_angles().ravel()), -12.0, 12.0)
        plant.step(DT, v)
        psi[k] = plant.motor_angles().ravel()
        tau[k] = plant.gear_torques().ravel()
    for j in range(6):
        n = int(4 * amp[j] / speed / DT)  # one full cycle of this motor
        pj, tj = psi[:n, j], tau[:n, j]
        assert tj.max() > 0.1 and tj.min() < -0.1  # both flanks were loaded
        measured = pj[tj > 0.0].min() - pj[tj < 0.0].max()
        assert measured == pytest.approx(band[j], rel=1e-3), f"joint {j}: {measured} vs {band[j]}"
    # inside the band the gear transmits nothing at all
    inside = np.abs(psi - psi0) < 0.45 * band
    assert np.all(tau[inside] == 0.0)


def test_free_motor_reaches_the_torque_speed_law(rig):
    """No contact: J_r w' = N k_t (V - k_e N w)/R - tau_c sgn w - b w settles at the speed the
    law gives, with the current (V - k_e N w)/R (every stall torque N k_t V / R here above the
    joint's breakaway, the lowest 5 V -> 6.95 N m against 5.5 N m)."""
    plant = Plant(rig, backlash=FREE, lock_frame=True)
    plant.reset(START)
    volts = np.array([5.0, -6.0, 12.0, 5.0, -12.0, 7.5])
    for j, m in enumerate(plant.motor_params):
        assert m.voltage_for_torque(m.static_friction) < abs(volts[j])
    for _ in range(500):
        plant.step(DT, volts)
    w = plant.motor_velocities().ravel()
    for j, m in enumerate(plant.motor_params):
        kn, ken = m.gear_ratio * m.torque_constant, m.gear_ratio * m.back_emf_constant
        w_ref = (kn * volts[j] / m.resistance - math.copysign(m.coulomb_friction, volts[j])) / (
            kn * ken / m.resistance + m.viscous_friction)
        assert w[j] == pytest.approx(w_ref, rel=1e-6)
        assert plant.motor_currents().ravel()[j] == pytest.approx((volts[j] - ken * w[j]) / m.resistance, rel=1e-6)
    assert abs(w[2]) < MotorParams().no_load_speed


@pytest.mark.parametrize("resistance, limited", [(2.0, False), (0.5, True)])
def test_stall_torque_and_the_driver_current_limit(rig, resistance, limited):
    """Motor pushing a held joint at standstill: the current is i = V/R, or the driver's current
    limit (10 A) when V/R exceeds it; the gear transmits N k_t i less what the gear train's
    friction holds at rest, which depends on how the rotor came to rest on the flank (a
    bounce, or creeping in against its running friction) but never exceeds the breakaway."""
    motors = motors_from_armature(rig.arms, MotorParams(resistance=resistance))
    plant = Plant(rig, motors, lock_frame=True)
    plant.reset(START)
    for _ in range(1500):
        plant.step(DT, np.full(6, 12.0))
    m = motors[0]
    i = 12.0 / resistance
    if limited:
        assert i > m.current_limit
        i = m.current_limit
    assert np.allclose(plant.motor_currents(), i, rtol=1e-6)
    tau = plant.gear_torques().ravel()
    assert np.abs(plant.motor_velocities()).max() < 1e-9  # at rest
    for j, mj in enumerate(motors):
        tau_em = mj.gear_ratio * mj.torque_constant * i
        assert abs(tau[j] - tau_em) <= mj.static_friction + 1e-9, (j, tau[j])
        assert tau[j] > 0.5 * tau_em


def test_zero_supply_brakes_through_the_back_emf_and_never_drives(rig):
    """E-stop relay: supply 0 V with the driver's outputs still low-impedance. Whatever the
    command, the only electromagnetic torque is the back-EMF brake -k_t k_e N^2 w / R: it opposes
    the motion at every step, the rotor slows down without reversing, and at rest stays at rest."""
    motors = motors_from_armature(rig.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0))
    plant = Plant(rig, motors, FREE, lock_frame=True)
    plant.reset(START)
    for _ in range(300):  # spin up
        plant.step(DT, np.full(6, 6.0))
    plant.set_supply_voltage(0.0)
    w_prev = plant.motor_velocities().ravel().copy()
    assert np.all(w_prev > 1.0)
    for k in range(300):
        plant.step(DT, np.full(6, 12.0))  # full command, no supply
        i = plant.motor_currents().ravel()
        w = plant.motor_velocities().ravel()
        wbar = 0.5 * (w + w_prev)  # the current is evaluated at the step's midpoint speed
        for j, m in enumerate(motors):
            assert i[j] == pytest.approx(-m.back_emf_constant * m.gear_ratio * wbar[j] / m.resistance, rel=1e-9)
        assert np.all(w <= w_prev) and np.all(w >= 0.0)
        w_prev = w.copy()
    assert np.all(w < 1e-6)
    # at rest, no supply: nothing moves whatever is commanded
    psi = plant.motor_angles().copy()
    for _ in range(100):
        plant.step(DT, np.array([12.0, -12.0, 5.0, 0.0, 12.0, -3.0]))
    assert np.abs(plant.motor_angles() - psi).max() < 1e-8


def test_zero_supply_with_floating_outputs_leaves_only_friction(rig):
    """Coasting (driver outputs open): no current at all; a spinning rotor decelerates at the
    Coulomb plus viscous rate only, and with friction removed it keeps its speed."""
    for friction in (True, False):
        base = MotorParams() if friction else MotorParams(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0)
        motors = motors_from_armature(rig.arms, base)
        plant = Plant(rig, motors, FREE, lock_frame=True)
        plant.reset(START)
        for _ in range(300):
            plant.step(DT, np.full(6, 6.0))
        plant.set_supply_voltage(0.0)
        w0 = plant.motor_velocities().ravel().copy()
        plant.step(DT, np.full(6, 12.0), open_circuit=[True] * 6)
        w1 = plant.motor_velocities().ravel()
        assert np.all(plant.motor_currents() == 0.0)
        for j, m in enumerate(motors):
            wm = 0.5 * (w0[j] + w1[j])
            decel = (m.coulomb_friction + m.viscous_friction * wm) / m.reflected_inertia
            assert (w0[j] - w1[j]) / DT == pytest.approx(decel, rel=1e-9, abs=1e-9)


def test_stiction_holds_a_motor_below_breakaway_and_it_runs_above(rig):
    """Free rotors (no contact), a constant motor torque at standstill: 0.9 x breakaway does
    not turn them at all (exactly zero speed, no creep), 1.1 x breakaway starts them and they
    settle at the speed where the torque-speed law meets the (lower) Coulomb friction."""
    plant = Plant(rig, backlash=FREE, lock_frame=True)
    plant.reset(START)
    ms = plant.motor_params
    v = [m.voltage_for_torque((0.9 if j < 3 else 1.1) * m.static_friction) for j, m in enumerate(ms)]
    psi0 = plant.motor_angles().ravel().copy()
    for _ in range(1000):
        plant.step(DT, v)
    w = plant.motor_velocities().ravel()
    assert np.array_equal(plant.motor_angles().ravel()[:3], psi0[:3])
    assert np.all(w[:3] == 0.0)
    for j in range(3, 6):
        m = ms[j]
        kn, ken = m.gear_ratio * m.torque_constant, m.gear_ratio * m.back_emf_constant
        w_run = (kn * v[j] / m.resistance - m.coulomb_friction) / (kn * ken / m.resistance + m.viscous_friction)
        assert w[j] == pytest.approx(w_run, rel=1e-6) and w_run > 0.1


def test_a_running_motor_sticks_again_when_the_drive_drops_below_breakaway(rig):
    """Running at 1.1 x breakaway, then the torque falls to 0.9 x breakaway (above Coulomb: it
    keeps running), then to 0.5 x Coulomb: it decelerates, stops and stays stopped (speed
    exactly 0, angle frozen) instead of creeping or chattering."""
    plant = Plant(rig, backlash=FREE, lock_frame=True)
    plant.reset(START)
    ms = plant.motor_params

    def volts(k):
        return [m.voltage_for_torque(k * m.static_friction) for m in ms]

    for _ in range(300):
        plant.step(DT, volts(1.1))
    assert np.all(plant.motor_velocities() > 0.0)
    for _ in range(300):
        plant.step(DT, volts(0.9))
    assert np.all(plant.motor_velocities() > 0.0)  # above Coulomb: still slipping
    low = [m.voltage_for_torque(0.5 * m.coulomb_friction) for m in ms]
    for _ in range(300):
        plant.step(DT, low)
    psi = plant.motor_angles().copy()
    assert np.all(plant.motor_velocities() == 0.0)
    for _ in range(300):
        plant.step(DT, low)
    assert np.array_equal(plant.motor_angles(), psi)
    assert plant.unconverged_substeps == 0


def test_motor_and_link_move_independently_inside_the_gap(rig):
    """Gravity off, unpowered, motors floating at the centre of their bands, the chain coasting:
    until a flank is reached the rotors keep their own speed (here: 0) while the links move."""
    p = dataclasses.replace(rig, gravity=0.0)
    motors = motors_from_armature(p.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0, viscous_friction=0.0))
    plant = Plant(p, motors)
    plant.reset(START, velocity=(0.02, 0.0, 0.0))
    plant.reset(dataclasses.replace(plant.state(), motor_rates=(0.0,) * 6))  # rotors at rest, links moving
    psi0 = plant.motor_angles().copy()
    q0 = plant.joint_angles().copy()
    for _ in range(20):
        plant.step(DT, np.zeros(6), open_circuit=[True] * 6)
    assert np.all(plant.gear_torques() == 0.0)
    assert np.array_equal(plant.motor_angles(), psi0)
    assert np.abs(plant.joint_angles() - q0).max() > 1e-3
    assert np.abs(plant.backlash_positions()).max() <= 0.5 * max(plant.backlash.dead_band)


def test_reference_torque_law():
    m = MotorParams()
    assert motor_torque(m, 12.0, 0.0) == pytest.approx((m.stall_torque, 6.0))
    assert motor_torque(m, 12.0, m.no_load_speed)[0] == pytest.approx(0.0, abs=1e-12)
    assert motor_torque(m, 12.0, -m.no_load_speed) == pytest.approx((m.gear_ratio * m.torque_constant * 10.0, 10.0))
    assert motor_torque(m, 50.0, 0.0) == motor_torque(m, 12.0, 0.0)  # clipped to the supply
    assert motor_torque(m, 12.0, 1.0, supply=0.0)[1] == pytest.approx(-m.back_emf_constant * m.gear_ratio / m.resistance)
    assert motor_torque(m, 12.0, 1.0, open_circuit=True) == (0.0, 0.0)
    assert len(default_motors()) == 6
    with pytest.raises(ValueError):
        MotorParams(resistance=0.0)
    with pytest.raises(ValueError):
        BacklashParams(dead_band=(0.1,) * 5)
