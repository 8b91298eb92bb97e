"""The wall-clock loop runs with the garbage collector frozen and off (rt.realtime), so a tick
must leave no reference cycle behind: each would stay in memory until the process ends (and,
under mlockall, in locked memory). Checked on whole runs, emulator and telemetry ring included:
with the collector off during the run, a collection afterwards must find nothing to free."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest

from coopbeam_rt.daemon import Daemon, RunOptions

RIG = Path(__file__).resolve().parents[1] / "config" / "rig.yaml"


def run_with_the_collector_off(d: Daemon) -> tuple[dict, int]:
    """(the run's summary, the objects a collection after it finds unreachable)."""
    gc.collect()
    gc.disable()
    try:
        s = d.run()
        return s, gc.collect()
    finally:
        gc.enable()


@pytest.mark.parametrize("telemetry", ["off", "rrd"])
def test_a_run_leaves_no_reference_cycles(tmp_path, telemetry):
    d = Daemon(RunOptions(RIG, trajectory="config", duration=1.0, approach_s=0.2, telemetry=telemetry,
                          out_dir=tmp_path))
    s, unreachable = run_with_the_collector_off(d)
    assert s["final_state"] == "STOPPED" and s["ticks"] > 1000
    assert unreachable == 0, f"{unreachable} objects in reference cycles after {s['ticks']} ticks"


def test_the_check_sees_a_cycle_made_per_tick(tmp_path):
    """The same check on a tick that builds one cycle (a list holding itself): it must fail."""
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=0.3, approach_s=0.1, out_dir=tmp_path))
    orig = d._compute

    def leaky(*a):
        x: list = []
        x.append(x)
        return orig(*a)

    d._compute = leaky
    s, unreachable = run_with_the_collector_off(d)
    assert unreachable >= s["ticks"]
