"""Variants of the shipped rig config for tests, written to a temporary file."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import yaml

RIG = Path(__file__).resolve().parents[1] / "config" / "rig.yaml"


def config_file(tmp_path: Path, name: str, *, faults: Optional[list[dict]] = None,
                centre: Optional[tuple[float, float]] = None) -> Path:
    """config/rig.yaml with the emulator's scheduled ``faults`` (wiring.emulation.faults: the
    CLI has no fault options) and/or another circle ``centre`` (m), as ``tmp_path / name``."""
    data = yaml.safe_load(RIG.read_text())
    if faults is not None:
        data["wiring"]["emulation"]["faults"] = list(faults)
    if centre is not None:
        assert "center_m" in data["trajectory"], "rig.yaml's trajectory is not the circle"
        data["trajectory"]["center_m"] = list(centre)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path
