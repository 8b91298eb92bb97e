"""The client side of the rig emulator's control channel (``coopbeam.EmulatorControl``).

The emulator (``sim_rig.daq.grpc``, run by ``coopbeam-rt emulator serve``) serves, beside NI's
NiDAQmx service, one unary method whose request and response are JSON objects: faults, the
e-stop, a held pose, its state and, after a run, the record of the plant's truth. This module
is what the daemon and the tests use to reach it; it lives with the HAL (the side that talks to
hardware) and knows only the wire format, not the emulator's code.
"""

from __future__ import annotations

import base64
import json
import re
import selectors
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Optional

import grpc
import numpy as np

__all__ = ["ControlClient", "METHOD", "TRUTH_COLUMNS", "TruthSamples", "start_emulator"]

# The wire name of the method (sim_rig.daq.grpc.control.METHOD serves it; a test pins both).
METHOD = "/coopbeam.EmulatorControl/Call"
#: the truth record's columns on the wire (sim_rig.truth_record.COLUMNS; a test pins both)
TRUTH_COLUMNS = ("t_s", "x_m", "y_m", "theta_rad", "w_mid_m", "w_gauge_m")


@dataclass(frozen=True)
class TruthSamples:
    """The emulator's truth in a window, decoded: ``t_s`` (n,) on the emulator host's monotonic
    clock, ``midpoint`` (n, 3) true x m, y m, theta rad, ``w_mid_m`` / ``w_gauge_m`` (n,) beam
    deflection at the midpoint and the gauge. ``status``: "ok", "partial" (the window's start
    was evicted), "evicted", "empty" (sim_rig.daq.grpc.control ``truth``)."""

    t_s: np.ndarray
    midpoint: np.ndarray
    w_mid_m: np.ndarray
    w_gauge_m: np.ndarray
    status: str
    stride: int
    window_rows: int
    oldest_s: Optional[float]
    newest_s: Optional[float]
    dt_s: float
    span_s: float


class ControlClient:
    """The tests' side of the control channel: ``ControlClient("127.0.0.1:PORT")``."""

    def __init__(self, target: str, timeout_s: float = 5.0) -> None:
        self.channel = grpc.insecure_channel(target)
        self._call = self.channel.unary_unary(METHOD)
        self.timeout_s = timeout_s

    def call(self, op: str, **kwargs: Any) -> dict[str, Any]:
        raw = json.dumps({"op": op, **kwargs}).encode("utf-8")
        return json.loads(self._call(raw, timeout=self.timeout_s).decode("utf-8"))

    def state(self, after_ticks: int = 0) -> dict[str, Any]:
        return self.call("state", after_ticks=after_ticks)

    def fault(self, kind: str, **fields: Any) -> int:
        return int(self.call("fault", fault={"kind": kind, **fields})["id"])

    def clear(self, fault_id: int) -> None:
        self.call("clear", id=fault_id)

    def remove_daq(self, device: str) -> int:
        return self.fault("daq_removed", device=device)

    def estop(self, pressed: bool = True, button: int = 1) -> None:
        self.call("estop", pressed=pressed, button=button)

    def set_pose(self, q: Any, curvature_per_m: Optional[float] = None) -> None:
        self.call("set_pose", q=[list(map(float, r)) for r in q], curvature_per_m=curvature_per_m)

    def stats(self) -> dict[str, Any]:
        return self.call("stats")

    def truth(self, from_s: float, to_s: float, stride: int = 1, max_rows: Optional[int] = None) -> TruthSamples:
        """The truth record's rows with ``from_s <= t <= to_s`` (the emulator host's monotonic s),
        fetched page by page. ``max_rows``: decimate (a stride chosen so at most that many rows
        come back; it multiplies ``stride``). Raises grpc.RpcError as :meth:`call` does
        (UNIMPLEMENTED from a server without the control channel, e.g. NI's own)."""
        if max_rows is not None:
            # an offset past the end: the window's row count, no rows
            first = self.call("truth", from_s=from_s, to_s=to_s, stride=stride, offset=1 << 62)
            total = int(first["count"])
            if total > max_rows:
                stride *= -(-total // max(1, int(max_rows)))
        pages: list[np.ndarray] = []
        offset, reply = 0, None
        while True:
            reply = self.call("truth", from_s=from_s, to_s=to_s, stride=stride, offset=offset)
            n = int(reply["n"])
            if n:
                raw = base64.b64decode(reply["rows_b64"])
                pages.append(np.frombuffer(raw, dtype="<f8").reshape(n, len(TRUTH_COLUMNS)))
            offset += n
            if n == 0 or offset >= int(reply["count"]):
                break
        if tuple(reply["columns"]) != TRUTH_COLUMNS:
            raise ValueError(f"the emulator's truth columns {reply['columns']} are not {TRUTH_COLUMNS}")
        rows = np.concatenate(pages) if pages else np.zeros((0, len(TRUTH_COLUMNS)))
        return TruthSamples(t_s=rows[:, 0].copy(), midpoint=rows[:, 1:4].copy(), w_mid_m=rows[:, 4].copy(),
                            w_gauge_m=rows[:, 5].copy(), status=str(reply["status"]), stride=int(reply["stride"]),
                            window_rows=int(reply["window_rows"]), oldest_s=reply["oldest_s"],
                            newest_s=reply["newest_s"], dt_s=float(reply["dt_s"]), span_s=float(reply["span_s"]))

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


_LISTENING = re.compile(r"listening on grpc://127\.0\.0\.1:(\d+) ")


def start_emulator(args: Sequence[str], *, cwd: Any = None, timeout_s: float = 60.0) -> tuple[subprocess.Popen, int]:
    """``coopbeam-rt emulator serve ARGS`` in its own process (``--port 0`` unless ARGS name a
    port); returns (process, port) once it prints its listening line on 127.0.0.1. The process
    is killed and RuntimeError raised if it does not say so within ``timeout_s``."""
    cmd = [sys.executable, "-m", "coopbeam_rt.cli", "emulator", "serve", *args]
    if "--port" not in args:
        cmd += ["--port", "0"]
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         stdin=subprocess.DEVNULL)
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    if not sel.select(timeout=timeout_s):
        p.kill()
        raise RuntimeError(f"the emulator did not start within {timeout_s:g} s")
    line = p.stdout.readline()
    m = _LISTENING.search(line)
    if m is None:
        p.kill()
        raise RuntimeError(f"the emulator's first line was {line!r}; stderr: {p.stderr.read()}")
    return p, int(m.group(1))
