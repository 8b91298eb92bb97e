"""The harness: the rig's devices on the emulated DAQ pins, wired by config/rig.yaml's channel
map, read and written through tasks built from the same map (as the HAL will build them)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.errors import DaqError

from coopbeam_rt.configuration import RigConfig, load_config
from coopbeam_rt.configuration.wiring import WiringConfig, physical_channel, terminal_name
from sim_rig.daq import EmulatedSystem, Harness
from sim_rig.faults import EStopPress, FaultSchedule

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"
LSB10 = 20.0 / 65536
DT = 0.001


@pytest.fixture(scope="module")
def cfg() -> RigConfig:
    return load_config(RIG)


def mid_angles(rig: Harness) -> np.ndarray:
    """Every joint at its Hall sensor's true mid-span angle (the rig's truth, not the shipped
    calibration, which is off by the truth's offsets; well inside the limits)."""
    return np.array([[rig.rig_truth.hall[3 * m + j].offset_rad for j in range(3)] for m in range(2)])


class Io:
    """Tasks from the channel map: one per device and kind, created once (the HAL's plan)."""

    def __init__(self, system: EmulatedSystem, wiring: WiringConfig) -> None:
        self.wiring = wiring
        self.t: dict[tuple[str, str], Any] = {}
        for d in wiring.devices:
            n = d.name
            ai = system.create_task(f"{n}_ai")
            for _, a in d.analog_inputs():
                ai.add_ai_voltage_chan(physical_channel(n, a.ai), -a.range_v, a.range_v,
                                       a.terminal_config)
            di = system.create_task(f"{n}_di")
            for _, pfi in d.digital_inputs():
                di.add_di_chan(physical_channel(n, pfi))
            ao = system.create_task(f"{n}_ao")
            for _, pin in d.analog_outputs():
                ao.add_ao_voltage_chan(physical_channel(n, pin), 0.0, 5.0)
            do = system.create_task(f"{n}_do")
            for _, pfi in d.digital_outputs():
                do.add_do_chan(physical_channel(n, pfi))
            co = system.create_task(f"{n}_co")
            for _, pwm in d.pwm_outputs():
                co.add_co_pulse_chan_freq(physical_channel(n, pwm.counter), pwm.frequency_hz, 0.5,
                                          output_terminal=terminal_name(n, pwm.pfi))
            for kind, task in (("ai", ai), ("di", di), ("ao", ao), ("do", do)):
                task.start()
            self.t.update({(n, "ai"): ai, (n, "di"): di, (n, "ao"): ao, (n, "do"): do, (n, "co"): co})

    def ai(self, m: int) -> dict[str, float]:
        d = self.wiring.device(m)
        vals = self.t[(d.name, "ai")].read()
        return {role: float(v) for (role, _), v in zip(d.analog_inputs(), vals)}

    def di(self, m: int) -> dict[str, bool]:
        d = self.wiring.device(m)
        vals = self.t[(d.name, "di")].read()
        return {role: bool(v) for (role, _), v in zip(d.digital_inputs(), vals)}

    def task(self, m: int, kind: str) -> Any:
        return self.t[(self.wiring.device(m).name, kind)]


def test_sensors_read_back_through_the_channel_map(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    q = mid_angles(rig)
    q[1, 2] += math.pi / 4  # arm 2 joint 3: an eighth of a turn up from mid-span
    rig.sense(q, 0.0)
    a1, a2 = io.ai(1), io.ai(2)
    lin = rig.emulation.hall_linearity_fraction * 5.0
    noise = 4 * rig.emulation.hall_noise_v + LSB10
    for role in ("hall_sensors[0]", "hall_sensors[1]", "hall_sensors[2]"):
        assert a1[role] == pytest.approx(2.5, abs=noise)  # mid-span: linearity error is 0 there
    # 4 V per turn times the sensor's true slope
    assert a2["hall_sensors[2]"] == pytest.approx(2.5 + 0.5 * rig.rig_truth.hall[5].gain, abs=noise + lin)
    assert a1["supply_monitor"] == pytest.approx(5.0, abs=LSB10)
    for d in (a1, a2):
        for j in range(3):
            assert d[f"limits[{j}].max"] == pytest.approx(5.0, abs=LSB10)  # NC: clear = high
    assert all(io.di(1).values()) and all(io.di(2).values())  # e-stop released, limits clear
    # arm 1, joint 2 to beyond its max trip angle (AI read), joint 1 below its min (PFI read)
    trips = cfg.wiring.calibration.limits.trip_rad  # type: ignore[union-attr]
    q[0, 1] = trips[0][1][1] + 0.01
    q[0, 0] = trips[0][0][0] - 0.01
    rig.sense(q, 0.0)
    assert io.ai(1)["limits[1].max"] == 0.0 and io.di(1)["limits[0].min"] is False
    assert io.di(1)["estop"] is True and io.di(2)["limits[0].min"] is True


def test_a_miswired_rig_reads_the_wrong_joint(cfg: RigConfig) -> None:
    w = cfg.wiring
    assert w is not None
    d1 = w.device(1)
    h = d1.hall_sensors
    swapped = d1.model_copy(update={"hall_sensors": (h[1], h[0], h[2])})
    bad = w.model_copy(update={"devices": (swapped, w.device(2))})
    rig = Harness.from_config(cfg, wiring=bad, seed=1)
    io = Io(rig.system, w)  # the HAL reads the map as shipped
    q = mid_angles(rig)
    q[0, 0] += 1.0  # only joint 1 moves
    rig.sense(q, 0.0)
    a = io.ai(1)
    assert a["hall_sensors[0]"] == pytest.approx(2.5, abs=0.005)  # joint 2's sensor
    assert a["hall_sensors[1]"] == pytest.approx(2.5 + 4.0 / (2 * math.pi), abs=0.03)  # joint 1's


def test_estop_cuts_driver_power_on_the_same_step(cfg: RigConfig) -> None:
    press_at = 0.005
    rig = Harness.from_config(cfg, faults=FaultSchedule().at(press_at, EStopPress(), duration_s=0.003))
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    q = mid_angles(rig)
    trace = []
    for k in range(12):
        rig.sense(q, 0.0)
        estop_ok = io.di(1)["estop"] and io.di(2)["estop"]
        io.task(1, "ao").write([2.5, 0.0])  # joint 1 of arm 1 at half magnitude
        io.task(1, "do").write([True, False, True])
        v = rig.drive()
        trace.append((round(rig.time_s, 6), estop_ok, v[0, 0], rig.motor_states[0][0]))
        rig.advance(DT)
    by_t = {t: (ok, v, s) for t, ok, v, s in trace}
    assert by_t[0.004] == (True, pytest.approx(12.0 * 0.48 / 0.98), "drive")
    ok, v, state = by_t[0.005]  # the press step: e-stop reads pressed and the motors are off
    assert (ok, v, state) == (False, 0.0, "coast")
    assert all(by_t[t][:2] == (False, 0.0) for t in (0.006, 0.007))
    # released at 0.008: powered again, but the MDDS10 waits for zero magnitude (it sees 2.5 V)
    assert by_t[0.008] == (True, 0.0, "brake") and by_t[0.011] == (True, 0.0, "brake")
    assert all(rig.motor_states[m][j] != "drive" for m in (0, 1) for j in (1, 2))


def test_estop_release_then_stop_level_rearms(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    rig.estop.press()
    rig.sense(mid_angles(rig))
    io.task(1, "ao").write([2.5, 2.5])
    assert np.all(rig.drive() == 0.0)
    rig.estop.release()
    rig.sense(mid_angles(rig))
    assert rig.drive()[0, 0] == 0.0 and rig.motor_states[0][0] == "brake"
    io.task(1, "ao").write([0.0, 0.0])  # the HAL's safe output: zero magnitude
    rig.drive()
    io.task(1, "ao").write([5.0, 0.0])
    io.task(1, "do").write([False, False, False])
    assert rig.drive()[0, 0] == pytest.approx(-12.0)


def test_md10c_through_the_counter(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    rig.sense(mid_angles(rig))
    co = io.task(2, "co")
    assert rig.drive()[1, 2] == 0.0 and rig.motor_states[1][2] == "brake"  # PWM idle low: brake
    co.write_ctr_freq(10e3, 0.25)  # auto-start
    io.task(2, "do").write([False, False, True])  # MD10C dir (PFI5) high
    assert rig.drive()[1, 2] == pytest.approx(3.0)
    io.task(2, "do").write([False, False, False])
    assert rig.drive()[1, 2] == pytest.approx(-3.0)
    co.stop()
    assert rig.drive()[1, 2] == 0.0 and rig.motor_states[1][2] == "brake"


def _analog_wiring(w: WiringConfig) -> WiringConfig:
    devices = []
    for d in w.devices:
        mdds = d.drivers.mdds10
        chans = tuple(c.model_copy(update={"dir": None}) for c in mdds.channels)
        mdds = mdds.model_copy(update={"mode": "analog", "channels": chans})
        devices.append(d.model_copy(update={"drivers": d.drivers.model_copy(update={"mdds10": mdds})}))
    return w.model_copy(update={"devices": tuple(devices)})


def test_analog_mode_ao_power_up_and_the_usb_unplug_hazard(cfg: RigConfig) -> None:
    """Why the shipped rig uses sign-magnitude: in analog mode a removed DAQ's AO falls to 0 V,
    which an armed MDDS10 reads as full speed; in sign-magnitude mode 0 V is stop."""
    w = _analog_wiring(cfg.wiring)  # type: ignore[arg-type]
    rig = Harness.from_config(cfg, wiring=w)
    ao = rig.system.create_task()
    ao.add_ao_voltage_chan("Dev1/ao0:1", 0.0, 5.0)
    rig.sense(mid_angles(rig))
    assert rig.daq(1).ao_v(0) == 0.0  # USB-6211 AO power-up state
    rig.drive()
    assert rig.motor_states[0][:2] == ["brake", "brake"]  # 0 V = full speed, refused at power-up
    ao.write([3.75, 3.75])
    rig.drive()
    assert rig.motor_states[0][:2] == ["brake", "brake"]  # still never saw the stop level
    ao.write([2.5, 2.5])
    rig.drive()
    ao.write([3.75, 2.5])
    v = rig.drive()
    assert v[0, 0] == pytest.approx(12.0 * 1.15 / 2.4) and v[0, 1] == 0.0
    rig.daq(1).remove()
    v = rig.drive()
    assert v[0, 0] == pytest.approx(-12.0) and v[0, 1] == pytest.approx(-12.0)  # full reverse!

    safe = Harness.from_config(cfg)  # sign-magnitude, as shipped
    ao2 = safe.system.create_task()
    ao2.add_ao_voltage_chan("Dev1/ao0:1", 0.0, 5.0)
    safe.sense(mid_angles(safe))
    ao2.write([3.0, 3.0])
    assert safe.drive()[0, 0] != 0.0
    safe.daq(1).remove()
    assert np.all(safe.drive()[0] == 0.0)


def test_strain_gauge_through_the_diff_channel(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg, seed=2)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    cal = cfg.wiring.calibration.strain_gauge  # type: ignore[union-attr]
    # the jig's shape (clamped-clamped, midpoint load): midpoint deflection w, curvature at the gauge
    L, x = cfg.plant.beam.length_m, cal.position_m
    w = 1.2e-3
    kappa = w * 24.0 * (4.0 * abs(x) - L) / L**3
    rig.sense(mid_angles(rig), kappa)
    v = io.ai(1)["strain_gauge"]
    t = rig.rig_truth  # the true gain and offset are in the jig's terms: they read w back
    assert (v - t.strain_offset_v) / t.strain_gain_v_per_m == pytest.approx(
        w, abs=4 * 0.002 / abs(t.strain_gain_v_per_m))
    # the shipped (provisional) calibration does not: its gain was derived for mode 1's shape
    assert abs((v - cal.offset_v) / cal.gain_v_per_m - w) > 0.1 * w
    rig.strain_common_mode_v = 0.3  # a ground offset at the amplifier: DIFF rejects it
    rig.sense(mid_angles(rig), kappa)
    assert io.ai(1)["strain_gauge"] == pytest.approx(v, abs=0.012)
    rse = rig.system.create_task()
    rse.add_ai_voltage_chan("Dev1/ai7", -10, 10, "RSE")
    io.task(1, "ai").stop()
    assert rse.read()[0] == pytest.approx(v + 0.3, abs=0.012)  # RSE sees the offset


def test_ratiometric_hall_against_the_supply_monitor(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg, seed=3)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    q = mid_angles(rig) + 1.0
    rig.sense(q)
    before = io.ai(2)
    rig.sensor_supply_v[1] = 4.8
    rig.sense(q)
    after = io.ai(2)
    assert after["supply_monitor"] == pytest.approx(4.8, abs=LSB10)
    r0 = before["hall_sensors[0]"] / before["supply_monitor"]
    r1 = after["hall_sensors[0]"] / after["supply_monitor"]
    assert r1 == pytest.approx(r0, abs=0.001)  # the ratio, not the volts, is the angle


def test_polarity_flips_the_motor_voltage(cfg: RigConfig) -> None:
    w = cfg.wiring
    assert w is not None
    d2 = w.device(2)
    md = d2.drivers.md10c.model_copy(update={"polarity": -1})
    d2 = d2.model_copy(update={"drivers": d2.drivers.model_copy(update={"md10c": md})})
    rig = Harness.from_config(cfg, wiring=w.model_copy(update={"devices": (w.device(1), d2)}))
    rig.sense(mid_angles(rig))
    co = rig.system.create_task()
    co.add_co_pulse_chan_freq("Dev2/ctr0", 10e3, 0.5)
    co.start()
    do = rig.system.create_task()
    do.add_do_chan("Dev2/port1/line1")
    do.write([True])
    assert rig.drive()[1, 2] == pytest.approx(-6.0)
    assert rig.driver_outputs[1][2].voltage_v == pytest.approx(6.0)  # at the terminals


def test_harness_needs_the_strain_sensitivity(cfg: RigConfig) -> None:
    with pytest.raises(ValueError, match="strain_sensitivity_v_m"):
        Harness(cfg.wiring)  # type: ignore[arg-type]
    rig = Harness(cfg.wiring, strain_sensitivity_v_m=1.0)  # type: ignore[arg-type]
    rig.sense(mid_angles(rig), 2.0)
    assert rig.strain.last_v == pytest.approx(2.05, abs=0.01)


def test_removed_daq_raises_on_the_next_call_only_for_that_device(cfg: RigConfig) -> None:
    rig = Harness.from_config(cfg)
    io = Io(rig.system, cfg.wiring)  # type: ignore[arg-type]
    rig.sense(mid_angles(rig))
    io.ai(2)
    rig.daq(2).remove()
    with pytest.raises(DaqError) as info:
        io.ai(2)
    assert info.value.error_code == DAQmxErrors.DEVICE_REMOVED.value == -200045
    io.ai(1)
