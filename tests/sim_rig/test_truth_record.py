"""The emulator's truth record: bounded, wraps around oldest-first, answers windows (and says
when a window's start was evicted); the in-process rig records one row per step on its clock."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim_rig.truth_record import COLUMNS, TruthRecord

ROOT = Path(__file__).resolve().parents[2]


def filled(capacity: int, n: int, dt: float = 0.001) -> TruthRecord:
    rec = TruthRecord(capacity)
    for k in range(n):
        t = k * dt
        rec.append(t, 10.0 + k, 20.0 + k, 30.0 + k, 40.0 + k, 50.0 + k)
    return rec


def test_memory_is_fixed_by_the_span_and_rate():
    rec = TruthRecord.for_period(1e-3, span_s=300.0)
    assert rec.capacity == 300_001
    assert rec.nbytes == rec.capacity * len(COLUMNS) * 8  # 14.4 MB for 5 min at 1 kHz
    before = rec.nbytes
    for k in range(2 * rec.capacity // 1000):
        rec.append(k * 1e-3, 0, 0, 0, 0, 0)
    assert rec.nbytes == before


def test_before_wrapping_every_row_is_kept_in_order():
    rec = filled(10, 7)
    w = rec.window(-1.0, 1.0)
    assert len(rec) == 7 and rec.evicted == 0 and w.complete
    np.testing.assert_array_equal(w.rows[:, 1], 10.0 + np.arange(7))
    assert rec.span() == (0.0, pytest.approx(0.006))


def test_wrap_around_keeps_the_newest_capacity_rows_oldest_first():
    rec = filled(10, 25)
    assert len(rec) == 10 and rec.evicted == 15
    w = rec.window(-1.0, 1.0)
    np.testing.assert_array_equal(w.rows[:, 1], 10.0 + np.arange(15, 25))
    assert np.all(np.diff(w.rows[:, 0]) > 0)
    assert not w.complete  # the window asked from -1 s: its start is gone
    assert w.oldest_s == pytest.approx(0.015) and w.newest_s == pytest.approx(0.024)
    for k, col in enumerate(COLUMNS[1:], start=1):  # every column travels with its stamp
        np.testing.assert_array_equal(w.rows[:, k], 10.0 * k + np.arange(15, 25))


@pytest.mark.parametrize("n", [25, 30])  # the split point inside and on the buffer's edge
def test_windows_across_the_split_point_are_inclusive_and_contiguous(n):
    rec = filled(10, n)
    lo, hi = (n - 8) * 0.001, (n - 3) * 0.001  # rows n-8 .. n-3, inclusive both ends
    w = rec.window(lo, hi)
    np.testing.assert_array_equal(w.rows[:, 1], 10.0 + np.arange(n - 8, n - 2))
    assert w.complete and w.total == 6


def test_stride_takes_every_kth_row_from_the_first():
    rec = filled(100, 50)
    w = rec.window(0.010, 0.030, stride=4)
    np.testing.assert_array_equal(w.rows[:, 1], 10.0 + np.arange(10, 31, 4))
    assert w.total == 21 and w.stride == 4


def test_empty_and_evicted_windows_say_so():
    rec = filled(10, 25)
    future = rec.window(1.0, 2.0)
    assert future.rows.shape == (0, len(COLUMNS)) and future.complete  # nothing there yet
    gone = rec.window(0.0, 0.010)
    assert gone.rows.shape[0] == 0 and not gone.complete  # it was there, and was overwritten
    empty = TruthRecord(4).window(0.0, 1.0)
    assert empty.rows.shape == (0, len(COLUMNS)) and empty.complete and math.isnan(empty.oldest_s)


def test_a_query_is_a_copy():
    rec = filled(10, 5)
    w = rec.window(0.0, 1.0)
    rec.append(1.0, 99, 99, 99, 99, 99)
    rec.clear()
    assert w.rows[0, 1] == 10.0 and len(rec) == 0


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError):
        TruthRecord(1)
    with pytest.raises(ValueError):
        TruthRecord.for_period(0.0)
    with pytest.raises(ValueError):
        filled(4, 2).window(0.0, 1.0, stride=0)


def test_the_in_process_rig_records_each_step_on_its_plant_clock():
    from coopbeam_rt.configuration import load_config
    from sim_rig.rig import EmulatedRig

    rig = EmulatedRig(load_config(ROOT / "config" / "rig.yaml"), seed=1)
    assert len(rig.truth) == 1  # the reset's state, current from t = 0
    for _ in range(5):
        rig.step(rig.dt)
    w = rig.truth.window(-1.0, 1.0)
    np.testing.assert_allclose(w.rows[:, 0], rig.dt * np.arange(6), atol=1e-12)
    np.testing.assert_array_equal(w.rows[-1, 1:4], rig.plant.midpoint())
    assert w.rows[-1, 4] == rig.plant.deflection(0.0) and w.rows[-1, 5] == rig.plant.deflection(rig.gauge_x)
    rig.reset()  # a new timeline
    assert len(rig.truth) == 1 and rig.truth.span() == (0.0, 0.0)
