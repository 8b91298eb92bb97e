"""The HAL contract, the same tests for every backend (issue 4, item 7).

Each backend runs against a held-pose emulator stepped in real time, driven and checked through
the emulator's control calls (true state, faults, e-stop, pose):

- ``sim``: :class:`~hal.backends.sim.SimIO` on the emulator in this process (its control calls
  answered in-process, :class:`hal_testing.LocalControl`);
- ``ni``: :class:`~hal.backends.ni.NiIO` over gRPC through the unmodified ``nidaqmx`` package
  against ``coopbeam-rt emulator serve`` in its own process.

What every backend must do: read back the emulator's true state within the sensor model's
error; turn each motor the configured way for a positive duty; write the safe outputs on close,
in every non-ACTIVE state and on every error; surface faults with their DAQmx codes; show a
pressed e-stop on the next read (or, where the DI lines are read with the previous tick's
posted writes, ni's ``di_read="posted"``, on the read of the tick after).
Backend-specific behaviour is tested in test_sim_backend.py and test_ni_grpc.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hal_testing import (
    AfterPostedWrites,
    arm_stopped,
    hall_error_bound,
    miswired,
    outputs_safe,
    start_cli,
    start_local_emulator,
    stop_cli,
    strain_error_bound,
)

from hal.backends.ni import NiIO
from hal.backends.sim import SimIO
from hal.base import HalError, RigIO, State
from hal.frame import Command
from hal.emulator_control import ControlClient
from sim_rig.daq.grpc import held_pose

DEVICE_REMOVED = -200045
DEV_CANNOT_BE_ACCESSED = -201003
DIGITAL_OUTPUT_NOT_SUPPORTED = -200012
ROUTE_NOT_SUPPORTED = -89136


@dataclass
class Emulated:
    """A backend and its emulator: ``factory(cfg, **options)`` makes a HAL on it, ``ctl`` is
    the emulator's control, ``open_tasks()`` what is still open on its emulated DAQs."""

    name: str
    factory: Callable[..., RigIO]
    ctl: ControlClient
    open_tasks: Callable[[], list[str]]


@pytest.fixture(scope="module", params=["sim", pytest.param("ni", marks=pytest.mark.hil)])
def emulated(request: pytest.FixtureRequest, cfg) -> Iterator[Emulated]:
    if request.param == "sim":
        harness, em, ctl = start_local_emulator(cfg)
        try:
            yield Emulated("sim", lambda c, **kw: SimIO(c, harness.system, **kw), ctl,
                           lambda: [t.name for t in harness.system.tasks if not t.closed])
        finally:
            em.stop()
        return
    p, port = start_cli("--plant", "held")
    ctl = ControlClient(f"127.0.0.1:{port}")
    try:
        yield Emulated("ni", lambda c, **kw: NiIO(c, daq=f"grpc://127.0.0.1:{port}", **kw), ctl,
                       lambda: ctl.stats()["sessions"])
    finally:
        ctl.close()
        code, out, err = stop_cli(p)
        assert code == 0, (out, err)


@pytest.fixture()
def backend(emulated: Emulated, cfg) -> Iterator[tuple[Callable[..., RigIO], ControlClient]]:
    """(make, ctl): ``make(cfg=None, **options)`` a HAL on this backend (closed at the end,
    after which no task may be left open on the emulated DAQs)."""
    made: list[RigIO] = []

    def make(c: Any = None, **kw: Any) -> RigIO:
        io = emulated.factory(c if c is not None else cfg, **kw)
        made.append(io)
        return io

    yield make, AfterPostedWrites(emulated.ctl, made)
    for io in made:
        io.close()
    emulated.ctl.set_pose(held_pose(cfg))
    assert emulated.open_tasks() == [], "every task cleared on the emulated DAQs"


def settle(ctl: ControlClient) -> dict[str, Any]:
    """The true state two emulator periods from now (the drivers have seen the last write)."""
    return ctl.state(after_ticks=2)


MIXED = [[0.4, -0.3, 0.6], [-0.5, 0.2, -0.7]]


def write_and_next(io: RigIO, c: Command) -> None:
    """``io.write(c)``, and if the backend posts its writes (ni's default: ``write()`` returns
    once they are issued) the next tick's ``read()``, which is where a posted write's failure
    is raised (one period later at most). A backend that confirms its writes must raise in
    ``write()`` itself: the read is not tried."""
    io.write(c)
    if getattr(io, "posted_writes", False):
        io.read()


def driving(make, read_first: bool = False) -> tuple[Any, Command]:
    """A configured, active HAL that has written the MIXED command (after one read if asked)."""
    io = make().configure()
    io.activate()
    c = Command()
    c.duty[:] = MIXED
    if read_first:
        io.read()
    io.write(c)
    return io, c


# --- sensors ---------------------------------------------------------------------------------------


def test_reads_are_the_emulators_true_state(cfg, backend):
    make, ctl = backend
    io = make().configure()
    bound = hall_error_bound(cfg)
    f = io.read()
    q_true = np.array(ctl.state()["joint_angles_rad"])
    assert np.allclose(q_true, held_pose(cfg))
    assert np.abs(f.q - q_true).max() <= bound
    assert not f.hall_fault.any() and not f.estop and not f.limits.any() and not f.any_fault
    assert f.supply_v == pytest.approx([5.0, 5.0], abs=1e-3)
    assert abs(f.deflection) <= strain_error_bound(cfg) and not f.strain_saturated  # beam undeflected
    assert [len(a) for a in f.raw_ai] == [len(d.analog_inputs()) for d in io.devices]
    rng = np.random.default_rng(4)
    for _ in range(3):
        q = held_pose(cfg) + rng.uniform(-0.25, 0.25, size=(2, 3))
        ctl.set_pose(q)
        settle(ctl)
        f = io.read()
        assert np.abs(f.q - q).max() <= bound
        assert not f.hall_fault.any()


def test_limits_trip_beyond_their_angle_after_the_debounce(cfg, backend):
    make, ctl = backend
    io = make().configure()
    trips = cfg.wiring.calibration.limits.trip_rad
    q = held_pose(cfg)
    q[0, 1] = trips[0][1][1] + 0.05  # beyond arm 1 joint 2's max (read on AI by threshold)
    q[1, 0] = trips[1][0][0] - 0.05  # below arm 2 joint 1's min (read on a PFI line)
    ctl.set_pose(q)
    settle(ctl)
    io.read()
    time.sleep(cfg.wiring.calibration.limits.debounce_s * 2)
    f = io.read()
    assert f.limits[0, 1, 1] and f.limits[1, 0, 0] and f.limits.sum() == 2
    assert f.any_fault and not f.hall_fault.any()
    ctl.set_pose(held_pose(cfg))
    settle(ctl)
    io.read()
    time.sleep(cfg.wiring.calibration.limits.debounce_s * 2)
    f = io.read()
    assert not f.limits.any() and not f.any_fault


@pytest.mark.parametrize("spec,check", [
    ({"kind": "hall_open_wire", "manipulator": 2, "joint": 3},
     lambda f: f.hall_fault[1, 2] and f.hall_fault.sum() == 1 and f.sensor_fault),
    ({"kind": "strain_saturation", "rail": "high"}, lambda f: f.strain_saturated and not f.hall_fault.any()),
    ({"kind": "estop_open_wire", "device": "Dev2"}, lambda f: f.estop),
], ids=["hall_open_wire", "strain_saturation", "estop_open_wire"])
def test_sensor_faults_surface_and_clear(backend, spec, check):
    make, ctl = backend
    io = make().configure()
    fid = ctl.fault(**spec)
    try:
        settle(ctl)
        f = io.read()
        assert check(f)
        assert f.any_fault == (spec["kind"] != "estop_open_wire")  # the e-stop is its own bit
    finally:
        ctl.clear(fid)
    settle(ctl)
    f = io.read()
    assert not f.hall_fault.any() and not f.strain_saturated and not f.estop and not f.any_fault


# --- drivers ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("arm,joint", [(m, j) for m in (1, 2) for j in (1, 2, 3)])
def test_a_positive_duty_turns_each_motor_the_configured_way(cfg, backend, arm, joint):
    make, ctl = backend
    io = make().configure()
    io.activate()
    supply = cfg.wiring.calibration.drivers.supply_v
    c = Command()
    for duty in (0.5, -0.7):
        c.clear()
        c.duty[arm - 1, joint - 1] = duty
        io.write(c)
        v = np.array(settle(ctl)["motor_voltage_v"])
        assert v[arm - 1, joint - 1] == pytest.approx(duty * supply, rel=0.02)
        others = np.ones((2, 3), dtype=bool)
        others[arm - 1, joint - 1] = False
        assert np.all(v[others] == 0.0)
    io.close()
    s = settle(ctl)
    assert arm_stopped(s, 1) and arm_stopped(s, 2)


def test_every_joint_at_once_and_nan_is_never_driven(cfg, backend):
    make, ctl = backend
    io, c = driving(make)
    v = np.array(settle(ctl)["motor_voltage_v"])
    assert np.allclose(v, c.duty * cfg.wiring.calibration.drivers.supply_v, rtol=0.02, atol=0.02)
    c.duty[:] = math.nan
    io.write(c)
    s = settle(ctl)
    assert arm_stopped(s, 1) and arm_stopped(s, 2)


# --- safe outputs ----------------------------------------------------------------------------------


def test_outputs_are_safe_unless_active_and_after_close(backend):
    make, ctl = backend
    io = make().configure()
    s = settle(ctl)
    assert outputs_safe(s, "Dev1") and outputs_safe(s, "Dev2")  # configure writes the safe levels
    c = Command()
    c.duty[:] = MIXED
    io.write(c)  # INACTIVE: the safe levels, not the command
    assert arm_stopped(settle(ctl), 1)
    io.activate()
    io.write(c)
    s = settle(ctl)
    assert np.all(np.abs(s["motor_voltage_v"]) > 1.0)
    io.deactivate()
    assert io.state is State.INACTIVE
    s = settle(ctl)
    assert arm_stopped(s, 1) and arm_stopped(s, 2) and outputs_safe(s, "Dev1") and outputs_safe(s, "Dev2")
    io.activate()
    io.write(c)
    assert not arm_stopped(settle(ctl), 2)
    io.close()
    assert io.state is State.FINALIZED
    s = settle(ctl)
    assert arm_stopped(s, 1) and arm_stopped(s, 2) and outputs_safe(s, "Dev1") and outputs_safe(s, "Dev2")
    io.close()  # idempotent


@pytest.mark.parametrize("fails_on", ["read", "write"])
def test_a_daq_removed_mid_run_faults_with_its_code_and_the_other_device_goes_safe(backend, fails_on):
    make, ctl = backend
    io, c = driving(make, read_first=True)
    s = settle(ctl)
    assert not arm_stopped(s, 1) and not arm_stopped(s, 2)
    fid = ctl.remove_daq("Dev2")
    try:
        with pytest.raises(HalError) as err:
            io.read() if fails_on == "read" else write_and_next(io, c)
        assert err.value.code == DEVICE_REMOVED
        assert io.state is State.ERROR and io.fault is err.value
        s = settle(ctl)
        assert arm_stopped(s, 1) and outputs_safe(s, "Dev1")  # the device that still answers: safe
        assert arm_stopped(s, 2) and not s["daqs"]["Dev2"]["present"]  # unplugged: unpowered
        with pytest.raises(HalError):
            io.activate()  # a latched fault: only a new configure leaves ERROR
        io.write(c)  # in ERROR: the safe levels again, the latched fault not raised again
        assert arm_stopped(settle(ctl), 1)
        with pytest.raises(HalError):
            io.read()
    finally:
        ctl.clear(fid)  # plugged back in: power-up state, the old tasks stay invalid
    io.configure()  # new tasks: drives again
    io.activate()
    io.write(c)
    assert not arm_stopped(settle(ctl), 2)
    io.close()


def test_a_daq_removed_before_configure_fails_the_open_with_its_code(backend):
    make, ctl = backend
    fid = ctl.remove_daq("Dev1")
    try:
        io = make()
        with pytest.raises(HalError) as err:
            io.configure()
        assert err.value.code == DEV_CANNOT_BE_ACCESSED
        assert io.state is State.ERROR
        io.close()
    finally:
        ctl.clear(fid)


def test_the_estop_reads_pressed_and_deactivate_makes_the_outputs_safe(backend):
    make, ctl = backend
    io = make().configure()
    io.activate()
    c = Command()
    c.duty[:] = 0.5
    io.write(c)
    assert not arm_stopped(settle(ctl), 1)
    ctl.estop(True, button=2)
    try:
        settle(ctl)
        f = io.read()
        if getattr(io, "posted_di", False) and not f.estop:
            # ni's di_read="posted": that read's lines were read with the write before the
            # press; the next tick's are read after it (test_ni_di_read.py pins the latency)
            io.write(c)
            f = io.read()
        assert f.estop
        s = settle(ctl)
        assert not s["drivers_powered"] and arm_stopped(s, 1) and arm_stopped(s, 2)
        io.deactivate()  # what the daemon's safety latch does on ESTOP
        s = settle(ctl)
        assert outputs_safe(s, "Dev1") and outputs_safe(s, "Dev2")
    finally:
        ctl.estop(False, button=2)
    settle(ctl)
    assert not io.read().estop
    s = settle(ctl)
    assert s["drivers_powered"] and arm_stopped(s, 1)  # released: powered, still commanded safe


# --- a mis-wired channel map: the DAQ's own error -------------------------------------------------


def test_a_do_on_an_input_only_pfi_fails_the_open_with_its_code(cfg, backend):
    make, ctl = backend
    io = make(miswired(cfg, dir="PFI0"))
    with pytest.raises(HalError) as err:
        io.configure()
    assert err.value.code == DIGITAL_OUTPUT_NOT_SUPPORTED
    assert getattr(err.value.__cause__, "error_code", None) == DIGITAL_OUTPUT_NOT_SUPPORTED  # a DaqError
    io.close()  # the fixture checks that the half-built device's tasks were cleared


def test_a_counter_routed_to_an_input_only_pfi_fails_on_start_and_outputs_stay_safe(cfg, backend):
    make, ctl = backend
    pwm = cfg.wiring.devices[0].drivers.md10c.pwm.model_copy(update={"pfi": "PFI1"})
    io = make(miswired(cfg, pwm=pwm)).configure()  # a counter is routed when it starts
    io.activate()
    c = Command()
    c.duty[0, 2] = 0.5  # the MD10C's counter starts: the route is checked
    with pytest.raises(HalError) as err:
        write_and_next(io, c)  # the read alone would not fail: only the counter's start does
    assert err.value.code == ROUTE_NOT_SUPPORTED
    s = settle(ctl)
    assert arm_stopped(s, 1) and arm_stopped(s, 2)
