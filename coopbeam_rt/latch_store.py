"""The latched FAULT/ESTOP on disk, so that it outlives the process (DESIGN "Safety model":
leaving a latch takes an explicit operator reset; a restart must never move the arms).

When the daemon latches FAULT or ESTOP and a state directory is in use (``run --state-dir``,
by default ``$STATE_DIRECTORY``, which systemd's ``StateDirectory=`` sets), it writes
``<state dir>/latched.json``. While that file exists every ``run`` refuses to start (a user
error: exit 2, nothing moves), until ``coopbeam-rt reset`` has checked the rig (e-stop
released, sensors plausible) and removed it. Dev and demo runs use no state directory and
persist nothing.

The write is atomic (a temporary file in the same directory, fsync, rename, fsync of the
directory): a crash or power cut leaves either no file or a whole one, never a truncated one.
A file that cannot be parsed still counts as latched: refusing to start is the safe reading.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

LATCH_FILE = "latched.json"
#: where ``coopbeam-rt reset`` looks when neither --state-dir nor $STATE_DIRECTORY is given:
#: the unit's StateDirectory=coopbeam-rt
SERVICE_STATE_DIR = Path("/var/lib/coopbeam-rt")


@dataclass(frozen=True)
class LatchRecord:
    state: str  # FAULT | ESTOP
    reason: str
    time: str  # wall clock, ISO 8601 UTC
    t_s: float  # run time of the latch (s since the loop started)
    run_dir: Optional[str]  # the run whose summary.json has the details

    def describe(self) -> str:
        run = f", run {self.run_dir}" if self.run_dir else ""
        return f"{self.state} since {self.time}: {self.reason}{run}"


def default_state_dir(environ: Optional[Mapping[str, str]] = None) -> Optional[Path]:
    """``$STATE_DIRECTORY`` (its first entry: systemd joins several with ':'), or None."""
    env = os.environ if environ is None else environ
    value = env.get("STATE_DIRECTORY", "")
    first = value.split(":", 1)[0]
    return Path(first) if first else None


class LatchStore:
    """``<state dir>/latched.json``: save on a latch, load at configure, clear on reset."""

    def __init__(self, state_dir: Path) -> None:
        self.state_dir = Path(state_dir)
        self.path = self.state_dir / LATCH_FILE

    def save(self, state: str, reason: str, t_s: float, run_dir: Optional[Path]) -> LatchRecord:
        """Write the record atomically (temp + fsync + rename + fsync of the directory)."""
        rec = LatchRecord(state, reason, time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), float(t_s),
                          None if run_dir is None else str(run_dir))
        self.state_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(f".{LATCH_FILE}.{os.getpid()}.tmp")
        data = (json.dumps(asdict(rec), indent=2) + "\n").encode()
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o640)
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, self.path)
        self._fsync_dir()
        return rec

    def load(self) -> Optional[LatchRecord]:
        """The latched record, or None when nothing is latched."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return None
        try:
            d = json.loads(text)
            return LatchRecord(str(d["state"]), str(d["reason"]), str(d["time"]), float(d["t_s"]),
                               d.get("run_dir"))
        except (ValueError, KeyError, TypeError) as exc:
            return LatchRecord("FAULT", f"unreadable latch file ({type(exc).__name__}: {exc})", "unknown",
                               float("nan"), None)

    def clear(self) -> None:
        """Remove the record (the operator's reset); no error if there is none."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            return
        self._fsync_dir()

    def _fsync_dir(self) -> None:
        fd = os.open(self.state_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
