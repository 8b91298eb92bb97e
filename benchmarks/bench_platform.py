"""The machine's own timing floor: how long a SCHED_FIFO thread that never sleeps is kept off
its CPU (hypervisor steal, SMIs, kernel work), which no loop on this machine can do better than.

    python benchmarks/bench_platform.py [--seconds 30] [--cpu N] [--json]

A tight loop on the loop's CPU (the daemon's default: the last allowed one) reads the monotonic
clock and histograms the gap between successive reads (1 us bins). On bare metal with an RT
kernel the largest gap is a few us; a gap of G us here means any loop tick that straddles it is
G us late or longer, whatever its code. Run it beside ``bench_daemon.py lateness`` to compare
the loop's lateness with the floor measured in the same period (ratios, not absolutes).
Reports the gap percentiles and max, the count (and rate) of gaps over 20, 50 and 250 us, and
the steal time the kernel accounted to the machine in the meantime (/proc/stat).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import time

import numpy as np


def _steal_ticks() -> int | None:
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8])  # cpu user nice system idle iowait irq softirq steal
    except (OSError, IndexError, ValueError):
        return None


def measure(seconds: float, cpu: int | None) -> dict:
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    fifo = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    except (PermissionError, OSError):
        fifo = False
    gc.disable()
    hist = np.zeros(100_001, dtype=np.int64)  # 1 us bins up to 100 ms, then overflow
    counts = [0] * len(hist)  # filled as a list (no numpy call in the spin), folded in after
    steal0, t_wall0 = _steal_ticks(), time.monotonic()
    clock = time.perf_counter
    end = clock() + seconds
    prev = clock()
    biggest = 0.0
    n = 0
    top = len(counts) - 1
    while True:
        now = clock()
        g = now - prev
        prev = now
        k = int(g * 1e6)
        counts[k if k < top else top] += 1
        if g > biggest:
            biggest = g
        n += 1
        if now > end:
            break
    steal1, elapsed = _steal_ticks(), time.monotonic() - t_wall0
    gc.enable()
    hist[:] = counts
    c = np.cumsum(hist)

    def pct(p: float) -> float:
        return float(np.searchsorted(c, p / 100.0 * n) + 1)

    over = {f"gaps_over_{u}us": int(hist[u:].sum()) for u in (20, 50, 250)}
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    return {
        "seconds": elapsed, "cpu": cpu, "sched_fifo": fifo, "samples": n,
        "gap_p99_99_us": pct(99.99), "gap_p99_999_us": pct(99.999), "gap_max_us": biggest * 1e6,
        **over, **{k.replace("gaps_over", "per_s_over"): v / elapsed for k, v in over.items()},
        "steal_s": None if steal0 is None or steal1 is None else (steal1 - steal0) / hz,
        "loadavg": os.getloadavg(),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to run on (default: the last allowed)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    cpu = a.cpu if a.cpu is not None else max(os.sched_getaffinity(0))
    out = measure(a.seconds, cpu)
    print(json.dumps(out, indent=2) if a.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
