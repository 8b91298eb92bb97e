"""Histogram and TimingStats: percentiles against numpy's on known data, constant memory however
many samples, the overflow bin, and the documented summary fields."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from coopbeam_rt.loop import Histogram, TimingStats

BIN = 1e-6
PS = (0, 0.1, 1, 10, 50, 90, 99, 99.9, 99.99, 100)


def filled(x: np.ndarray) -> Histogram:
    h = Histogram()
    for v in x.tolist():
        h.add(v)
    return h


def lateness_like(n: int, seed: int = 0) -> np.ndarray:
    """A loop's lateness: most a few us, a long tail to ~ms (lognormal)."""
    return np.random.default_rng(seed).lognormal(np.log(5e-6), 1.2, n)


@pytest.mark.parametrize("x", [
    lateness_like(50_000),
    np.arange(1, 1001) * 1e-5,  # sparse: 10 us apart, samples on bin edges, the max at 10 ms
    np.array([3e-6]),
    np.array([7e-6, 2e-6, 7e-6, 5e-6]),
], ids=["lognormal", "sparse-on-edges", "one", "four"])
def test_percentiles_are_numpys_rounded_up_to_the_bin(x):
    """Never below numpy's inverted_cdf percentile (the ceil(p n / 100)-th sample), at most one
    bin above it."""
    h = filled(x)
    for p in PS:
        ref = float(np.percentile(x, p, method="inverted_cdf"))
        got = h.percentile(p)
        assert ref - 1e-12 <= got <= ref + BIN * (1 + 1e-6), (p, got, ref)


def test_percentiles_match_numpys_default_within_one_bin_on_dense_data():
    x = lateness_like(200_000, seed=1)
    h = filled(x)
    for p in (1, 10, 25, 50, 75, 90, 95, 99):
        assert abs(h.percentile(p) - np.percentile(x, p)) <= BIN, p
    assert h.n == x.size and h.max == x.max() and h.sum == pytest.approx(x.sum(), rel=1e-12)


def test_values_past_the_last_bin_report_the_exact_max():
    x = np.concatenate([np.full(98, 4e-6), [0.02, 0.5]])  # 20 ms and 0.5 s: the overflow bin
    h = filled(x)
    assert h.counts[-1] == 2 and h.max == 0.5
    assert h.percentile(99.5) == 0.5 and h.percentile(100) == 0.5
    assert h.percentile(50) == pytest.approx(5e-6)  # 4 us lands in [4, 5) us
    s = h.summary_us()
    assert s["max_us"] == pytest.approx(5e5) and s["p99_9_us"] == pytest.approx(5e5)


def test_memory_is_constant_whatever_the_number_of_samples():
    """Fixed bins: 200 000 samples (overflow and negative ones too) allocate nothing that stays,
    and the counts array is the same one, of the same size."""
    h = Histogram()
    counts = h.counts
    x = np.concatenate([lateness_like(199_000), np.full(500, 1.0), np.full(500, -1e-6)]).tolist()
    h.add(1e-6)  # warm up (first-call allocations)
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        for v in x:
            h.add(v)
        h.percentile(99)
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 4096, after - before  # a list of the samples would be > 1.6 MB
    assert h.counts is counts and h.counts.shape == (10_001,) and h.counts.sum() == h.n == 200_001
    assert all(isinstance(v, (int, float)) for k, v in vars(h).items() if k != "counts")


def test_empty_histogram():
    h = Histogram()
    assert np.isnan(h.percentile(50)) and h.summary_us() == {"n": 0}


def test_histogram_summary_fields_are_the_documented_ones_in_us():
    x = lateness_like(10_000, seed=3)
    h = filled(x)
    s = h.summary_us()
    assert set(s) == {"n", "mean_us", "p50_us", "p99_us", "p99_9_us", "max_us"}
    assert s["n"] == x.size
    assert s["mean_us"] == pytest.approx(1e6 * x.mean(), rel=1e-9)
    for key, p in (("p50_us", 50), ("p99_us", 99), ("p99_9_us", 99.9)):
        assert s[key] == pytest.approx(1e6 * h.percentile(p), rel=1e-12)
    assert s["max_us"] == pytest.approx(1e6 * x.max(), rel=1e-12)
    assert s["p50_us"] <= s["p99_us"] <= s["p99_9_us"] <= s["max_us"]


def test_timing_stats_summary_has_the_documented_fields():
    st = TimingStats()
    for k in range(100):
        st.lateness.add(k * 1e-6)
        st.compute.add(50e-6)
        st.io.add(20e-6)
    st.overrun()
    st.overrun()
    st.consecutive_overruns = 0
    st.overrun()
    st.skipped = 4
    s = st.summary()
    assert set(s) == {"lateness", "compute", "io", "overruns", "skipped_ticks", "max_consecutive_overruns"}
    assert s["overruns"] == 3 and s["max_consecutive_overruns"] == 2 and s["skipped_ticks"] == 4
    assert s["lateness"]["n"] == 100 and s["compute"]["p50_us"] == pytest.approx(50.0)  # capped at the max
    st.emulator.add(1e-4)  # only once the in-process emulator was timed
    assert set(st.summary()) - set(s) == {"emulator"} and st.summary()["emulator"]["n"] == 1
