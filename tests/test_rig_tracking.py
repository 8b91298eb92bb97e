"""Closed-loop tracking of Section 6's circle on the emulated rig (issue 5's demo target).

The loop is the daemon's tick in lockstep at 1 kHz: HAL read -> Estimator -> per-manipulator
FATAC + VFC (config/rig.yaml through the factory, nominal parameters) -> DriveModel with the
controller's reference joint speeds -> HAL write -> EmulatedRig.step (true parameters,
backlash, Hall noise and linearity error, strain noise). The start pose is held for HOLD_S
(gravity is learned there), then one turn of the circle; the RMSE is taken over that turn,
from the *true* midpoint pose (``rig.plant.midpoint()``) against X_d, and must not exceed the
paper's hardware Table 6. docs/rig-control.md has the numbers and the reasons.

These runs use the *exact* emulator (``RigTruth`` with scale 0: motors, geometry and sensors as
the controller and the shipped calibration believe; the plant/nominal mass mismatch stays),
explicitly: they guard the controller design and its variants against each other, which the
shipped gains were tuned for. The honest emulator (the truth a seed draws) is
``test_tracks_within_table6_on_the_honest_emulator`` (issue 10 item 6).

Also here: the paper's printed update-law sign (eq. 51) and the literal per-arm feedback (each
FATAC on its own arm's FK, fighting the other through the clamp) do measurably worse, and unit
checks of the fused midpoint, the grasp targets, the torque map and the rate filter.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import rig_loop

from coopbeam_rt import factory
from coopbeam_rt.configuration import load_config, system_params
from coopbeam_rt.control import trajectory as traj
from coopbeam_rt.control.cooperative import CooperativeController, MidpointFusion
from coopbeam_rt.estimation import Estimator, RateFilter
from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.slow_subsystem import SlowSubsystem

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"
TABLE6 = np.array([6.108e-3, 7.392e-3, 1.510e-2])  # m, m, rad: the paper's hardware RMSE
HOLD_S = 1.0  # the daemon's approach/hold before the trajectory starts


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


def config_with(cfg, changes: dict):
    """A copy of ``cfg`` with {"dotted.key.path": value} changes, validated again
    (e.g. {"fatac.manipulators.0.kd": [1.1, 1.1, 1.1]})."""
    from coopbeam_rt.configuration import validate_config

    data = cfg.model_dump(by_alias=True, exclude_none=True)
    for path, value in changes.items():
        *head, last = path.split(".")
        node = data
        for key in head:
            node = node[int(key)] if isinstance(node, (list, tuple)) else node[key]
        if isinstance(node, tuple):
            raise TypeError(f"{path}: cannot assign into a tuple")
        node[int(last) if isinstance(node, list) else last] = value
    return validate_config(data, source="test_rig_tracking overrides")


def run_rig(cfg, *, printed_sign: bool = False, feedback: str = "ls", vfc: bool = True,
            hold_s: float = HOLD_S, drive_speed: str = "reference", estimator: dict | None = None,
            turns: float = 1.0, seed: int | None = None, truth=None) -> dict:
    """One lockstep run: hold the start pose, then ``turns`` turns of the configured circle.

    ``drive_speed``: the speed DriveModel.duty feeds the back-EMF forward with: "reference"
    (``ctl.qd_des``, the design), "measured" (the estimator's rates) or "none".
    ``estimator``: keyword arguments for Estimator (filter cut-offs, order, fusion).
    """
    if truth is None:  # the exact emulator (module docstring)
        from sim_rig.truth import RigTruth

        truth = RigTruth.from_config(cfg, seed, scale=0.0)
    elif truth == "drawn":  # the honest emulator: the truth the seed draws
        truth = None
    loop = rig_loop.build(cfg, "config" if vfc else None, seed=seed, feedback=feedback, estimator=estimator,
                          truth=truth)
    rig, io, ctl, drive, est, cmd, dt = loop.rig, loop.io, loop.ctl, loop.drive, loop.est, loop.cmd, loop.dt
    if printed_sign:  # eq. (51) as printed: W' = +Q^-1 Z s (right only for e = X_d - X)
        for f in ctl.fatacs:
            f.gamma *= -1.0  # in place: the bank reads each Fatac's gamma through a view
    circle = factory.trajectory(cfg)
    period = cfg.trajectory.period_s
    start = circle.sample(0.0)[0]
    zero = np.zeros(3)
    zero6 = np.zeros((2, 3))
    n_hold, n_run = int(round(hold_s / dt)), int(round(turns * period / dt))
    err_true = np.zeros((n_run, 3))
    err_est = np.zeros((n_run, 3))
    deflection = np.zeros(n_run)
    modes = np.zeros((n_run, rig.plant.n_modes))
    saturated = 0
    limit = cfg.actuation.duty_limit
    try:
        for k in range(n_hold + n_run):
            t = k * dt
            frame = io.read()
            est.update(frame.q, frame.deflection)
            if k < n_hold:
                x_des, xd_des, xdd_des = start, zero, zero
            else:
                x_des, xd_des, xdd_des = circle.sample(t - hold_s)
            tau = ctl.step(t, frame.q, est.joint_rates, x_des, xd_des, xdd_des,
                           est.midpoint[2], est.vdot, dt)
            speed = {"reference": ctl.qd_des, "measured": est.joint_rates}.get(drive_speed, zero6)
            drive.duty(tau, speed, out=cmd.duty)
            if k >= n_hold:
                j = k - n_hold
                err_true[j] = rig.plant.midpoint() - x_des
                err_est[j] = est.midpoint - x_des
                deflection[j] = rig.plant.deflection(0.0)
                modes[j] = rig.plant.modal_coordinates()
                saturated += int(np.count_nonzero(np.abs(cmd.duty) >= limit - 1e-12))
                if not np.all(np.abs(err_true[j]) < 0.3):  # fell off: the rest counts as lost
                    err_true[j:] = err_true[j]
                    err_est[j:] = err_est[j]
                    deflection[j:] = deflection[j]
                    modes[j:] = modes[j]
                    break
            io.write(cmd)
            rig.step()
    finally:
        io.close()
    return {
        "rmse": np.sqrt(np.mean(err_true**2, axis=0)),
        "rmse_est": np.sqrt(np.mean(err_est**2, axis=0)),
        "deflection_rms": float(np.sqrt(np.mean(deflection**2))),  # at the gauge, static sag included
        "deflection_ac_rms": float(np.std(deflection)),  # about its mean
        "mode_ac_rms": np.std(modes, axis=0),  # modal coordinates (mass-normalised), about their means
        "saturation": saturated / (6 * n_run),
    }


@pytest.fixture(scope="module")
def chosen(cfg):
    return run_rig(cfg)


def _fmt(r) -> str:
    return (f"true RMSE {np.round(r['rmse'] * 1e3, 2)} mm/mrad ({np.round(r['rmse'] / TABLE6, 2)} of "
            f"Table 6), estimated {np.round(r['rmse_est'] * 1e3, 2)}, saturation {r['saturation']:.2%}")


def test_tracks_the_section6_circle_within_table6(chosen) -> None:
    """The shipped config tracks the circle no worse than the paper's hardware (true pose);
    measured 0.50 / 0.42 / 0.09 of Table 6, so 0.6 also guards against regressions. On the
    exact emulator (see the module docstring; the honest one: the test below)."""
    r = chosen
    assert np.all(r["rmse"] <= TABLE6), _fmt(r)
    assert np.all(r["rmse"] <= 0.6 * TABLE6), _fmt(r)
    assert np.all(r["rmse_est"] <= 0.3 * TABLE6), _fmt(r)  # what the controller sees: ~1 mm
    assert r["saturation"] < 0.01, _fmt(r)
    assert r["deflection_rms"] < 0.5e-3  # the static sag is 0.30 mm


def test_tracks_within_table6_on_the_honest_emulator(cfg) -> None:
    """The truth drawn from the default seed (motors, friction, geometry, Hall offsets and gains
    off the nominal; the config's provisional calibration): the retuned gains (issue 10) stay
    within Table 6 without saturating (the shipped gains before it: 6.0 / 2.1 / 0.96 of Table 6,
    57 % saturation)."""
    r = run_rig(cfg, truth="drawn")
    assert np.all(r["rmse"] <= TABLE6), _fmt(r)
    assert r["saturation"] < 0.01, _fmt(r)


def test_printed_update_sign_does_worse(cfg, chosen) -> None:
    """Eq. (51)'s printed sign makes the adaptation push the error up: off Table 6 by far."""
    wrong = run_rig(cfg, printed_sign=True)
    assert np.any(wrong["rmse"] > TABLE6), _fmt(wrong)
    assert np.max(wrong["rmse"] / chosen["rmse"]) > 5.0, (_fmt(wrong), _fmt(chosen))


def test_literal_per_arm_feedback_fights_through_the_clamp(cfg, chosen) -> None:
    """Each FATAC on its own arm's FK: the two disagree by the sensors' errors and wind the
    internal wrench up until the drives saturate. With per-joint clipping that left Table 6
    (9.1 / 4.6 mm / 7.3 mrad, 40 % saturation); the direction-keeping saturation (actuation
    ``saturation: scale``) now contains it, but the fight still shows: the drives saturate
    (measured 4.3 % of the samples against the fused feedback's 0 %) and x and theta are worse
    (4.05 mm / 3.49 mrad against 3.48 / 1.86)."""
    literal = run_rig(cfg, feedback="per_arm")
    assert literal["saturation"] > 0.02 and chosen["saturation"] < 0.005, (_fmt(literal), _fmt(chosen))
    assert literal["rmse"][0] > chosen["rmse"][0] and literal["rmse"][2] > 1.5 * chosen["rmse"][2], (
        _fmt(literal), _fmt(chosen))


# --- unit checks of the pieces -------------------------------------------------------------
def _perturbed_angles(cfg, seed: int):
    nominal = system_params(cfg, "nominal")
    sub = SlowSubsystem(nominal)
    x = np.array([0.60, 0.16, 0.08])
    q = np.array(sub.joint_angles(x))
    rng = np.random.default_rng(seed)
    return nominal, sub, x, q + rng.normal(scale=3e-3, size=(2, 3)), rng


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fusion_is_the_least_squares_pose_over_six_joints(cfg, seed) -> None:
    nominal, sub, x, q_meas, rng = _perturbed_angles(cfg, seed)
    qd = rng.normal(scale=0.5, size=(2, 3))

    def residual(xx):
        return (np.array(sub.joint_angles(xx)) - q_meas).ravel()

    xs = x.copy()  # Gauss-Newton to convergence with a finite-difference Jacobian
    for _ in range(30):
        r = residual(xs)
        jac = np.array([(residual(xs + 1e-7 * e) - r) / 1e-7 for e in np.eye(3)]).T
        xs -= np.linalg.lstsq(jac, r, rcond=None)[0]
    fu = MidpointFusion(nominal, "ls")
    fu.update(q_meas, qd)
    assert np.allclose(fu.x, xs, atol=2e-6), (fu.x, xs)
    # rates: the exact least-squares solution of q_i' = A_i X' (A_i = J_i^-1 R_i, R_i at the
    # chord angle the fusion linearises at)
    g = [kinematics.forward(nominal.arms[i].lengths, nominal.geometry.bases[i], q_meas[i]) for i in range(2)]
    rs = beam_rigid.grasp_map(float(beam_rigid.midpoint_from_grasps(g[0], g[1])[2]), nominal.beam.length)
    a = np.vstack([np.linalg.solve(kinematics.jacobian(nominal.arms[i].lengths, q_meas[i]), rs[i]) for i in range(2)])
    xd_ref = np.linalg.lstsq(a, qd.ravel(), rcond=None)[0]
    assert np.allclose(fu.xd, xd_ref, rtol=1e-9, atol=1e-12), (fu.xd, xd_ref)


def test_chord_fusion_is_the_estimators_old_midpoint(cfg) -> None:
    nominal, _, _, q_meas, _ = _perturbed_angles(cfg, 3)
    fu = MidpointFusion(nominal, "chord")
    fu.update(q_meas, np.zeros((2, 3)))
    g = [kinematics.forward(nominal.arms[i].lengths, nominal.geometry.bases[i], q_meas[i]) for i in range(2)]
    assert np.allclose(fu.x, beam_rigid.midpoint_from_grasps(g[0], g[1]), atol=1e-12)


def test_targets_torques_and_reference_speeds(cfg) -> None:
    nominal, sub, x, q_meas, rng = _perturbed_angles(cfg, 4)
    ctl = factory.cooperative_controller(cfg)
    xd, xdd = np.array([0.3, -0.1, 0.2]), np.array([1.0, 2.0, -3.0])
    tau = ctl.step(0.5, q_meas, np.zeros((2, 3)), x, xd, xdd, 0.1, 0.02, 1e-3).copy()
    L, off = nominal.beam.length, nominal.geometry.grasp_offsets
    g = beam_rigid.grasp_poses(x, L, off)
    r = beam_rigid.grasp_map(x[2], L)
    rdx = beam_rigid.grasp_map_dot_times(x[2], xd[2], L)
    for i in range(2):
        assert np.allclose(ctl.grasp_des[i], g[i], atol=1e-12)
        assert np.allclose(ctl.grasp_des_rate[i], r[i] @ xd, atol=1e-12)
        assert np.allclose(ctl.grasp_des_acc[i], r[i] @ xdd + rdx[i], atol=1e-12)
        jac = kinematics.jacobian(nominal.arms[i].lengths, q_meas[i])
        assert np.allclose(tau[i], jac.T @ (ctl.u[i] + ctl.f_vfc[3 * i: 3 * i + 3]), atol=1e-9)
        assert np.allclose(jac @ ctl.qd_des[i], r[i] @ xd, atol=1e-12)
    # the grasp poses fed back are the rigid beam's at the fused midpoint
    gf = beam_rigid.grasp_poses(ctl.midpoint, L, off)
    assert np.allclose(ctl.grasp, np.array(gf), atol=1e-12)
    assert np.any(ctl.f_vfc != 0.0)


def test_butterworth_rate_filter_tracks_ramps_and_rolls_noise_off() -> None:
    dt = 1e-3
    for order in (1, 2):
        f = RateFilter((2, 3), dt, 30.0, order)
        for k in range(400):
            f.update(np.full((2, 3), 0.7 * k * dt))
        assert np.allclose(f.rate, 0.7, rtol=1e-9)
    rng = np.random.default_rng(0)
    y = rng.normal(scale=1e-3, size=(4000, 2, 3))
    # same low-frequency delay: 1-pole at 21.2 Hz (7.5 ms) vs Butterworth at 30 Hz (7.5 ms)
    noise = {}
    for order, fc in ((1, 30.0 / math.sqrt(2.0)), (2, 30.0)):
        f = RateFilter((2, 3), dt, fc, order)
        out = np.array([f.update(v).copy() for v in y])
        noise[order] = float(out[200:].std())
    assert noise[2] < 0.4 * noise[1], noise
    est = Estimator(system_params(load_config(RIG), "nominal"), dt)
    assert est.qd.order == 2 and est.midpoint_rate.shape == (3,)


def test_output_scale_is_the_drives_torque_per_duty(cfg) -> None:
    """The paper's hardware unit is a duty fraction: one unit is N k_t V_s / R of joint torque."""
    drive = factory.drive_model(cfg)
    for g in cfg.fatac.manipulators:
        assert np.allclose(g.output_scale, drive.torque_per_duty, rtol=1e-3)


def test_circle_is_within_the_drives(cfg) -> None:
    """The configured period is feasible: feed-forward duty (nominal model, back-EMF, the
    drive model's nominal gear friction) stays below the duty limit with room for feedback."""
    nominal = SlowSubsystem(system_params(cfg, "nominal"))
    drive = factory.drive_model(cfg)
    circle = factory.trajectory(cfg)
    peak = 0.0
    for t in np.linspace(0.0, cfg.trajectory.period_s, 200):
        x, xd, xdd = circle.sample(t)
        m, h = nominal.dynamics(x, xd)
        taus = nominal.task_to_joint_torques(x, m @ xdd + h)
        for i, st in enumerate(nominal.arm_states(x, xd)):
            peak = max(peak, float(np.abs(drive.duty(taus[i], st.qd)).max()))
    assert peak < 0.75 * cfg.actuation.duty_limit, peak


if __name__ == "__main__":  # the numbers of docs/rig-control.md: .venv/bin/python tests/test_rig_tracking.py
    import sys

    base = load_config(RIG)
    tables = {}  # Tables 4 and 5 as printed (Lambda, K_d, Q), output_scale kept
    for i, (lam, kd) in enumerate((([28, 28, 28], [1.1, 1.1, 1.1]), ([27, 28, 28], [0.7, 0.7, 3.7]))):
        p = f"fatac.manipulators.{i}."
        tables.update({p + "lambda": lam, p + "kd": kd, p + "q_m": 1000.0, p + "q_c": 1000.0, p + "q_g": 1000.0})
    variants = {  # name: (config changes, run_rig options)
        "shipped config": ({}, {}),
        "VFC off": ({}, dict(vfc=False)),
        "printed update sign": ({}, dict(printed_sign=True)),
        "per-arm FK feedback": ({}, dict(feedback="per_arm")),
        "chord fusion": ({}, dict(feedback="chord")),
        "drive speed = measured rates": ({}, dict(drive_speed="measured")),
        "1-pole 40 Hz rate filter": ({}, dict(estimator=dict(joint_cutoff_hz=40.0, joint_filter_order=1))),
        "hold 0.5 s": ({}, dict(hold_s=0.5)),
        "seed 7": ({}, dict(seed=7)),
        "Tables 4/5 as printed": (tables, {}),
        "Q as Tables (1000)": ({f"fatac.manipulators.{i}.{k}": 1000.0 for i in (0, 1) for k in ("q_c", "q_g")}, {}),
        "theta K_d as Tables": ({"fatac.manipulators.0.kd": [1.1, 1.1, 1.1], "fatac.manipulators.1.kd": [0.7, 0.7, 3.7]}, {}),
    }
    wanted = sys.argv[1:] or list(variants)
    for name in wanted:
        changes, options = variants[name]
        r = run_rig(config_with(base, changes) if changes else base, **options)
        print(f"{name:30s} {_fmt(r)}; deflection RMS {r['deflection_rms'] * 1e3:.3f} mm "
              f"(about its mean {r['deflection_ac_rms'] * 1e3:.3f} mm), modes "
              f"{np.round(r['mode_ac_rms'] * 1e6, 3)} um")
