"""WallClock on simulated time (an injected clock and sleep, no wall-clock limits): deadlines are
absolute, "skip" drops the missed ticks and realigns to the grid, "catch_up" runs them back to
back, every tick gets one lateness sample (on an overrun, against the missed deadline, the same
in both policies), and the overrun counters count and reset. Also LockstepClock."""

from __future__ import annotations

import random

import pytest

from coopbeam_rt.loop import LockstepClock, TimingStats, WallClock

T = 1e-3  # 1 kHz
EPOCH = 1000.0  # the simulated monotonic clock's reading at start (not 0: t_0 must be used)
READ_S = 1e-9  # each clock reading takes this long (so a spin always ends)


class FakeTime:
    """A monotonic clock that moves only when read, slept on or worked on."""

    def __init__(self, oversleep=lambda: 0.0, read_s: float = READ_S) -> None:
        self.t = EPOCH
        self.t0 = EPOCH  # the clock's start() reading, kept here: a buggy clock may move its own
        self.oversleep = oversleep
        self.read_s = read_s
        self.sleeps: list[float] = []

    def clock(self) -> float:
        self.t += self.read_s
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0
        self.sleeps.append(s)
        self.t += s + self.oversleep()

    def work(self, s: float) -> None:
        self.t += s


def make(policy: str = "skip", spin_s: float = 0.0, oversleep=lambda: 0.0, read_s: float = READ_S):
    ft = FakeTime(oversleep, read_s)
    clock = WallClock(T, policy, spin_s=spin_s, clock=ft.clock, sleep=ft.sleep)
    clock.start()
    ft.t0 = clock.t0
    return ft, clock, TimingStats()


def run(ft, clock, stats, work: list[float]) -> list[tuple[float, float]]:
    """One tick per entry: work for that long, then wait. (scheduled t, time since start())
    of each tick started by wait_next."""
    out = []
    for w in work:
        ft.work(w)
        clock.wait_next(stats)
        out.append((clock.t, ft.t - ft.t0))
    return out


def test_deadlines_are_absolute_no_drift_over_10000_jittery_ticks():
    """Work up to half a period and sleeps that overrun by up to 0.3 periods: every tick still
    starts within the jitter of t_0 + k T. A deadline relative to the last wake-up (or to the
    end of the work) drifts by the mean jitter every tick, ~1.5 s after 10 000 ticks."""
    rng = random.Random(1)
    ft, clock, stats = make(oversleep=lambda: rng.uniform(0.0, 0.3 * T))
    n = 10_000
    ticks = run(ft, clock, stats, [rng.uniform(0.0, 0.5 * T) for _ in range(n)])
    worst = max(abs(wall - (k + 1) * T) for k, (_, wall) in enumerate(ticks))
    assert worst <= 0.3 * T + 1e-6, worst
    assert [t for t, _ in ticks] == [(k + 1) * T for k in range(n)]
    assert stats.overruns == 0 and stats.skipped == 0 and stats.lateness.n == n
    assert ticks[-1][1] == pytest.approx(n * T, abs=0.3 * T + 1e-6)


def test_spin_sleeps_short_of_the_deadline_and_spins_onto_it():
    """spin_s = 0.2 T and sleeps that overrun by up to 0.1 T: the sleep ends before the
    deadline, the spin lands on it (lateness ~ one clock reading, not the sleep's jitter)."""
    rng = random.Random(2)
    ft, clock, stats = make(spin_s=0.2 * T, oversleep=lambda: rng.uniform(0.0, 0.1 * T), read_s=1e-6)
    run(ft, clock, stats, [0.3 * T] * 200)
    assert all(s == pytest.approx(0.5 * T, abs=5e-6) for s in ft.sleeps)  # 1 - 0.3 - 0.2
    assert stats.lateness.n == 200 and stats.lateness.max <= 1e-6 + 1e-12


@pytest.mark.parametrize("w, dropped", [(1.2, 1), (2.3, 2), (3.5, 3), (10.9, 10)])
def test_skip_drops_the_missed_ticks_and_realigns_to_the_next_future_deadline(w, dropped):
    """Tick 5 (started on time at 5 T) works w periods: the deadlines at or before 5 T + w T are
    dropped and the loop resumes on the next grid deadline, on time."""
    ft, clock, stats = make("skip")
    work = [0.1 * T] * 5 + [w * T] + [0.1 * T] * 5
    ticks = run(ft, clock, stats, work)
    assert ticks[4][0] == pytest.approx(5 * T)
    t_next, wall_next = ticks[5]
    assert t_next == pytest.approx((6 + dropped) * T)  # the first grid point after 5 T + w T
    assert (5 + w) * T < t_next <= (6 + w) * T
    assert wall_next == pytest.approx(t_next, abs=1e-8)  # woken on the grid, not w T after
    assert stats.skipped == dropped and stats.overruns == 1
    assert [t for t, _ in ticks[6:]] == pytest.approx([(6 + dropped + k + 1) * T for k in range(5)])
    assert stats.lateness.n == len(work)  # one sample per tick, the overrun's included
    assert stats.lateness.max == pytest.approx((w - 1) * T, abs=1e-8)  # against the missed deadline


def test_catch_up_runs_the_missed_ticks_back_to_back():
    """Tick 5 works 3.5 periods: ticks 6, 7 and 8 start at once (no sleep), each late against its
    own deadline (2.5, 1.5, 0.5 T); tick 9 waits for its deadline again. Nothing is skipped."""
    ft, clock, stats = make("catch_up")
    run(ft, clock, stats, [0.1 * T] * 5)
    sleeps_before = len(ft.sleeps)
    ticks = run(ft, clock, stats, [3.5 * T, 0.0, 0.0])
    assert len(ft.sleeps) == sleeps_before  # back to back
    assert [t for t, _ in ticks] == pytest.approx([6 * T, 7 * T, 8 * T])
    assert all(wall == pytest.approx(8.5 * T, abs=1e-8) for _, wall in ticks)
    assert stats.lateness.last == pytest.approx(0.5 * T, abs=1e-8)
    assert stats.lateness.max == pytest.approx(2.5 * T, abs=1e-8)
    assert stats.overruns == 3 and stats.consecutive_overruns == 3 and stats.skipped == 0
    (t9, wall9), = run(ft, clock, stats, [0.0])
    assert t9 == pytest.approx(9 * T) and wall9 == pytest.approx(9 * T, abs=1e-8)
    assert stats.consecutive_overruns == 0 and stats.max_consecutive_overruns == 3
    assert stats.lateness.n == 9


@pytest.mark.parametrize("policy", ["skip", "catch_up"])
def test_both_policies_record_the_overrun_lateness_against_the_missed_deadline(policy):
    """The same long tick gives the same worst lateness and one sample per tick in either
    policy (skip used to record only the wake-up after realigning: the worst tick was lost)."""
    ft, clock, stats = make(policy)
    run(ft, clock, stats, [0.2 * T] * 10 + [4.25 * T] + [0.0] * 10)
    assert stats.lateness.n == 21
    assert stats.lateness.max == pytest.approx(3.25 * T, abs=1e-8)
    assert stats.lateness.percentile(100) == pytest.approx(3.25 * T, abs=1e-8)


def test_overrun_counters_count_bursts_and_reset_on_a_deadline_met():
    """skip: each tick of a burst of 1.5 T ticks overruns (it starts on the grid, ends past the
    next deadline); the first tick that meets its deadline resets consecutive_overruns."""
    ft, clock, stats = make("skip")
    seen = []
    for w in [0.1] * 3 + [1.5] * 4 + [0.1] * 2 + [1.5] * 2 + [0.1]:
        run(ft, clock, stats, [w * T])
        seen.append((stats.overruns, stats.consecutive_overruns, stats.max_consecutive_overruns))
    assert seen == [(0, 0, 0)] * 3 + [(1, 1, 1), (2, 2, 2), (3, 3, 3), (4, 4, 4)] + \
        [(4, 0, 4)] * 2 + [(5, 1, 4), (6, 2, 4), (6, 0, 4)]
    assert stats.skipped == 6
    assert stats.summary()["max_consecutive_overruns"] == 4 and stats.summary()["skipped_ticks"] == 6


def test_on_time_is_not_an_overrun_and_start_restarts_the_grid():
    ft, clock, stats = make("skip")
    ft.work(T - 2 * READ_S)  # wait_next's reading of the clock lands just before the deadline
    clock.wait_next(stats)
    assert stats.overruns == 0 and clock.t == pytest.approx(T)
    ft.work(5 * T)
    clock.start()  # a new run: k = 0 and t_0 = now, nothing of the old grid is kept
    assert clock.t == 0.0
    run(ft, clock, stats, [0.5 * T])
    assert stats.overruns == 0 and clock.t == pytest.approx(T)
    assert ft.t - clock.t0 == pytest.approx(T, abs=1e-8)  # the new t_0


def test_unknown_overrun_policy_is_refused():
    with pytest.raises(ValueError, match="skip.*catch_up"):
        WallClock(T, "drop")


def test_lockstep_advances_the_emulator_one_period_per_tick():
    steps: list[float] = []
    clock, stats = LockstepClock(T, steps.append), TimingStats()
    clock.start()
    for _ in range(5):
        clock.wait_next(stats)
    assert steps == [T] * 5 and clock.t == pytest.approx(5 * T)
    assert stats.lateness.n == 5 and stats.lateness.max == 0.0 and stats.overruns == 0
