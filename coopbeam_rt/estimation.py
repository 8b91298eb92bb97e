"""Estimation (DESIGN "One tick" step 3): grasp poses from both arms' forward kinematics, the beam
midpoint pose fused from all six joints, and rates from a filtered difference.

Midpoint: :class:`coopbeam_rt.control.cooperative.MidpointFusion` in its least-squares mode, the
same estimate the cooperative controller feeds back (so the daemon's "estimated" RMSE is the
error the controller acts on). ``grasps`` keeps each arm's own FK grasp pose for display.

Joint rates: the backward difference through a second-order Butterworth low-pass at 30 Hz
(``RateFilter(order=2)``). Hall noise (0.5 mV rms on 5 V, 0.8 mrad, plus the 16-bit AI's
0.3 mV step) differentiated at 1 kHz is ~1.1 rad/s rms; a first-order filter only flattens the
differentiated noise (it stays white to Nyquist): 0.19 rad/s at 40 Hz (4 ms delay), 0.10 at
20 Hz (8 ms). The Butterworth at 30 Hz leaves 0.035 rad/s at a 7.5 ms delay (measured on the
emulator through the HAL: 0.03-0.04 rad/s rms per joint). The delay is well inside the loop:
the motors' back-EMF makes the arms heavily overdamped (position-loop poles at 4-20 rad/s).

Vibration velocity (the VFC's input): the calibrated strain channel through a first-order
filter at 150 Hz (the beam's first mode is 33 Hz: 12 degrees of lag there; strain noise 2 mV
-> ~5 mm/s rms, against ~20 mm/s for a 0.1 mm mode-1 vibration).
"""

from __future__ import annotations

import math

import numpy as np

from coopbeam_rt.model.params import SystemParams


class RateFilter:
    """Filtered backward difference of an array signal.

    ``order=1``: v_k = a v_(k-1) + (1 - a) d_k, a = exp(-2 pi f_c dt), d_k = (y_k - y_(k-1)) / dt.
    ``order=2``: d_k through a second-order Butterworth low-pass (bilinear transform, cut-off
    pre-warped to f_c), unity DC gain. The first difference of white noise grows with
    frequency, which a first-order low-pass only flattens (the output noise stays white up to
    Nyquist); the second-order one rolls it off. For the same low-frequency delay (~ 1.41/(2 pi
    f_c) vs 1/(2 pi f_c)) it leaves about a third of the noise (docs/rig-control.md).
    """

    def __init__(self, shape, dt: float, cutoff_hz: float, order: int = 1) -> None:
        if order not in (1, 2):
            raise ValueError(f"order must be 1 or 2, got {order}")
        if not 0 < cutoff_hz < 0.5 / dt:
            raise ValueError(f"cut-off {cutoff_hz} Hz must lie in (0, Nyquist = {0.5 / dt} Hz)")
        self.dt = dt
        self.order = order
        self.a = math.exp(-2 * math.pi * cutoff_hz * dt)
        k = math.tan(math.pi * cutoff_hz * dt)
        norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
        self.b0 = k * k * norm
        self.a1 = 2.0 * (k * k - 1.0) * norm
        self.a2 = (1.0 - math.sqrt(2.0) * k + k * k) * norm
        self.shape = tuple(shape)
        n = int(np.prod(shape)) if shape != () else 1
        self._out_l = [0.0] * n  # the filter runs on plain floats (6 values: faster than numpy)
        self._x1l, self._x2l, self._y1l, self._y2l = ([0.0] * n for _ in range(4))
        self._prev_l = [0.0] * n
        self.primed = False

    @property
    def rate(self) -> np.ndarray:
        """The last rates as an array of the filter's shape (a copy; the loop reads the list
        ``update_list`` returns)."""
        return np.array(self._out_l).reshape(self.shape)

    def update(self, y: np.ndarray) -> np.ndarray:
        """Feed the next sample; returns the rates as an array (``rate``)."""
        self.update_list(np.asarray(y, dtype=float).ravel().tolist())
        return self.rate

    def update_list(self, yl: list[float], interval: float | None = None) -> list[float]:
        """Feed the next sample as a flat list of floats (the loop's path: no numpy per
        element); returns the rates as a list (the filter's own buffer: copy to keep).

        ``interval``: the time since the previous sample when it is known (the HAL's read
        stamps). On a wall clock a late or skipped tick makes it 1.5-2 periods, and the
        difference over it divided by the nominal period would be a rate spike of that factor,
        which the FATAC's K_d turns into a kick; the difference is therefore divided by the
        measured interval when it is off the period by more than 1 % (within 1 % the nominal
        period: lockstep stays bit for bit what it was), bounded to [0.5, 10] periods. The
        filter's coefficients stay the design's (their change with the interval is second order)."""
        if not self.primed:
            self._prev_l = list(yl)
            self.primed = True
            return self._out_l
        dt = self.dt
        if interval is not None and abs(interval - dt) > 0.01 * dt:
            interval = 0.5 * dt if interval < 0.5 * dt else (10.0 * dt if interval > 10.0 * dt else interval)
            inv_dt = 1.0 / interval
        else:
            inv_dt = 1.0 / dt
        prev = self._prev_l
        out = self._out_l
        if self.order == 1:
            a, b = self.a, 1.0 - self.a
            for k in range(len(yl)):
                out[k] = a * out[k] + b * (yl[k] - prev[k]) * inv_dt
        else:
            b0, a1, a2 = self.b0, self.a1, self.a2
            x1, x2, y1, y2 = self._x1l, self._x2l, self._y1l, self._y2l
            for k in range(len(yl)):
                d = (yl[k] - prev[k]) * inv_dt
                o = b0 * (d + 2.0 * x1[k] + x2[k]) - a1 * y1[k] - a2 * y2[k]
                x2[k] = x1[k]
                x1[k] = d
                y2[k] = y1[k]
                y1[k] = o
                out[k] = o
        self._prev_l = yl[:]
        return out

    def reset(self) -> None:
        self.primed = False
        for buf in (self._out_l, self._x1l, self._x2l, self._y1l, self._y2l):
            buf[:] = [0.0] * len(buf)


class Estimator:
    def __init__(self, params: SystemParams, dt: float, joint_cutoff_hz: float = 30.0,
                 vibration_cutoff_hz: float = 150.0, joint_filter_order: int = 2,
                 fusion: str = "ls") -> None:
        from coopbeam_rt.control.cooperative import MidpointFusion

        self.params = params
        self.lengths = tuple(np.array(a.lengths) for a in params.arms)
        self.bases = params.geometry.bases
        self.qd = RateFilter((2, 3), dt, joint_cutoff_hz, joint_filter_order)
        self.vib = RateFilter((), dt, vibration_cutoff_hz)
        self.fusion = MidpointFusion(params, fusion)
        self.vdot = 0.0
        self._t_prev: float | None = None

    def update(self, q: np.ndarray, deflection: float) -> None:
        """Feed one tick's joint angles ((2, 3), rad) and calibrated deflection (m)."""
        self.update_rows(np.asarray(q, dtype=float).tolist(), float(deflection))

    def update_rows(self, ql: list[list[float]], deflection: float, t: float | None = None) -> None:
        """:meth:`update` with the angles as nested lists of floats (the loop's path). ``t``:
        the read's time stamp (``SensorFrame.t``): the rates then difference over the measured
        sample interval (``RateFilter.update_list``)."""
        interval = None
        if t is not None:
            if self._t_prev is not None:
                interval = t - self._t_prev
            self._t_prev = t
        r = self.qd.update_list(ql[0] + ql[1], interval)
        fu = self.fusion
        fu.arms[0].update(*ql[0])
        fu.arms[1].update(*ql[1])
        fu.update(ql, [r[0:3], r[3:6]], kinematics_done=True)
        self.vdot = self.vib.update_list([deflection], interval)[0]

    @property
    def midpoint_rows(self) -> list[float]:
        """The fused midpoint pose (x, y, theta) as the fusion's own list (live: copy to keep)."""
        return self.fusion.x

    @property
    def midpoint(self) -> np.ndarray:
        """The fused midpoint pose (x, y, theta), m, m, rad (a copy)."""
        return np.array(self.fusion.x)

    @property
    def midpoint_rate(self) -> np.ndarray:
        """Its rate, m/s, m/s, rad/s (a copy)."""
        return np.array(self.fusion.xd)

    @property
    def grasps(self) -> np.ndarray:
        """Each arm's own FK grasp pose (2, 3), for display."""
        return np.array([self.fusion.arms[0].pose, self.fusion.arms[1].pose])

    @property
    def joint_rate_rows(self) -> list[list[float]]:
        """The filtered joint rates as rows (per arm 3 floats, rad/s; built per call)."""
        r = self.qd._out_l
        return [r[0:3], r[3:6]]

    @property
    def joint_rates(self) -> np.ndarray:
        return self.qd.rate

    def reset(self) -> None:
        self.qd.reset()
        self.vib.reset()
        self._t_prev = None
