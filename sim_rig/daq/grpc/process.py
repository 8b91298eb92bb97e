"""The rig emulator in real time: a thread that steps the harness (and a plant) on the wall clock.

Per period ``dt`` (deadlines on ``time.monotonic``, absolute, so the emulated clock follows the
wall clock and errors do not accumulate)::

    sense(q, kappa)          # the sensors' outputs go on the DAQ pins for this period
    ... RPC threads read and write the emulated DAQs meanwhile ...
    v = drive()              # at the end of the period: output pins -> drivers -> motor volts
    q, kappa = plant.step(dt, v, motor_states)
    advance(dt)

If the thread wakes late by more than one period it steps the missed periods back to back (at
most ``max_catch_up``; beyond that it drops them and re-anchors, counting a *slip*), so the
emulated time stays with the wall clock and a stall never turns into a burst of many steps.

The plant is pluggable (:class:`Plant`): :class:`HeldPose` holds the joints at a pose and
integrates nothing (the default until a full rig plant exists); a plant with dynamics plugs in
with the same two methods.

The truth record (:mod:`sim_rig.truth_record`): after every plant step (and once at start) the
emulator appends the plant's true midpoint pose and beam deflections, stamped with
``time.monotonic()`` taken right after the new state went on the sensor pins, i.e. the moment
from which the DAQs show it. A plant reports its truth through an optional ``truth()`` method
(:class:`RigPlant`: the rig plant's own state; :class:`HeldPose`: the held joints' forward
kinematics when it was given ``midpoint_of``, else nothing). The daemon fetches the run's window
after its loop has ended, over the control channel (op ``truth``), and scores against it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any, Optional, Protocol

import numpy as np

from sim_rig.daq.harness import Harness
from sim_rig.truth_record import DEFAULT_SPAN_S, TruthRecord

#: (x m, y m, theta rad, deflection at the midpoint m, at the gauge m), or None: no truth
Truth = Optional[tuple[float, float, float, float, float]]


class Plant(Protocol):
    """What the emulator needs from a plant model (joint angles are the model's relative q)."""

    def reset(self) -> tuple[np.ndarray, float]:
        """Initial (q (2, 3) rad, beam curvature at the gauge 1/m)."""

    def step(self, dt_s: float, motor_voltage_v: np.ndarray, motor_states: list[list[str]]
             ) -> tuple[np.ndarray, float]:
        """Integrate ``dt_s`` with the drivers' outputs; return the new (q, curvature)."""


class HeldPose:
    """No dynamics: the joints stay where they are put (``set_pose``), the beam undeflected.

    Its truth (``midpoint_of`` given: q (2, 3) -> true midpoint (x, y, theta), the plant's
    forward kinematics) is the held pose itself, the beam straight (deflections 0) unless a
    curvature was set, whose deflection shape a held pose does not know (NaN). Without
    ``midpoint_of`` it records nothing: the run then has no truth score, and says so."""

    def __init__(self, q: Any, curvature_per_m: float = 0.0,
                 midpoint_of: Optional[Callable[[np.ndarray], Any]] = None) -> None:
        self.q = np.array(q, dtype=float).reshape(2, 3)
        self.curvature_per_m = float(curvature_per_m)
        self.midpoint_of = midpoint_of

    def set_pose(self, q: Any, curvature_per_m: Optional[float] = None) -> None:
        self.q = np.array(q, dtype=float).reshape(2, 3)
        if curvature_per_m is not None:
            self.curvature_per_m = float(curvature_per_m)

    def reset(self) -> tuple[np.ndarray, float]:
        return self.q, self.curvature_per_m

    def step(self, dt_s: float, motor_voltage_v: np.ndarray, motor_states: list[list[str]]
             ) -> tuple[np.ndarray, float]:
        return self.q, self.curvature_per_m

    def truth(self) -> Truth:
        if self.midpoint_of is None:
            return None
        x, y, th = (float(v) for v in self.midpoint_of(self.q))
        w = 0.0 if self.curvature_per_m == 0.0 else float("nan")
        return x, y, th, w, w


class RigPlant:
    """The full rig plant of :class:`sim_rig.rig.EmulatedRig` (two arms, the flexible beam, geared
    motors behind backlash) as a :class:`Plant`; the emulator uses the rig's own harness."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig

    def reset(self) -> tuple[np.ndarray, float]:
        r = self.rig
        return r.joint_angles(), float(r.plant.curvature(r.gauge_x))

    def step(self, dt_s: float, motor_voltage_v: np.ndarray, motor_states: list[list[str]]
             ) -> tuple[np.ndarray, float]:
        r = self.rig
        coast = [st == "coast" for row in motor_states for st in row]
        r.plant.step(dt_s, motor_voltage_v, open_circuit=coast)
        return r.joint_angles(), float(r.plant.curvature(r.gauge_x))

    def truth(self) -> Truth:
        p = self.rig.plant
        x = p.midpoint()
        return float(x[0]), float(x[1]), float(x[2]), p.deflection(0.0), p.deflection(self.rig.gauge_x)


def midpoint_by_fk(cfg: Any) -> Callable[[np.ndarray], np.ndarray]:
    """q (2, 3) -> the beam midpoint (x, y, theta) from both arms' forward kinematics with the
    plant's (true) geometry: the truth of a :class:`HeldPose`."""
    from coopbeam_rt.configuration import system_params
    from coopbeam_rt.model.beam_rigid import midpoint_from_grasps
    from coopbeam_rt.model.kinematics import forward

    params = system_params(cfg, "plant")
    lengths = [np.array(a.lengths, dtype=float) for a in params.arms]
    bases = [np.array(b, dtype=float) for b in params.geometry.bases]

    def midpoint(q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(2, 3)
        return midpoint_from_grasps(forward(lengths[0], bases[0], q[0]), forward(lengths[1], bases[1], q[1]))

    return midpoint


class EmulatorProcess:
    """Owns a :class:`Harness` and a :class:`Plant` and steps them every ``dt_s`` in a thread.

    Everything that touches the harness takes ``self.lock`` (the emulated system's lock, which
    every emulated DAQ call takes too), so RPC threads and this thread interleave per call.
    """

    def __init__(self, harness: Harness, plant: Plant, dt_s: float = 1e-3, max_catch_up: int = 5,
                 truth_span_s: float = DEFAULT_SPAN_S) -> None:
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        self.harness = harness
        self.plant = plant
        self.dt_s = float(dt_s)
        self.max_catch_up = int(max_catch_up)
        self.lock = harness.system.lock
        self.ticks = 0  # periods stepped
        self.slips = 0  # periods dropped because the thread was too late
        self.late_max_s = 0.0  # worst wake-up lateness
        self.q, self.curvature = plant.reset()
        self._tick_cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.error: Optional[BaseException] = None
        #: the plant's truth, one row per period (``truth_span_s`` of it; module docstring)
        self.truth = TruthRecord.for_period(self.dt_s, truth_span_s)
        with self.lock:
            harness.sense(self.q, self.curvature)
            self._record_truth()

    def _record_truth(self) -> None:
        """Append the plant's truth, stamped now: the sensor pins show this state from now on.
        Call with the lock held, right after ``sense``."""
        fn = getattr(self.plant, "truth", None)
        row = fn() if fn is not None else None
        if row is not None:
            self.truth.append(time.monotonic(), *row)

    # -- one period ------------------------------------------------------------------------
    def step(self) -> None:
        """End the current period (drive, plant, advance) and sense for the next one.

        If the plant fails (e.g. the beam left the arms' workspace) the error is kept for the
        control channel and the joints are held where they were: the DAQs keep working."""
        h = self.harness
        with self.lock:
            v = h.drive()
            try:
                self.q, self.curvature = self.plant.step(self.dt_s, v, h.motor_states)
            except Exception as exc:  # noqa: BLE001
                self.error = exc
                self.plant = HeldPose(np.array(self.q, dtype=float), self.curvature)
            h.advance(self.dt_s)
            h.sense(self.q, self.curvature)
            if self.error is None:  # after a plant failure the held joints are no truth: none
                self._record_truth()
        with self._tick_cond:
            self.ticks += 1
            self._tick_cond.notify_all()

    # -- the thread --------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="emulator-rt", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        with self._tick_cond:
            self._tick_cond.notify_all()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        dt = self.dt_s
        deadline = time.monotonic() + dt
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now < deadline:
                    time.sleep(deadline - now)
                    continue
                late = now - deadline
                self.late_max_s = max(self.late_max_s, late)
                due = 1 + int(late / dt)
                if due > self.max_catch_up:
                    self.slips += due - self.max_catch_up
                    due = self.max_catch_up
                    deadline = now  # re-anchor: drop what cannot be caught up
                for _ in range(due):
                    self.step()
                deadline += due * dt
        except BaseException as exc:  # noqa: BLE001 - keep it for the control channel to report
            self.error = exc

    def wait_ticks(self, n: int, timeout_s: float = 2.0) -> bool:
        """Block until ``n`` more periods have been stepped (False on timeout or if stopped)."""
        with self._tick_cond:
            target = self.ticks + n
            end = time.monotonic() + timeout_s
            while self.ticks < target:
                left = end - time.monotonic()
                if left <= 0 or not self.running:
                    return self.ticks >= target
                self._tick_cond.wait(left)
            return True

    # -- what the control channel reports ---------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        h = self.harness
        with self.lock:
            daqs = {}
            for dev in h.daqs:
                daqs[dev.name] = {
                    "present": dev.present,
                    "ao_v": [dev.ao_v(0), dev.ao_v(1)],
                    "pfi_out": [_signal(dev.pfi_output(i)) for i in range(4, 8)],
                    "ai_v": list(dev.ai_pin_v),
                    "pfi_in_v": list(dev.pfi_in_v),
                }
            return {
                "time_s": h.time_s,
                "ticks": self.ticks,
                "slips": self.slips,
                "late_max_s": self.late_max_s,
                "dt_s": self.dt_s,
                "joint_angles_rad": np.asarray(h.joint_angles_rad).tolist(),
                "curvature_per_m": h.curvature_per_m,
                "motor_voltage_v": np.asarray(h.motor_voltage_v).tolist(),
                "motor_states": [list(r) for r in h.motor_states],
                "driver_terminal_v": [[o.voltage_v for o in row] for row in h.driver_outputs],
                "drivers_powered": bool(h.drivers_powered),
                "estop_pressed": [bool(p) for p in h.estop.pressed],
                "daqs": daqs,
                "plant": type(self.plant).__name__,
                "error": None if self.error is None else repr(self.error),
            }


def _signal(sig: Any) -> dict[str, float]:
    return {"duty": float(sig.duty), "frequency_hz": float(sig.frequency_hz)}
