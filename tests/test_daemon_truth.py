"""The daemon scores the run against the emulator's truth record after the loop, never reading
the plant in the loop (DESIGN "Dependency direction"): lockstep on the in-process rig's record;
a local NI rig has none. (HIL over the control channel: tests/hal/test_daemon_truth_hil.py.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.configuration import load_config
from coopbeam_rt.daemon import Daemon, RunOptions
from coopbeam_rt.simulation.metrics import rmse

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


def test_lockstep_scores_the_truth_without_reading_the_plant_in_the_loop(tmp_path, cfg):
    d = Daemon(RunOptions(RIG, trajectory="circle", duration=0.5, approach_s=0.2, telemetry="off",
                          out_dir=tmp_path), cfg)
    plant = d.rig.plant
    in_loop = [False]
    reads_in_loop = []
    real_midpoint = plant.midpoint

    def midpoint():
        if in_loop[0]:
            reads_in_loop.append(True)
            raise AssertionError("the daemon read the plant's truth in the loop")
        return real_midpoint()

    plant.midpoint = midpoint
    loop = d._loop

    def watched_loop():
        in_loop[0] = True
        try:
            loop()
        finally:
            in_loop[0] = False

    d._loop = watched_loop
    # the reference: the true pose as the old per-tick read saw it, from the record's own rows
    s = d.run()
    assert reads_in_loop == [] and s["final_state"] == "STOPPED", s["faults"]
    assert s["rmse_true_source"] == "in-process emulator record"
    rows = d.rig.truth.window(-1.0, 1e9).rows
    tau, mid = rows[:, 0], rows[:, 1:4]
    track = (tau >= 0.2 - 1e-9) & (tau <= d.metrics.window_end_s + 1e-9)
    # the window is the tracked trajectory: it ends where the trajectory does, not after the ramp
    assert d._duration() - d.dt < d.metrics.window_end_s <= d._duration() < d.metrics.last_t
    dur = d._duration()
    xd = np.array([d.trajectory.sample_rows(min(v, dur))[0] for v in tau[track]])
    np.testing.assert_allclose(s["rmse_true_m_m_rad"], rmse(mid[track], xd), rtol=1e-12)
    assert s["rmse_true_samples"] == d.metrics.tracked  # one truth row per scored tick
    assert all(v > 0 for v in s["rmse_true_m_m_rad"][:2])  # a moving beam is never exactly on X_d


def test_a_local_ni_rig_has_no_truth(tmp_path, cfg):
    d = Daemon.__new__(Daemon)  # only the scoring step: no HAL opened
    from coopbeam_rt.run_metrics import RunMetrics

    d.metrics = RunMetrics(track_from_s=0.0)
    d.metrics.add(0.0, [0.0] * 3, [0.0] * 3, 0.0)
    d._t_start, d.rig = 0.0, None
    d.hal = type("LocalNi", (), {"grpc_target": None})()
    score, source = d._truth_score()
    assert score is None and source == "none: a real rig (local NI-DAQmx) has no truth record"
