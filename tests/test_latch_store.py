"""The persisted latch file (coopbeam_rt.latch_store): written whole or not at all, read back,
an unreadable file still counts as latched, cleared by the reset, $STATE_DIRECTORY as default."""

from __future__ import annotations

import json
import math
from pathlib import Path

from coopbeam_rt.latch_store import LATCH_FILE, LatchStore, default_state_dir


def test_save_load_clear_round_trip(tmp_path):
    store = LatchStore(tmp_path / "state")  # created on the first save
    assert store.load() is None
    rec = store.save("ESTOP", "e-stop pressed", 1.25, tmp_path / "runs" / "r1")
    assert store.path == tmp_path / "state" / LATCH_FILE
    assert sorted(p.name for p in store.state_dir.iterdir()) == [LATCH_FILE]  # no temp file left
    data = json.loads(store.path.read_text())
    assert data == {"state": "ESTOP", "reason": "e-stop pressed", "time": rec.time, "t_s": 1.25,
                    "run_dir": str(tmp_path / "runs" / "r1")}
    assert store.load() == rec
    assert "ESTOP since" in rec.describe() and "e-stop pressed" in rec.describe()
    store.save("FAULT", "second", 2.0, None)  # replaces the record atomically
    assert store.load().reason == "second"
    store.clear()
    assert store.load() is None and not store.path.exists()
    store.clear()  # nothing to clear: no error


def test_an_unreadable_file_still_refuses(tmp_path):
    store = LatchStore(tmp_path)
    store.path.write_text("{truncated")
    rec = store.load()
    assert rec is not None and rec.state == "FAULT" and "unreadable latch file" in rec.reason
    assert math.isnan(rec.t_s)


def test_state_directory_default():
    assert default_state_dir({}) is None
    assert default_state_dir({"STATE_DIRECTORY": ""}) is None
    assert default_state_dir({"STATE_DIRECTORY": "/var/lib/coopbeam-rt"}) == Path("/var/lib/coopbeam-rt")
    assert default_state_dir({"STATE_DIRECTORY": "/var/lib/a:/var/lib/b"}) == Path("/var/lib/a")
