"""The HIL target: an emulator this suite starts (``emulator serve``, the rig plant, in its own
process, real time) or the ``--daq`` server given on the pytest command line.

The self-started emulator runs the shipped rig config with the Hall offsets a perfect one-point
calibration would give (``emulator truth --write-calibrated-config``), the plant at rest at the start pose,
until the session ends; every test that drives it leaves the arms at rest wherever its run
ended (the gear train holds them), as a rig would be between experiments.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from hil_target import RIG, ROOT, HilTarget, control_or_none, start_emulator

from hal.emulator_control import ControlClient


@pytest.fixture(scope="session")
def hil(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Iterator[HilTarget]:
    daq = request.config.getoption("--daq")
    cfg_opt = request.config.getoption("--hil-config")
    config = Path(cfg_opt).resolve() if cfg_opt else RIG
    if daq is not None:
        from hal.backends import valid_daq_url

        if not valid_daq_url(daq):
            raise pytest.UsageError(f"--daq {daq!r}: expected grpc://HOST:PORT")
        target = HilTarget(daq, config, False, control_or_none(daq.removeprefix("grpc://")))
        yield target
        if target.control is not None:
            target.control.close()
        return
    # the suite's own emulator: the shipped rig with the emulator's default truth, and the Hall
    # offsets of a perfect one-point calibration (issue 10: the Table 6 bound applies with the
    # true offsets written into the config until the calibration tools exist)
    calibrated = tmp_path_factory.mktemp("hil") / "rig-calibrated.yaml"
    made = subprocess.run([sys.executable, "-m", "coopbeam_rt.cli", "emulator", "truth", "--config", str(config),
                           "--write-calibrated-config", str(calibrated)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert made.returncode == 0, made.stderr
    config = calibrated
    p, port = start_emulator(config)
    ctl = ControlClient(f"127.0.0.1:{port}")
    try:
        yield HilTarget(f"grpc://127.0.0.1:{port}", config, True, ctl, p)
    finally:
        ctl.close()
        p.send_signal(signal.SIGTERM)
        try:
            out, err = p.communicate(timeout=30)
        finally:
            if p.poll() is None:
                p.kill()
        assert p.returncode == 0, (out, err)


@pytest.fixture()
def motion(hil: HilTarget, request: pytest.FixtureRequest) -> HilTarget:
    """The target, for a test that moves the arms: always on the suite's own emulator; on a
    ``--daq`` target only with ``--hil-allow-motion``."""
    if not hil.self_started and not request.config.getoption("--hil-allow-motion"):
        pytest.skip("moves the arms: give --hil-allow-motion to run it against --daq")
    return hil
