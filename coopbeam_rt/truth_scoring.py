"""Scoring a run against the emulator's truth record, after the loop has ended.

DESIGN: the daemon never reads the plant's truth while it runs. While it runs it keeps only
what it knows anyway: ``t_start``, the loop's start on the clock the emulator stamps its record
with, and the trajectory X_d, a deterministic function of trajectory time. After the loop (the
outputs safe) it fetches the emulator's truth rows (t_i, X_i) for the run's window and scores

    e_i = X_i - X_d(min(t_i - t_start, t_end_plan))       (x m, y m, theta rad)

over the samples whose trajectory time t_i - t_start lies in the same window the estimate's
RMSE uses (``RunMetrics``: from ``track_from_s``, the end of the approach, to the last tick the
loop scored, the STOPPING ramp included with X_d held at its end), in lockstep and in HIL alike.

Time alignment. A row stamped t_i is the plant state the sensor pins show from t_i until the
next row, t_i + h (h: the emulator's period). In lockstep the stamps are the loop's virtual
time itself, so sample i *is* tick i's state and the score equals the old per-tick one to
rounding. In HIL the stamp is ``time.monotonic()`` just after the emulator put the state on
the pins; the state was integrated to the end of its period, so the instant it describes is
at most one period h before its stamp (the step's compute time and a late wake-up: a catch-up
step is stamped when it finishes), and X_d is compared at the stamp: a residual offset
delta_i in [0, h]. Shifting X_d by delta_i changes each error by |X_d(tau_i) - X_d(tau_i -
delta_i)| <= h max|X_d'|, and the RMSE is a norm over the samples, so by the triangle
inequality the score moves by at most the RMS of those changes: at most
``alignment_bound`` = max_i |X_d(tau_i) - X_d(tau_i - h)| per coordinate (for a smooth X_d,
h max|X_d'|: 0.31 mm in x and y for the paper's circle, 0.1 m at pi rad/s, with h = 1 ms;
0 in theta, which the circle holds constant). The score reports that bound beside itself.
The loop's own sample times do not enter: the truth is scored on the emulator's grid.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["TruthScore", "score_truth"]

#: slack on the window's ends for stamps that went through a sum of periods (lockstep's
#: plant time accumulates dt; the loop's tick time is k dt): far below any period
STAMP_TOLERANCE_S = 1e-9


@dataclass(frozen=True)
class TruthScore:
    """The result: ``rmse`` (x, y, theta) or None with ``reason`` why there is none."""

    rmse: Optional[list[float]]
    samples: int
    reason: Optional[str] = None
    alignment_bound: list[float] = field(default_factory=lambda: [math.nan] * 3)
    max_gap_s: float = math.nan  # the longest time between two scored rows (a late emulator)


def score_truth(t_s: np.ndarray, midpoint: np.ndarray, x_des: Callable[[float], Sequence[float]],
                t_start: float, track_from_s: float, track_to_s: float, period_s: float,
                tolerance_s: float = STAMP_TOLERANCE_S,
                record_span: Optional[tuple[float, float]] = None) -> TruthScore:
    """RMSE of the true ``midpoint`` rows (n, 3), stamped ``t_s`` (n,) on the record's clock,
    against ``x_des(tau)`` (X_d at trajectory time tau, the caller's hold after the plan's end
    included) with tau = t - ``t_start``, over ``track_from_s <= tau <= track_to_s``.

    ``record_span``: (oldest, newest) stamp the record held when it was asked (default: the
    first and last of ``t_s``). Each row holds until the next, so the window is covered when a
    row was current at its start (oldest <= start) and the record went on to its end (newest
    >= end), each to within one period ``period_s``; a real-time emulator that slipped leaves
    gaps inside (``max_gap_s``) but its held state is still the truth across them. No score
    (``rmse`` None, ``reason`` says why) when the window is not covered (evicted, the emulator
    restarted, or the plant stopped recording), has no row, or has a non-finite pose."""
    t_s = np.asarray(t_s, dtype=float).reshape(-1)
    midpoint = np.asarray(midpoint, dtype=float).reshape(-1, 3)
    if len(t_s) != len(midpoint):
        raise ValueError(f"{len(t_s)} stamps for {len(midpoint)} poses")
    if not track_to_s >= track_from_s:
        return TruthScore(None, 0, f"no tracked window (the loop scored no tick after the approach, "
                          f"{track_from_s:g} s)")
    if record_span is None:
        record_span = (float(t_s[0]), float(t_s[-1])) if len(t_s) else (math.nan, math.nan)
    tau = t_s - t_start
    sel = (tau >= track_from_s - tolerance_s) & (tau <= track_to_s + tolerance_s)
    n = int(sel.sum())
    if n == 0:
        return TruthScore(None, 0, f"the truth record has no sample in the window "
                          f"[{track_from_s:.6g}, {track_to_s:.6g}] s of trajectory time")
    tau, x = tau[sel], midpoint[sel]
    slack = period_s + tolerance_s
    first, last = record_span[0] - t_start, record_span[1] - t_start
    if not (first <= track_from_s + slack and last >= track_to_s - slack):
        return TruthScore(None, n, f"the truth record covers [{first:.6g}, {last:.6g}] s, not all of the window "
                          f"[{track_from_s:.6g}, {track_to_s:.6g}] s (evicted, the emulator restarted, or the "
                          "plant stopped recording)")
    if not np.isfinite(x).all():
        return TruthScore(None, n, "the truth record has non-finite poses in the window")
    xd = np.array([x_des(float(v))[:3] for v in tau], dtype=float)
    xd_early = np.array([x_des(float(v) - period_s)[:3] for v in tau], dtype=float)
    err = x - xd
    rmse = np.sqrt(np.mean(err * err, axis=0))
    bound = np.max(np.abs(xd - xd_early), axis=0)
    gap = float(np.max(np.diff(tau))) if n > 1 else 0.0
    return TruthScore([float(v) for v in rmse], n, None, [float(v) for v in bound], gap)
