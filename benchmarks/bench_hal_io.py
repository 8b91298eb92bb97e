"""One HAL I/O round (read everything, write everything, both devices): sim vs ni over gRPC.

    python benchmarks/bench_hal_io.py [--json] [--rounds N] [--rate HZ] [--server sync|aio]
                                      [--concurrency call|device|none] [--writes confirmed|posted]
                                      [--command varying|constant] [--pin] [--only sim|ni]

- ``sim``: SimIO in-process on a Harness (the emulated USB-6211 tasks), back to back.
- ``ni``: NiIO with ``daq=grpc://127.0.0.1:PORT`` through the unmodified nidaqmx package
  against the emulated DAQ server (``python -m coopbeam_rt.cli.emulator serve``) in its own
  process, paced at ``--rate`` rounds per second (a loop sleeps between ticks; 0 = back to
  back), the GC frozen and disabled as the daemon's loop runs it.

Each round sends a different command (slow sinusoids per joint, signs change now and then), so
the AO and counter writes happen every round and the DO writes when a direction changes.
"RPCs per round" is counted twice: by the backend (``RigIO.calls``) and by the server (the
control channel's per-method counts), which must agree.

Beside the round, the same run times the bare RPC round trip (the control channel's
``{"op": "ping"}``, one unary call, paced and timed like the rounds, before and after them) and
reports CPU per round on each side: the client's ``time.process_time`` and the server's
user + system time from /proc, the latter also split into what the emulator's own 1 kHz thread
costs with no client at all (measured for 2 s before the rounds) and the rest (the RPCs).

Targets (issue 10 item 4): sim median <= 20 us; ni median <= 2.5 ms and p99 <= 5 ms at 100 Hz
(``--only ni --rate 100``). Wall-clock numbers on a shared machine: compare medians and read
p99 with the machine's load in mind; the CPU per round is far less sensitive to it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from coopbeam_rt.configuration import load_config  # noqa: E402
from coopbeam_rt.rt.realtime import collector_frozen  # noqa: E402
from hal.frame import Command  # noqa: E402

TARGETS = {"sim": {"median_us": 20.0}, "ni": {"median_us": 2500.0, "p99_us": 5000.0}}


def _stats(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "p999_us": float(np.percentile(us, 99.9)), "max_us": float(us.max()), "n": int(us.size)}


#: ``--command constant``: the command stops changing (a held pose): k is frozen at 0
_CONSTANT = False


def _command(k: int, c: Command) -> None:
    t = 0.0 if _CONSTANT else k * 0.004
    c.duty[:] = 0.6 * np.sin(0.7 * t + np.arange(6).reshape(2, 3))


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc), s."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _paced(n: int, rate_hz: float, before, timed) -> np.ndarray:
    """``n`` calls of ``timed()`` (each after an untimed ``before(k)``), paced at ``rate_hz``
    (a sleep to the next absolute deadline; 0: back to back) with the collector frozen as in the
    loop; their durations in ns."""
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    period = int(1e9 / rate_hz) if rate_hz > 0 else 0
    with collector_frozen():
        nxt = clock()
        for k in range(n):
            before(k)
            t0 = clock()
            timed()
            out[k] = clock() - t0
            if period:
                nxt += period
                delay = nxt - clock()
                if delay > 0:
                    time.sleep(delay / 1e9)
                else:
                    nxt = clock()
    return out


def _rounds(io, n: int, rate_hz: float, warmup: int = 200) -> np.ndarray:
    c = Command()
    for k in range(warmup):
        _command(k, c)
        io.read()
        io.write(c)

    def round_trip() -> None:
        io.read()
        io.write(c)

    return _paced(n, rate_hz, lambda k: _command(warmup + k, c), round_trip)


def _pings(ctl, n: int, rate_hz: float) -> np.ndarray:
    """The bare RPC round trip: one unary call of the control channel (``ping``), paced and
    timed as the rounds are."""
    return _paced(n, rate_hz, lambda k: None, lambda: ctl.call("ping"))


def bench_sim(cfg, rounds: int) -> dict:
    from hal.backends.sim import SimIO
    from sim_rig.daq.harness import Harness

    rig = Harness.from_config(cfg)
    from sim_rig.daq.grpc import held_pose

    rig.sense(held_pose(cfg), 0.0)
    io = SimIO(cfg, rig.system).configure()
    io.activate()
    c0 = io.calls
    ns = _rounds(io, rounds, 0.0)
    calls = (io.calls - c0) / (rounds + 200)
    io.close()
    return {"backend": "sim", **_stats(ns), "calls_per_round": calls}


def _start_server(args) -> tuple[subprocess.Popen, int]:
    cmd = [sys.executable, "-m", "coopbeam_rt.cli.emulator", "serve", "--port", "0", "--server", args.server,
           "--plant", args.plant, "--config", str(args.config)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    m = re.search(r"grpc://[^:]+:(\d+)", line)
    if m is None:
        p.kill()
        raise SystemExit(f"the emulator did not start: {line!r}")
    if args.pin:
        os.sched_setaffinity(p.pid, {1})
    return p, int(m.group(1))


def bench_ni(cfg, args) -> dict:
    from hal.backends.ni import NiIO
    from hal.emulator_control import ControlClient

    if args.pin:
        os.sched_setaffinity(0, {0})
    p, port = _start_server(args)
    try:
        ctl = ControlClient(f"127.0.0.1:{port}")
        for _ in range(50):
            ctl.call("ping")
        # the emulator's own thread (steps the plant every dt) with no client calls
        idle_s, idle_cpu0 = time.perf_counter(), _proc_cpu_s(p.pid)
        time.sleep(2.0)
        idle_cpu_per_s = (_proc_cpu_s(p.pid) - idle_cpu0) / (time.perf_counter() - idle_s)
        n_ping = max(200, args.rounds // 3)
        ping_ns = [_pings(ctl, n_ping // 2, args.rate)]
        kw = {"writes": args.writes} if args.writes else {}
        io = NiIO(cfg, daq=f"grpc://127.0.0.1:{port}", concurrency=args.concurrency, **kw)
        t0 = time.perf_counter()
        io.configure()
        t_open = time.perf_counter() - t0
        io.activate()
        n_setup = ctl.stats()["rpc_count"]
        c0 = io.calls
        cpu_c0, cpu_s0, wall0 = time.process_time(), _proc_cpu_s(p.pid), time.perf_counter()
        ns = _rounds(io, args.rounds, args.rate)
        if hasattr(io, "wait_posted"):
            io.wait_posted()  # the last round's posted writes are part of its cost
        cpu_c, cpu_s = time.process_time() - cpu_c0, _proc_cpu_s(p.pid) - cpu_s0
        wall = time.perf_counter() - wall0
        stats = ctl.stats()
        total = args.rounds + 200
        per_method = {k: v for k, v in stats["rpc_counts"].items()}
        calls = (io.calls - c0) / (args.rounds + 200)
        io.close()
        ping_ns.append(_pings(ctl, n_ping - n_ping // 2, args.rate))
        ctl.close()
        rpcs = (stats["rpc_count"] - n_setup - 1) / total  # -1: the stats call itself
    finally:
        p.send_signal(2)
        try:
            p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
    return {"backend": "ni", "transport": "grpc", "server": args.server, "plant": args.plant, "concurrency": args.concurrency,
            "writes": io.writes, "command": args.command, "rate_hz": args.rate, "pinned": bool(args.pin), **_stats(ns),
            "calls_per_round": calls, "rpcs_per_round_server": rpcs,
            "configure_s": t_open, "client_cpu_us_per_round": cpu_c / args.rounds * 1e6,
            # the CPU counters cover the timed rounds only, not the warm-up (divided by the
            # warm-up too, as before, they read ~10 % low)
            "server_cpu_us_per_round": cpu_s / args.rounds * 1e6,
            "server_idle_cpu_us_per_s": idle_cpu_per_s * 1e6,
            "server_rpc_cpu_us_per_round": (cpu_s - idle_cpu_per_s * wall) / args.rounds * 1e6,
            "bare_rpc": {k: v for k, v in _stats(np.concatenate(ping_ns)).items()},
            "rpc_counts": per_method}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print JSON only")
    ap.add_argument("--rounds", type=int, default=3000, help="timed rounds per backend")
    ap.add_argument("--rate", type=float, default=250.0, help="ni rounds per second (0: back to back)")
    ap.add_argument("--server", choices=("sync", "aio"), default="sync")
    ap.add_argument("--concurrency", choices=("call", "device", "none"), default="call")
    ap.add_argument("--plant", choices=("held", "rig"), default="held",
                    help="the emulator's plant: held joints (default: the I/O path alone) or the full rig")
    ap.add_argument("--writes", choices=("confirmed", "posted"), default=None,
                    help="NiIO writes: wait for each result or post them (collected next call); "
                         "default: NiIO's default (posted)")
    ap.add_argument("--command", choices=("varying", "constant"), default="varying",
                    help="a new command every round (default: every output written every round) or "
                         "one constant command (what is unchanged is not rewritten: the reads only)")
    ap.add_argument("--pin", action="store_true", help="client on CPU 0, server on CPU 1")
    ap.add_argument("--only", choices=("sim", "ni"), default=None)
    ap.add_argument("--config", type=Path, default=ROOT / "config" / "rig.yaml")
    args = ap.parse_args(argv)
    global _CONSTANT
    _CONSTANT = args.command == "constant"
    cfg = load_config(args.config)
    load0 = os.getloadavg()[0]
    results = []
    if args.only in (None, "sim"):
        results.append(bench_sim(cfg, max(args.rounds, 5000)))
    if args.only in (None, "ni"):
        results.append(bench_ni(cfg, args))
    for r in results:
        t = TARGETS[r["backend"]]
        r["meets_target"] = all(r[k] <= v for k, v in t.items())
    out = {"machine": {"python": platform.python_version(), "cpus": os.cpu_count(),
                       "platform": platform.platform(), "loadavg_1min_before": load0,
                       "loadavg_1min_after": os.getloadavg()[0]}, "results": results}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"HAL I/O round, both devices (python {platform.python_version()}, {os.cpu_count()} CPUs, "
          f"load average {out['machine']['loadavg_1min_before']:.2f} -> {out['machine']['loadavg_1min_after']:.2f})")
    for r in results:
        extra = ""
        if r["backend"] == "ni":
            extra = (f"  [{r['server']} server ({r['plant']} plant), concurrency {r['concurrency']}, {r['writes']} writes, {r['rate_hz']:g} Hz"
                     f"{', pinned' if r['pinned'] else ''}; server counted {r['rpcs_per_round_server']:.2f} RPCs/round; "
                     f"CPU/round client {r['client_cpu_us_per_round']:.0f} us, server "
                     f"{r['server_cpu_us_per_round']:.0f} us (of which RPCs {r['server_rpc_cpu_us_per_round']:.0f} us; "
                     f"the emulator thread alone {r['server_idle_cpu_us_per_s'] / 1e3:.0f} ms/s)]\n"
                     f"       bare RPC (ping), same run: median {r['bare_rpc']['median_us']:8.1f} us  "
                     f"p99 {r['bare_rpc']['p99_us']:8.1f} us")
        print(f"  {r['backend']:4s} median {r['median_us']:8.1f} us  p99 {r['p99_us']:8.1f} us  "
              f"max {r['max_us']:8.1f} us  calls/round {r['calls_per_round']:.2f}  "
              f"target {'met' if r['meets_target'] else 'MISSED'}{extra}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
