"""A run's summary metrics, accumulated tick by tick in constant memory.

The daemon may run for hours at 1 kHz: keeping every tick for the end-of-run RMSE would grow
memory without bound (and, under ``mlockall``, fault in fresh pages inside ticks). The RMSE,
deflection peak and RMS are sums, so they are kept as running sums of floats instead; the
result equals :func:`coopbeam_rt.simulation.metrics.rmse` on the stored series to rounding
(tests/test_run_metrics.py).

Only what the loop knows goes in: the estimate, X_d, the measured deflection. The true pose is
not read in the loop (DESIGN); the run is scored against the emulator's truth record after the
loop (:mod:`coopbeam_rt.truth_scoring`) over the window this class defines: tick times from
``track_from_s`` to ``last_t``, the last tick added.
"""

from __future__ import annotations

import math
from collections.abc import Sequence


class RunMetrics:
    """RMSE of the midpoint estimate against X_d over the tracked trajectory: from
    ``track_from_s`` on (after the approach), for the ticks the caller marks ``scored`` (the
    daemon: while RUNNING, so the ramp-down after the trajectory is not in it; issue 12's
    window, the same for ``rmse_est`` and ``rmse_true``); peak and RMS deflection over the whole
    run; ``last_t`` the last tick time added, ``window_end_s`` the last scored one."""

    def __init__(self, track_from_s: float) -> None:
        self.track_from_s = float(track_from_s)
        self.ticks = 0
        self.tracked = 0
        self._se = [0.0, 0.0, 0.0]  # sum of squared (estimate - X_d)
        self.last_t = math.nan  # the last tick's time
        self.window_end_s = math.nan  # the last scored tick's time (the window's end)
        self._d2 = 0.0
        self.deflection_peak = 0.0

    def add(self, t: float, x_des: Sequence[float], x_est: Sequence[float], deflection: float,
            scored: bool = True) -> None:
        self.ticks += 1
        self.last_t = t
        d = float(deflection)
        self._d2 += d * d
        if abs(d) > self.deflection_peak or d != d:  # NaN propagates to the peak
            self.deflection_peak = abs(d)
        if t < self.track_from_s or not scored:
            return
        self.tracked += 1
        self.window_end_s = t
        se = self._se
        for k in range(3):
            e = float(x_est[k]) - float(x_des[k])
            se[k] += e * e

    @property
    def rmse(self) -> list[float]:
        """(x, y, theta) RMSE of the estimate after the approach; NaN before any tracked tick."""
        return [math.sqrt(v / self.tracked) if self.tracked else math.nan for v in self._se]

    @property
    def deflection_rms(self) -> float:
        return math.sqrt(self._d2 / self.ticks) if self.ticks else math.nan
