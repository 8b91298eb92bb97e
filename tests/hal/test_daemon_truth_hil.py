"""HIL: the daemon on the ni backend against an emulator server is scored, after its loop,
against the emulator's truth record fetched over the control channel; a DAQ server without the
control channel (as NI's own gRPC Device Server) gives no score and says why. Only 127.0.0.1."""

from __future__ import annotations

import numpy as np
import pytest
from hal_testing import CONFIG

from coopbeam_rt.daemon import Daemon, RunOptions

pytestmark = pytest.mark.hil  # the ni backend over gRPC against emulated DAQ servers started here


def _ni_run(tmp_path, cfg, port: int) -> tuple[Daemon, dict]:
    """A short hold at 100 Hz, the ni default (the stuck monitor trips after ~100 ticks of a held
    plant that does not move: this run has ~50; 50 Hz is below the gains' discrete-time limits
    and refused at configure)."""
    d = Daemon(RunOptions(CONFIG, backend="ni", daq=f"grpc://127.0.0.1:{port}", clock="wall", trajectory="hold",
                          rate_hz=100.0, duration=0.3, approach_s=0.2, telemetry="off", realtime=False,
                          out_dir=tmp_path), cfg)
    return d, d.run()


def test_a_hil_run_is_scored_over_the_control_channel(tmp_path, cfg, held_server):
    """The held-pose emulator in its own process (``emulator serve --plant held``): its truth
    is the held midpoint, X_d holds the start the daemon measured, so the score is exactly
    their difference, however noisy the sensors were. A FAULT (overruns on a busy machine)
    must not lose the score of what was tracked before it."""
    port, _ = held_server
    d, s = _ni_run(tmp_path, cfg, port)
    # the posted DI lines (e-stop, limits) are never used more than two periods old
    assert d.hal.posted_di and d.hal.di_max_age_s == pytest.approx(2.0 * d.dt)
    assert d.metrics.tracked > 0, s["faults"]  # the approach (10 ticks) ended
    assert s["rmse_true_source"] == f"emulator truth record over the control channel (127.0.0.1:{port})"
    held = np.array(cfg.simulation.initial_midpoint)
    start = np.array(d.trajectory.inner.sample_rows(0.0)[0])
    np.testing.assert_allclose(s["rmse_true_m_m_rad"], np.abs(held - start), rtol=1e-6, atol=1e-12)
    # scored on the emulator's grid (1 kHz, less where it slipped on a busy host: max_gap_s),
    # not on the loop's 100 Hz ticks
    span = d.metrics.window_end_s - d.metrics.track_from_s
    assert d.metrics.tracked < s["rmse_true_samples"] <= span / cfg.simulation.dt_s + 2
    assert cfg.simulation.dt_s * 0.5 < s["rmse_true_max_gap_s"] < span


def test_a_daq_server_without_the_control_channel_gives_no_truth_and_says_why(tmp_path, cfg):
    from sim_rig.daq.grpc import EmulatorServer
    from sim_rig.daq.grpc.server import _OPTIONS
    from sim_rig.daq.grpc.servicer import generic_handler

    class NiOnly(EmulatorServer):
        """NiDAQmx only, as NI's gRPC Device Server: no coopbeam.EmulatorControl."""

        def _start_sync(self) -> None:
            from concurrent import futures

            import grpc

            server = grpc.server(futures.ThreadPoolExecutor(max_workers=2), options=_OPTIONS)
            server.add_generic_rpc_handlers((generic_handler(self.servicer),))
            self._bind(server)
            server.start()
            self._server = server

    srv = NiOnly(cfg, plant="held")
    port = srv.start()
    try:
        d, s = _ni_run(tmp_path, cfg, port)
    finally:
        srv.stop()
    assert d.metrics.tracked > 0, s["faults"]
    assert "rmse_true_m_m_rad" not in s
    assert s["rmse_true_source"].startswith("none: the DAQ server at 127.0.0.1:") and "control channel" in s["rmse_true_source"]
