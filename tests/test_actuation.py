"""The drive model's loop path (duty_rows, floats) is the same law as duty (numpy)."""

from __future__ import annotations

import math

import numpy as np

from coopbeam_rt.control.actuation import DriveModel

DRIVE = DriveModel(resistance=2.1, torque_constant=0.0185, back_emf_constant=0.0185, gear_ratio=139.0,
                   supply_voltage=12.0, duty_limit=0.95)


def test_duty_rows_equals_duty_including_saturation():
    rng = np.random.default_rng(5)
    tau = rng.normal(size=(2, 3)) * 15.0  # some beyond the stall torque: saturated
    speed = rng.normal(size=(2, 3)) * 2.0
    ref = DRIVE.duty(tau, speed)
    out = np.array(DRIVE.duty_rows(tau.tolist(), speed.tolist()))
    np.testing.assert_allclose(out, ref, rtol=1e-14, atol=0)
    assert np.any(np.abs(ref) == 0.95) and np.any(np.abs(ref) < 0.95)


def test_duty_sign_and_back_emf_feed_forward():
    zero = [[0.0] * 3] * 2
    d = np.array(DRIVE.duty_rows([[1.0, 0.0, 0.0], [0.0] * 3], zero))
    assert d[0, 0] > 0 and d[0, 1] == 0.0
    assert math.isclose(d[0, 0], 1.0 / DRIVE.stall_torque, rel_tol=1e-12)
    v = np.array(DRIVE.duty_rows(zero, [[0.0, 1.0, 0.0], [0.0] * 3]))
    assert math.isclose(v[0, 1], DRIVE.back_emf_constant * DRIVE.gear_ratio / DRIVE.supply_voltage, rel_tol=1e-12)


def test_a_nan_torque_stays_nan_for_the_safety_monitor():
    """Saturation must not turn a NaN into a full-scale duty."""
    d = np.array(DRIVE.duty_rows([[math.nan, 0.0, 0.0], [0.0] * 3], [[0.0] * 3] * 2))
    assert math.isnan(d[0, 0])
    assert np.isnan(DRIVE.duty(np.array([math.nan]), np.zeros(1))[0])
