"""Helpers shared by the HAL tests (fixtures are in conftest.py): the emulator CLI in its own
process, an in-process real-time emulator answering the same control calls, the sensor model's
error bounds and what "safe" looks like on the emulated pins."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from coopbeam_rt.configuration import RigConfig
from hal.emulator_control import ControlClient, start_emulator
from sim_rig.daq.grpc import ControlService, EmulatorProcess, make_emulator
from sim_rig.daq.grpc.control import ControlError

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "config" / "rig.yaml"


def _exact_config() -> Path:
    """config/rig.yaml with the exact emulator (``perturbation.scale: 0``: its sensors are what
    the shipped calibration says). The HAL tests check that the HAL decodes the pins through a
    calibration that matches the sensors; the truth's perturbation is sim_rig's (test_truth)."""
    text = SHIPPED.read_text()
    exact, n = re.subn(r"(?m)^(\s+scale:) 1\.0\b", r"\1 0.0", text)
    assert n == 1, "rig.yaml's wiring.emulation.perturbation.scale moved"
    path = Path(tempfile.mkdtemp(prefix="coopbeam-hal-")) / "rig-exact.yaml"
    path.write_text(exact)
    return path


CONFIG = _exact_config()


# --- the emulator CLI ----------------------------------------------------------------------------


def start_cli(*args: str, config: Path | None = CONFIG) -> tuple[subprocess.Popen, int]:
    """``coopbeam-rt emulator serve ARGS`` on 127.0.0.1 (port 0 unless ARGS say otherwise, the
    exact-emulator CONFIG unless they name one); (process, port) once it prints its listening line."""
    extra = ["--config", str(config)] if config is not None and "--config" not in args else []
    return start_emulator([*extra, *args], cwd=ROOT, timeout_s=30)


def stop_cli(p: subprocess.Popen, sig: int = signal.SIGTERM) -> tuple[int, str, str]:
    """Signal the server and wait: (exit code, stdout, stderr)."""
    p.send_signal(sig)
    try:
        out, err = p.communicate(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, out, err


# --- the same emulator in-process -----------------------------------------------------------------


class LocalControl(ControlClient):
    """:class:`ControlClient`'s calls on an in-process emulator: the same JSON requests to the
    same :class:`ControlService`, without the gRPC hop (so the sim backend's tests drive and
    check the emulator exactly as the ni backend's do)."""

    def __init__(self, service: ControlService) -> None:  # noqa: D107 - no channel
        self.service = service

    def call(self, op: str, **kwargs: Any) -> dict[str, Any]:
        try:
            return json.loads(json.dumps(self.service.handle(json.loads(json.dumps({"op": op, **kwargs})))))
        except ControlError as exc:
            raise RuntimeError(f"{exc.code}: {exc}") from None

    def close(self) -> None:
        pass


def start_local_emulator(cfg: RigConfig) -> tuple[Any, EmulatorProcess, LocalControl]:
    """A held-pose harness stepped in real time on a thread (as the CLI server does), and its
    control: (harness, emulator, control). Stop it with ``emulator.stop()``."""
    harness, plant = make_emulator(cfg, "held")
    em = EmulatorProcess(harness, plant, cfg.simulation.dt_s)
    em.start()
    return harness, em, LocalControl(ControlService(em))


# --- what the sensor model allows and what "safe" is ------------------------------------------------


def hall_error_bound(cfg: RigConfig) -> float:
    """Angle error the sensor model allows: linearity + 4 sigma noise + 1 LSB of +-10 V, in rad."""
    em, cal = cfg.wiring.emulation, cfg.wiring.calibration.hall
    volts = em.hall_linearity_fraction * cal.supply_v + 4 * em.hall_noise_v + 20 / 65536
    return volts / cal.supply_v * cal.electrical_angle_rad / (cal.high_fraction - cal.low_fraction)


def strain_error_bound(cfg: RigConfig) -> float:
    """Deflection error of one strain read: 4 sigma of the amplifier noise, in m (+ rounding)."""
    return 4 * cfg.wiring.emulation.strain_noise_v / abs(cfg.wiring.calibration.strain_gauge.gain_v_per_m) + 1e-6


def outputs_safe(state: dict[str, Any], device: str) -> bool:
    """Sign-magnitude MDDS10 (config/rig.yaml): AO 0 V, every PFI output low (counter stopped)."""
    d = state["daqs"][device]
    return all(abs(v) < 1e-3 for v in d["ao_v"]) and all(s["duty"] == 0.0 for s in d["pfi_out"])


def arm_stopped(state: dict[str, Any], arm: int) -> bool:
    return all(v == 0.0 for v in state["motor_voltage_v"][arm - 1])


def miswired(cfg: RigConfig, **md10c: Any) -> RigConfig:
    """The config with device 1's MD10C wiring changed past the schema (as if hand-edited)."""
    d0, d1 = cfg.wiring.devices
    drivers = d0.drivers.model_copy(update={"md10c": d0.drivers.md10c.model_copy(update=md10c)})
    bad = d0.model_copy(update={"drivers": drivers})
    return cfg.model_copy(update={"wiring": cfg.wiring.model_copy(update={"devices": (bad, d1)})})


class AfterPostedWrites(ControlClient):
    """``ctl``'s calls, but the emulator's truth (``state``) and its counts (``stats``) are read only once every posted
    write of ``hals`` has been answered. The ni backend posts its writes by default
    (``write()`` returns once they are issued), so "write, then look at the pins from the
    emulator's side" needs the write to have landed first; whether a posted write's *failure*
    reaches the loop is tested on its own (test_ni_grpc.py)."""

    def __init__(self, ctl: ControlClient, hals: list[Any]) -> None:  # noqa: D107 - no channel
        self.ctl = ctl
        self.hals = hals

    def call(self, op: str, **kwargs: Any) -> dict[str, Any]:
        if op in ("state", "stats"):  # the truth and the RPC counts include every write made
            for io in self.hals:
                wait = getattr(io, "wait_posted", None)
                if wait is not None:
                    wait()
        return self.ctl.call(op, **kwargs)

    def close(self) -> None:
        pass  # the fixture closes the real client


def started(make: Any, duty: float = 0.3) -> tuple[Any, Any]:
    """(io, command): ``make()`` configured and active, one read and one write of a constant
    ``duty`` on every joint done (the set-up of the ni tests that start from a driving HAL)."""
    from hal.frame import Command

    io = make().configure()
    io.activate()
    c = Command()
    c.duty[:] = duty
    io.read()
    io.write(c)
    return io, c
