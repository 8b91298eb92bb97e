"""The config picks the vibration law: eq. (52) by default, the clamped-grasp law on request,
built with the loop's period, and the daemon runs with either."""

from __future__ import annotations

from pathlib import Path

import pytest

from coopbeam_rt import factory
from coopbeam_rt.configuration import ConfigError, load_config, validate_config
from coopbeam_rt.control.vfc import VFC, ClampedVFC
from coopbeam_rt.daemon import Daemon, RunOptions

RIG = Path(__file__).resolve().parents[1] / "config" / "rig.yaml"


def _with_vfc(**vfc) -> object:
    data = load_config(RIG).model_dump(by_alias=True, exclude_none=True)
    data["vfc"].update(vfc)
    return validate_config(data, source="test")


def test_the_default_is_the_papers_law():
    assert type(factory.vfc(load_config(RIG))) is VFC


def test_the_clamped_law_is_built_with_its_gains_and_the_loop_period():
    cfg = _with_vfc(law="clamped", clamped={"k_w_n_per_m": 7000.0, "highpass_hz": 2.0})
    law = factory.vfc(cfg, dt=0.004)
    assert isinstance(law, ClampedVFC)
    assert (law.k_w, law.dt, law.highpass_hz) == (7000.0, 0.004, 2.0)
    assert factory.vfc(cfg).dt == cfg.simulation.dt_s


def test_an_unknown_law_or_a_bad_gain_is_a_config_error():
    with pytest.raises(ConfigError, match="law"):
        _with_vfc(law="piezo")
    with pytest.raises(ConfigError, match="k_w_n_per_m"):
        _with_vfc(law="clamped", clamped={"k_w_n_per_m": -1.0})


def test_the_daemon_runs_with_the_clamped_law(tmp_path):
    cfg = _with_vfc(law="clamped")
    d = Daemon(RunOptions(RIG, trajectory="hold", duration=0.3, approach_s=0.2, out_dir=tmp_path), cfg=cfg)
    assert isinstance(d.controller.vfc, ClampedVFC)
    s = d.run()
    assert s["final_state"] == "STOPPED" and not s["faults"]
    assert d.controller.vfc.force != 0.0  # the law acted on the measured deflection
