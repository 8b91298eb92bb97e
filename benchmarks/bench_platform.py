"""The machine's own timing floor: how long a SCHED_FIFO thread that never sleeps is kept off
its CPU (hypervisor steal, SMIs, kernel work), which no loop on this machine can do better than.

    python benchmarks/bench_platform.py [--seconds 30] [--cpu N] [--work-us 48] [--json]

A tight loop on the loop's CPU (the daemon's default: the last allowed one) reads the monotonic
clock and histograms the gap between successive reads (1 us bins). On bare metal with an RT
kernel the largest gap is a few us; a gap of G us here means any loop tick that straddles it is
G us late or longer, whatever its code. Run it beside ``bench_daemon.py lateness`` to compare
the loop's lateness with the floor measured in the same period (ratios, not absolutes).
Reports the gap percentiles and max, the count (and rate) of gaps over 20, 50 and 250 us, and
the steal time the kernel accounted to the machine in the meantime (/proc/stat).

``fixed_work``: the same thread then runs one fixed piece of pure-Python float work, calibrated
to take about ``--work-us`` (the tick compute's median), back to back for a third of
``--seconds``, and reports its median, p99 and p99.9. Its code never changes, so its tail is the
machine's alone (preemption, and a neighbour on the sibling hyperthread or the host slowing it):
the floor for ``bench_daemon.py compute``'s p99 at that median.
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


def _work(n: int) -> float:
    """A fixed amount of float arithmetic in the interpreter (what a tick's compute mostly is)."""
    a, b = 0.5, 0.25
    for k in range(n):
        a = a * 0.999 + b * 1e-3
        b = b * 0.998 + a * 2e-3
    return a + b


def fixed_work(seconds: float, work_us: float) -> dict:
    """Median / p99 / p99.9 of back-to-back runs of one fixed ``_work`` (calibrated here to about
    ``work_us``), on the CPU and scheduling ``measure`` set up."""
    clock = time.perf_counter
    n = 200
    while True:  # calibrate: the iteration count for about work_us
        t0 = clock()
        _work(n)
        dt = clock() - t0
        if dt > 200e-6:
            break
        n *= 2
    n = max(1, int(n * work_us * 1e-6 / dt))
    gc.disable()
    times = []
    end = clock() + seconds
    while clock() < end:
        t0 = clock()
        _work(n)
        times.append(clock() - t0)
    gc.enable()
    t = np.array(times[10:]) * 1e6  # the first few warm the caches
    med, p99, p999 = (float(np.percentile(t, q)) for q in (50, 99, 99.9))
    return {"iterations": n, "runs": len(t), "median_us": med, "p99_us": p99, "p99_9_us": p999,
            "max_us": float(t.max()), "p99_over_median": p99 / med}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--cpu", type=int, default=None, help="CPU to run on (default: the last allowed)")
    ap.add_argument("--work-us", type=float, default=48.0,
                    help="fixed_work: the size of the fixed work, us (default 48: the tick compute's median)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    cpu = a.cpu if a.cpu is not None else max(os.sched_getaffinity(0))
    out = measure(a.seconds, cpu)
    out["fixed_work"] = fixed_work(a.seconds / 3, a.work_us)
    print(json.dumps(out, indent=2) if a.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
