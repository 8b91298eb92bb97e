"""The ni backend's DI lines read with the posted writes (``di_read="posted"``, the default).

The DI read (e-stop on PFI0, the min limit switches on PFI1-3) of tick k+1's frame goes out
right after tick k's writes, posted with them; read() waits only for the AI reads. Pinned here,
over gRPC against the emulated DAQ server in its own process: the e-stop's latency in ticks
(posted: the frame of the tick after next at the latest; fresh: the next); the first read of
ACTIVE (and after safe()) reads its lines itself; a posted DI read's failure is the next call's
HalError with its code; which calls read() waits for, the order on the wire and the RPCs per
round (unchanged: one per device and kind).
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hal_testing import outputs_safe, started

from hal.backends.ni import NiIO
from hal.base import HalError, State
from hal.frame import Command

pytestmark = pytest.mark.hil  # the ni backend over gRPC against an emulated DAQ server

DEVICE_REMOVED = -200045


def settled(ctl) -> None:
    """Two emulator periods from now: the emulated DI lines show what was just pressed."""
    ctl.state(after_ticks=2)


def test_posted_is_the_default_and_fresh_or_confirmed_writes_read_their_own_lines(cfg):
    assert NiIO(cfg, daq="grpc://127.0.0.1:1").posted_di
    assert not NiIO(cfg, daq="grpc://127.0.0.1:1", di_read="fresh").posted_di
    assert not NiIO(cfg, daq="grpc://127.0.0.1:1", writes="confirmed").posted_di  # posted with posted writes only
    assert not NiIO(cfg, daq="grpc://127.0.0.1:1", concurrency="none").posted_di
    with pytest.raises(HalError, match="di_read"):
        NiIO(cfg, daq="grpc://127.0.0.1:1", di_read="stale")


@pytest.mark.parametrize("di_read", ["posted", "fresh"])
def test_a_pressed_estop_is_seen_by_the_tick_after_next_at_the_latest(ni, di_read):
    """Pressed between two ticks (after tick k's writes have been answered, before tick k+1's
    read, the worst case for posted): fresh shows it in frame k+1, posted in frame k+2 --
    frame k+1 carries the lines read with tick k's writes, before the press -- and every frame
    after; released, likewise."""
    make, ctl = ni
    io = make(di_read=di_read).configure()
    io.activate()
    c = Command()
    c.duty[:] = 0.2
    for _ in range(3):
        assert not io.read().estop
        io.write(c)
    for pressed in (True, False):
        io.wait_posted()  # tick k's writes (and posted DI read) have been answered
        ctl.estop(pressed, button=1)
        settled(ctl)
        seen = []
        for _ in range(4):
            seen.append(io.read().estop)
            io.write(c)
        if di_read == "fresh":
            assert seen == [pressed] * 4
        else:
            assert seen == [not pressed] + [pressed] * 3  # one period late, never later


def test_a_press_while_the_loop_runs_is_never_seen_later_than_the_tick_after_next(ni):
    """Pressed at a moment the test does not control (between a write and the next read, with
    the posted calls possibly still in flight): frame k+1 may or may not show it, k+2 does."""
    make, ctl = ni
    io = make().configure()
    io.activate()
    c = Command()
    for _ in range(3):
        io.read()
        io.write(c)
    ctl.estop(True, button=1)
    settled(ctl)
    io.read()  # k+1: either
    io.write(c)
    assert io.read().estop  # k+2


@pytest.mark.parametrize("reset", ["configure", "activate", "safe"])
def test_the_first_read_after_activate_or_safe_reads_its_lines_itself(ni, reset):
    """A DI read posted before the e-stop was pressed is not handed out after a
    (re)activation or safe(): the first frame shows the press."""
    make, ctl = ni
    io = make()
    c = Command()
    c.duty[:] = 0.2
    if reset != "configure":
        io.configure()
        io.activate()
        io.read()
        io.write(c)  # a DI read posted (and answered below): the press is after it
        io.wait_posted()
    ctl.estop(True, button=1)
    settled(ctl)
    if reset == "configure":
        io.configure()
        io.activate()
    elif reset == "activate":
        io.deactivate()
        io.activate()
    else:
        io.safe()
    assert io.read().estop


def _daq_error(code: int):
    from nidaqmx.errors import DaqError

    def failing(*a, **k):
        raise DaqError("injected DI read failure", code)

    return failing


def test_a_posted_di_read_failure_is_the_next_calls_halerror_with_its_code(ni):
    make, ctl = ni
    io, c = started(make)
    io.wait_posted()
    io.read()
    dev = io._io[1]
    real = dev.di_reader.read_one_sample_one_line
    code = -200279
    dev.di_reader.read_one_sample_one_line = _daq_error(code)
    try:
        io.write(c)  # posted: returns; the DI read goes out with the writes and fails
        io.wait_posted()
        assert io.state is State.ACTIVE
    finally:
        dev.di_reader.read_one_sample_one_line = real
    with pytest.raises(HalError) as err:
        io.read()
    assert err.value.code == code and io.state is State.ERROR
    assert "DI read, posted" in str(err.value)
    s = ctl.state(after_ticks=2)
    assert outputs_safe(s, "Dev1") and outputs_safe(s, "Dev2")


def test_a_daq_removed_between_ticks_fails_the_posted_di_read_and_the_next_call_raises(ni):
    """A constant command: the tick's only posted call is the DI read; the DAQ is unplugged
    after the read, before the write: that DI read fails, and the next call (here the next
    write) raises it with its code, after the safe levels went to the other device."""
    make, ctl = ni
    io, c = started(make)
    io.read()
    io.wait_posted()
    fid = ctl.remove_daq("Dev2")
    try:
        io.write(c)  # unchanged outputs: only the DI reads go out (Dev2's fails)
        io.wait_posted()
        assert io.state is State.ACTIVE
        with pytest.raises(HalError) as err:
            io.write(c)
        assert err.value.code == DEVICE_REMOVED and io.state is State.ERROR
        assert "DI read, posted" in str(err.value)
        assert outputs_safe(ctl.state(after_ticks=2), "Dev1")
        io.close()
    finally:
        ctl.clear(fid)


class _Spy:
    """Wraps every driver call of a NiIO's devices: ``log`` gets (tag, device, kind) at each
    call's start, where tag is what the test set in ``tag``; ``in_flight`` counts the calls
    of each kind under way, and ``shared`` records any call that started while a call of
    another phase (read: AI/DI; write: the rest) was under way."""

    READS = ("ai", "di")

    def __init__(self, io: NiIO) -> None:
        self.tag = ""
        self.log: list[tuple[str, str, str]] = []
        self.lock = threading.Lock()
        self.in_flight: dict[str, int] = {}
        self.overlaps: list[tuple[str, dict[str, int]]] = []
        for dev in io._io:
            self._wrap(dev.ai_reader, "read_one_sample", dev.name, "ai")
            self._wrap(dev.di_reader, "read_one_sample_one_line", dev.name, "di")
            self._wrap(dev.ao_writer, "write_one_sample", dev.name, "ao")
            self._wrap(dev.do_writer, "write_one_sample_one_line", dev.name, "do")
            for w in dev.co_writers:
                self._wrap(w, "write_one_sample_pulse_frequency", dev.name, "co")

    def _wrap(self, obj, method: str, device: str, kind: str) -> None:
        real = getattr(obj, method)

        def call(*a, **k):
            with self.lock:
                self.log.append((self.tag, device, kind))
                if kind == "ai" and any(n for other, n in self.in_flight.items() if other != "ai"):
                    self.overlaps.append((kind, dict(self.in_flight)))
                self.in_flight[kind] = self.in_flight.get(kind, 0) + 1
            try:
                return real(*a, **k)
            finally:
                with self.lock:
                    self.in_flight[kind] -= 1

        setattr(obj, method, call)

    def kinds(self, tag: str) -> list[str]:
        return sorted(k for t, _, k in self.log if t == tag)


@pytest.mark.parametrize("concurrency", ["call", "device"])
def test_read_waits_for_the_ai_reads_only_and_a_round_makes_the_same_calls(ni, concurrency):
    make, ctl = ni
    io = make(concurrency=concurrency).configure()
    io.activate()
    spy = _Spy(io)
    c = Command()
    before = ctl.stats()["rpc_counts"]
    calls0 = io.calls
    n = 20
    for k in range(n):
        c.duty[:] = 0.31 + 0.01 * (k % 5)  # AO and counter written every round, directions once
        spy.tag = f"read{k}"
        io.read()
        spy.tag = f"write{k}"
        io.write(c)
        io.wait_posted()  # everything write() issued is in write{k}'s tag
    spy.tag = "end"
    # the first read of ACTIVE reads its lines itself; every later one only the AI
    assert spy.kinds("read0") == ["ai", "ai", "di", "di"]
    for k in range(1, n):
        assert spy.kinds(f"read{k}") == ["ai", "ai"], k
    for k in range(n):  # the DI reads went out with the writes: after them, in that phase
        w = spy.kinds(f"write{k}")
        assert w.count("di") == 2 and w.count("ai") == 0 and len(w) > 2, (k, w)
    # per round, one call per device and kind, as with fresh DI reads: n + 1 DI reads per
    # device for n reads (the last round's posted one, answered, still unused)
    delta = {m: v - before.get(m, 0) for m, v in ctl.stats()["rpc_counts"].items() if v - before.get(m, 0)}
    assert delta["ReadAnalogF64"] == 2 * n and delta["ReadDigitalLines"] == 2 * (n + 1)
    assert delta["WriteAnalogF64"] == 2 * n and delta["WriteCtrFreqScalar"] == 2 * n
    assert io.calls - calls0 == sum(delta.values())


def test_nothing_shares_the_read_phase_and_its_ai_reads_go_first(ni):
    """Back to back (no wait between a write and the next read): after the first read (which
    reads its DI lines itself, beside the AI) no write or DI read is under way when an AI read
    starts; with fresh DI (calls in order, concurrency="none") the
    AI reads go out before the DI reads."""
    make, _ = ni
    io = make().configure()
    io.activate()
    spy = _Spy(io)
    c = Command()
    for k in range(30):
        c.duty[:] = 0.3 * np.sin(0.3 * k + np.arange(6).reshape(2, 3))
        io.read()
        if k == 0:
            assert spy.kinds("") == ["ai", "ai", "di", "di"]
            spy.overlaps.clear()
        io.write(c)
    assert not spy.overlaps, spy.overlaps[:3]
    io2 = make(di_read="fresh", concurrency="none").configure()
    io2.activate()
    spy2 = _Spy(io2)
    spy2.tag = "read"
    io2.read()
    assert [(d, k) for _, d, k in spy2.log] == [("Dev1", "ai"), ("Dev2", "ai"), ("Dev1", "di"), ("Dev2", "di")]


def test_a_posted_di_read_older_than_di_max_age_s_is_not_used(ni):
    make, _ = ni
    io = make(di_max_age_s=0.0).configure()  # every posted read too old: each read reads its own
    io.activate()
    spy = _Spy(io)
    c = Command()
    for k in range(3):
        spy.tag = f"read{k}"
        io.read()
        spy.tag = "write"
        io.write(c)
        io.wait_posted()  # its DI read counted as the write's
    assert all(spy.kinds(f"read{k}") == ["ai", "ai", "di", "di"] for k in range(3))
