"""systemd's notify protocol (``sd_notify``) without the python-systemd dependency.

The protocol is one datagram of newline-separated ``KEY=VALUE`` assignments sent to the
``AF_UNIX`` socket named in ``$NOTIFY_SOCKET``: a file-system path (``/run/systemd/notify``) or,
when it starts with ``@``, a name in the abstract namespace. systemd learns the sender's PID
from the socket credentials, which is why the unit's ``NotifyAccess=main`` only accepts messages
from the main process: send from the loop process, never from a helper.

The daemon's use (systemd/coopbeam-rt.service is ``Type=notify`` with ``WatchdogSec=``)::

    notifier = notifier_from_environment(unset=True)   # children do not inherit the socket
    ... configure the HAL ...
    notifier.ready(status="READY, outputs safe, 1000 Hz")
    pinger = WatchdogPinger(notifier)                  # half of $WATCHDOG_USEC
    while running:                                     # the loop
        ...
        pinger.poll(now)                               # WATCHDOG=1 when due: one comparison
    notifier.stopping(status="STOPPING")
    call_pinging(pinger, telemetry.stop)               # shutdown waits keep pinging

Outside systemd (``NOTIFY_SOCKET`` unset) every call is a no-op that returns False. Sends never
block and never raise: a full socket queue or a vanished receiver is counted in ``dropped``
(the loop must not stall on a status message).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Callable, Mapping
from typing import Optional, TypeVar, Union

__all__ = ["Notifier", "WatchdogPinger", "call_pinging", "notifier_from_environment", "watchdog_usec"]

T = TypeVar("T")

log = logging.getLogger(__name__)

Address = Union[str, bytes]


def _parse_address(value: Optional[str]) -> Optional[Address]:
    """The socket address of ``$NOTIFY_SOCKET``, or None if unset or unsupported."""
    if not value:
        return None
    if value.startswith("/"):
        return value
    if value.startswith("@"):
        return b"\0" + value[1:].encode()
    # e.g. "vsock:CID:PORT" (systemd >= 253, for VMs): not needed on the rig PC
    log.warning("NOTIFY_SOCKET=%r is not an absolute path or an abstract socket: "
                "systemd notifications are off", value)
    return None


def watchdog_usec(environ: Optional[Mapping[str, str]] = None, pid: Optional[int] = None) -> Optional[int]:
    """The service watchdog timeout in microseconds from ``$WATCHDOG_USEC``, or None when there
    is no watchdog for this process (unset, invalid, zero, or ``$WATCHDOG_PID`` names another
    process), as ``sd_watchdog_enabled``."""
    env = os.environ if environ is None else environ
    raw = env.get("WATCHDOG_USEC")
    if not raw:
        return None
    try:
        usec = int(raw)
    except ValueError:
        return None
    if usec <= 0:
        return None
    wpid = env.get("WATCHDOG_PID")
    if wpid:
        try:
            if int(wpid) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    return usec


class Notifier:
    """Sends notify messages to one socket address (None: a no-op notifier)."""

    def __init__(self, address: Optional[Address], *, watchdog_usec: Optional[int] = None) -> None:
        self.address = address
        self._watchdog_usec = watchdog_usec
        self._pid = os.getpid()  # a forked child must not speak for the main process
        self._sock: Optional[socket.socket] = None
        self.sent = 0
        self.dropped = 0
        self.last_error: Optional[str] = None
        self._warned = False

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def watchdog_usec(self) -> Optional[int]:
        """The watchdog timeout in microseconds systemd expects WATCHDOG=1 within, or None."""
        return self._watchdog_usec

    # --- the messages -----------------------------------------------------------------------
    def ready(self, status: Optional[str] = None) -> bool:
        """``READY=1``: start-up is complete (after configure: HAL open, outputs safe)."""
        return self.send("READY=1", *self._status(status))

    def watchdog(self) -> bool:
        """``WATCHDOG=1``: the loop is alive."""
        return self.send("WATCHDOG=1")

    def status(self, text: str) -> bool:
        """``STATUS=...``: one line shown by ``systemctl status`` (state, rate, faults)."""
        return self.send(*self._status(text))

    def stopping(self, status: Optional[str] = None) -> bool:
        """``STOPPING=1``: the service is shutting down (the controlled stop has begun)."""
        return self.send("STOPPING=1", *self._status(status))

    def extend_timeout(self, usec: int) -> bool:
        """``EXTEND_TIMEOUT_USEC=``: a slow start or stop is still making progress."""
        return self.send(f"EXTEND_TIMEOUT_USEC={int(usec)}")

    @staticmethod
    def _status(text: Optional[str]) -> tuple[str, ...]:
        if text is None:
            return ()
        return ("STATUS=" + " ".join(str(text).split("\n")),)

    def send(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram; True if the socket took it."""
        if self.address is None or not assignments:
            return False
        if os.getpid() != self._pid:
            return False  # a forked helper: NotifyAccess=main would drop it anyway
        data = "\n".join(assignments).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(data, socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL, self.address)
        except OSError as exc:
            self.dropped += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            if not self._warned:  # once: the loop may call this every second for hours
                self._warned = True
                log.warning("systemd notification not delivered to %r: %s", self.address, self.last_error)
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "Notifier":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Notifier({self.address!r}, watchdog_usec={self._watchdog_usec})"


def notifier_from_environment(environ: Optional[Mapping[str, str]] = None, *, unset: bool = False) -> Notifier:
    """A :class:`Notifier` for ``$NOTIFY_SOCKET`` (a no-op one when it is unset).

    ``unset=True`` removes ``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` from
    ``os.environ`` (as ``sd_notify(unset_environment=1)``), so processes started later (the
    telemetry process, subprocesses) cannot talk to systemd in the daemon's name.
    """
    env = os.environ if environ is None else environ
    n = Notifier(_parse_address(env.get("NOTIFY_SOCKET")), watchdog_usec=watchdog_usec(env))
    if unset:
        for key in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID"):
            os.environ.pop(key, None)
    return n


class WatchdogPinger:
    """Sends WATCHDOG=1 at most every ``interval_s`` (default: half the watchdog timeout, as
    sd_watchdog_enabled(3) advises). ``poll(now)`` costs one comparison when nothing is due,
    so the loop can call it every tick. Inactive (poll returns False) without a watchdog."""

    def __init__(self, notifier: Notifier, interval_s: Optional[float] = None) -> None:
        self.notifier = notifier
        usec = notifier.watchdog_usec()
        if interval_s is None:
            interval_s = None if usec is None else usec / 2e6
        self.interval_s = interval_s
        self.active = notifier.enabled and interval_s is not None
        self._next = float("-inf")

    def poll(self, now: float) -> bool:
        """``now``: the loop's monotonic time in s. True when a ping was sent."""
        if not self.active or now < self._next:
            return False
        self._next = now + self.interval_s  # type: ignore[operator]
        return self.notifier.watchdog()

    def ping(self) -> bool:
        """WATCHDOG=1 now, whatever the schedule (outside the loop, where there is no loop
        time to poll with: configure, shutdown). True when a ping was sent."""
        if not self.active:
            return False
        return self.notifier.watchdog()


def call_pinging(pinger: WatchdogPinger, fn: Callable[..., T], *args, **kwargs) -> T:
    """``fn(*args, **kwargs)``, pinging the watchdog every ``pinger.interval_s`` while it runs.

    The loop's pings stop with the loop, but shutdown can wait much longer than WatchdogSec
    (the telemetry process drains and finalises its recording; a remote HAL closes over the
    network): systemd would abort the daemon before its summary is written. So the work runs
    in a helper thread and this thread joins it in slices, pinging between them. Returns what
    ``fn`` returns and re-raises what it raises. Without a watchdog it is a plain call.
    """
    if not pinger.active:
        return fn(*args, **kwargs)
    box: dict = {}

    def work() -> None:
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
            box["error"] = exc

    th = threading.Thread(target=work, name=f"pinging-{getattr(fn, '__name__', 'call')}", daemon=True)
    th.start()
    while True:
        pinger.ping()
        th.join(pinger.interval_s)
        if not th.is_alive():
            break
    if "error" in box:
        raise box["error"]
    return box["value"]
