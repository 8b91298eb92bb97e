"""The daemon's running-sum metrics equal the batch metrics over the stored series."""

from __future__ import annotations

import math

import numpy as np

from coopbeam_rt.run_metrics import RunMetrics
from coopbeam_rt.simulation.metrics import rms, rmse


def test_running_sums_equal_batch_rmse_after_the_approach():
    rng = np.random.default_rng(2)
    n, dt, approach = 3000, 1e-3, 0.5
    t = np.arange(n) * dt
    x_des = rng.normal(size=(n, 3))
    est = x_des + rng.normal(size=(n, 3)) * [1e-3, 2e-3, 3e-3]
    est[t < approach] += 1.0  # big errors during the approach: must not count
    defl = rng.normal(size=n) * 1e-4
    m = RunMetrics(track_from_s=approach)
    for k in range(n):
        m.add(t[k], x_des[k], est[k], defl[k])
    track = t >= approach
    np.testing.assert_allclose(m.rmse, rmse(est[track], x_des[track]), rtol=1e-9)
    assert m.last_t == t[-1] and m.window_end_s == t[-1]  # the truth score's window ends there
    assert m.ticks == n and m.tracked == int(track.sum())
    assert math.isclose(m.deflection_rms, rms(defl), rel_tol=1e-9)
    assert m.deflection_peak == np.abs(defl).max()


def test_no_tracked_tick_gives_nan():
    m = RunMetrics(track_from_s=1.0)
    m.add(0.0, [0.0] * 3, [1.0] * 3, 0.0)
    assert all(math.isnan(v) for v in m.rmse) and m.tracked == 0
    m.add(1.0, [0.0] * 3, [1.0] * 3, 0.0)
    assert m.rmse == [1.0, 1.0, 1.0] and m.last_t == 1.0


def test_unscored_ticks_leave_the_window():
    """The daemon scores only while RUNNING: the ramp-down's ticks (scored=False) add nothing to
    the RMSE and do not move the window's end; they still count for the deflection."""
    m = RunMetrics(track_from_s=0.0)
    m.add(0.0, [0.0] * 3, [1.0] * 3, 0.0)
    m.add(1.0, [0.0] * 3, [1.0] * 3, 0.0)
    m.add(2.0, [0.0] * 3, [5.0] * 3, 1e-3, scored=False)  # a large ramp-down error: not counted
    assert m.rmse == [1.0, 1.0, 1.0] and m.tracked == 2
    assert m.window_end_s == 1.0 and m.last_t == 2.0 and m.ticks == 3
    assert m.deflection_peak == 1e-3
