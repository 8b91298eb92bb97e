"""The client side of the rig emulator's control channel (``coopbeam.EmulatorControl``).

The emulator (``sim_rig.daq.grpc``, run by ``coopbeam-rt emulator serve``) serves, beside NI's
NiDAQmx service, one unary method whose request and response are JSON objects: faults, the
e-stop, a held pose, its state and, after a run, the record of the plant's truth. This module
is what the daemon and the tests use to reach it; it lives with the HAL (the side that talks to
hardware) and knows only the wire format, not the emulator's code.
"""

from __future__ import annotations

import json
from typing import Any, Optional

import grpc

__all__ = ["ControlClient", "METHOD"]

# The wire name of the method (sim_rig.daq.grpc.control.METHOD serves it; a test pins both).
METHOD = "/coopbeam.EmulatorControl/Call"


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

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
