"""The daemon's timing: tick compute cost and loop lateness.

    python benchmarks/bench_daemon.py compute [--seconds S] [--json]
    python benchmarks/bench_daemon.py lateness [--seconds 300] [--rate 1000] [--backend sim|ni]
                                              [--daq grpc://127.0.0.1:PORT] [--json]

``compute``: estimation + both FATACs + VFC + safety + actuation per tick, no I/O
(``Daemon._compute``), from the daemon's own per-tick histogram, twice: in a lockstep run of the
config's trajectory on the in-process emulator (the emulator's step runs between ticks and
evicts the caches: the worst case, what the 1 kHz in-process set-up sees), and replaying that
run's recorded sensor frames with nothing between ticks (``compute_replayed``: what a loop
whose I/O is a short driver call sees). Both in one process, so their ratio is meaningful on a
noisy machine. The garbage collector is frozen and off, as in the wall-clock loop.
``lateness``: wake-up after each absolute deadline on the wall clock, with the telemetry process
running (an .rrd in a temporary directory): in-process emulator at 1 kHz, or the ni backend over
gRPC against ``coopbeam-rt emulator serve`` at the HIL rate. Reports p50/p99/p99.9/max,
overruns, and the real-time set-up that was in force (SCHED_FIFO needs the privilege).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from coopbeam_rt.daemon import Daemon, RunOptions
from coopbeam_rt.rt.realtime import collector_frozen

ROOT = Path(__file__).resolve().parents[1]


def _record_reads(d: Daemon, frames: list) -> None:
    """Keep a copy of what every HAL read returned (angles, deflection; the flags are quiet)."""
    read = d.hal.read

    def recording():
        f = read()
        frames.append((f.q.copy(), f.deflection))
        return f

    d.hal.read = recording


def _replay_reads(d: Daemon, frames: list) -> None:
    """Feed the recorded frames back in order; the emulator does not step (lockstep no-op)."""
    it = iter(frames)
    frame = d.hal.frame
    d.rig.step = lambda dt: None

    def replaying():
        q, deflection = next(it)
        frame.q[...] = q
        frame.deflection = deflection
        return frame

    d.hal.read = replaying


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("compute", "lateness"))
    ap.add_argument("--seconds", type=float, default=None)
    ap.add_argument("--rate", type=float, default=None)
    ap.add_argument("--backend", choices=("sim", "ni"), default="sim")
    ap.add_argument("--daq", default=None)
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "rig.yaml")
    ap.add_argument("--spin-us", type=float, default=None,
                    help="wall clock: spin this long before each deadline (default: the daemon's)")
    ap.add_argument("--telemetry", default="rrd", help="lateness: the telemetry sink (default rrd)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        if a.what == "compute":
            opts = RunOptions(a.config, trajectory="config", duration=a.seconds or 10.0, approach_s=0.5,
                              telemetry="off", out_dir=Path(tmp))
            frames: list = []
            d = Daemon(opts)
            replay = Daemon(opts)
            _record_reads(d, frames)
            # the collector as the wall-clock loop runs it (frozen, off), so a collection pause
            # of the lockstep emulator's garbage does not land in a tick
            with collector_frozen():
                s = d.run()
                _replay_reads(replay, frames)
                s["timing"]["compute_replayed"] = replay.run()["timing"]["compute"]
        else:
            opts = RunOptions(a.config, backend=a.backend, daq=a.daq, trajectory="hold",
                              duration=a.seconds or 300.0, approach_s=0.5, clock="wall",
                              rate_hz=a.rate, telemetry=a.telemetry, out_dir=Path(tmp))
            if a.spin_us is not None:
                opts.spin_s = a.spin_us * 1e-6
        if a.what != "compute":
            s = Daemon(opts).run()
    out = {"what": a.what, "final_state": s["final_state"], "faults": s["faults"], "ticks": s["ticks"],
           "rate_hz": s["rate_hz"], "backend": a.backend, **s["timing"],
           "telemetry": s.get("telemetry"), "realtime": s.get("realtime")}
    print(json.dumps(out, indent=2) if a.json else
          "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
