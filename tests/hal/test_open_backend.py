"""hal.backends.open_backend: the one place a backend is picked by name."""

from __future__ import annotations

from pathlib import Path

import pytest

from coopbeam_rt.configuration import load_config
from hal.backends import BackendUnavailable, open_backend, valid_daq_url

RIG = Path(__file__).resolve().parents[2] / "config" / "rig.yaml"


@pytest.fixture(scope="module")
def cfg():
    return load_config(RIG)


def test_sim_gives_the_hal_on_a_fresh_emulated_rig(cfg):
    from hal.backends.sim import SimIO
    from sim_rig.rig import EmulatedRig

    io, rig = open_backend("sim", cfg, seed=3)
    assert isinstance(io, SimIO) and isinstance(rig, EmulatedRig)
    with io:  # the HAL really runs on that rig's DAQs: a read sees its joints
        f = io.read()
    assert f.q.shape == (2, 3) and not f.estop


def test_ni_gives_the_nidaqmx_hal_without_touching_a_device(cfg):
    from hal.backends.ni import NiIO

    io, rig = open_backend("ni", cfg, daq="grpc://127.0.0.1:1")  # nothing listens: not opened yet
    assert isinstance(io, NiIO) and rig is None


@pytest.mark.parametrize("name, daq, message", [
    ("can", None, "unknown backend 'can' (expected one of sim, ni)"),
    ("sim", "grpc://127.0.0.1:5000", "--daq applies to --backend ni only"),
    ("ni", "http://127.0.0.1:5000", "expected grpc://HOST:PORT"),
    ("ni", "grpc://127.0.0.1:0", "expected grpc://HOST:PORT"),
])
def test_bad_choices_are_value_errors_with_their_reason(cfg, name, daq, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        open_backend(name, cfg, daq=daq)


def test_a_missing_nidaqmx_is_backend_unavailable(cfg, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "hal.backends.ni", None)  # import fails as if not installed
    with pytest.raises(BackendUnavailable, match="the ni backend cannot be loaded"):
        open_backend("ni", cfg)


def test_daq_urls():
    assert valid_daq_url("grpc://localhost:31763") and valid_daq_url("grpc://[::1]:50051/")
    assert not valid_daq_url("grpc://localhost:70000") and not valid_daq_url("localhost:31763")
