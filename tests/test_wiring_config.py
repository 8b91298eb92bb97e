"""The ``wiring:`` section: channel map against the USB-6211's capabilities, calibration, faults.

Malformed maps are built like tests/test_config.py does: load config/rig.yaml as plain data,
mutate one thing, dump it to tmp_path and check the loader's message names the exact key, the
bad value and what the USB-6211 allows.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pydantic
import pytest
import yaml

from coopbeam_rt.configuration import ConfigError, load_config, validate_config
from coopbeam_rt.configuration.wiring import (
    PinUse,
    WiringConfig,
    canonical_pin,
    physical_channel,
    terminal_name,
)

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "config" / "rig.yaml"


def base() -> dict[str, Any]:
    """rig.yaml as plain data (merge keys resolved, aliases unshared by the JSON round trip)."""
    return json.loads(json.dumps(yaml.safe_load(RIG.read_text())))


def errors_of(tmp_path: Path, data: Any) -> list[str]:
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError) as info:
        load_config(path)
    errors = info.value.errors
    assert all(e.startswith(f"{path}:") for e in errors), errors
    return errors


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """Mutation at a dotted path below ``wiring`` (digits index lists)."""

    def mutate(d: dict[str, Any]) -> None:
        node: Any = d["wiring"]
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        for p in parents:
            node = node[p]
        node[last] = value

    return mutate


def _del(path: str) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        node: Any = d["wiring"]
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        for p in parents:
            node = node[p]
        del node[last]

    return mutate


def _both(*mutations: Callable[[dict[str, Any]], None]) -> Callable[[dict[str, Any]], None]:
    def mutate(d: dict[str, Any]) -> None:
        for m in mutations:
            m(d)

    return mutate


def _third_device(d: dict[str, Any]) -> None:
    d["wiring"]["devices"].append(dict(d["wiring"]["devices"][1], name="Dev3"))


def _analog_mode(d: dict[str, Any]) -> None:
    d["wiring"]["devices"][0]["drivers"]["mdds10"]["mode"] = "analog"  # dirs are still there


def _pwm_magnitude_on_ctr0(d: dict[str, Any]) -> None:
    ch = d["wiring"]["devices"][1]["drivers"]["mdds10"]["channels"][0]
    del ch["ao"]
    ch["pwm"] = {"counter": "ctr0", "pfi": "PFI7", "frequency_hz": 10000}  # PFI7: channel 1's dir


D0 = "wiring.devices[0]"
D1 = "wiring.devices[1]"

# (name, mutation, fragments every one of which must appear in one message)
INVALID_MAPS: list[tuple[str, Callable[[dict[str, Any]], None], list[str]]] = [
    ("AI beyond ai15", _set("devices.0.hall_sensors.0.ai", "ai16"),
     [f"{D0}.hall_sensors[0].ai: expected an analog input ai0..ai15 (the USB-6211 has 16 in RSE), "
      "got 'ai16'"]),
    ("not a pin name", _set("devices.1.supply_monitor.ai", "A3"),
     [f"{D1}.supply_monitor.ai: expected an analog input ai0..ai15", "got 'A3'"]),
    ("DIFF on ai8..ai15", _set("devices.0.strain_gauge.ai", "ai9"),
     [f"{D0}.strain_gauge.ai: expected ai0..ai7 with terminal_config DIFF (pairs aiN/aiN+8; ai9 is "
      "the negative input of ai1)", "got 'ai9'"]),
    ("pin on the negative input of a DIFF pair", _set("devices.0.limits.0.max.ai", "ai15"),
     [f"{D0}.limits[0].max.ai: ai15 is the negative input of strain_gauge (DIFF); expected each "
      "pin once, got 'ai15'"]),
    ("DIFF pair whose negative input is taken", _set("devices.0.supply_monitor.ai", "ai15"),
     [f"{D0}.strain_gauge.terminal_config: the DIFF pair needs ai15 as its negative input, but "
      "ai15 is already used by supply_monitor"]),
    ("AI used twice", _set("devices.1.hall_sensors.2.ai", "ai0"),
     [f"{D1}.hall_sensors[2].ai: ai0 is already used by hall_sensors[0]; expected each pin once"]),
    ("AI range not a USB-6211 range", _set("devices.0.hall_sensors.1.range_v", 2),
     [f"{D0}.hall_sensors[1].range_v: expected one of the USB-6211 input ranges 10, 5, 1, 0.2",
      "got 2"]),
    ("AI range clips the Hall output", _set("devices.0.hall_sensors.1.range_v", 1),
     [f"{D0}.hall_sensors[1].range_v: expected a range_v >= 4.5 V: +-1 V clips the Hall output"]),
    ("AI range clips a threshold limit", _set("devices.1.limits.2.max.range_v", 0.2),
     [f"{D1}.limits[2].max.range_v: expected a range_v >= 2.75 V: +-0.2 V clips the limit "
      "threshold band"]),
    ("e-stop on an output-only PFI", _set("devices.0.estop.pfi", "PFI5"),
     [f"{D0}.estop.pfi: PFI5 is output-only on the USB-6211 (PFI4..PFI7); expected an input line "
      "PFI0..PFI3, got 'PFI5'"]),
    ("limit on an output-only PFI", _set("devices.1.limits.1.min.pfi", "pfi7"),
     [f"{D1}.limits[1].min.pfi: PFI7 is output-only on the USB-6211"]),
    ("DO (direction) on an input-only PFI", _set("devices.0.drivers.md10c.dir", "PFI2"),
     [f"{D0}.drivers.md10c.dir: PFI2 is input-only on the USB-6211 (PFI0..PFI3); expected an "
      "output line PFI4..PFI7, got 'PFI2'"]),
    ("counter routed to an input-only PFI", _set("devices.0.drivers.md10c.pwm.pfi", "PFI1"),
     [f"{D0}.drivers.md10c.pwm.pfi: a counter output routes only to PFI4..PFI7 on the USB-6211 "
      "(PFI1 is input-only), got 'PFI1'"]),
    ("counter routed to a non-PFI terminal", _set("devices.0.drivers.md10c.pwm.pfi", "ao0"),
     [f"{D0}.drivers.md10c.pwm.pfi: expected PFI4..PFI7 (a USB-6211 counter output routes only "
      "there), got 'ao0'"]),
    ("third counter", _set("devices.1.drivers.md10c.pwm.counter", "ctr2"),
     [f"{D1}.drivers.md10c.pwm.counter: expected a counter ctr0 or ctr1 (the USB-6211 has two), "
      "got 'ctr2'"]),
    ("counter PFI also used as a DO", _set("devices.0.drivers.md10c.pwm.pfi", "PFI6"),
     [f"{D0}.drivers.md10c.pwm.pfi: PFI6 carries the counter output of drivers.md10c.pwm; a PFI "
      "used by a counter is not a DO"]),
    ("counter used twice", _pwm_magnitude_on_ctr0,
     [f"{D1}.drivers.md10c.pwm.counter: ctr0 already generates the PWM of "
      "drivers.mdds10.channels[0].pwm; each counter drives one output"]),
    ("third analog output", _set("devices.0.drivers.mdds10.channels.1.ao", "ao2"),
     [f"{D0}.drivers.mdds10.channels[1].ao: expected an analog output ao0 or ao1 (the USB-6211 "
      "has two), got 'ao2'"]),
    ("AO used twice", _set("devices.0.drivers.mdds10.channels.1.ao", "ao0"),
     [f"{D0}.drivers.mdds10.channels[1].ao: ao0 is already used by drivers.mdds10.channels[0]"]),
    ("PFI input used twice", _set("devices.1.limits.0.min.pfi", "PFI0"),
     [f"{D1}.limits[0].min.pfi: PFI0 is already used by estop; expected each pin once"]),
    ("DO used twice", _set("devices.1.drivers.mdds10.channels.1.dir", "PFI5"),
     [f"{D1}.drivers.md10c.dir: PFI5 is already used by drivers.mdds10.channels[1].dir"]),
    ("direction line in analog mode", _analog_mode,
     [f"{D0}.drivers.mdds10.channels[0].dir: not used in analog mode: remove it (or set mode: "
      "sign_magnitude)", f"{D0}.drivers.mdds10.channels[1].dir: not used in analog mode"]),
    ("sign-magnitude without a direction line", _del("devices.1.drivers.mdds10.channels.0.dir"),
     [f"{D1}.drivers.mdds10.channels[0].dir: missing: required in sign_magnitude mode"]),
    ("sign-magnitude without a magnitude", _del("devices.1.drivers.mdds10.channels.1.ao"),
     [f"{D1}.drivers.mdds10.channels[1]: missing: the magnitude, either ao (a 0..5 V level) or "
      "pwm (a counter)"]),
    ("joint driven twice", _set("devices.0.drivers.md10c.joint", 2),
     [f"{D0}.drivers.md10c.joint: joint 2 is already driven by drivers.mdds10.channels[1]; "
      "expected joints 1, 2 and 3 driven once each, got 2"]),
    ("MD10C PWM too fast", _set("devices.1.drivers.md10c.pwm.frequency_hz", 25000),
     [f"{D1}.drivers.md10c.pwm.frequency_hz: expected frequency_hz <= 20000 (the MD10C's maximum "
      "PWM frequency), got 25000"]),
    ("counter frequency beyond the timebase", _set("devices.1.drivers.md10c.pwm.frequency_hz", 3e7),
     [f"{D1}.drivers.md10c.pwm.frequency_hz: expected a frequency in [0.0186, 2e+07] Hz"]),
    ("limit on both a PFI and an AI", _set("devices.0.limits.1.min.ai", "ai8"),
     [f"{D0}.limits[1].min.ai: expected either pfi or ai, not both"]),
    ("limit on neither", _set("devices.0.limits.2.max", {}),
     [f"{D0}.limits[2].max: missing: either pfi (a PFI0..PFI3 line) or ai (read by threshold)"]),
    ("AI option on a PFI limit", _set("devices.0.limits.0.min.range_v", 10),
     [f"{D0}.limits[0].min.range_v: only used with ai: remove it"]),
    ("two strain gauges", _set("devices.1.strain_gauge", {"ai": "ai7", "terminal_config": "DIFF"}),
     [f"{D1}.strain_gauge: the beam has one strain gauge, already on devices[0]; remove it here"]),
    ("no strain gauge", _set("devices.0.strain_gauge", None),
     ["wiring.devices: missing: one device must carry strain_gauge"]),
    ("two devices on one manipulator", _set("devices.1.manipulator", 1),
     [f"{D1}.manipulator: manipulator 1 is already on devices[0]; expected one device per "
      "manipulator, got 1"]),
    ("manipulator 3", _set("devices.1.manipulator", 3),
     [f"{D1}.manipulator: expected 1 or 2, got 3"]),
    ("duplicate device name", _set("devices.1.name", "DEV1"),
     [f"{D1}.name: device name already used by devices[0]; expected two different names (DAQmx "
      "names are case-insensitive), got 'DEV1'"]),
    ("device name with a channel in it", _set("devices.0.name", "Dev1/ai0"),
     [f"{D0}.name: expected a DAQmx device name such as Dev1", "got 'Dev1/ai0'"]),
    ("not a USB-6211", _set("devices.0.product_type", "USB-6009"),
     [f"{D0}.product_type: expected 'USB-6211', got 'USB-6009'"]),
    ("three devices", _third_device,
     ["wiring.devices: expected a list of exactly 2 devices, one per manipulator (3 given)"]),
    ("two Hall sensors", _del("devices.0.hall_sensors.2"),
     [f"{D0}.hall_sensors: expected a list of exactly 3 Hall sensors (joints 1, 2, 3) (2 given)"]),
    ("unknown key in a device", _set("devices.0.hall_sensor", []),
     [f"{D0}.hall_sensor: unknown key (did you mean 'hall_sensors'?)"]),
    ("bad terminal config", _set("devices.0.hall_sensors.0.terminal_config", "NRSE"),
     [f"{D0}.hall_sensors[0].terminal_config: expected 'RSE' or 'DIFF', got 'NRSE'"]),
]

INVALID_CALIBRATION: list[tuple[str, Callable[[dict[str, Any]], None], list[str]]] = [
    ("trip min above max", _set("calibration.limits.trip_rad.1.2", [2.2, 0.45]),
     ["wiring.calibration.limits.trip_rad[1][2]: expected min < max, got [2.2, 0.45]"]),
    ("NC limit whose broken wire would not read tripped",
     _set("calibration.limits.active_level", "high"),
     ["wiring.calibration.limits.active_level: expected 'low': with normally-closed wiring and "
      "input_bias pull_down, a broken wire reads low, which must mean tripped, got 'high'"]),
    ("normally-open e-stop", _set("calibration.estop.contact", "normally_open"),
     ["wiring.calibration.estop.contact: expected 'normally_closed', got 'normally_open'"]),
    ("Hall band upside down", _set("calibration.hall.high_fraction", 0.05),
     ["wiring.calibration.hall.high_fraction: expected high_fraction > low_fraction (0.1), got 0.05"]),
    ("electrical angle beyond one turn", _set("calibration.hall.electrical_angle_rad", 7.0),
     ["wiring.calibration.hall.electrical_angle_rad: expected an electrical angle in (0, 2 pi]"]),
    ("Hall direction 0", _set("calibration.hall.sensors.0.1.direction", 0),
     ["wiring.calibration.hall.sensors[0][1].direction: expected 1 or -1, got 0"]),
    ("strain gain zero", _set("calibration.strain_gauge.gain_v_per_m", 0),
     ["wiring.calibration.strain_gauge.gain_v_per_m: expected a non-zero gain, got 0"]),
    ("strain offset outside the rails", _set("calibration.strain_gauge.offset_v", 12.0),
     ["wiring.calibration.strain_gauge.offset_v: expected an offset between the rails (-9.5, 9.5) V"]),
    ("hysteresis band outside the signal", _set("calibration.limits.ai_hysteresis_v", 6.0),
     ["wiring.calibration.limits.ai_hysteresis_v: expected the band ai_threshold_v +- "
      "ai_hysteresis_v/2 inside (0, output_high_v = 5.0) V, got 6.0"]),
    ("stop band wider than the stop level", _set("calibration.drivers.mdds10_stop_band_v", 2.5),
     ["wiring.calibration.drivers.mdds10_stop_band_v: expected a number in [0, 2.5), got 2.5"]),
]

INVALID_FAULTS: list[tuple[str, list[Any], list[str]]] = [
    ("both a time and an event",
     [{"kind": "estop_press", "at_s": 1.0, "on": {"kind": "drivers_unpowered"}}],
     ["wiring.emulation.faults[0].on: expected either at_s (a time) or on (an event), not both"]),
    ("no trigger", [{"kind": "brownout", "supply_v": 6.0}],
     ["wiring.emulation.faults[0].at_s: missing: either at_s (a time in s) or on (an event)"]),
    ("unknown fault kind", [{"kind": "meteor_strike", "at_s": 1.0}],
     ["wiring.emulation.faults[0].kind: expected one of 'estop_press'"]),
    ("unknown device", [{"kind": "daq_removed", "device": "Dev9", "at_s": 0.5}],
     ["wiring.emulation.faults[0].device: expected one of the wired devices (Dev1, Dev2), got 'Dev9'"]),
    ("chained to itself",
     [{"kind": "hall_noisy", "manipulator": 1, "joint": 2, "noise_v": 0.1,
       "on": {"kind": "fault_applied", "index": 0}}],
     ["wiring.emulation.faults[0].on.index: expected the index of another entry of faults (0..0, "
      "not 0), got 0"]),
    ("a third e-stop button", [{"kind": "estop_press", "button": 3, "at_s": 0.1}],
     ["wiring.emulation.faults[0].button: expected 1 or 2, got 3"]),
    ("event with a bad joint",
     [{"kind": "driver_fault", "manipulator": 2, "driver": "md10c",
       "on": {"kind": "limit_tripped", "manipulator": 2, "joint": 4, "end": "max"}}],
     ["wiring.emulation.faults[0].on.joint: expected 1, 2 or 3, got 4"]),
]


@pytest.mark.parametrize(
    "mutate, expected",
    [(m, e) for _, m, e in INVALID_MAPS] + [(m, e) for _, m, e in INVALID_CALIBRATION],
    ids=[f"map: {n}" for n, _, _ in INVALID_MAPS] + [f"calibration: {n}" for n, _, _ in INVALID_CALIBRATION])
def test_invalid_channel_map_or_calibration_is_rejected_with_its_message(
    tmp_path: Path, mutate: Callable[[dict[str, Any]], None], expected: list[str]
) -> None:
    data = base()
    mutate(data)
    errors = errors_of(tmp_path, data)
    for fragment in expected:
        assert any(fragment in e for e in errors), f"{fragment!r} not in {errors}"


def test_there_are_at_least_15_invalid_channel_maps() -> None:
    assert len(INVALID_MAPS) >= 15




@pytest.mark.parametrize("faults, expected", [(f, e) for _, f, e in INVALID_FAULTS],
                         ids=[n for n, _, _ in INVALID_FAULTS])
def test_invalid_fault_schedule_is_rejected(tmp_path: Path, faults: list[Any],
                                            expected: list[str]) -> None:
    data = base()
    data["wiring"]["emulation"]["faults"] = faults
    errors = errors_of(tmp_path, data)
    for fragment in expected:
        assert any(fragment in e for e in errors), f"{fragment!r} not in {errors}"


def test_error_points_at_the_line_of_the_bad_pin(tmp_path: Path) -> None:
    good = "strain_gauge: {ai: ai7, range_v: 10, terminal_config: DIFF}"
    assert good in RIG.read_text()
    text = RIG.read_text().replace(good, good.replace("ai7", "ai9"), 1)
    path = tmp_path / "line.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    (error,) = info.value.errors
    line = int(error.split(":")[1])
    assert "strain_gauge: {ai: ai9" in text.splitlines()[line - 1]
    assert "wiring.devices[0].strain_gauge.ai: expected ai0..ai7 with terminal_config DIFF" in error


def test_an_invalid_pin_is_reported_once_not_also_as_a_conflict(tmp_path: Path) -> None:
    data = base()
    data["wiring"]["devices"][0]["estop"]["pfi"] = "PFI4"  # output-only, and the MD10C's PWM pin
    errors = errors_of(tmp_path, data)
    assert len(errors) == 1 and "estop.pfi: PFI4 is output-only" in errors[0], errors


def test_several_problems_are_reported_together(tmp_path: Path) -> None:
    data = base()
    dev = data["wiring"]["devices"][0]
    dev["hall_sensors"][0]["ai"] = "ai16"  # field error
    dev["estop"]["pfi"] = "PFI1"  # pin conflict with limits[0].min (cross check)
    data["wiring"]["calibration"]["limits"]["trip_rad"][0][0] = [3.0, 1.0]  # calibration
    errors = errors_of(tmp_path, data)
    assert len(errors) == 3, errors
    assert any("hall_sensors[0].ai: expected an analog input" in e for e in errors)
    assert any("limits[0].min.pfi: PFI1 is already used by estop" in e for e in errors)
    assert any("trip_rad[0][0]: expected min < max" in e for e in errors)


# ---------------------------------------------------------------------------------------------
# The shipped map
# ---------------------------------------------------------------------------------------------


def test_shipped_rig_wiring_loads() -> None:
    cfg = load_config(RIG)
    w = cfg.wiring
    assert isinstance(w, WiringConfig)
    d1, d2 = w.device(1), w.device(2)
    assert (d1.name, d2.name) == ("Dev1", "Dev2")
    assert w.strain_device is d1 and d2.strain_gauge is None
    assert [h.ai for h in d1.hall_sensors] == ["ai0", "ai1", "ai2"]
    assert d1.strain_gauge is not None and d1.strain_gauge.terminal_config == "DIFF"
    assert d1.estop.pfi == "PFI0"
    assert [lim.min.pfi for lim in d1.limits] == ["PFI1", "PFI2", "PFI3"]
    assert [lim.max.ai for lim in d1.limits] == ["ai4", "ai5", "ai6"]
    for d in (d1, d2):
        assert d.drivers.mdds10.mode == "sign_magnitude"
        assert [c.joint for c in d.drivers.mdds10.channels] == [1, 2]
        assert d.drivers.md10c.joint == 3
        assert (d.drivers.md10c.pwm.counter, d.drivers.md10c.pwm.pfi) == ("ctr0", "PFI4")
        pins = [u.pin for u in d.pin_table()]
        assert len(pins) == len(set(pins))  # no pin twice
    assert "PFI4" in {u.pin for u in d1.pin_table() if u.kind == "ctr_out"}
    assert PinUse("ai15", "ai_neg", "strain_gauge") in d1.pin_table()
    cal = w.calibration
    assert cal.hall.supply_v == 5.0 and (cal.hall.low_fraction, cal.hall.high_fraction) == (0.1, 0.9)
    assert math.isclose(cal.hall.electrical_angle_rad, 2 * math.pi)
    assert cal.limits.contact == "normally_closed" and cal.limits.active_level == "low"
    assert cal.estop.contact == "normally_closed"
    assert cal.strain_gauge.position_m == cfg.simulation.probe_x_m
    assert w.emulation is not None and w.emulation.faults == ()


def test_hal_views_of_a_device() -> None:
    d1 = load_config(RIG).wiring.device(1)  # type: ignore[union-attr]
    roles = [r for r, _ in d1.analog_inputs()]
    assert roles == ["hall_sensors[0]", "hall_sensors[1]", "hall_sensors[2]", "supply_monitor",
                     "strain_gauge", "limits[0].max", "limits[1].max", "limits[2].max"]
    assert d1.digital_inputs() == (("estop", "PFI0"), ("limits[0].min", "PFI1"),
                                   ("limits[1].min", "PFI2"), ("limits[2].min", "PFI3"))
    assert d1.digital_outputs() == (("drivers.mdds10.channels[0].dir", "PFI6"),
                                    ("drivers.mdds10.channels[1].dir", "PFI7"),
                                    ("drivers.md10c.dir", "PFI5"))
    assert d1.analog_outputs() == (("drivers.mdds10.channels[0]", "ao0"),
                                   ("drivers.mdds10.channels[1]", "ao1"))
    (role, pwm), = d1.pwm_outputs()
    assert role == "drivers.md10c.pwm" and pwm.frequency_hz == 10000


def test_pin_names_normalise_and_map_to_daqmx_names(tmp_path: Path) -> None:
    assert canonical_pin("AI3") == "ai3" and canonical_pin(" pfi5 ") == "PFI5"
    assert canonical_pin("Dev1/ai3") is None and canonical_pin(3) is None
    assert physical_channel("Dev1", "ai7") == "Dev1/ai7"
    assert physical_channel("Dev2", "PFI2") == "Dev2/port0/line2"
    assert physical_channel("Dev2", "PFI6") == "Dev2/port1/line2"
    assert physical_channel("Dev1", "CTR1") == "Dev1/ctr1"
    assert terminal_name("Dev1", "pfi4") == "/Dev1/PFI4"
    with pytest.raises(ValueError):
        physical_channel("Dev1", "PFI9")
    data = base()
    data["wiring"]["devices"][0]["hall_sensors"][0]["ai"] = "AI0"
    data["wiring"]["devices"][0]["estop"]["pfi"] = "pfi0"
    cfg = validate_config(data)
    assert cfg.wiring.devices[0].hall_sensors[0].ai == "ai0"  # type: ignore[union-attr]
    assert cfg.wiring.devices[0].estop.pfi == "PFI0"  # type: ignore[union-attr]


def test_wiring_is_optional_and_frozen() -> None:
    data = base()
    del data["wiring"]
    assert validate_config(data).wiring is None
    cfg = load_config(RIG)
    with pytest.raises(pydantic.ValidationError):
        cfg.wiring.devices[0].estop.pfi = "PFI1"  # type: ignore[union-attr,misc]


def test_analog_mode_is_accepted_and_pwm_magnitude_needs_a_fifth_output() -> None:
    data = base()
    mdds = data["wiring"]["devices"][0]["drivers"]["mdds10"]
    mdds["mode"] = "analog"
    for ch in mdds["channels"]:
        del ch["dir"]
    w = validate_config(data).wiring
    assert w is not None and w.devices[0].drivers.mdds10.mode == "analog"
    assert w.devices[0].digital_outputs() == (("drivers.md10c.dir", "PFI5"),)
    # Sign-magnitude with a PWM magnitude needs a counter output *and* a DO per channel: with
    # the MD10C's PWM + DIR that is five outputs, and the USB-6211 has four (PFI4..7).
    data = base()
    _pwm_magnitude_on_ctr0(data)
    data["wiring"]["devices"][1]["drivers"]["mdds10"]["channels"][0]["pwm"]["counter"] = "ctr1"
    with pytest.raises(ConfigError) as info:
        validate_config(data)
    assert any("PFI7 carries the counter output of drivers.mdds10.channels[0].pwm" in e
               for e in info.value.errors), info.value.errors


def test_faults_in_the_config_load() -> None:
    data = base()
    data["wiring"]["emulation"]["faults"] = [
        {"kind": "estop_press", "at_s": 0.5, "duration_s": 0.2},
        {"kind": "daq_removed", "device": "dev2",
         "on": {"kind": "limit_tripped", "manipulator": 1, "joint": 2, "end": "max"}, "delay_s": 0.01},
        {"kind": "hall_open_wire", "manipulator": 2, "joint": 1, "wire": "ground",
         "on": {"kind": "fault_applied", "index": 1}},
    ]
    faults = validate_config(data).wiring.emulation.faults  # type: ignore[union-attr]
    assert [f.kind for f in faults] == ["estop_press", "daq_removed", "hall_open_wire"]
    assert faults[1].on.kind == "limit_tripped" and faults[1].delay_s == 0.01  # type: ignore[union-attr]
