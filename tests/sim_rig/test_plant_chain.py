"""The plant's fused closed-chain routine (sim_rig.plant.chain) against the model's literal
forms: M_cr, C_cr X' + G_cr from SlowSubsystem.matrices (eq. 15, term by term), A = J^-1 R from
kinematics.jacobian and beam_rigid.grasp_map, the generalized force U = R_r^T J^-T tau, and the
joint angles from kinematics.inverse."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config, system_params
from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.slow_subsystem import SlowSubsystem
from sim_rig.actuators import MotorParams, motors_from_armature
from sim_rig.plant import ClosedChain, Plant, task_forces

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"


@pytest.fixture(scope="module")
def rig():
    p = system_params(load_config(RIG), "plant")
    p0 = dataclasses.replace(p, arms=tuple(dataclasses.replace(a, armature=(0.0, 0.0, 0.0)) for a in p.arms))
    return p0


def _poses(n, seed):
    """Random states around the rig's circle (centre (0.58, 0.20), r 0.10, theta ~0.1)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = rng.uniform(0, 2 * math.pi)
        r = rng.uniform(0.0, 0.11)
        x = np.array([0.58 + r * math.sin(a), 0.20 + r * math.cos(a), 0.1 + rng.uniform(-0.15, 0.15)])
        xd = rng.normal(0.0, [0.3, 0.3, 1.0])
        out.append((x, xd))
    return out


def test_chain_matches_slow_subsystem(rig):
    sub = SlowSubsystem(rig)
    chain = ClosedChain(rig)
    for x, xd in _poses(25, 1):
        m_ref, c_ref, g_ref = sub.matrices(x, xd)
        m, h, a = chain.matrices(x, xd)
        assert np.allclose(m, m_ref, rtol=1e-12, atol=1e-12)
        assert np.allclose(h, c_ref @ xd + g_ref, rtol=1e-11, atol=1e-11)
        # A = dq/dX = J^-1 R, per arm
        qs = sub.joint_angles(x)
        rs = beam_rigid.grasp_map(float(x[2]), rig.beam.length)
        for i in range(2):
            a_ref = np.linalg.solve(kinematics.jacobian(sub.lengths[i], qs[i]), rs[i])
            assert np.allclose(a[3 * i:3 * i + 3], a_ref, rtol=1e-11, atol=1e-11)


def test_joint_angles_match_inverse_kinematics(rig):
    sub = SlowSubsystem(rig)
    chain = ClosedChain(rig)
    for x, _ in _poses(25, 2):
        q = np.array(chain.joint_angles(*x)).reshape(2, 3)
        for i, qi in enumerate(sub.joint_angles(x)):
            # equal up to 2 pi (q3 is wrapped by kinematics.inverse, not by the plant)
            d = q[i] - qi
            assert np.allclose(np.angle(np.exp(1j * d)), 0.0, atol=1e-12)
            fk = kinematics.forward(rig.arms[i].lengths, rig.geometry.bases[i], q[i])
            g = beam_rigid.grasp_poses(x, rig.beam.length, rig.geometry.grasp_offsets)[i]
            assert np.allclose(fk[:2], g[:2], atol=1e-12)


def test_task_forces_is_the_transpose_of_the_velocity_map(rig):
    """U . X' = tau . q' for every tau (virtual work): U = sum A_i^T tau_i = R_r^T J^-T tau."""
    chain = ClosedChain(rig)
    sub = SlowSubsystem(rig)
    rng = np.random.default_rng(3)
    for x, xd in _poses(10, 3):
        tau = rng.normal(size=6)
        u = task_forces(chain, x, tau)
        _, _, a = chain.matrices(x)
        assert u @ xd == pytest.approx(tau @ (a @ xd), rel=1e-12, abs=1e-12)
        # eq. (15)'s U_cr = R_r^T J^-T tau written with the model's matrices
        qs = sub.joint_angles(x)
        rs = beam_rigid.grasp_map(float(x[2]), rig.beam.length)
        u_ref = sum(rs[i].T @ np.linalg.solve(kinematics.jacobian(sub.lengths[i], qs[i]).T, tau[3 * i:3 * i + 3])
                    for i in range(2))
        assert np.allclose(u, u_ref, rtol=1e-11, atol=1e-11)
        # and SlowSubsystem.task_to_joint_torques' split maps back onto the same U
        t1, t2 = sub.task_to_joint_torques(x, u)
        assert np.allclose(task_forces(chain, x, np.concatenate([t1, t2])), u, rtol=1e-10, atol=1e-10)


def test_joint_angles_stay_continuous_across_the_atan2_cut(rig):
    """Arm 2 reaches left: its wrist direction from its base is near +-pi, and crosses atan2's
    cut when the wrist passes below the base; q must stay continuous (no 2 pi jump)."""
    # no dry friction in the gears, so that the unpowered rig really falls through the cut
    free = motors_from_armature(rig.arms, MotorParams(coulomb_friction=0.0, static_friction=0.0))
    plant = Plant(rig, free, n_modes=0)
    plant.reset((0.58, 0.10, 0.1), velocity=(0.0, -0.4, 0.0))
    q_prev = plant.joint_angles().copy()
    for _ in range(400):
        plant.step(1e-3, np.zeros(6), open_circuit=[True] * 6)
        q = plant.joint_angles()
        assert np.abs(q - q_prev).max() < 0.05
        q_prev = q.copy()
    x = plant.midpoint()
    raw = np.array(plant.chain.joint_angles(*x)).reshape(2, 3)
    # the principal-branch IK did jump by 2 pi on the way (else this test tests nothing) ...
    assert abs(abs(raw[1, 0] - q[1, 0]) - 2 * math.pi) < 1e-9
    # ... and the plant's continuous angles still give the right grasp
    fk = kinematics.forward(rig.arms[1].lengths, rig.geometry.bases[1], q[1])
    g = beam_rigid.grasp_poses(x, rig.beam.length, rig.geometry.grasp_offsets)[1]
    assert np.allclose(fk[:2], g[:2], atol=1e-12)
