"""``sim``: the rig emulator in-process, through its emulated USB-6211 tasks.

The emulated tasks mirror the DAQmx calls the ``ni`` backend makes (one task per device and
kind, created once; one read per input kind and one write per output kind per tick), so the
emulator's DAQmx rules (input-only PFIs, ranges, reserved resources, a removed device) apply
here too.
"""

from __future__ import annotations

import numpy as np

from coopbeam_rt.configuration import RigConfig
from coopbeam_rt.configuration.wiring import DeviceWiring, physical_channel, terminal_name
from hal.base import DeviceIO, RigIO
from hal.counters import PwmPlan


class _SimDevice(DeviceIO):
    def __init__(self, system, d: DeviceWiring) -> None:
        self.calls = 0
        n = d.name
        self.tasks = []
        try:
            self.ai = self._task(system, f"{n}_ai")
            for _, a in d.analog_inputs():
                self.ai.add_ai_voltage_chan(physical_channel(n, a.ai), min_val=-a.range_v,
                                            max_val=a.range_v, terminal_config=a.terminal_config)
            self.di = self._task(system, f"{n}_di")
            for _, pfi in d.digital_inputs():
                self.di.add_di_chan(physical_channel(n, pfi))
            self.ao = self._task(system, f"{n}_ao")
            for _, pin in d.analog_outputs():
                self.ao.add_ao_voltage_chan(physical_channel(n, pin), min_val=0.0, max_val=5.0)
            self.do = self._task(system, f"{n}_do")
            for _, pfi in d.digital_outputs():
                self.do.add_do_chan(physical_channel(n, pfi))
            self.pwm_freq = [float(pwm.frequency_hz) for _, pwm in d.pwm_outputs()]
            self.pwm_plans = [PwmPlan(f) for f in self.pwm_freq]
            # one CO task per counter, so each can be stopped (idle low) on its own
            self.co = []
            for _, pwm in d.pwm_outputs():
                t = self._task(system, f"{n}_{pwm.counter}")
                t.add_co_pulse_chan_freq(physical_channel(n, pwm.counter), freq=pwm.frequency_hz,
                                         duty_cycle=0.5, idle_state="LOW",
                                         output_terminal=terminal_name(n, pwm.pfi))
                self.co.append(t)
            for t in (self.ai, self.di, self.ao, self.do):
                t.start()
        except Exception:
            self.close()
            raise
        self._last_duty: list[float | None] = [None] * len(self.co)  # None: stopped (idle low)
        self._last_do: list[bool] | None = None

    def _task(self, system, name: str):
        t = system.create_task(name)
        self.tasks.append(t)
        return t

    def read(self, ai_out: np.ndarray, di_out: np.ndarray) -> None:
        self.ai.read(out=ai_out)
        self.di.read(out=di_out)
        self.calls += 2

    def write(self, ao: np.ndarray, pwm_duty: np.ndarray, do: np.ndarray) -> None:
        # On-demand outputs hold their last value, so unchanged DO lines and counter duties are
        # not rewritten: fewer driver calls per tick (what matters over USB and gRPC).
        self.ao.write(ao)
        n = 1
        levels = do.tolist()
        if levels != self._last_do:
            self.do.write(levels)
            self._last_do = levels
            n += 1
        last = self._last_duty
        for k, x in enumerate(pwm_duty.tolist()):
            duty = self.pwm_plans[k](x)
            if duty == last[k]:
                continue
            if duty is None:
                self.co[k].stop()
            else:
                self.co[k].write_ctr_freq(self.pwm_freq[k], duty, auto_start=True)
            last[k] = duty
            n += 1
        self.calls += n

    def close(self) -> None:
        for t in self.tasks:
            try:
                t.close()
            except Exception:  # noqa: BLE001
                pass


class SimIO(RigIO):
    """The HAL on an in-process emulated rig (``sim_rig``): give it the emulator's DAQ system."""

    name = "sim"

    def __init__(self, cfg: RigConfig, system) -> None:
        super().__init__(cfg)
        self.system = system

    def _open_device(self, wiring: DeviceWiring) -> DeviceIO:
        return _SimDevice(self.system, wiring)
