"""The daemon's safety paths on the in-process emulator (lockstep): every fault of issue 5
item 6 ends with safe outputs and its reason in the summary; the e-stop acts on the tick that
first reads it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from coopbeam_rt.daemon import Daemon, RunOptions

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"
T_FAULT = 0.1


def run_with(faults, **kw) -> tuple[Daemon, dict]:
    opts = RunOptions(RIG, trajectory="hold", duration=0.5, approach_s=0.3, faults=faults, **kw)
    d = Daemon(opts)
    return d, d.run()


def assert_safe(d: Daemon) -> None:
    """After the run: the emulator's drivers put out nothing, whatever the HAL last wrote."""
    v = d.rig.step()
    assert np.all(v == 0.0), v


def test_estop_reaches_safe_outputs_within_one_tick():
    d, s = run_with([{"kind": "estop_press", "at_s": T_FAULT}])
    assert s["final_state"] == "ESTOP"
    assert any("e-stop" in f for f in s["faults"])
    (tr,) = [t for t in s["transitions"] if t["to"] == "ESTOP"]
    assert T_FAULT <= tr["t"] <= T_FAULT + d.dt + 1e-9  # the first tick that reads it
    assert_safe(d)


@pytest.mark.parametrize("fault, reason", [
    ({"kind": "limit_stuck", "manipulator": 1, "joint": 2, "end": "max", "state": "tripped"}, "limit max of arm 1 joint 2"),
    ({"kind": "limit_open_wire", "manipulator": 2, "joint": 1, "end": "min"}, "limit min of arm 2 joint 1"),
    ({"kind": "hall_open_wire", "manipulator": 2, "joint": 3}, "Hall sensor arm 2 joint 3 in its diagnostic zone"),
    ({"kind": "hall_noisy", "manipulator": 1, "joint": 1, "noise_v": 0.5}, "jumped"),
    ({"kind": "strain_saturation", "rail": "high"}, "strain amplifier saturated"),
    ({"kind": "daq_removed", "device": "Dev2"}, "-200045"),
])
def test_each_fault_ends_safe_with_its_reason(fault, reason):
    d, s = run_with([{**fault, "at_s": T_FAULT}])
    assert s["final_state"] == "FAULT", s["faults"]
    assert any(reason in f for f in s["faults"]), s["faults"]
    (tr,) = [t for t in s["transitions"] if t["to"] == "FAULT"]
    assert tr["t"] >= T_FAULT - 1e-9
    assert_safe(d)


def test_non_finite_control_value_faults(monkeypatch):
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=0.3, approach_s=0.2))
    orig = d.controller.update  # the loop's call: torques as rows of floats

    def poisoned(*a, **k):
        tau = orig(*a, **k)
        if a[0] >= T_FAULT:
            tau = [(tau[0][0], math.nan, tau[0][2]), tau[1]]
        return tau

    monkeypatch.setattr(d.controller, "update", poisoned)
    s = d.run()
    assert s["final_state"] == "FAULT" and any("non-finite" in f for f in s["faults"])
    assert_safe(d)


def test_weight_norm_bound_faults():
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=0.3, approach_s=0.2))
    d.monitors.weight_norm_limit = 1e-9  # any adaptation at all exceeds it
    s = d.run()
    assert s["final_state"] == "FAULT" and any("weight norm" in f for f in s["faults"])
    assert_safe(d)


def test_estop_pressed_at_start_refuses_to_start():
    d, s = run_with([{"kind": "estop_press", "at_s": 0.0}])
    assert s["final_state"] != "RUNNING" and s["ticks"] == 0
    assert any("e-stop" in f for f in s["faults"])


def test_overrun_watchdog_stops_the_rig():
    """Ticks that take 5x the period on the wall clock: after max_consecutive_overruns the
    watchdog latches FAULT and the outputs go safe."""
    import time as _time

    d = Daemon(RunOptions(RIG, trajectory="hold", duration=2.0, approach_s=0.2, clock="wall",
                          rate_hz=500, realtime=False, max_consecutive_overruns=5))
    orig = d.controller.update

    def slow(t, *a, **k):
        if t >= 0.1:
            _time.sleep(0.01)
        return orig(t, *a, **k)

    d.controller.update = slow
    s = d.run()
    assert s["final_state"] == "FAULT"
    assert any("watchdog" in f and "overruns" in f for f in s["faults"]), s["faults"]
    assert s["timing"]["overruns"] >= 5
    assert_safe(d)


def test_an_io_stall_stops_the_rig_with_its_reason():
    """A HAL read that hangs for 10 periods and then returns: FAULT naming the stall, safe
    outputs (a read that never returns is the gRPC deadline's / DAQmx timeout's job, a HAL
    fault, and systemd's WatchdogSec's beyond that)."""
    import time as _time

    d = Daemon(RunOptions(RIG, trajectory="hold", duration=2.0, approach_s=0.2, clock="wall",
                          rate_hz=500, realtime=False, io_stall_s=0.01))
    orig, calls = d.hal.read, [0]

    def hangs_once():
        calls[0] += 1
        if calls[0] == 60:
            _time.sleep(0.02)
        return orig()

    d.hal.read = hangs_once
    s = d.run()
    assert s["final_state"] == "FAULT"
    assert any(f.startswith("I/O stall") for f in s["faults"]), s["faults"]
    assert 55 <= s["ticks"] <= 60
    assert_safe(d)
