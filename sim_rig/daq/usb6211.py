"""Channel-level emulation of a NI USB-6211, with a task API shaped like NI-DAQmx's.

Two sides:

- the **rig side** (the screw terminals): the harness sets the voltage at each AI pin and PFI
  input (:meth:`EmulatedUSB6211.set_ai`, :meth:`~EmulatedUSB6211.set_pfi_input`) and reads
  what the device drives: AO voltages (:meth:`~EmulatedUSB6211.ao_v`) and PFI4..7 outputs as
  :class:`~sim_rig.devices.signals.DigitalSignal` (static level, or a counter's PWM);
- the **host side** (what the HAL calls): :class:`EmulatedSystem` holds devices by name and
  creates :class:`EmulatedTask` objects; a task gets channels of one kind (``add_ai_voltage_chan``,
  ``add_ao_voltage_chan``, ``add_di_chan``, ``add_do_chan``, ``add_co_pulse_chan_freq``) and is
  read/written on demand, one sample per channel, like a DAQmx task with no sample timing.

What is emulated (USB-6211 specifications):

- AI: 16 single-ended inputs (RSE/NRSE), 8 DIFF pairs aiN/aiN+8; ``DEFAULT`` is DIFF for
  ai0..7 and RSE for ai8..15, as DAQmx does for M Series. Ranges +-10, +-5, +-1, +-0.2 V: the
  requested min/max is coerced to the smallest range holding both (DAQmx input limit coercion).
  16-bit: ``code = clip(round(v / lsb), -32768, 32767)``, ``lsb = 2 range / 65536``; reads
  return ``code * lsb`` (so inputs beyond the range read as the range's end: clipping). One AI
  task may run at a time (one ADC).
- AO: ao0, ao1, +-10 V, 16-bit (``lsb = 20 / 65536``); writes outside the channel's min/max are
  rejected whole; outputs hold their value when the task stops or is cleared; power-up 0 V.
- DIO: PFI0..3 = port0/line0..3, input-only; PFI4..7 = port1/line0..3, output-only. Inputs
  read high at or above 1.5 V. Outputs power up low and hold their level.
- Counters ctr0, ctr1: pulse-train generation (frequency, duty) on the 80 MHz timebase, each
  pulse's high and low time at least 2 ticks, values quantised to whole ticks; output routed to
  PFI4..7 (defaults: ctr0 -> PFI4, ctr1 -> PFI5); duty and frequency can be rewritten while
  running; a stopped counter drives its idle state (default low).
- Removal (USB unplugged): every call on a task of that device raises -200045, creating a
  channel on it -201003; outputs read 0 V / low (the device is unpowered). After
  :meth:`~EmulatedUSB6211.reinsert` the device is back at its power-up state and old tasks stay
  invalid (-200045) until cleared.

Time: :meth:`EmulatedSystem.advance` moves every device's clock (counter phase; nothing else
depends on wall time), so a lockstep run is deterministic. All calls take the system's lock,
so a HIL server thread and the rig's thread can share the devices.
"""

from __future__ import annotations

import math
import re
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Optional, Union

import numpy as np

from sim_rig.daq import errors as E
from sim_rig.daq.errors import raise_daq
from sim_rig.devices.signals import LOGIC_THRESHOLD_V, DigitalSignal, NoiseStream

__all__ = ["EmulatedSystem", "EmulatedTask", "EmulatedUSB6211"]

N_AI = 16
AI_RANGES_V = (0.2, 1.0, 5.0, 10.0)  # ascending, for coercion
AO_RANGE_V = 10.0
AO_LSB_V = 2 * AO_RANGE_V / 65536
TIMEBASE_HZ = 80e6
MIN_TICKS = 2
MAX_TICKS = 2**32 - 1
DEFAULT_CTR_TERMINAL = {0: 4, 1: 5}  # ctr0 -> PFI4, ctr1 -> PFI5

_NO_BUFFER = np.empty(0)  # "no checked read buffer yet" (never passed by a caller)

_TERM = {"RSE": "RSE", "NRSE": "NRSE", "DIFF": "DIFF", "DEFAULT": "DEFAULT"}


def _term_name(value: Any) -> str:
    """'RSE' / nidaqmx.constants.TerminalConfiguration.RSE -> 'RSE'."""
    name = getattr(value, "name", value)
    name = str(name).upper()
    if name not in _TERM:
        raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AI.TermCfg\nRequested Value: {value!r}\n"
                  "Possible Values: RSE, NRSE, DIFF")
    return name


def _level_high(value: Any) -> bool:
    name = str(getattr(value, "name", value)).upper()
    if name not in ("LOW", "HIGH"):
        raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: CO.Pulse.IdleState\nRequested Value: "
                  f"{value!r}\nPossible Values: LOW, HIGH")
    return name == "HIGH"


# ---------------------------------------------------------------------------------------------
# Channels
# ---------------------------------------------------------------------------------------------


@dataclass
class _AIChan:
    name: str
    index: int
    term: str  # RSE, NRSE or DIFF (DEFAULT resolved)
    min_val: float
    max_val: float
    range_v: float

    @property
    def neg(self) -> int:
        return self.index + 8 if self.term == "DIFF" else -1


@dataclass
class _AOChan:
    name: str
    index: int
    min_val: float
    max_val: float


@dataclass
class _DIOChan:
    name: str
    pfi: int  # 0..7


@dataclass
class _COChan:
    name: str
    counter: int
    frequency_hz: float
    duty: float
    idle_high: bool
    terminal: str  # as set by the user; checked when the task starts
    _pf: float = -1.0  # the frequency _period was computed for
    _period: int = 0

    @property
    def period_ticks(self) -> int:
        """Timebase ticks per period at ``frequency_hz`` (cached: asked on every duty write)."""
        if self._pf != self.frequency_hz:
            self._pf, self._period = self.frequency_hz, round(TIMEBASE_HZ / self.frequency_hz)
        return self._period


@dataclass
class _Counter:
    running: bool = False
    frequency_hz: float = 0.0
    duty: float = 0.0
    idle_high: bool = False
    pfi: int = -1  # the PFI it drives, -1 if not routed
    phase: float = 0.0
    t0_s: float = 0.0


def _pulse_ticks(frequency_hz: float, duty: float) -> Optional[tuple[float, float]]:
    """(actual frequency, actual duty) on the 80 MHz timebase, or None if not generable."""
    if not (math.isfinite(frequency_hz) and math.isfinite(duty)) or frequency_hz <= 0:
        return None
    period = round(TIMEBASE_HZ / frequency_hz)
    high = round(duty * period)
    low = period - high
    if not (MIN_TICKS <= high <= MAX_TICKS and MIN_TICKS <= low <= MAX_TICKS):
        return None
    return TIMEBASE_HZ / period, high / period


def _co_ok(frequency_hz: float, duty: float) -> tuple[bool, bool]:
    """(frequency ok, duty ok) for error reporting."""
    f_ok = math.isfinite(frequency_hz) and (
        TIMEBASE_HZ / MAX_TICKS <= frequency_hz <= TIMEBASE_HZ / (2 * MIN_TICKS)
    )
    d_ok = math.isfinite(duty) and 0.0 < duty < 1.0 and _pulse_ticks(frequency_hz, duty) is not None
    return f_ok, d_ok


# ---------------------------------------------------------------------------------------------
# The device
# ---------------------------------------------------------------------------------------------


class EmulatedUSB6211:
    """One USB-6211: its pins (rig side) and its state; tasks act on it (host side)."""

    product_type = "USB-6211"

    def __init__(
        self,
        name: str,
        system: "EmulatedSystem",
        *,
        serial_number: int = 0,
        ai_noise_v: float = 0.0,
        noise: NoiseStream | None = None,
    ) -> None:
        self.name = name
        self.system = system
        self.serial_number = serial_number
        self.ai_noise_v = float(ai_noise_v)
        self._noise = noise if noise is not None else NoiseStream(0)
        self.ai_pin_v = [0.0] * N_AI  # voltage at each AI terminal vs AI GND
        self.pfi_in_v = [0.0] * 4  # voltage at PFI0..3
        self.present = True
        self.generation = 0  # bumped by each removal: tasks of an older generation are stale
        self.time_s = 0.0
        self.calls = 0  # host-side calls that reached the device (reads, writes, starts...)
        self._power_up()

    def _power_up(self) -> None:
        self._ao_v = [0.0, 0.0]
        self._do_level = [False] * 4  # PFI4..7 as static lines
        self._pfi_src: list[Optional[Union[str, int]]] = [None] * 4  # None, 'do' or counter
        self.counters = [_Counter(), _Counter()]
        self._reserved: dict[tuple[str, int], "EmulatedTask"] = {}
        self._pfi_sig = [DigitalSignal.low()] * 4  # what PFI4..7 drive (see pfi_signals)
        self._pfi_stale: set[int] = set()  # PFIs whose source changed since their signal was made

    def _refresh_pfi(self, i: int) -> None:
        """PFI ``i`` (4..7) changed source or state (a write, start or stop): its signal is
        rebuilt when someone looks at the pin (a counter's duty may change every tick; building
        a signal nobody reads before the next change is wasted)."""
        self._pfi_stale.add(i)

    def pfi_signals(self) -> list[DigitalSignal]:
        """What PFI4..7 drive now (index 0 = PFI4), as the device is powered. Rig side."""
        if self._pfi_stale:
            for i in self._pfi_stale:
                src = self._pfi_src[i - 4]
                if isinstance(src, int):
                    c = self.counters[src]
                    if c.running and c.pfi == i:
                        sig = DigitalSignal(c.duty, c.frequency_hz, c.phase, c.t0_s)
                    else:
                        sig = DigitalSignal.static(c.idle_high)
                else:
                    sig = DigitalSignal.static(self._do_level[i - 4])
                self._pfi_sig[i - 4] = sig
            self._pfi_stale.clear()
        return self._pfi_sig

    # -- rig side: inputs ------------------------------------------------------------------

    def set_ai(self, pin: Union[int, str], volts: float) -> None:
        """Voltage at an AI terminal (``3`` or ``'ai3'``), relative to AI GND."""
        i = pin if isinstance(pin, int) else int(str(pin).lower().removeprefix("ai"))
        self.ai_pin_v[i] = float(volts)

    def set_pfi_input(self, pfi: Union[int, str], volts: float) -> None:
        """Voltage at PFI0..3."""
        i = pfi if isinstance(pfi, int) else int(str(pfi).upper().removeprefix("PFI"))
        if not 0 <= i <= 3:
            raise ValueError(f"PFI{i} is not an input of the USB-6211")
        self.pfi_in_v[i] = float(volts)

    # -- rig side: outputs -----------------------------------------------------------------

    def ao_v(self, index: Union[int, str]) -> float:
        """Voltage at ao0/ao1 (0 V while the device is removed: it is unpowered)."""
        i = index if isinstance(index, int) else int(str(index).lower().removeprefix("ao"))
        return self._ao_v[i] if self.present else 0.0

    def pfi_output(self, pfi: Union[int, str]) -> DigitalSignal:
        """What PFI4..7 drives: a static level or a running counter's PWM."""
        i = pfi if isinstance(pfi, int) else int(str(pfi).upper().removeprefix("PFI"))
        if not 4 <= i <= 7:
            raise ValueError(f"PFI{i} is not an output of the USB-6211")
        if not self.present:
            return DigitalSignal.low()
        return self.pfi_signals()[i - 4]

    def pfi_level(self, pfi: Union[int, str], t_s: Optional[float] = None) -> bool:
        """Instantaneous level of PFI4..7 at ``t_s`` (default: the device's clock)."""
        return self.pfi_output(pfi).level_at(self.time_s if t_s is None else t_s)

    # -- rig side: events ------------------------------------------------------------------

    def advance(self, dt_s: float) -> None:
        self.time_s += dt_s

    def remove(self) -> None:
        """Unplug the USB cable: unpowered, every task on it fails with -200045."""
        with self.system.lock:
            if self.present:
                self.present = False
                self.generation += 1
                self._power_up()

    def reinsert(self) -> None:
        """Plug it back: power-up state; tasks created before the removal stay invalid."""
        with self.system.lock:
            self.present = True

    def reset_device(self) -> None:
        """DAQmx Reset Device: aborts its tasks and returns to the power-up state."""
        with self.system.lock:
            if not self.present:
                raise_daq(E.DEV_CANNOT_BE_ACCESSED, f"Device: {self.name}")
            self.generation += 1
            self._power_up()

    def __repr__(self) -> str:
        return f"EmulatedUSB6211({self.name!r}, present={self.present})"


# ---------------------------------------------------------------------------------------------
# Physical channel names
# ---------------------------------------------------------------------------------------------

_RANGE = re.compile(r"^(ai|ao|ctr)(\d+)(?::(\d+))?$", re.IGNORECASE)
_LINES = re.compile(r"^port(\d+)(?:/line(\d+)(?::(\d+))?)?$", re.IGNORECASE)


def _expand(spec: str) -> list[tuple[str, str]]:
    """'Dev1/ai0:2, Dev1/ai5' -> [('Dev1', 'ai0'), ('Dev1', 'ai1'), ('Dev1', 'ai2'), ('Dev1', 'ai5')]."""
    out: list[tuple[str, str]] = []
    for item in str(spec).split(","):
        item = item.strip().lstrip("/")
        if not item:
            continue
        dev, _, rest = item.partition("/")
        m = _RANGE.match(rest)
        if m:
            kind, a = m.group(1).lower(), int(m.group(2))
            b = int(m.group(3)) if m.group(3) is not None else a
            step = 1 if b >= a else -1
            out.extend((dev, f"{kind}{k}") for k in range(a, b + step, step))
            continue
        m = _LINES.match(rest)
        if m:
            port = int(m.group(1))
            if m.group(2) is None:
                out.extend((dev, f"port{port}/line{k}") for k in range(4))
            else:
                a = int(m.group(2))
                b = int(m.group(3)) if m.group(3) is not None else a
                step = 1 if b >= a else -1
                out.extend((dev, f"port{port}/line{k}") for k in range(a, b + step, step))
            continue
        out.append((dev, rest))
    return out


# ---------------------------------------------------------------------------------------------
# Tasks
# ---------------------------------------------------------------------------------------------


class EmulatedTask:
    """A DAQmx-like task on one emulated device: one channel kind, on-demand reads and writes."""

    def __init__(self, system: "EmulatedSystem", name: str) -> None:
        self.system = system
        self.name = name
        self.kind: Optional[str] = None  # 'ai', 'ao', 'di', 'do', 'co'
        self.device: Optional[EmulatedUSB6211] = None
        self._generation = -1
        self._chans: list[Any] = []
        self.running = False
        self.closed = False
        self._ai_plan: list[tuple[int, int, float, float]] = []
        self._out: Optional[np.ndarray] = _NO_BUFFER  # the read buffer the fast path fills (see read)
        self._out_mv: Any = None
        self._di_pfis: tuple[int, ...] = ()

    # -- bookkeeping -----------------------------------------------------------------------

    @property
    def channel_names(self) -> list[str]:
        return [c.name for c in self._chans]

    @property
    def number_of_channels(self) -> int:
        return len(self._chans)

    def __enter__(self) -> "EmulatedTask":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"EmulatedTask({self.name!r}, kind={self.kind}, channels={self.channel_names})"

    def _check(self) -> EmulatedUSB6211:
        """Raise as DAQmx does for a cleared task or a removed device; return the device."""
        if self.closed:
            raise_daq(E.INVALID_TASK, task_name=self.name)
        dev = self.device
        if dev is None:
            raise_daq(E.NO_CHANS_IN_TASK, task_name=self.name)
        if not dev.present or dev.generation != self._generation:  # type: ignore[union-attr]
            raise_daq(E.DEVICE_REMOVED, f"Device: {dev.name}", self.name)  # type: ignore[union-attr]
        dev.calls += 1  # type: ignore[union-attr]
        return dev  # type: ignore[return-value]

    def _resolve(self, spec: str, kind: str) -> list[tuple[EmulatedUSB6211, str]]:
        self._out = _NO_BUFFER  # the channels change: the read buffer is checked again
        if self.closed:
            raise_daq(E.INVALID_TASK, task_name=self.name)
        items = _expand(spec)
        if not items:
            raise_daq(E.PHYSICAL_CHAN_DOES_NOT_EXIST, f"Physical Channel Name: {spec!r}", self.name)
        out = []
        for dev_name, chan in items:
            dev = self.system.devices.get(dev_name.lower())
            if dev is None:
                raise_daq(E.INVALID_DEVICE_ID, f"Device Specified: {dev_name}", self.name)
            if not dev.present:
                raise_daq(E.DEV_CANNOT_BE_ACCESSED, f"Device: {dev.name}", self.name)
            self._check_type(dev, chan, kind)
            if self.device is not None and self.device is not dev:
                raise_daq(E.MULTI_DEVS_IN_TASK, f"Devices: {self.device.name}, {dev.name}", self.name)
            if self.kind is not None and self.kind != kind:
                raise_daq(E.MULTI_CHAN_TYPES_IN_TASK, f"Existing channels: {self.kind}, new: {kind}",
                          self.name)
            full = f"{dev.name}/{chan}"
            if any(c.name.lower() == full.lower() for c in self._chans) or any(
                d is dev and c.lower() == chan.lower() for d, c in out
            ):
                raise_daq(E.CHAN_ALREADY_IN_TASK, f"Channel Name: {full}", self.name)
            out.append((dev, chan))
        return out

    def _check_type(self, dev: EmulatedUSB6211, chan: str, kind: str) -> None:
        c = chan.lower()
        exists_as = None
        m = re.fullmatch(r"(ai|ao|ctr)(\d+)", c)
        if m:
            n = int(m.group(2))
            limit = {"ai": N_AI, "ao": 2, "ctr": 2}[m.group(1)]
            if n < limit:
                exists_as = {"ai": "ai", "ao": "ao", "ctr": "co"}[m.group(1)]
        m = re.fullmatch(r"port(\d+)/line(\d+)", c)
        if m and int(m.group(1)) in (0, 1) and int(m.group(2)) < 4:
            exists_as = "di" if m.group(1) == "0" else "do"
        if exists_as is None:
            hint = ""
            if re.fullmatch(r"pfi\d+", c):
                n = int(c[3:])
                if n < 8:
                    hint = (f"\nPFI{n} is a terminal; its static line is "
                            f"{dev.name}/port{n // 4}/line{n % 4}")
            raise_daq(E.PHYSICAL_CHAN_DOES_NOT_EXIST,
                      f"Physical Channel Name: {chan}\nDevice: {dev.name}{hint}", self.name)
        if exists_as == kind:
            return
        if kind == "do" and exists_as == "di":
            raise_daq(E.DIGITAL_OUTPUT_NOT_SUPPORTED,
                      f"Physical Channel: {dev.name}/{chan} (PFI{int(c[-1])}, input-only)", self.name)
        raise_daq(E.INVALID_PHYS_CHAN_TYPE,
                  f"Physical Channel: {dev.name}/{chan}\nChannel type: {exists_as}, requested: {kind}",
                  self.name)

    def _bind(self, dev: EmulatedUSB6211, kind: str) -> None:
        if self.device is None:
            self.device = dev
            self._generation = dev.generation
            self.kind = kind

    # -- channel creation ------------------------------------------------------------------

    def add_ai_voltage_chan(
        self,
        physical_channel: str,
        min_val: float = -10.0,
        max_val: float = 10.0,
        terminal_config: Any = "DEFAULT",
    ) -> list[str]:
        """Add AI voltage channels (DAQmxCreateAIVoltageChan); returns their names."""
        with self.system.lock:
            items = self._resolve(physical_channel, "ai")
            term_req = _term_name(terminal_config)
            if not (math.isfinite(min_val) and math.isfinite(max_val)) or min_val >= max_val:
                raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AI.Min/AI.Max\nRequested: "
                          f"{min_val!r}..{max_val!r}", self.name)
            need = max(abs(min_val), abs(max_val))
            rng = next((r for r in AI_RANGES_V if need <= r * (1 + 1e-12)), None)
            if rng is None:
                raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AI.Max\nRequested Value: "
                          f"{max(max_val, -min_val)!r}\nPossible Values: -10.0 to 10.0", self.name)
            new = []
            for dev, chan in items:
                n = int(chan[2:])
                term = term_req if term_req != "DEFAULT" else ("DIFF" if n < 8 else "RSE")
                if term == "DIFF" and n >= 8:
                    raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AI.TermCfg\nRequested Value: "
                              f"DIFF\nPhysical Channel: {dev.name}/{chan}\nPossible Values: RSE, NRSE "
                              f"(ai{n} is the negative input of ai{n - 8} in DIFF)", self.name)
                new.append(_AIChan(f"{dev.name}/{chan}", n, term, float(min_val), float(max_val),
                                   rng))
            used = {c.index for c in self._chans} | {c.neg for c in self._chans if c.neg >= 0}
            for c in new:
                pins = {c.index} | ({c.neg} if c.neg >= 0 else set())
                clash = pins & used
                if clash:
                    raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AI.TermCfg\nPhysical Channel: "
                              f"{c.name}\nai{min(clash)} is already used in this task (a DIFF "
                              "channel uses aiN and aiN+8)", self.name)
                used |= pins
            self._bind(items[0][0], "ai")
            self._chans.extend(new)
            self._ai_plan = [
                (c.index, c.neg, 2 * c.range_v / 65536, 65536 / (2 * c.range_v)) for c in self._chans
            ]
            return [c.name for c in new]

    def add_ao_voltage_chan(self, physical_channel: str, min_val: float = -10.0,
                            max_val: float = 10.0) -> list[str]:
        """Add AO voltage channels; min/max must lie within the +-10 V range."""
        with self.system.lock:
            items = self._resolve(physical_channel, "ao")
            if not (math.isfinite(min_val) and math.isfinite(max_val)) or min_val >= max_val or (
                min_val < -AO_RANGE_V or max_val > AO_RANGE_V
            ):
                raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: AO.Min/AO.Max\nRequested: "
                          f"{min_val!r}..{max_val!r}\nPossible Values: -10.0 to 10.0", self.name)
            self._bind(items[0][0], "ao")
            new = [_AOChan(f"{d.name}/{c}", int(c[2:]), float(min_val), float(max_val)) for d, c in items]
            self._chans.extend(new)
            return [c.name for c in new]

    def add_di_chan(self, lines: str) -> list[str]:
        """Add DI lines, one channel per line (port0/line0..3 = PFI0..3)."""
        return self._add_dio(lines, "di")

    def add_do_chan(self, lines: str) -> list[str]:
        """Add DO lines, one channel per line (port1/line0..3 = PFI4..7)."""
        return self._add_dio(lines, "do")

    def _add_dio(self, lines: str, kind: str) -> list[str]:
        with self.system.lock:
            items = self._resolve(lines, kind)
            self._bind(items[0][0], kind)
            new = []
            for dev, chan in items:
                m = re.fullmatch(r"port(\d+)/line(\d+)", chan.lower())
                assert m is not None
                new.append(_DIOChan(f"{dev.name}/{chan}", int(m.group(1)) * 4 + int(m.group(2))))
            self._chans.extend(new)
            return [c.name for c in new]

    def add_co_pulse_chan_freq(
        self,
        counter: str,
        freq: float = 1000.0,
        duty_cycle: float = 0.5,
        idle_state: Any = "LOW",
        output_terminal: Optional[str] = None,
    ) -> list[str]:
        """Add a pulse-train (PWM) output on a counter; routed to its default PFI unless
        ``output_terminal`` (``/Dev1/PFI6``) is given (DAQmx property CO.Pulse.Term)."""
        with self.system.lock:
            items = self._resolve(counter, "co")
            f_ok, d_ok = _co_ok(freq, duty_cycle)
            if not f_ok:
                raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: CO.Pulse.Freq\nRequested Value: "
                          f"{freq!r}", self.name)
            if not d_ok:
                raise_daq(E.INVALID_ATTRIBUTE_VALUE, f"Property: CO.Pulse.DutyCyc\nRequested Value: "
                          f"{duty_cycle!r}\nPossible Values: greater than 0, less than 1 (each pulse "
                          "at least 2 ticks of 80 MHz high and low)", self.name)
            idle = _level_high(idle_state)
            self._bind(items[0][0], "co")
            new = []
            for dev, chan in items:
                n = int(chan[3:])
                term = output_terminal or f"/{dev.name}/PFI{DEFAULT_CTR_TERMINAL[n]}"
                new.append(_COChan(f"{dev.name}/{chan}", n, float(freq), float(duty_cycle), idle, term))
            self._chans.extend(new)
            return [c.name for c in new]

    def set_co_pulse_term(self, terminal: str, channel: int = 0) -> None:
        """Route a counter output (DAQmx CO.Pulse.Term); checked when the task starts."""
        with self.system.lock:
            if self.closed:
                raise_daq(E.INVALID_TASK, task_name=self.name)
            if self.kind != "co":
                raise_daq(E.NO_CHANS_IN_TASK, "no counter output channel", self.name)
            self._chans[channel].terminal = terminal

    # -- lifecycle -------------------------------------------------------------------------

    def _resources(self, dev: EmulatedUSB6211) -> list[tuple[str, int]]:
        if self.kind == "ai":
            return [("ai", 0)]
        if self.kind == "ao":
            return [("ao", c.index) for c in self._chans]
        if self.kind == "do":
            return [("pfi_out", c.pfi) for c in self._chans]
        if self.kind == "co":
            out = []
            for c in self._chans:
                out.append(("ctr", c.counter))
                out.append(("pfi_out", self._route(dev, c)))
            return out
        return []  # DI lines are not exclusive

    def _route(self, dev: EmulatedUSB6211, c: _COChan) -> int:
        t = str(c.terminal).strip()
        m = re.fullmatch(r"/?(?:([^/]+)/)?PFI(\d+)", t, re.IGNORECASE)
        if m is None or (m.group(1) is not None and m.group(1).lower() != dev.name.lower()) or int(
            m.group(2)
        ) > 7:
            raise_daq(E.INVALID_ROUTING_DESTINATION, f"Destination Device: {dev.name}\nDestination "
                      f"Terminal: {t}\nProperty: CO.Pulse.Term", self.name)
        n = int(m.group(2))  # type: ignore[union-attr]
        if n < 4:
            raise_daq(E.ROUTE_NOT_SUPPORTED_BY_HW, f"Suggested: route to PFI4..PFI7\nSource: "
                      f"Ctr{c.counter}InternalOutput\nDestination: /{dev.name}/PFI{n} (input-only)\n"
                      "Property: CO.Pulse.Term", self.name)
        return n

    def _claim(self, dev: EmulatedUSB6211, hold: bool) -> None:
        res = self._resources(dev)
        for r in res:
            other = dev._reserved.get(r)
            if other is not None and other is not self:
                what = {"ai": "analog input", "ao": "ao", "pfi_out": "PFI", "ctr": "ctr"}[r[0]]
                label = f"{what}{r[1]}" if r[0] != "ai" else "the AI converter"
                raise_daq(E.RESOURCE_RESERVED, f"Resource: {label} on {dev.name}\nReserved by task: "
                          f"{other.name!r}", self.name)
        if hold:
            for r in res:
                dev._reserved[r] = self

    def _release(self, dev: EmulatedUSB6211) -> None:
        for r, owner in list(dev._reserved.items()):
            if owner is self:
                del dev._reserved[r]

    def start(self) -> None:
        with self.system.lock:
            dev = self._check()
            if self.running:
                return
            if not self._chans:
                raise_daq(E.NO_CHANS_IN_TASK, task_name=self.name)
            self._claim(dev, hold=True)
            self.running = True
            if self.kind == "co":
                for c in self._chans:
                    ctr = dev.counters[c.counter]
                    f, d = _pulse_ticks(c.frequency_hz, c.duty)  # type: ignore[misc]
                    pfi = self._route(dev, c)
                    ctr.running, ctr.frequency_hz, ctr.duty = True, f, d
                    ctr.idle_high, ctr.pfi, ctr.phase, ctr.t0_s = c.idle_high, pfi, 0.0, dev.time_s
                    dev._pfi_src[pfi - 4] = c.counter
                    dev._refresh_pfi(pfi)

    def stop(self) -> None:
        with self.system.lock:
            dev = self._check()
            self._stop(dev)

    def _stop(self, dev: EmulatedUSB6211) -> None:
        if self.kind == "co":
            for c in self._chans:
                ctr = dev.counters[c.counter]
                if ctr.running and dev._reserved.get(("ctr", c.counter)) is self:
                    ctr.running = False  # the output goes to the idle state
                    if ctr.pfi >= 4:
                        dev._refresh_pfi(ctr.pfi)
        self._release(dev)
        self.running = False

    def close(self) -> None:
        """Clear the task (never raises: a HAL must always be able to clean up)."""
        with self.system.lock:
            if self.closed:
                return
            dev = self.device
            if dev is not None and dev.present and dev.generation == self._generation:
                self._stop(dev)
            self.running = False
            self.closed = True

    clear = close

    def is_task_done(self) -> bool:
        with self.system.lock:
            self._check()
            return not self.running

    # -- reads -----------------------------------------------------------------------------

    def read(self, out: Optional[np.ndarray] = None) -> np.ndarray:
        """One sample per channel: volts (AI, float64) or levels (DI, bool)."""
        with self.system.lock:
            dev = self.device
            # the per-tick call: a started task whose device has not gone since (a removal or
            # reset bumps the generation; a running task is bound and not cleared), into the
            # buffer of the last call. Everything else, and every error, takes the general path.
            if self.running and dev.generation == self._generation and out is self._out:
                dev.calls += 1
                mv = self._out_mv
                if self.kind == "ai":
                    if dev.ai_noise_v:
                        return self._read_ai(dev, out)
                    pins = dev.ai_pin_v
                    floor = math.floor
                    k = 0
                    for p, q, lsb, inv in self._ai_plan:
                        code = floor((pins[p] - pins[q] if q >= 0 else pins[p]) * inv + 0.5)
                        mv[k] = (code if -32768 <= code <= 32767 else (32767 if code > 0 else -32768)) * lsb
                        k += 1
                    return out
                if self.kind == "di":
                    pins = dev.pfi_in_v
                    k = 0
                    for p in self._di_pfis:
                        mv[k] = pins[p] >= LOGIC_THRESHOLD_V
                        k += 1
                    return out
            dev = self._check()
            if self.kind not in ("ai", "di"):
                raise_daq(E.INVALID_PHYS_CHAN_TYPE, "read needs an AI or DI task", self.name)
            if not self.running:
                self._claim(dev, hold=False)
            n = len(self._chans)
            if out is None:
                out = np.empty(n, dtype=float if self.kind == "ai" else bool)
            elif out.shape[0] < n:
                raise_daq(E.READ_BUFFER_TOO_SMALL, f"Required: {n}, given: {out.shape[0]}", self.name)
            elif self.running and out.ndim == 1 and out.flags.c_contiguous and out.flags.writeable and \
                    out.dtype == (np.float64 if self.kind == "ai" else np.bool_):
                # this buffer, checked, is what the next calls may fill directly
                self._out, self._out_mv = out, memoryview(out)
                self._di_pfis = tuple(c.pfi for c in self._chans) if self.kind == "di" else ()
            if self.kind == "di":
                pins = dev.pfi_in_v
                for k, c in enumerate(self._chans):
                    out[k] = pins[c.pfi] >= LOGIC_THRESHOLD_V
                return out
            return self._read_ai(dev, out)

    def _read_ai(self, dev: EmulatedUSB6211, out: np.ndarray) -> np.ndarray:
        """Quantise every channel (with the device's noise, if any) into ``out``."""
        pins = dev.ai_pin_v
        sigma = dev.ai_noise_v
        noise = dev._noise
        floor = math.floor
        for k, (p, q, lsb, inv) in enumerate(self._ai_plan):
            v = pins[p] - pins[q] if q >= 0 else pins[p]
            if sigma:
                v += sigma * noise.normal()
            code = floor(v * inv + 0.5)
            if code > 32767:
                code = 32767
            elif code < -32768:
                code = -32768
            out[k] = code * lsb
        return out

    # -- writes ----------------------------------------------------------------------------

    def _values(self, data: Any) -> list[Any]:
        if isinstance(data, np.ndarray):
            vals = data.ravel().tolist()
        elif isinstance(data, (list, tuple)):
            vals = list(data)
        else:
            vals = np.atleast_1d(np.asarray(data)).ravel().tolist()
        if len(vals) != len(self._chans):
            raise_daq(E.WRITE_NUM_CHANS_MISMATCH, f"Channels in task: {len(self._chans)}, in data: "
                      f"{len(vals)}", self.name)
        return vals

    def write(self, data: Any) -> int:
        """Write one value per channel: volts (AO) or levels (DO). Returns samples written (1)."""
        with self.system.lock:
            dev = self.device
            if self.running and self.kind == "ao" and dev.generation == self._generation \
                    and type(data) is np.ndarray and data.shape == (len(self._chans),):
                # the per-tick call: a started AO task, a vector of the right length
                vals = data.tolist()
                for c, v in zip(self._chans, vals):
                    if not c.min_val <= v <= c.max_val:  # also NaN: the general path raises
                        break
                else:
                    dev.calls += 1
                    aov = dev._ao_v
                    floor = math.floor
                    for c, v in zip(self._chans, vals):
                        aov[c.index] = floor(v / AO_LSB_V + 0.5) * AO_LSB_V
                    return 1
            dev = self._check()
            if self.kind == "ao":
                vals = [float(v) for v in self._values(data)]
                for c, v in zip(self._chans, vals):
                    if not (c.min_val <= v <= c.max_val):  # also rejects NaN
                        raise_daq(E.INVALID_AO_DATA_WRITE, f"Channel: {c.name}\nValue: {v!r}\n"
                                  f"Minimum: {c.min_val!r}, Maximum: {c.max_val!r}", self.name)
                if not self.running:
                    self._claim(dev, hold=False)
                for c, v in zip(self._chans, vals):
                    dev._ao_v[c.index] = math.floor(v / AO_LSB_V + 0.5) * AO_LSB_V
                return 1
            if self.kind == "do":
                vals = [bool(v) for v in self._values(data)]
                if not self.running:
                    self._claim(dev, hold=False)
                for c, v in zip(self._chans, vals):
                    dev._do_level[c.pfi - 4] = v
                    dev._pfi_src[c.pfi - 4] = "do"
                    dev._refresh_pfi(c.pfi)
                return 1
            raise_daq(E.INVALID_PHYS_CHAN_TYPE, "write needs an AO or DO task; use write_ctr_freq "
                      "for counters", self.name)
            return 0  # pragma: no cover

    def write_ctr_freq(self, frequency_hz: Any, duty_cycle: Any, auto_start: bool = True) -> int:
        """Update pulse frequency and duty (one value, or one per channel) while generating."""
        with self.system.lock:
            dev = self.device
            if self.running and self.kind == "co" and len(self._chans) == 1 and type(duty_cycle) is float \
                    and dev.generation == self._generation:
                # the per-tick call: a new duty for a running one-counter task at its frequency
                c = self._chans[0]
                if frequency_hz == c.frequency_hz and 0.0 < duty_cycle < 1.0:
                    period = c.period_ticks
                    high = round(duty_cycle * period)
                    if MIN_TICKS <= high <= period - MIN_TICKS:
                        dev.calls += 1
                        c.duty = duty_cycle
                        ctr = dev.counters[c.counter]
                        ad = high / period
                        if ad != ctr.duty:
                            x = ctr.phase + ctr.frequency_hz * (dev.time_s - ctr.t0_s)
                            ctr.phase, ctr.t0_s = x - math.floor(x), dev.time_s
                            ctr.duty = ad
                            dev._refresh_pfi(ctr.pfi)
                        return 1
            dev = self._check()
            if self.kind != "co":
                raise_daq(E.INVALID_PHYS_CHAN_TYPE, "write_ctr_freq needs a counter output task",
                          self.name)
            n = len(self._chans)
            fs = _per_channel(frequency_hz, n, self)
            ds = _per_channel(duty_cycle, n, self)
            ticks = []
            for c, f, d in zip(self._chans, fs, ds):
                pt = _pulse_ticks(f, d) if 0.0 < d < 1.0 else None
                if pt is None:
                    f_ok, _ = _co_ok(f, d)
                    if not f_ok:
                        raise_daq(E.CO_FREQ_OUT_OF_RANGE, f"Channel: {c.name}\nRequested frequency: "
                                  f"{f!r}", self.name)
                    raise_daq(E.CO_DUTY_OUT_OF_RANGE, f"Channel: {c.name}\nRequested duty cycle: "
                              f"{d!r}\nFrequency: {f!r}\nPossible values: greater than 0, less than 1 "
                              "(each pulse at least 2 ticks of 80 MHz)", self.name)
                ticks.append(pt)
            if not self.running:
                if not auto_start:
                    raise_daq(E.CO_WRITE_NOT_RUNNING, task_name=self.name)
                for c, f, d in zip(self._chans, fs, ds):
                    c.frequency_hz, c.duty = f, d
                self.start()
                return 1
            for c, f, d, (af, ad) in zip(self._chans, fs, ds, ticks):
                c.frequency_hz, c.duty = f, d
                ctr = dev.counters[c.counter]
                if af == ctr.frequency_hz and ad == ctr.duty:
                    continue  # the same pulse train: nothing changes on the pin
                x = ctr.phase + ctr.frequency_hz * (dev.time_s - ctr.t0_s)
                ctr.phase, ctr.t0_s = x - math.floor(x), dev.time_s
                ctr.frequency_hz, ctr.duty = af, ad
                dev._refresh_pfi(ctr.pfi)
            return 1


def _per_channel(x: Any, n: int, task: EmulatedTask) -> list[float]:
    """A scalar for every channel, or one value per channel."""
    if isinstance(x, (int, float)) and not isinstance(x, bool):
        return [float(x)] * n
    vals = [float(v) for v in np.atleast_1d(np.asarray(x, dtype=float)).ravel()]
    if len(vals) == 1:
        return vals * n
    if len(vals) != n:
        raise_daq(E.WRITE_NUM_CHANS_MISMATCH, f"Channels in task: {n}, in data: {len(vals)}",
                  task.name)
    return vals


# ---------------------------------------------------------------------------------------------
# The system
# ---------------------------------------------------------------------------------------------


class EmulatedSystem:
    """The emulated DAQmx system: devices by (case-insensitive) name, tasks, one clock, one lock."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.devices: dict[str, EmulatedUSB6211] = {}
        self.tasks: list[EmulatedTask] = []
        self._task_counter = 0

    def add_device(self, name: str, **kwargs: Any) -> EmulatedUSB6211:
        with self.lock:
            if name.lower() in self.devices:
                raise ValueError(f"device {name!r} already exists")
            dev = EmulatedUSB6211(name, self, serial_number=kwargs.pop("serial_number",
                                  0x1F000000 + len(self.devices)), **kwargs)
            self.devices[name.lower()] = dev
            return dev

    def device(self, name: str) -> EmulatedUSB6211:
        dev = self.devices.get(name.lower())
        if dev is None:
            raise_daq(E.INVALID_DEVICE_ID, f"Device Specified: {name}")
        return dev  # type: ignore[return-value]

    @property
    def device_names(self) -> list[str]:
        return [d.name for d in self.devices.values()]

    def create_task(self, name: str = "") -> EmulatedTask:
        with self.lock:
            if not name:
                self._task_counter += 1
                name = f"_unnamedTask<{self._task_counter}>"
            task = EmulatedTask(self, name)
            self.tasks = [t for t in self.tasks if not t.closed]
            self.tasks.append(task)
            return task

    @property
    def time_s(self) -> float:
        return next(iter(self.devices.values())).time_s if self.devices else 0.0

    def advance(self, dt_s: float) -> None:
        with self.lock:
            for dev in self.devices.values():
                dev.advance(dt_s)

    def devices_iter(self) -> Iterable[EmulatedUSB6211]:
        return self.devices.values()

