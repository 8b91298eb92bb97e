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

import math
import threading
import time
from typing import Literal, Optional

import numpy as np

from coopbeam_rt.configuration import RigConfig
from coopbeam_rt.configuration.wiring import WiringConfig
from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.slow_subsystem import SlowSubsystem
from sim_rig.actuators.gearbox import BacklashParams
from sim_rig.daq.harness import Harness
from sim_rig.plant.plant import Plant
from sim_rig.truth import RigTruth
from sim_rig.truth_record import TruthRecord

__all__ = ["EmulatedRig", "RealTimeRunner", "PoseError", "holding_torques", "midpoint_from_joint_angles",
           "static_sag"]

POSE_TOLERANCE_M = 1e-3  # m: how far arm 2's grasp may be from where arm 1's angles put it
POSE_TOLERANCE_RAD = 1e-2  # rad: the same for the grasp orientation and every joint angle


class PoseError(ValueError):
    """Six joint angles that do not describe one rig pose (the arms would not hold the beam)."""


def midpoint_from_joint_angles(params, q, *, tol_m: float = POSE_TOLERANCE_M,
                               tol_rad: float = POSE_TOLERANCE_RAD) -> np.ndarray:
    """The beam midpoint pose X (x0, y0, theta) that joint angles ``q`` (2 x 3 or 6, rad, arm 1
    then arm 2) put the rig in: forward kinematics of arm 1 gives grasp 1 and with it X;
    arm 2's forward kinematics must then reach grasp 2 of that X within ``tol_m`` / ``tol_rad``
    (a closed chain: six angles over-determine three coordinates), and the rig's own inverse
    kinematics at X (its elbow branches) must give back the six angles within ``tol_rad``.
    Raises :class:`PoseError` with the mismatch otherwise."""
    qa = np.asarray(q, dtype=float).reshape(-1)
    if qa.shape != (6,) or not np.all(np.isfinite(qa)):
        raise PoseError(f"need 6 finite joint angles (rad, arm 1 then arm 2), got {np.asarray(q).tolist()!r}")
    geo, hl = params.geometry, 0.5 * params.beam.length
    lengths = [tuple(link.length for link in arm.links) for arm in params.arms]
    g1 = kinematics.forward(lengths[0], geo.bases[0], qa[:3])
    th = float(g1[2]) - geo.grasp_offsets[0]
    th = math.atan2(math.sin(th), math.cos(th))
    x = np.array([g1[0] + hl * math.cos(th), g1[1] + hl * math.sin(th), th])
    g2 = kinematics.forward(lengths[1], geo.bases[1], qa[3:])
    want = beam_rigid.grasp_poses(x, params.beam.length, geo.grasp_offsets)[1]
    dpos = math.hypot(g2[0] - want[0], g2[1] - want[1])
    dphi = abs(math.remainder(float(g2[2] - want[2]), 2.0 * math.pi))
    if dpos > tol_m or dphi > tol_rad:
        raise PoseError(f"arm 2's angles {np.round(qa[3:], 4).tolist()} put its grasp {dpos * 1e3:.1f} mm and "
                        f"{dphi:.3f} rad from where arm 1's {np.round(qa[:3], 4).tolist()} hold the beam's end "
                        f"(tolerance {tol_m * 1e3:g} mm, {tol_rad:g} rad): not one rig pose")
    try:
        q_ik = np.concatenate(SlowSubsystem(params).joint_angles(x))
    except kinematics.UnreachableError as exc:
        raise PoseError(f"midpoint {np.round(x, 4).tolist()} from these angles: {exc}") from None
    dq = np.abs(np.remainder(q_ik - qa + math.pi, 2.0 * math.pi) - math.pi)
    if dq.max() > tol_rad:
        raise PoseError(f"joint angles {np.round(qa, 4).tolist()} are not on the rig's elbow branches "
                        f"(arm 1 elbow-up, arm 2 elbow-down: {np.round(q_ik, 4).tolist()} at that midpoint)")
    return x


def static_sag(params, modes, midpoint) -> np.ndarray:
    """The beam's static modal deflection under its weight at a midpoint pose (the plant's
    mass-normalised clamped-clamped modes ``modes``)."""
    th = float(np.asarray(midpoint, dtype=float)[2])
    return -params.gravity * np.cos(th) * modes.gamma_uniform / modes.omega**2


def holding_torques(params, modes, midpoint) -> np.ndarray:
    """The six joint torques (N m) that hold the rig at rest at ``midpoint`` with the beam in its
    static sag: gravity of the arms and the beam shared between the grasps as
    ``SlowSubsystem.task_to_joint_torques`` does (no internal squeeze). What the unpowered gear
    trains' static friction must hold (sim_rig/actuators/motor.py) and the gear preload of a
    reset. ``modes``: the plant's ``BeamModes`` (None: a rigid beam)."""
    x = np.asarray(midpoint, dtype=float)
    sub = SlowSubsystem(params)
    _, _, u = sub.matrices(x, np.zeros(3))
    if modes is not None:
        u = u + np.array([0.0, 0.0, -params.gravity * np.sin(x[2])
                          * float(modes.gamma_uniform @ static_sag(params, modes, x))])
    return np.concatenate(sub.task_to_joint_torques(x, u))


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
        modes = self.plant.modes
        sag = None if modes is None else static_sag(self.params, modes, x)
        tau = holding_torques(self.params, modes, x)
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
