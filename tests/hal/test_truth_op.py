"""The control channel's ``truth`` op through a real gRPC server on 127.0.0.1 (the held-pose
emulator: its truth is the held pose's forward kinematics, a known constant), and its client
``ControlClient.truth``: windows on the host's monotonic clock, pages, stride, empty and evicted
windows, bad requests."""

from __future__ import annotations

import time

import grpc
import numpy as np
import pytest

from hal.emulator_control import TRUTH_COLUMNS, ControlClient
from sim_rig.daq.grpc import EmulatorServer, control
from sim_rig.truth_record import COLUMNS, TruthRecord


@pytest.fixture(scope="module")
def served(cfg):
    srv = EmulatorServer(cfg, plant="held")
    port = srv.start()
    ctl = ControlClient(f"127.0.0.1:{port}", timeout_s=5.0)
    try:
        yield srv, ctl
    finally:
        ctl.close()
        srv.stop()


def test_the_wire_columns_are_the_records():
    assert TRUTH_COLUMNS == COLUMNS


def test_a_window_of_the_held_pose_is_its_true_midpoint_on_the_monotonic_clock(served, cfg):
    srv, ctl = served
    t0 = time.monotonic()
    assert srv.emulator.wait_ticks(50)
    t1 = time.monotonic()
    got = ctl.truth(t0, t1)
    assert got.status == "ok" and got.dt_s == srv.emulator.dt_s
    assert 40 <= len(got.t_s) <= 1.5 * (t1 - t0) / got.dt_s + 2  # one row per period, no more
    assert got.t_s[0] >= t0 and got.t_s[-1] <= t1 and np.all(np.diff(got.t_s) > 0)
    np.testing.assert_allclose(got.midpoint, np.tile(cfg.simulation.initial_midpoint, (len(got.t_s), 1)),
                               atol=1e-9)  # FK of the held pose = the IK's input
    assert np.all(got.w_mid_m == 0.0) and np.all(got.w_gauge_m == 0.0)


def test_a_set_pose_changes_the_recorded_truth(served, cfg):
    srv, ctl = served
    q0 = srv.emulator.plant.q.copy()
    try:
        q = q0.copy()
        q[0, 0] += 0.01
        q[1, 0] += 0.01
        ctl.set_pose(q)
        t0 = time.monotonic()
        srv.emulator.wait_ticks(5)
        got = ctl.truth(t0, time.monotonic())
        assert len(got.t_s) and not np.allclose(got.midpoint[-1], cfg.simulation.initial_midpoint, atol=1e-4)
    finally:
        ctl.set_pose(q0)


def test_pages_and_stride_return_every_row_once(served, monkeypatch):
    srv, ctl = served
    t0 = time.monotonic()
    assert srv.emulator.wait_ticks(60)
    t1 = time.monotonic()
    whole = srv.emulator.truth.window(t0, t1).rows
    monkeypatch.setattr(control, "TRUTH_PAGE_ROWS", 7)  # the server's page: many pages
    got = ctl.truth(t0, t1)
    np.testing.assert_array_equal(got.t_s, whole[:, 0])
    strided = ctl.truth(t0, t1, stride=5)
    np.testing.assert_array_equal(strided.t_s, whole[::5, 0])
    capped = ctl.truth(t0, t1, max_rows=10)  # decimated to at most 10 rows, evenly
    assert 1 <= len(capped.t_s) <= 10 and capped.stride == -(-len(whole) // 10)
    assert capped.window_rows == len(whole)


def test_a_future_window_is_empty_and_an_overwritten_one_says_evicted(served):
    srv, ctl = served
    now = time.monotonic()
    future = ctl.truth(now + 100.0, now + 200.0)
    assert future.status == "empty" and len(future.t_s) == 0
    small = TruthRecord(20)  # a tiny record, overwritten within 20 periods
    real, srv.emulator.truth = srv.emulator.truth, small
    try:
        t0 = time.monotonic()
        srv.emulator.wait_ticks(5)
        t_mid = time.monotonic()
        srv.emulator.wait_ticks(60)
        gone = ctl.truth(t0, t_mid)
        assert gone.status == "evicted" and len(gone.t_s) == 0
        part = ctl.truth(t0, time.monotonic())
        assert part.status == "partial" and 0 < len(part.t_s) <= 20
    finally:
        srv.emulator.truth = real


@pytest.mark.parametrize("req", [{}, {"from_s": 1.0}, {"from_s": 2.0, "to_s": 1.0},
                                 {"from_s": "x", "to_s": 1.0}, {"from_s": 0.0, "to_s": 1.0, "stride": 0},
                                 {"from_s": float("nan"), "to_s": 1.0}])
def test_bad_requests_are_invalid_argument(served, req):
    _, ctl = served
    with pytest.raises(grpc.RpcError) as err:
        ctl.call("truth", **req)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT


def test_a_plant_without_truth_records_nothing(cfg):
    from sim_rig.daq.grpc import EmulatorProcess, HeldPose
    from sim_rig.daq.harness import Harness

    emu = EmulatorProcess(Harness.from_config(cfg), HeldPose(np.zeros((2, 3))))  # no midpoint_of
    emu.step()
    assert len(emu.truth) == 0


def test_a_ten_minute_window_comes_whole_in_pages_under_grpcs_message_limit(served):
    """600 s at 1 kHz: 600 001 rows, 28.8 MB; every reply stays under gRPC's default 4 MB (the
    client uses the default), so paging is what makes it work; decimated on request."""
    srv, ctl = served
    rec = TruthRecord.for_period(1e-3)  # the default span (15 min)
    n = 600_001
    base = time.monotonic() - 700.0  # in the past: the emulator's own rows follow, in order
    rec._buf[:n, 0] = base + 1e-3 * np.arange(n)
    rec._buf[:n, 1] = np.arange(n)
    rec._n = n
    real, srv.emulator.truth = srv.emulator.truth, rec
    try:
        whole = ctl.truth(base, base + 600.0)
        assert whole.status == "ok" and len(whole.t_s) == n
        np.testing.assert_array_equal(whole.midpoint[:, 0], np.arange(n))
        thin = ctl.truth(base, base + 600.0, max_rows=200_000)
        assert thin.stride == 4 and len(thin.t_s) == -(-n // 4) <= 200_000
        np.testing.assert_array_equal(thin.midpoint[:, 0], np.arange(0, n, 4))
    finally:
        srv.emulator.truth = real
