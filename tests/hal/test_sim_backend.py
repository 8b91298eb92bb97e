"""What only the ``sim`` backend does: lockstep on an in-process emulator whose pins the test
sets directly (the strain gauge's deflection from a curvature), and its driver calls per round
(one per device and kind; unchanged DO lines and counters not rewritten). The behaviour every
backend shares is test_contract.py's."""

from __future__ import annotations

import numpy as np
import pytest
from hal_testing import ROOT, strain_error_bound

from coopbeam_rt.configuration import load_config
from hal.backends.sim import SimIO
from hal.base import HalError
from hal.frame import Command
from sim_rig.daq.harness import Harness

Q_MID = np.array([[1.5, -1.55, 0.25], [3.25, -1.2, 1.3]])  # the calibration's 50 % points


@pytest.fixture()
def rig_io(cfg):
    rig = Harness.from_config(cfg)
    io = SimIO(cfg, rig.system)
    yield rig, io
    io.close()


def test_strain_reads_back_the_deflection(cfg, rig_io):
    from coopbeam_rt.configuration import beam_params
    from coopbeam_rt.model.beam_modes import BeamModes
    from sim_rig.devices.strain import deflection_per_curvature

    rig, io = rig_io
    io.configure()
    modes = BeamModes.from_fem(beam_params(cfg.plant.beam), n_modes=1, n_elements=40)
    per_curv = deflection_per_curvature(modes, cfg.wiring.calibration.strain_gauge.position_m)
    for kappa in (-0.02, 0.0, 0.03):
        rig.sense(Q_MID, kappa)
        f = io.read()
        assert f.deflection == pytest.approx(kappa * per_curv, abs=strain_error_bound(cfg))
        assert not f.strain_saturated
    rig.sense(Q_MID, 10.0)  # far beyond the amplifier's range
    assert io.read().strain_saturated


def test_one_round_is_one_driver_call_per_device_and_kind(rig_io):
    rig, io = rig_io
    io.configure()
    io.activate()
    rig.sense(Q_MID, 0.0)
    devices = [rig.system.device(d.name) for d in io.devices]
    c = Command()
    c.duty[:] = 0.3
    io.read()
    io.write(c)
    emulated0, calls0 = sum(d.calls for d in devices), io.calls
    n = 20
    for k in range(n):
        c.duty[:] = 0.31 + 0.01 * (k % 5)  # magnitudes and counter duties change, directions not
        io.read()
        io.write(c)
    # per device: AI read, DI read, AO write, counter write
    assert io.calls - calls0 == sum(d.calls for d in devices) - emulated0 == 8 * n
    c.duty[:] = -0.3  # every direction line changes: one DO write per device, once
    calls1 = io.calls
    io.write(c)
    io.write(c)
    assert io.calls - calls1 == (2 + 2 + 2) + 2  # AO + counter + DO, then AO only
    total = io.calls
    io.close()
    assert io.calls > total  # a running total: the safe writes of close() add to it, nothing is lost


def test_config_without_wiring_is_rejected():
    cfg = load_config(ROOT / "config" / "paper-sim.yaml")
    with pytest.raises(HalError, match="wiring"):
        SimIO(cfg, None)
