"""The fixed-rate loop's clocks and its timing statistics.

``WallClock`` keeps absolute deadlines on the monotonic clock (t_k = t_0 + k T, so errors never
accumulate) and sleeps to each; its overrun policy is ros2_control's ``overruns.manage``: "skip"
drops the missed deadlines and resumes on the next future one, "catch_up" runs the missed ticks
back to back. ``LockstepClock`` advances a virtual time (and the emulator) by exactly one period
per tick: deterministic and faster than real time.

``TimingStats`` keeps fixed-bin histograms (no allocation per tick) and answers percentiles, so
a five-minute run's timing is reported without logging each tick.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

# histogram bins: 0..10 ms in 1 us steps, then an overflow bin (values in seconds)
_BIN_S = 1e-6
_NBINS = 10_000


class Histogram:
    def __init__(self) -> None:
        self.counts = np.zeros(_NBINS + 1, dtype=np.int64)
        self.n = 0
        self.max = 0.0
        self.sum = 0.0
        self.last = 0.0

    def add(self, x: float) -> None:
        self.last = x
        k = int(x / _BIN_S)
        self.counts[k if 0 <= k < _NBINS else (_NBINS if k >= _NBINS else 0)] += 1
        self.n += 1
        self.sum += x
        if x > self.max:
            self.max = x

    def percentile(self, p: float) -> float:
        """Upper edge of the bin holding the p-th percentile (s); exact to 1 us."""
        if self.n == 0:
            return float("nan")
        c = np.cumsum(self.counts)
        k = int(np.searchsorted(c, p / 100.0 * self.n))
        return self.max if k >= _NBINS else (k + 1) * _BIN_S

    def summary_us(self) -> dict:
        if self.n == 0:
            return {"n": 0}
        return {"n": self.n, "mean_us": 1e6 * self.sum / self.n, "p50_us": 1e6 * self.percentile(50),
                "p99_us": 1e6 * self.percentile(99), "p99_9_us": 1e6 * self.percentile(99.9),
                "max_us": 1e6 * self.max}


class TimingStats:
    def __init__(self) -> None:
        self.lateness = Histogram()  # wake-up after the deadline
        self.compute = Histogram()  # estimation + control + safety + actuation
        self.io = Histogram()  # HAL read + write
        self.emulator = Histogram()  # the in-process emulator's step on the wall clock (sim only)
        self.overruns = 0
        self.consecutive_overruns = 0
        self.max_consecutive_overruns = 0
        self.skipped = 0

    def summary(self) -> dict:
        out = {"lateness": self.lateness.summary_us(), "compute": self.compute.summary_us(),
               "io": self.io.summary_us(), "overruns": self.overruns, "skipped_ticks": self.skipped,
               "max_consecutive_overruns": self.max_consecutive_overruns}
        if self.emulator.n:
            out["emulator"] = self.emulator.summary_us()
        return out


class WallClock:
    """Absolute deadlines on time.monotonic; sleep, then spin the last ``spin_s`` for accuracy."""

    def __init__(self, period: float, overrun: str = "skip", spin_s: float = 0.0) -> None:
        if overrun not in ("skip", "catch_up"):
            raise ValueError(f"overrun policy must be 'skip' or 'catch_up', got {overrun!r}")
        self.period = period
        self.overrun = overrun
        self.spin_s = spin_s
        self.t0 = time.monotonic()
        self.k = 0
        self.deadline = self.t0

    def now(self) -> float:
        return time.monotonic() - self.t0

    def start(self) -> None:
        self.t0 = time.monotonic()
        self.k = 0
        self.deadline = self.t0

    def wait_next(self, stats: TimingStats) -> None:
        """Sleep to the next deadline; record lateness and overruns."""
        self.k += 1
        self.deadline = self.t0 + self.k * self.period
        now = time.monotonic()
        if now > self.deadline:  # the tick's work ran past the deadline: an overrun
            stats.overruns += 1
            stats.consecutive_overruns += 1
            stats.max_consecutive_overruns = max(stats.max_consecutive_overruns, stats.consecutive_overruns)
            if self.overrun == "skip":
                missed = int((now - self.deadline) / self.period) + 1
                stats.skipped += missed
                self.k += missed
                self.deadline = self.t0 + self.k * self.period
            else:
                stats.lateness.add(now - self.deadline)
                return
        else:
            stats.consecutive_overruns = 0
        wake = self.deadline - self.spin_s
        delay = wake - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        while time.monotonic() < self.deadline:
            pass
        stats.lateness.add(time.monotonic() - self.deadline)

    @property
    def t(self) -> float:
        """Scheduled time of the current tick (s since start)."""
        return self.k * self.period


class LockstepClock:
    """Virtual time: each tick advances ``advance(period)`` (the emulator) and nothing sleeps."""

    def __init__(self, period: float, advance: Callable[[float], object]) -> None:
        self.period = period
        self.advance = advance
        self.k = 0

    def start(self) -> None:
        self.k = 0

    def wait_next(self, stats: TimingStats) -> None:
        self.advance(self.period)
        self.k += 1
        stats.lateness.add(0.0)

    @property
    def t(self) -> float:
        return self.k * self.period
