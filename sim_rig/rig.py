"""The whole emulated rig: the plant, the sensors, drivers and e-stop on two emulated USB-6211s,
the scripted faults, one clock.

Per control period (lockstep)::

    frame = hal.read()          # the HAL reads the pins the last ``sense`` put there
    ... the controller ...
    hal.write(command)          # the HAL sets the DAQs' output pins
    rig.step(dt)                # drivers -> motor voltages -> plant over dt -> new sensor pins

The Hall sensors read the joint (link-side) angles, after the gearbox backlash: the paper's
sensors are "coupled with the motors", but a sensor on the motor side would hide the backlash
the paper says made link 2 shake, and the controller's task is the link's pose. (Plant offers
both; ``hall_reads`` = "motor" switches to the gearbox-output angles.)

The rig is the emulator's truth (:class:`sim_rig.truth.RigTruth`, ``rig_truth``: drawn from
the seed around the emulator's own hardware and the config's ``plant`` section): true motors,
link lengths and bases in the plant, true Hall offsets and gains, the true strain gauge.
``seed`` (default ``wiring.emulation.seed``) selects that truth and the noise, one seed for one
reproducible rig. (``truth`` is the other truth: the record of what the plant did.)

The plant starts at rest at the configured midpoint pose with the gears preloaded by the static
holding torques (as a rig parked on its brakes), the beam in its static sag.
"""

from __future__ import annotations

import threading
import time
from typing import Literal, Optional

import numpy as np

from coopbeam_rt.configuration import RigConfig
from coopbeam_rt.configuration.wiring import WiringConfig
from coopbeam_rt.model.slow_subsystem import SlowSubsystem
from sim_rig.actuators.gearbox import BacklashParams
from sim_rig.daq.harness import Harness
from sim_rig.plant.plant import Plant
from sim_rig.truth import RigTruth
from sim_rig.truth_record import TruthRecord

__all__ = ["EmulatedRig", "RealTimeRunner"]


class EmulatedRig:
    """Plant + harness; ``step(dt)`` advances exactly dt (deterministic for a given seed)."""

    def __init__(
        self,
        cfg: RigConfig,
        *,
        seed: Optional[int] = None,
        faults=None,
        wiring: Optional[WiringConfig] = None,
        hall_reads: Literal["joint", "motor"] = "joint",
        rig_truth: Optional[RigTruth] = None,
    ) -> None:
        """``seed``: the emulator's seed (its truth, noise, fault jitter; default
        ``wiring.emulation.seed``); ``rig_truth`` replaces the drawn truth (e.g.
        ``RigTruth.from_config(cfg, scale=0)``, the exact emulator)."""
        if cfg.wiring is None:
            raise ValueError("the config has no wiring section: the emulator needs the channel map")
        self.cfg = cfg
        em = cfg.wiring.emulation
        self.seed = int(seed if seed is not None else (em.seed if em is not None else 0))
        self.rig_truth = rig_truth if rig_truth is not None else RigTruth.from_config(cfg, self.seed)
        assert self.rig_truth.params is not None and self.rig_truth.motors is not None
        self.params = self.rig_truth.params
        backlash = BacklashParams() if em is None or em.backlash_rad is None else BacklashParams(
            dead_band=tuple(v for arm in em.backlash_rad for v in arm))
        self.plant = Plant(self.params, motors=self.rig_truth.motors, backlash=backlash,
                           n_modes=cfg.beam_model.n_modes, n_elements=cfg.beam_model.n_elements)
        kwargs: dict = {"seed": self.seed}
        if faults is not None:
            kwargs["faults"] = faults
        self.harness = Harness.from_config(cfg, wiring=wiring, rig_truth=self.rig_truth, **kwargs)
        self.gauge_x = cfg.wiring.calibration.strain_gauge.position_m
        self.hall_reads = hall_reads
        self.dt = cfg.simulation.dt_s
        self._volts = np.zeros((2, 3))
        #: what the plant really did, one row per step (sim_rig.truth_record), stamped by
        #: ``clock``: None = the rig's own virtual time (``plant.t``, the time a lockstep loop
        #: advances it by); a wall-clock user sets ``time.monotonic`` (the HAL's clock)
        self.truth = TruthRecord.for_period(self.dt)
        self.clock = None
        self.reset(seed=seed)

    @property
    def system(self):
        """The emulated DAQ system the HAL's ``sim`` backend opens its tasks on."""
        return self.harness.system

    @property
    def t(self) -> float:
        return self.plant.t

    def reset(self, midpoint=None, seed: Optional[int] = None) -> None:
        x = np.array(self.cfg.simulation.initial_midpoint if midpoint is None else midpoint, dtype=float)
        sub = SlowSubsystem(self.params)
        _, _, g = sub.matrices(x, np.zeros(3))
        modes = self.plant.modes
        c, s = np.cos(x[2]), np.sin(x[2])
        sag = -self.params.gravity * c * modes.gamma_uniform / modes.omega**2
        u = g + np.array([0.0, 0.0, -self.params.gravity * s * float(modes.gamma_uniform @ sag)])
        tau = np.concatenate(sub.task_to_joint_torques(x, u))
        self.plant.reset(x, seed=self.seed if seed is None else seed, modes=sag, preload=tau)
        self.sense()
        self.truth.clear()  # a new timeline: the plant's clock restarts
        self.record_truth()

    def record_truth(self) -> None:
        """Append the present true state to ``truth``: it is current from now on (the sensor
        pins show it until the next step)."""
        p = self.plant
        x = p._x  # the state itself (no copy per step), not the read-out API a user would call
        self.truth.append(p.t if self.clock is None else self.clock(), x[0], x[1], x[2],
                          p.deflection(0.0), p.deflection(self.gauge_x))

    def joint_angles(self) -> np.ndarray:
        """What the Hall sensors see (2, 3)."""
        if self.hall_reads == "motor":
            return np.asarray(self.plant.motor_angles()).reshape(2, 3)
        return np.asarray(self.plant.joint_angles()).reshape(2, 3)

    def sense(self) -> None:
        """Put the plant's present state on the sensor pins."""
        self.harness.sense(self.joint_angles(), self.plant.curvature(self.gauge_x))

    def step(self, dt: Optional[float] = None) -> np.ndarray:
        """Drivers from the DAQ output pins, the plant over dt, the clock, new sensor pins.
        Returns the motor voltages applied over the step (2, 3)."""
        dt = self.dt if dt is None else dt
        v = self.harness.drive()
        states = self.harness.motor_states
        coast = [st == "coast" for row in states for st in row]
        self.plant.step(dt, v, open_circuit=coast)
        self.harness.advance(dt)
        self.sense()
        self.record_truth()
        self._volts = v
        return v


class RealTimeRunner:
    """Steps an EmulatedRig on its own thread, following the monotonic clock (HIL mode).

    The emulated DAQ is thread-safe (one lock), so the HAL can read and write from another
    thread or from gRPC handlers while this thread integrates. If the host cannot keep up, the
    runner steps with the period it has and counts the late ticks instead of speeding time up.
    """

    def __init__(self, rig: EmulatedRig, period: Optional[float] = None) -> None:
        self.rig = rig
        self.period = rig.dt if period is None else period
        self.late_ticks = 0
        self.ticks = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim_rig-realtime", daemon=True)

    def start(self) -> "RealTimeRunner":
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._thread.join(timeout)

    def __enter__(self) -> "RealTimeRunner":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _run(self) -> None:
        next_t = time.monotonic()
        lock = self.rig.system.lock
        try:
            while not self._stop.is_set():
                with lock:
                    self.rig.step(self.period)
                self.ticks += 1
                next_t += self.period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    self.late_ticks += 1
                    if delay < -10 * self.period:
                        next_t = time.monotonic()  # resynchronise instead of spiralling
        except BaseException as exc:  # noqa: BLE001 - recorded for the owner to inspect
            self.error = exc
