"""The emulator's truth record: a bounded ring of what the plant really did.

DESIGN ("Dependency direction"): the daemon never reads the plant's truth while it runs; a run
on the emulator is scored afterwards against this record. The emulator appends one row per
period, *after* the plant step, stamped with the time at which that state became current (the
state the sensor pins show from then on, until the next row):

    t_s        the emulator's clock: ``time.monotonic()`` of the host for the real-time server
               (sim_rig.daq.grpc.process.EmulatorProcess), the rig's virtual time in lockstep
               (sim_rig.rig.EmulatedRig: the time the loop advances it by)
    x_m, y_m, theta_rad   the true beam midpoint pose
    w_mid_m    the beam's deflection at its midpoint (m, normal to the chord)
    w_gauge_m  the deflection at the strain gauge (m)

Bounded: preallocated (capacity, 6) float64, one contiguous 48-byte row per append, so a long
run never grows memory and never allocates in the emulator's period. The default span is
``DEFAULT_SPAN_S`` = 900 s (15 min) at the emulator's rate: 900 000 rows at 1 kHz = 43.2 MB of
address space, committed page by page as it is written (``np.zeros``: the kernel's zero pages),
so a 3 s demo touches ~150 kB. A 10-minute run plus its approach, ramp and start-up fits whole;
longer runs lose their oldest rows (``evicted`` counts them) and a window reaching back past the
oldest row says so (:meth:`TruthRecord.window` ``complete``).

One writer (the emulator's thread) and any readers (control-channel RPC threads): a lock around
the append (a few hundred ns) and around the copy a query takes.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

__all__ = ["COLUMNS", "DEFAULT_SPAN_S", "TruthRecord", "TruthWindow"]

#: the row layout (also the wire's column names, sim_rig.daq.grpc.control ``truth``)
COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "w_mid_m", "w_gauge_m")
#: seconds of history the record keeps by default (at the emulator's own rate)
DEFAULT_SPAN_S = 900.0


@dataclass(frozen=True)
class TruthWindow:
    """The rows of one window query, as a copy (the ring moves on meanwhile).

    ``rows``: (n, 6) in :data:`COLUMNS` order (every ``stride``-th row of the window);
    ``complete``: False when rows of the window's start were already evicted (the record then
    starts inside the window, at ``oldest_s``); ``total``: rows in the window before striding.
    """

    rows: np.ndarray
    complete: bool
    oldest_s: float
    newest_s: float
    total: int
    stride: int


class TruthRecord:
    """A ring of (t, x, y, theta, deflection at the midpoint, at the gauge), oldest overwritten."""

    def __init__(self, capacity: int) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be at least 2 rows, got {capacity!r}")
        self.capacity = int(capacity)
        self._buf = np.zeros((self.capacity, len(COLUMNS)))
        self._n = 0  # rows ever appended since the last clear
        self._lock = threading.Lock()

    @classmethod
    def for_period(cls, dt_s: float, span_s: float = DEFAULT_SPAN_S) -> "TruthRecord":
        """A record holding ``span_s`` of history at one row per ``dt_s``."""
        if not dt_s > 0 or not span_s > 0:
            raise ValueError(f"dt_s and span_s must be positive, got {dt_s!r}, {span_s!r}")
        return cls(int(np.ceil(span_s / dt_s)) + 1)

    @property
    def nbytes(self) -> int:
        return int(self._buf.nbytes)

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    @property
    def evicted(self) -> int:
        """Rows overwritten so far (the record no longer holds them)."""
        return max(0, self._n - self.capacity)

    def clear(self) -> None:
        """Forget every row (a plant reset starts a new timeline)."""
        with self._lock:
            self._n = 0

    def append(self, t_s: float, x_m: float, y_m: float, theta_rad: float, w_mid_m: float,
               w_gauge_m: float) -> None:
        """One row; ``t_s`` must not go backwards (queries bisect on it)."""
        with self._lock:
            self._buf[self._n % self.capacity] = (t_s, x_m, y_m, theta_rad, w_mid_m, w_gauge_m)
            self._n += 1

    def _ordered(self) -> np.ndarray:
        """The held rows oldest first (a copy). Call with the lock held."""
        n, cap = self._n, self.capacity
        if n <= cap:
            return self._buf[:n].copy()
        k = n % cap
        return np.concatenate((self._buf[k:], self._buf[:k]))

    def span(self) -> tuple[float, float] | None:
        """(oldest t, newest t) held, or None when empty."""
        with self._lock:
            if self._n == 0:
                return None
            n, cap = self._n, self.capacity
            oldest = self._buf[0 if n <= cap else n % cap, 0]
            return float(oldest), float(self._buf[(n - 1) % cap, 0])

    def window(self, from_s: float, to_s: float, stride: int = 1) -> TruthWindow:
        """The rows with ``from_s <= t <= to_s``, every ``stride``-th (the first one included).

        ``complete`` is False when the record's oldest row is later than ``from_s`` and rows
        have been evicted (the window's start is gone); a window before the first row ever
        recorded (nothing evicted) is complete and empty there. An empty window (no rows in
        it) has ``rows.shape == (0, 6)``."""
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride!r}")
        with self._lock:
            evicted = self._n > self.capacity
            # only the span of interest is copied: bisect on the two ordered halves
            n, cap = self._n, self.capacity
            if n == 0:
                return TruthWindow(np.zeros((0, len(COLUMNS))), True, float("nan"), float("nan"), 0, stride)
            if n <= cap:
                parts = (self._buf[:n],)
            else:
                k = n % cap
                parts = (self._buf[k:], self._buf[:k])
            oldest, newest = float(parts[0][0, 0]), float(self._buf[(n - 1) % cap, 0])
            pieces = []
            for p in parts:
                if len(p) == 0:
                    continue
                t = p[:, 0]
                lo = int(np.searchsorted(t, from_s, side="left"))
                hi = int(np.searchsorted(t, to_s, side="right"))
                if hi > lo:
                    pieces.append(p[lo:hi])
            rows = np.concatenate(pieces) if pieces else np.zeros((0, len(COLUMNS)))
        total = len(rows)
        if stride > 1:
            rows = rows[::stride]
        complete = not (evicted and oldest > from_s)
        return TruthWindow(np.ascontiguousarray(rows), complete, oldest, newest, total, stride)
