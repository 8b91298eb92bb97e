"""Scoring against the truth record (coopbeam_rt.truth_scoring): exact on a known trajectory,
the window as RunMetrics's, a one-period misalignment bounded by the reported bound, and no
score (with a reason) when the record does not cover the window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from coopbeam_rt.control import trajectory as traj
from coopbeam_rt.truth_scoring import score_truth

CIRCLE = traj.circle((0.58, 0.20), 0.10, 2.0, 0.1)
H = 1e-3  # the emulator's period
T_START = 12345.678  # the loop's start on the record's (monotonic) clock
FROM, TO = 1.0, 3.0


def x_des(tau: float):
    return CIRCLE.sample_rows(tau)[0]


def stamps(t0: float = 0.0, t1: float = 4.0, h: float = H) -> np.ndarray:
    return T_START + np.arange(int(round((t1 - t0) / h)) + 1) * h + t0


def truth_on(t: np.ndarray, shift_s: float = 0.0, offset=(0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([x_des(v - T_START + shift_s) for v in t]) + np.asarray(offset)


def test_a_truth_equal_to_x_d_scores_zero():
    t = stamps()
    s = score_truth(t, truth_on(t), x_des, T_START, FROM, TO, period_s=H)
    assert s.reason is None
    np.testing.assert_allclose(s.rmse, [0.0, 0.0, 0.0], atol=1e-15)
    assert s.samples == int(round((TO - FROM) / H)) + 1  # both ends inclusive, as RunMetrics


def test_a_constant_offset_scores_exactly_the_offset():
    t = stamps()
    off = (2e-3, -3e-3, 0.05)
    s = score_truth(t, truth_on(t, offset=off), x_des, T_START, FROM, TO, period_s=H)
    np.testing.assert_allclose(s.rmse, np.abs(off), rtol=1e-12)


def test_only_the_window_counts():
    t = stamps()
    x = truth_on(t)
    tau = t - T_START
    x[tau < FROM - 1e-6] += 1.0  # the approach: must not count
    x[tau > TO + 1e-6] -= 1.0  # after the last scored tick: must not count
    s = score_truth(t, x, x_des, T_START, FROM, TO, period_s=H)
    np.testing.assert_allclose(s.rmse, [0.0, 0.0, 0.0], atol=1e-15)


def test_a_one_period_misalignment_is_within_the_reported_bound():
    """Stamps one period late (the worst the emulator's stamping can be): the score moves off 0
    by about |X_d'| h, and never beyond the bound the score reports."""
    t = stamps()
    s = score_truth(t, truth_on(t, shift_s=-H), x_des, T_START, FROM, TO, period_s=H)
    speed = 0.10 * 2 * math.pi / 2.0  # the circle's speed, m/s
    bx, by, bth = s.alignment_bound
    assert bx == pytest.approx(speed * H, rel=1e-3) and by == pytest.approx(speed * H, rel=1e-3)
    assert bth == pytest.approx(0.0, abs=1e-15)  # theta constant on the circle
    assert 0.5 * speed * H < s.rmse[0] <= bx and 0.5 * speed * H < s.rmse[1] <= by
    # ... while a stamp error of one period on the *trajectory's* start (t_start off by h)
    # is the same thing seen from the other side: bounded the same way
    s2 = score_truth(t, truth_on(t), x_des, T_START + H, FROM, TO, period_s=H)
    assert s2.rmse[0] <= s2.alignment_bound[0] and s2.rmse[0] > 0.5 * speed * H


def test_a_record_that_misses_either_end_of_the_window_gives_no_score():
    t = stamps(t0=1.5)  # the start evicted
    s = score_truth(t, truth_on(t), x_des, T_START, FROM, TO, period_s=H)
    assert s.rmse is None and "covers" in s.reason, s.reason
    t = stamps(t1=2.0)  # the plant stopped recording
    s = score_truth(t, truth_on(t), x_des, T_START, FROM, TO, period_s=H)
    assert s.rmse is None and "covers" in s.reason, s.reason
    t = stamps(t0=1.0 + 0.5 * H)  # within a period of the end: fine (a coarser grid)
    assert score_truth(t, truth_on(t), x_des, T_START, FROM, TO, period_s=H).rmse is not None


def test_no_samples_no_window_or_non_finite_truth_give_no_score():
    t = stamps()
    assert "no sample" in score_truth(t, truth_on(t), x_des, T_START + 100, FROM, TO, period_s=H).reason
    assert "no tracked window" in score_truth(t, truth_on(t), x_des, T_START, FROM, FROM - H, period_s=H).reason
    x = truth_on(t)
    x[2000, 1] = np.nan
    assert "non-finite" in score_truth(t, x, x_des, T_START, FROM, TO, period_s=H).reason
    empty = score_truth(np.zeros(0), np.zeros((0, 3)), x_des, T_START, FROM, TO, period_s=H)
    assert empty.rmse is None and empty.samples == 0
