"""DESIGN's dependency direction, checked on the source: an import against it is a design bug.

Every ``import`` statement (also the ones inside functions) of every module is read with
``ast``; a forbidden import anywhere fails, with the file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def _violations(package: str, forbidden: tuple[str, ...], allowed_files: tuple[str, ...] = ()) -> list[str]:
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in allowed_files:
            continue
        for line, mod in _imports(path):
            if any(mod == f or mod.startswith(f + ".") for f in forbidden):
                bad.append(f"{rel}:{line}: imports {mod}")
    return bad


@pytest.mark.parametrize("package, forbidden, allowed", [
    # sim_rig stands for hardware, which knows nothing of our HAL, controllers or daemon
    ("sim_rig", ("hal", "coopbeam_rt.control", "coopbeam_rt.daemon", "coopbeam_rt.cli"), ()),
    # controllers never touch hardware (ros2_control): no hal, no sim_rig
    ("coopbeam_rt/control", ("hal", "sim_rig"), ()),
    ("coopbeam_rt/model", ("hal", "sim_rig", "coopbeam_rt.control"), ()),
    # hal imports sim_rig only where the sim backend builds its in-process emulator
    ("hal", ("sim_rig",), ("hal/backends/__init__.py", "hal/backends/sim.py")),
])
def test_dependency_direction(package: str, forbidden: tuple[str, ...], allowed: tuple[str, ...]) -> None:
    assert _violations(package, forbidden, allowed) == []


def test_the_check_sees_an_import_inside_a_function(tmp_path: Path) -> None:
    """The scan would catch the import this test plants (a late import inside a function)."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from hal.drivers import DriverEncoder\n", encoding="utf-8")
    assert _imports(f) == [(2, "hal.drivers")]


def test_control_channel_wire_name_matches_the_server() -> None:
    """The HAL's client and the emulator's service name the same method (the wire contract;
    neither imports the other)."""
    from hal.emulator_control import METHOD as client_method
    from sim_rig.daq.grpc.control import METHOD as server_method

    assert client_method == server_method == "/coopbeam.EmulatorControl/Call"
