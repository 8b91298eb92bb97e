"""ClampedVFC (coopbeam_rt/control/vfc.py, docs/vfc-clamped.md): the vibration law re-derived for
a beam clamped at both grasps, on the emulated rig.

The emulator runs are the daemon's tick in lockstep at 1 kHz (HAL read -> Estimator -> per-arm
FATAC + the vibration law through CooperativeController -> DriveModel on the reference speeds
-> HAL write -> EmulatedRig.step), seeded. The start pose is held; after HOLD_S the beam's
first mode is kicked by KICK_M at the midpoint (the plant's modal coordinate is set, nothing
else), and the decay of its amplitude sqrt(da1^2 + (a1'/omega_1)^2) (the plant's truth) is
measured over the next AFTER_S. The law is injected exactly as the daemon would see it: as the
controller's ``vfc`` object (ClampedVFC has VFC's ``forces`` signature), no controller change.

What must hold: with the law the kick decays measurably faster than with no vibration control;
the same law with its sign flipped, and the law with its deflection term dropped (a pure
velocity feedback of the same force at omega_1: the paper's structure), do not.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import rig_loop

from coopbeam_rt.control.vfc import VFC, ClampedVFC

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"
HOLD_S = 1.0  # gravity learned (q_G = 1: 0.1-0.2 s time constant), start transient settled
AFTER_S = 0.4
KICK_M = 1e-3  # first-mode kick, deflection at the midpoint
K_W = 5000.0  # N/m: the documented gain (docs/vfc-clamped.md: margin ~2.8x to the start-up instability)
OMEGA_1 = 207.03  # rad/s, first clamped-clamped mode of the rig's beam
FIT = (0.05, 0.35)  # s after the kick: the window of the decay-rate fit


# --- the law on its own -------------------------------------------------------------------
def test_forces_are_normal_equal_and_moment_free() -> None:
    law = ClampedVFC(K_W, 1e-3)
    rng = np.random.default_rng(0)
    for theta, vdot in zip(rng.uniform(-3, 3, 20), rng.normal(scale=0.05, size=20)):
        f = law.forces(theta, 0.143, vdot).copy()
        assert f[2] == 0.0 and f[5] == 0.0
        np.testing.assert_allclose(f[:3], f[3:], atol=0)
        tangent = np.array([math.cos(theta), math.sin(theta)])
        normal = np.array([-math.sin(theta), math.cos(theta)])
        assert abs(f[:2] @ tangent) < 1e-12 * (1 + abs(f).max())
        assert 2 * f[:2] @ normal == pytest.approx(law.force, abs=1e-12)


def test_pushes_against_the_high_passed_deflection() -> None:
    dt, fh = 1e-3, 3.0
    law = ClampedVFC(K_W, dt, highpass_hz=fh)
    # a deflection ramp of 1 mm over 10 ms: w~ follows it (minus the slow leak), F = -k_w w~
    for _ in range(10):
        law.forces(0.0, 0.143, 0.1)
    leak = math.exp(-2 * math.pi * fh * dt)
    w_expected = sum(0.1 * dt * leak**k for k in range(10))
    assert law.w_hp == pytest.approx(w_expected, rel=1e-12)
    assert law.force == pytest.approx(-K_W * w_expected, rel=1e-12)
    assert law._out[1] < 0.0  # theta = 0: the normal is +y, the force pushes down against +w
    # a held deflection gives no force in the end (the static sag is not fought)
    for _ in range(2000):
        law.forces(0.0, 0.143, 0.0)
    assert abs(law.force) < 1e-6 * K_W * w_expected
    # the rate term and the limit
    trim = ClampedVFC(0.0, dt, k_v=10.0, force_limit=0.5)
    assert trim.normal_force(0.02) == pytest.approx(-0.2)
    assert trim.normal_force(1.0) == -0.5 and trim.normal_force(-1.0) == 0.5
    law.reset()
    assert law.w_hp == 0.0 and law.force == 0.0


def test_buffer_reuse_and_validation() -> None:
    law = ClampedVFC(K_W, 1e-3)
    a = law.forces(0.1, 0.1, 0.01)
    assert law.forces(0.1, 0.1, 0.02) is a
    out = np.empty(6)
    assert law.forces(0.1, 0.1, 0.0, out=out) is out
    for bad in (dict(k_w=math.nan, dt=1e-3), dict(k_w=1.0, dt=0.0), dict(k_w=1.0, dt=1e-3, highpass_hz=600.0),
                dict(k_w=1.0, dt=1e-3, force_limit=0.0), dict(k_w=1.0, dt=1e-3, k_v=math.inf)):
        with pytest.raises(ValueError):
            ClampedVFC(**bad)


# --- on the emulator ----------------------------------------------------------------------
def frictionless_truth(cfg, seed: int):
    """The exact emulator (scale 0) with the gear train's dry friction taken out: at a held pose
    the stuck gears (breakaway 2-5.5 N m) pass none of the law's small high-frequency forces, so
    the law itself is measured on gears that can move (test_stuck_gears_leave_the_law_no_authority)."""
    from sim_rig.truth import RigTruth

    t = RigTruth.from_config(cfg, seed, scale=0.0)
    motors = tuple(dataclasses.replace(m, coulomb_friction=0.0, static_friction=0.0) for m in t.motors)
    return dataclasses.replace(t, motors=motors)


def kicked_decay(cfg, law, *, seed: int = 0, truth: object = "frictionless") -> dict:
    """Hold the start pose with ``law`` as the controller's vibration law (None: none), kick
    mode 1 at HOLD_S, return the decay rate of its amplitude over FIT and the amplitudes.
    ``truth``: "frictionless" (default, :func:`frictionless_truth`), or a RigTruth / None (drawn)."""
    from coopbeam_rt import factory

    if isinstance(truth, str):
        truth = frictionless_truth(cfg, seed)
    loop = rig_loop.build(cfg, law, seed=seed, truth=truth)
    rig, io, ctl, drive, est, cmd, dt = loop.rig, loop.io, loop.ctl, loop.drive, loop.est, loop.cmd, loop.dt
    start = factory.trajectory(cfg).sample(0.0)[0]
    zero = np.zeros(3)
    plant = rig.plant
    phi0 = float(plant.modes.shape(0.0)[0])
    omega = float(plant.modes.omega[0])
    n_hold, n_after = int(round(HOLD_S / dt)), int(round(AFTER_S / dt))
    amp = np.zeros(n_after)
    peak_duty = 0.0
    a_static = 0.0
    try:
        for k in range(n_hold + n_after):
            if k == n_hold:
                st = plant.state()
                modes = list(st.modes)
                a_static = modes[0]
                modes[0] += KICK_M / phi0
                plant.reset(dataclasses.replace(st, modes=tuple(modes)))
                rig.sense()
            frame = io.read()
            est.update(frame.q, frame.deflection)
            tau = ctl.step(k * dt, frame.q, est.joint_rates, start, zero, zero, est.midpoint[2], est.vdot, dt)
            drive.duty(tau, ctl.qd_des, out=cmd.duty)
            io.write(cmd)
            rig.step()
            if k >= n_hold:
                a, ad = plant.modal_coordinates()[0], plant.modal_velocities()[0]
                amp[k - n_hold] = abs(phi0) * math.hypot(a - a_static, ad / omega)
                peak_duty = max(peak_duty, float(np.abs(cmd.duty).max()))
    finally:
        io.close()
    t = (np.arange(n_after) + 1) * dt
    sel = (t >= FIT[0]) & (t <= FIT[1])
    rate = -np.polyfit(t[sel], np.log(amp[sel]), 1)[0]
    return {"rate": float(rate), "amp": amp, "t": t, "at_0.3": float(amp[int(round(0.3 / dt)) - 1]),
            "peak_duty": peak_duty}


@pytest.fixture(scope="module")
def cfg():
    from coopbeam_rt.configuration import load_config

    return load_config(RIG)


@pytest.fixture(scope="module")
def runs(cfg):
    dt = cfg.simulation.dt_s
    return {
        "none": kicked_decay(cfg, None),
        "law": kicked_decay(cfg, ClampedVFC(K_W, dt)),
        "flipped": kicked_decay(cfg, ClampedVFC(-K_W, dt)),
        # the deflection term dropped, the same force amplitude at omega_1 on the rate instead
        # (sign of the paper's -Phi v'): in quadrature with what clamped grasps need
        "rate_only": kicked_decay(cfg, ClampedVFC(0.0, dt, k_v=K_W / OMEGA_1)),
        "paper": kicked_decay(cfg, VFC(cfg.vfc.lambda_, cfg.vfc.gain, cfg.vfc.sigma)),
    }


def _fmt(runs) -> str:
    return ", ".join(f"{k}: {r['rate']:.2f} 1/s, {r['at_0.3'] * 1e3:.3f} mm at 0.3 s" for k, r in runs.items())


def test_kick_decays_measurably_faster_with_the_law(runs) -> None:
    """Measured (seed 0): 2.06 1/s without (structural 1.04, the rest the chain's back-EMF),
    3.16 1/s with k_w = 5000 N/m; amplitude at 0.3 s 0.544 -> 0.334 mm (docs/vfc-clamped.md)."""
    none, law = runs["none"], runs["law"]
    assert law["amp"][0] == pytest.approx(none["amp"][0], rel=0.05)  # the same kick
    assert law["rate"] > 1.25 * none["rate"], _fmt(runs)
    assert law["rate"] - none["rate"] > 0.5, _fmt(runs)
    assert law["at_0.3"] < 0.75 * none["at_0.3"], _fmt(runs)
    assert law["peak_duty"] < 0.5  # far from saturation (the hold itself needs ~0.2)


def test_wrong_laws_do_not(runs) -> None:
    """The flipped sign grows the vibration; the dropped deflection term (rate feedback only)
    and the paper's eq. (52) at Section 7's gains stay near the uncontrolled decay."""
    none = runs["none"]
    assert runs["flipped"]["rate"] < 0.0, _fmt(runs)
    assert runs["flipped"]["at_0.3"] > none["at_0.3"], _fmt(runs)
    for name in ("rate_only", "paper"):
        r = runs[name]
        assert not (r["rate"] > 1.25 * none["rate"] and r["at_0.3"] < 0.75 * none["at_0.3"]), _fmt(runs)
        assert abs(r["rate"] - none["rate"]) < 0.5 * (runs["law"]["rate"] - none["rate"]), _fmt(runs)


def test_law_is_repeatable_across_noise_seeds(cfg, runs) -> None:
    dt = cfg.simulation.dt_s
    for seed in (1, 2):
        none = kicked_decay(cfg, None, seed=seed)
        law = kicked_decay(cfg, ClampedVFC(K_W, dt), seed=seed)
        assert law["rate"] > 1.25 * none["rate"], (seed, law["rate"], none["rate"])


def test_stuck_gears_leave_the_law_no_authority(cfg, runs) -> None:
    """On the exact emulator *with* its gear-train friction, the held arms' gears are stuck (the
    hold needs a few N m, the breakaway is 2-5.5 N m): the law's forces at omega_1 never break
    them away, so the kick decays as without it (measured 1.65 1/s both). A finding for the rig:
    the vibration law acts only on moving joints; here it is the structural and back-EMF damping
    alone. The frictionless runs above show the law itself works."""
    from sim_rig.truth import RigTruth

    dt = cfg.simulation.dt_s
    exact = RigTruth.from_config(cfg, 0, scale=0.0)
    none = kicked_decay(cfg, None, truth=exact)
    law = kicked_decay(cfg, ClampedVFC(K_W, dt), truth=exact)
    assert abs(law["rate"] - none["rate"]) < 0.25 * (runs["law"]["rate"] - runs["none"]["rate"]), (law, none)
