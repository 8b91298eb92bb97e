"""systemd's side of sd_notify for tests: a bound AF_UNIX datagram socket (NOTIFY_SOCKET)."""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path


class Receiver:
    """systemd's side: a bound AF_UNIX datagram socket, drained by a thread while the daemon
    runs (the kernel queues only ~10 datagrams per socket: net.unix.max_dgram_qlen)."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.messages: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop.is_set():
            try:
                self.messages.append(self.sock.recv(4096).decode())
            except socket.timeout:
                continue

    def close(self) -> list[str]:
        time.sleep(0.1)  # the last datagrams
        self._stop.set()
        self._thread.join()
        self.sock.close()
        return self.messages

    def wait_for(self, prefix: str, timeout_s: float) -> bool:
        """True once a message starting with ``prefix`` has arrived (polls; False on timeout)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if any(m.startswith(prefix) for m in list(self.messages)):
                return True
            time.sleep(0.02)
        return False
