"""Fixtures of the HAL tests (helpers: hal_testing.py)."""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from hal_testing import CONFIG, AfterPostedWrites, start_cli, stop_cli

from coopbeam_rt.configuration import RigConfig, load_config
from hal.backends.ni import NiIO
from hal.emulator_control import ControlClient


@pytest.fixture()
def emulator_cli() -> Iterator[Callable[..., tuple[subprocess.Popen, int]]]:
    """``emulator_cli(*args)`` starts the CLI server (see :func:`hal_testing.start_cli`);
    whatever is still running at the end of the test is killed."""
    started: list[subprocess.Popen] = []

    def start(*args: str, **kw: Any) -> tuple[subprocess.Popen, int]:
        p, port = start_cli(*args, **kw)
        started.append(p)
        return p, port

    yield start
    for p in started:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=20)


@pytest.fixture(scope="module")
def cfg() -> RigConfig:
    return load_config(CONFIG)


@pytest.fixture(scope="module")
def held_server() -> Iterator[tuple[int, ControlClient]]:
    """A held-pose emulator (deterministic truth) in its own process, for a whole module:
    (port, control client). It must exit 0 at the end."""
    p, port = start_cli("--plant", "held")
    ctl = ControlClient(f"127.0.0.1:{port}")
    try:
        yield port, ctl
    finally:
        ctl.close()
        code, out, err = stop_cli(p)
        assert code == 0, (out, err)


@pytest.fixture()
def ni(cfg, held_server):
    """(make, ctl) on the module's held emulator: ``make(**options)`` an NiIO over gRPC (closed
    at the end, after which no task may be left on the server; the e-stop is released again),
    ``ctl`` its control client, waiting for posted writes before it reads the emulator."""
    port, ctl = held_server
    made: list[NiIO] = []

    def make(**kw) -> NiIO:
        io = NiIO(cfg, daq=f"grpc://127.0.0.1:{port}", **kw)
        made.append(io)
        return io

    yield make, AfterPostedWrites(ctl, made)
    for io in made:
        io.close()
    ctl.estop(False, button=1)
    assert ctl.stats()["sessions"] == [], "every task cleared on the server"
