"""The HIL target of the ``hil`` tests and how the suite starts its own emulator (fixtures in
conftest.py)."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from hal.emulator_control import ControlClient
from hal.emulator_control import start_emulator as start_emulator_process

ROOT = Path(__file__).resolve().parents[2]
RIG = ROOT / "config" / "rig.yaml"


@dataclass
class HilTarget:
    """Where the hil tests point: ``daq`` for ``--daq``; ``control`` is the emulator's control
    channel (None on a real rig's NI server); ``self_started``: the suite owns it."""

    daq: str
    config: Path
    self_started: bool
    control: Optional[ControlClient]
    process: Optional[subprocess.Popen] = None

    @property
    def address(self) -> str:
        return self.daq.removeprefix("grpc://")


def start_emulator(config: Path) -> tuple[subprocess.Popen, int]:
    return start_emulator_process(["--config", str(config)], cwd=ROOT)


def control_or_none(address: str) -> Optional[ControlClient]:
    """The emulator's control channel if the server speaks it (a real NI server does not)."""
    ctl = ControlClient(address, timeout_s=2.0)
    try:
        ctl.call("ping")
    except Exception:  # noqa: BLE001 - grpc.RpcError (UNIMPLEMENTED on a real NI server, or down)
        ctl.close()
        return None
    return ctl
