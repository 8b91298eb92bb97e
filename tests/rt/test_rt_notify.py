"""The sd_notify client against real AF_UNIX datagram sockets (what systemd listens on)."""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

from coopbeam_rt.rt import Notifier, WatchdogPinger, notifier_from_environment
from coopbeam_rt.rt.notify import watchdog_usec

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture()
def receiver(tmp_path):
    """A bound datagram socket at a path, as systemd's /run/systemd/notify; SO_PASSCRED on, so
    the sender's PID arrives with each message (what NotifyAccess=main checks)."""
    path = str(tmp_path / "notify")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_PASSCRED, 1)
    s.settimeout(5.0)
    yield path, s
    s.close()


def recv(s: socket.socket) -> tuple[str, int]:
    """(message, sender pid)."""
    data, anc, _, _ = s.recvmsg(4096, socket.CMSG_SPACE(struct.calcsize("3i")))
    pid = -1
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == socket.SCM_CREDENTIALS:
            pid, _, _ = struct.unpack("3i", payload[: struct.calcsize("3i")])
    return data.decode(), pid


def test_messages_reach_a_path_socket(receiver):
    path, s = receiver
    n = notifier_from_environment({"NOTIFY_SOCKET": path})
    assert n.enabled
    assert n.ready(status="READY outputs safe, 1000 Hz")
    assert recv(s) == ("READY=1\nSTATUS=READY outputs safe, 1000 Hz", os.getpid())
    assert n.watchdog()
    assert recv(s)[0] == "WATCHDOG=1"
    assert n.status("RUNNING 999.8 Hz\nsecond line")  # STATUS is one line
    assert recv(s)[0] == "STATUS=RUNNING 999.8 Hz second line"
    assert n.extend_timeout(5_000_000)
    assert recv(s)[0] == "EXTEND_TIMEOUT_USEC=5000000"
    assert n.stopping(status="STOPPING ramp")
    assert recv(s)[0] == "STOPPING=1\nSTATUS=STOPPING ramp"
    assert n.sent == 5 and n.dropped == 0
    n.close()


def test_messages_reach_an_abstract_socket():
    name = f"coopbeam-rt-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("\0" + name)
        s.settimeout(5.0)
        n = notifier_from_environment({"NOTIFY_SOCKET": "@" + name})
        assert n.address == b"\0" + name.encode()
        assert n.ready()
        assert s.recv(4096) == b"READY=1"


def test_without_notify_socket_everything_is_a_no_op():
    n = notifier_from_environment({})
    assert not n.enabled
    assert not any((n.ready(), n.watchdog(), n.status("x"), n.stopping()))
    assert n.sent == 0 and n.dropped == 0
    assert not WatchdogPinger(n).poll(0.0)
    # unsupported address forms are off too (with a warning), not an error
    assert not notifier_from_environment({"NOTIFY_SOCKET": "relative/path"}).enabled
    assert not notifier_from_environment({"NOTIFY_SOCKET": "vsock:2:1234"}).enabled


def test_watchdog_usec_follows_sd_watchdog_enabled():
    me = os.getpid()
    assert watchdog_usec({"WATCHDOG_USEC": "2000000"}) == 2_000_000
    assert watchdog_usec({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(me)}) == 2_000_000
    assert watchdog_usec({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(me + 1)}) is None
    for bad in ({}, {"WATCHDOG_USEC": ""}, {"WATCHDOG_USEC": "0"}, {"WATCHDOG_USEC": "x"},
                {"WATCHDOG_USEC": "-5"}, {"WATCHDOG_USEC": "10", "WATCHDOG_PID": "x"}):
        assert watchdog_usec(bad) is None, bad
    n = notifier_from_environment({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "2000000"})
    assert n.watchdog_usec() == 2_000_000


def test_pinger_sends_at_half_the_watchdog_period(receiver):
    path, s = receiver
    n = notifier_from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    p = WatchdogPinger(n)
    assert p.active and p.interval_s == 1.0
    sent = [t for t in (0.0, 0.001, 0.5, 0.999, 1.0, 1.5, 2.0, 2.0) if p.poll(100.0 + t)]
    assert sent == [0.0, 1.0, 2.0]
    assert [recv(s)[0] for _ in sent] == ["WATCHDOG=1"] * 3
    assert not WatchdogPinger(notifier_from_environment({"NOTIFY_SOCKET": path})).active  # no watchdog


def test_unset_environment_keeps_children_out(receiver, monkeypatch):
    path, _ = receiver
    monkeypatch.setenv("NOTIFY_SOCKET", path)
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = notifier_from_environment(unset=True)
    assert n.enabled and n.watchdog_usec() == 1_000_000
    for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
        assert key not in os.environ


def test_a_real_process_notifies_with_its_own_pid(receiver):
    """The daemon's side as a separate process: systemd identifies it by the sender PID."""
    path, s = receiver
    code = ("from coopbeam_rt.rt import notifier_from_environment as f\n"
            "n = f(unset=True)\n"
            "import os, sys\n"
            "assert 'NOTIFY_SOCKET' not in os.environ\n"
            "sys.exit(0 if n.ready(status='READY') and n.stopping() else 1)\n")
    child = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "NOTIFY_SOCKET": path})
    assert child.wait(timeout=60) == 0
    assert recv(s) == ("READY=1\nSTATUS=READY", child.pid)
    assert recv(s) == ("STOPPING=1", child.pid)


def test_a_forked_helper_cannot_speak_for_the_main_process(receiver):
    path, s = receiver
    n = notifier_from_environment({"NOTIFY_SOCKET": path})
    pid = os.fork()
    if pid == 0:  # the child: a telemetry process forked from the loop process
        os._exit(0 if not n.watchdog() else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert n.watchdog()
    assert recv(s) == ("WATCHDOG=1", os.getpid())  # only the parent's message arrived


def test_sends_never_block_nor_raise(receiver, tmp_path):
    path, s = receiver
    n = Notifier(path)
    t0 = time.monotonic()
    results = [n.watchdog() for _ in range(5000)]  # nobody reads: the queue fills up
    assert time.monotonic() - t0 < 5.0
    assert not all(results) and n.dropped == results.count(False) and n.last_error
    gone = Notifier(str(tmp_path / "no-such-socket"))
    assert not gone.ready() and gone.dropped == 1


def test_ping_sends_now_whatever_the_schedule(receiver):
    path, s = receiver
    p = WatchdogPinger(notifier_from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"}))
    assert p.poll(100.0)  # the loop's ping: the next is due at 101
    assert p.ping() and p.ping()  # outside the loop: sent at once
    assert [recv(s)[0] for _ in range(3)] == ["WATCHDOG=1"] * 3
    assert not p.poll(100.5)  # the loop's schedule is unchanged
    assert not WatchdogPinger(notifier_from_environment({"NOTIFY_SOCKET": path})).ping()  # no watchdog


def test_call_pinging_keeps_pinging_while_a_slow_call_runs(receiver):
    """A shutdown wait longer than the watchdog period (the telemetry drain): WATCHDOG=1 keeps
    coming every interval, and the call's result and exceptions come back to the caller."""
    import threading

    from coopbeam_rt.rt.notify import call_pinging

    path, s = receiver
    p = WatchdogPinger(notifier_from_environment({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"}))
    threads = []

    def slow(x, *, y):
        threads.append(threading.current_thread())
        time.sleep(0.32)
        return x + y

    assert call_pinging(p, slow, 1, y=2) == 3
    assert threads[0] is not threading.main_thread()
    s.settimeout(0.2)
    pings = []
    try:
        while True:
            pings.append(recv(s)[0])
    except socket.timeout:
        pass
    assert pings == ["WATCHDOG=1"] * len(pings) and 3 <= len(pings) <= 9  # one per 0.05 s over 0.32 s

    def fails():
        raise KeyError("gone")

    with pytest.raises(KeyError, match="gone"):
        call_pinging(p, fails)
    # without a watchdog: a plain call in this thread
    off = WatchdogPinger(notifier_from_environment({}))
    assert call_pinging(off, lambda: threading.current_thread()) is threading.current_thread()
