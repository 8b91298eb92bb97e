"""The emulated rig at rest: the gear trains' static friction holds the unpowered arms, a drive
beyond the breakaway moves them (issue 10 item 1).

The holding check (:func:`_held_drift`) runs the plant unpowered from rest at a pose with the
gears preloaded by the static holding torques (as ``EmulatedRig.reset`` does) and measures how
far any joint moves. With the old regularised Coulomb law (0.3 N m, linear below 0.01 rad/s) the
arms fell (2.3 rad in 60 s, measured on the old plant with this check); the same regularised law
at 5.5 N m still creeps, at ~tau w_s / tau_c, by 0.15 rad in 60 s: the 1e-4 rad over 60 s asked
here needs the stick regime. ``test_a_wrong_friction_fails_the_holding_check`` shows the check can fail.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config, system_params
from sim_rig.actuators import MotorParams, default_motors, motors_from_armature
from sim_rig.plant import Plant
from sim_rig.rig import EmulatedRig, holding_torques, static_sag

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"
HOLD_RAD = 1e-4
BRAKE, COAST = [False] * 6, [True] * 6


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


@pytest.fixture(scope="module")
def rig(cfg):
    return system_params(cfg, "plant")


def _poses(cfg, n: int) -> list[np.ndarray]:
    """The start pose and n poses around the configured circle (theta of the start pose)."""
    x0 = np.array(cfg.simulation.initial_midpoint, dtype=float)
    c, r = np.array(cfg.trajectory.center_m, dtype=float), float(cfg.trajectory.radius_m)
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    return [x0] + [np.array([c[0] + r * math.sin(t), c[1] - r * math.cos(t), x0[2]]) for t in a]


def _at_rest(plant: Plant, params, x) -> None:
    modes = plant.modes
    plant.reset(x, modes=None if modes is None else static_sag(params, modes, x),
                preload=holding_torques(params, modes, x))


def _held_drift(plant: Plant, seconds: float, dt: float, open_circuit, extra_modes=None) -> float:
    """Largest joint excursion (rad) over ``seconds`` unpowered (0 V, brake or coast)."""
    if extra_modes is not None:
        st = plant.state()
        plant.reset(dataclasses.replace(st, modes=tuple(np.add(st.modes, extra_modes))))
    q0 = plant.joint_angles().copy()
    drift = 0.0
    for k in range(int(round(seconds / dt))):
        plant.step(dt, np.zeros(6), open_circuit)
        if k % 10 == 9:
            drift = max(drift, float(np.abs(plant.joint_angles() - q0).max()))
    return drift


def test_breakaway_exceeds_the_holding_torque_wherever_the_rig_sits(cfg, rig):
    """Over the start pose and the Section 6 circle (721 poses), every joint's static holding
    torque stays below its breakaway by the documented margin (>= 1.38x, motor.py)."""
    plant = Plant(rig, n_modes=3)
    tau = np.array([holding_torques(rig, plant.modes, x) for x in _poses(cfg, 720)])
    peak = np.abs(tau).max(axis=0)
    ts = np.array([m.static_friction for m in plant.motor_params])
    tc = np.array([m.coulomb_friction for m in plant.motor_params])
    assert np.all(ts >= tc) and np.all(tc > 0.0)
    margin = ts / peak
    assert margin.min() >= 1.38, margin
    # the constraint binds: the largest holding torque is within 2x of the breakaway
    assert margin.min() < 2.0


@pytest.mark.parametrize("open_circuit", [BRAKE, COAST], ids=["brake", "coast"])
def test_unpowered_rig_holds_the_start_pose_for_60_s(rig, cfg, open_circuit):
    """60 s, rigid beam, 10 ms substeps (the stuck plant is at equilibrium; the substep only
    sets how often it is checked): no joint moves by 1e-4 rad; the rotors are exactly at rest."""
    plant = Plant(rig, n_modes=0, max_substep=0.01)
    _at_rest(plant, rig, cfg.simulation.initial_midpoint)
    psi0 = plant.motor_angles().copy()
    assert _held_drift(plant, 60.0, 0.01, open_circuit) < HOLD_RAD
    assert np.array_equal(plant.motor_angles(), psi0)
    assert np.all(plant.motor_velocities() == 0.0)
    assert plant.unconverged_substeps == 0


@pytest.mark.parametrize("open_circuit", [BRAKE, COAST], ids=["brake", "coast"])
def test_unpowered_rig_holds_while_the_beam_rings(rig, cfg, open_circuit):
    """The full plant (3 beam modes, 1 ms steps, 3 s) started with an extra 2 mm of beam
    deflection: the ringing beam loads the joints dynamically, the gear trains stay stuck
    (gearbox outputs exactly still). The joints then move only inside what the gears allow:
    arm 2 joint 3 holds ~0.01 N m at rest, so the ringing knocks it across its dead band."""
    plant = Plant(rig)
    _at_rest(plant, rig, cfg.simulation.initial_midpoint)
    extra = [2e-3 / plant.modes.shape(0.0)[0], 0.0, 0.0]
    psi0 = plant.motor_angles().copy()
    drift = _held_drift(plant, 3.0, 1e-3, open_circuit, extra_modes=extra)
    assert np.array_equal(plant.motor_angles(), psi0)
    assert drift < max(plant.backlash.dead_band)
    assert np.abs(plant.modal_coordinates()[0] - static_sag(rig, plant.modes, plant.midpoint())[0]) < 0.5 * extra[0]


def test_unpowered_rig_holds_everywhere_on_the_circle(rig, cfg):
    """Eight poses around the circle, 10 s each (rigid beam, 10 ms substeps, brake)."""
    for x in _poses(cfg, 8)[1:]:
        plant = Plant(rig, n_modes=0, max_substep=0.01)
        _at_rest(plant, rig, x)
        assert _held_drift(plant, 10.0, 0.01, BRAKE) < HOLD_RAD, x


def test_a_wrong_friction_fails_the_holding_check(rig, cfg):
    """Breakaway 2.0 N m on the chain-driven joints, below the 2.87 N m arm 1 joint 1 holds at
    the start pose: the same check sees the arms fall within a second."""
    x0 = cfg.simulation.initial_midpoint
    weak = MotorParams(coulomb_friction=1.5, static_friction=2.0)
    assert np.abs(holding_torques(rig, None, x0)).max() > weak.static_friction
    plant = Plant(rig, motors_from_armature(rig.arms, weak), n_modes=0, max_substep=0.01)
    _at_rest(plant, rig, x0)
    assert _held_drift(plant, 1.0, 0.01, BRAKE) > 100 * HOLD_RAD


@pytest.mark.parametrize("joint", [0, 2, 4])
def test_a_single_joint_moves_beyond_its_breakaway_and_not_below(rig, cfg, joint):
    """One motor of the resting rig driven (0.5 s, 1 ms, full plant) at its holding torque
    +- 0.5 breakaway: nothing moves at all; at +- 1.5 breakaway it breaks away (the other
    joints follow through the closed chain)."""
    x0 = cfg.simulation.initial_midpoint
    for k, moves in ((-0.5, False), (0.5, False), (-1.5, True), (1.5, True)):
        plant = Plant(rig)
        _at_rest(plant, rig, x0)
        tau = holding_torques(rig, plant.modes, x0)
        m = plant.motor_params[joint]
        v = np.zeros(6)
        v[joint] = m.voltage_for_torque(tau[joint] + k * m.static_friction)
        psi0, q0 = plant.motor_angles().ravel().copy(), plant.joint_angles().ravel().copy()
        for _ in range(500):
            plant.step(1e-3, v)
        dpsi = plant.motor_angles().ravel()[joint] - psi0[joint]
        dq = plant.joint_angles().ravel()[joint] - q0[joint]
        if moves:
            assert math.copysign(1.0, dpsi) == math.copysign(1.0, k) and abs(dpsi) > 1e-2, (k, dpsi)
            assert math.copysign(1.0, dq) == math.copysign(1.0, k) and abs(dq) > 1e-3, (k, dq)
        else:
            assert dpsi == 0.0 and abs(dq) < 1e-12, (k, dpsi, dq)
        assert plant.unconverged_substeps == 0


def test_friction_only_dissipates(rig, cfg):
    """The rig launched unpowered (coast) from the start pose at 5 cm/s: gravity, beam, gears,
    stick and slip. The total energy never rises above its start (the scheme's own error is
    ~1e-4 of the energy exchanged), and the rig comes to rest with the kinetic energy gone."""
    plant = Plant(rig)
    x0 = cfg.simulation.initial_midpoint
    plant.reset(x0, velocity=(0.05, 0.0, 0.0), modes=static_sag(rig, plant.modes, x0),
                preload=holding_torques(rig, plant.modes, x0))
    e0 = plant.energies()
    kin0 = e0.kinetic + e0.motor_kinetic
    e_prev = e0.total
    rises = 0.0
    for _ in range(1500):
        plant.step(1e-3, np.zeros(6), COAST)
        e = plant.energies().total
        rises = max(rises, e - e_prev)
        e_prev = e
    assert rises < 1e-3 * kin0, rises
    e1 = plant.energies()
    assert e1.total < e0.total - 0.5 * kin0
    assert np.all(plant.motor_velocities() == 0.0)  # stuck again
    assert e1.kinetic < 1e-4 * kin0  # what is left: the lightly damped beam still ringing


def test_stick_slip_runs_restore_bit_for_bit(rig):
    """A run through breakaways, slips and re-sticks, restored from a mid-run PlantState (the
    friction regimes included), repeats exactly; a state without regimes derives them."""
    plant = Plant(rig)
    x0 = (0.58, 0.10, 0.1)
    _at_rest(plant, rig, x0)
    tau = holding_torques(rig, plant.modes, x0)
    ms = plant.motor_params

    def volts(k):
        t = 2.0 * k * 1e-3  # 2 Hz
        return [m.voltage_for_torque(tau[j] + 1.3 * m.static_friction * math.sin(2 * math.pi * (t + 0.1 * j)))
                for j, m in enumerate(ms)]

    for k in range(400):
        plant.step(1e-3, volts(k))
    st = plant.state()
    run = []
    for k in range(400, 800):
        plant.step(1e-3, volts(k))
        run.append(plant.state())
    plant.reset(st)
    for k, ref in zip(range(400, 800), run):
        plant.step(1e-3, volts(k))
        assert plant.state() == ref
    regimes_seen = {r[1] for s in run for r in s.regimes}
    assert regimes_seen >= {-1, 0, 1}  # the run did stick and slip both ways


def test_emulated_rig_starts_at_rest_and_stays(cfg):
    """The emulator's whole rig (sensors, drivers at 0 duty) reset at the configured pose: the
    Hall angles the daemon would read after 2 s equal those at the start."""
    er = EmulatedRig(cfg, seed=1)
    q0 = er.plant.joint_angles().copy()
    for _ in range(2000):
        er.step()
    assert np.abs(er.plant.joint_angles() - q0).max() < HOLD_RAD
    assert np.all(er.plant.motor_velocities() == 0.0)


def test_default_motors_are_per_joint():
    ms = default_motors()
    assert ms[0] == ms[1] == ms[3] == ms[4] and ms[2] == ms[5]
    assert ms[2].static_friction < ms[0].static_friction  # joint 3 has no chain
    with pytest.raises(ValueError, match="static_friction"):
        MotorParams(coulomb_friction=3.0, static_friction=2.0)
