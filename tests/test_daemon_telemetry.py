"""The daemon's telemetry end to end: the loop writes rows into the ring, the separate telemetry
process writes a real Rerun recording that reads back with the entities and one row per tick;
killing that process mid-run does not stop or stall the run, and the lost rows are counted."""

from __future__ import annotations

import os
import signal
from collections import defaultdict
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader

from coopbeam_rt.daemon import Daemon, RunOptions

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"


def rows_per_entity(path: Path) -> dict[str, int]:
    counts: dict[str, int] = defaultdict(int)
    for ch in RrdReader(path).stream():
        if not ch.is_static:
            counts[ch.entity_path] += ch.to_record_batch().num_rows
    return counts


def test_run_writes_a_recording_with_every_tick(tmp_path):
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=0.3, approach_s=0.2, telemetry="rrd",
                          out_dir=tmp_path))
    s = d.run()
    assert s["final_state"] == "STOPPED", s["faults"]
    rrd = Path(s["run_dir"]) / "telemetry.rrd"
    counts = rows_per_entity(rrd)
    ticks = s["ticks"]
    assert s["telemetry"]["written"] == ticks and s["telemetry"]["dropped"] == 0
    for entity in ("/midpoint/x/desired", "/midpoint/x/actual", "/errors/y", "/joints/arm1/q1",
                   "/duty/arm2/motor3", "/beam/deflection", "/loop/compute_us", "/daemon/state"):
        assert counts[entity] == ticks, (entity, counts[entity], ticks)
    assert any("STOPPING" in e or "events" in e for e in counts), counts.keys()


def test_killing_the_telemetry_process_does_not_stop_the_run(tmp_path):
    # longer than the ring (8192 rows = 8.2 s at 1 kHz) so the undrained ring must overflow
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=9.0, approach_s=0.2, telemetry="rrd",
                          out_dir=tmp_path))
    orig = d.controller.update
    killed = []

    def step(t, *a, **k):
        if t >= 0.3 and not killed:
            os.kill(d.telemetry.proc.pid, signal.SIGKILL)
            killed.append(t)
        return orig(t, *a, **k)

    d.controller.update = step
    s = d.run()
    assert killed
    assert s["final_state"] == "STOPPED", s["faults"]
    assert s["ticks"] > 9000  # the whole run happened
    tel = s["telemetry"]
    assert tel["written"] + tel["dropped"] == s["ticks"]
    assert tel["dropped"] > 0  # the ring filled once nobody drained it, and says so
