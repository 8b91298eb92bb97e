"""The emulator server's rig plant starts at rest at the configured pose or at ``--pose``
(6 joint angles -> the beam midpoint by arm 1's forward kinematics, arm 2 checked)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config, system_params
from coopbeam_rt.model.slow_subsystem import SlowSubsystem
from sim_rig.daq.grpc import held_pose, make_emulator
from sim_rig.daq.grpc.process import HeldPose, RigPlant
from sim_rig.rig import PoseError, midpoint_from_joint_angles

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "config" / "rig.yaml"
CIRCLE_TOP = np.array([0.58, 0.30, 0.1])  # the top of the Section 6 circle


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


@pytest.fixture(scope="module")
def params(cfg):
    return system_params(cfg, "plant")


def _angles(params, x) -> np.ndarray:
    return np.vstack(SlowSubsystem(params).joint_angles(np.asarray(x, dtype=float)))


def test_joint_angles_give_back_their_midpoint(cfg, params):
    x0 = np.array(cfg.simulation.initial_midpoint)
    assert np.allclose(midpoint_from_joint_angles(params, held_pose(cfg)), x0, atol=1e-12)
    assert np.allclose(midpoint_from_joint_angles(params, _angles(params, CIRCLE_TOP).ravel()), CIRCLE_TOP, atol=1e-12)


def test_angles_that_are_not_one_pose_are_refused(params):
    q = _angles(params, CIRCLE_TOP)
    q[1, 0] += 0.05  # arm 2 swung away from the beam's end
    with pytest.raises(PoseError, match="arm 2"):
        midpoint_from_joint_angles(params, q)
    q = _angles(params, CIRCLE_TOP)
    q[1, 2] += 2e-4  # within the tolerance: accepted
    assert np.allclose(midpoint_from_joint_angles(params, q), CIRCLE_TOP, atol=1e-12)
    with pytest.raises(PoseError, match="6 finite"):
        midpoint_from_joint_angles(params, [0.0] * 5)


def test_the_rig_plant_starts_at_rest_at_the_pose(cfg, params):
    q = _angles(params, CIRCLE_TOP)
    harness, plant = make_emulator(cfg, "rig", pose=q)
    assert isinstance(plant, RigPlant)
    rig = plant.rig
    assert np.allclose(rig.plant.midpoint(), CIRCLE_TOP, atol=1e-12)
    # the true rig holds the beam at that midpoint with its own geometry (the truth's link and
    # base errors, ~1 mm): its joints are at the true inverse kinematics, near the pose
    q_true = np.concatenate(SlowSubsystem(rig.params).joint_angles(CIRCLE_TOP)).reshape(2, 3)
    assert np.allclose(rig.plant.joint_angles(), q_true, atol=1e-9)
    assert np.abs(np.asarray(rig.plant.joint_angles()) - q).max() < 0.02
    q0, _ = plant.reset()
    for _ in range(1000):  # 1 s unpowered (terminals at 0 V)
        qk, _ = plant.step(1e-3, np.zeros((2, 3)), [["brake"] * 3] * 2)
    assert np.abs(qk - q0).max() < 1e-4
    # without a pose: the configured start; auto is the rig too, held only when asked for
    _, p2 = make_emulator(cfg, "auto")
    assert isinstance(p2, RigPlant)
    assert np.allclose(p2.rig.plant.midpoint(), cfg.simulation.initial_midpoint, atol=1e-12)
    _, p3 = make_emulator(cfg, "held", pose=q)
    assert isinstance(p3, HeldPose)


def test_cli_refuses_a_pose_the_arms_cannot_share():
    q = [0.1, 0.2, 0.3, 2.0, -1.0, 0.5]
    r = subprocess.run([sys.executable, "-m", "coopbeam_rt.cli.emulator", "serve", "--pose",
                        ",".join(str(v) for v in q)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--pose" in r.stderr and "Traceback" not in r.stderr
