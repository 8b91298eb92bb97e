"""The pieces of a hand-built control loop on the in-process emulator, for tests that step the
controller themselves (instead of through the daemon) to vary one part of it."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class RigLoop:
    rig: Any  # sim_rig.rig.EmulatedRig
    io: Any  # hal.backends.sim.SimIO, configured and active
    ctl: Any  # CooperativeController
    drive: Any  # DriveModel
    est: Any  # Estimator
    cmd: Any  # hal.frame.Command
    dt: float

    def close(self) -> None:
        self.io.close()


def build(cfg, vfc: Any = "config", *, seed: int | None = None, feedback: str = "ls",
          estimator: dict | None = None, truth: Any = None) -> RigLoop:
    """Emulated rig, its HAL (active), the config's per-arm FATACs on the nominal model with
    ``vfc`` as the vibration law ("config": the config's; None: none; else that object), the
    drive model and an estimator (``estimator``: its keyword arguments). ``truth``: the
    emulator's (``sim_rig.truth.RigTruth``; default: drawn from the seed)."""
    from coopbeam_rt import factory
    from coopbeam_rt.configuration import system_params
    from coopbeam_rt.control.cooperative import CooperativeController
    from coopbeam_rt.estimation import Estimator
    from hal.backends.sim import SimIO
    from hal.frame import Command
    from sim_rig.rig import EmulatedRig

    rig = EmulatedRig(cfg, seed=seed, rig_truth=truth)
    io = SimIO(cfg, rig.system).configure()
    io.activate()
    dt = cfg.simulation.dt_s
    nominal = system_params(cfg, "nominal")
    built = factory.cooperative_controller(cfg)
    law = built.vfc if isinstance(vfc, str) and vfc == "config" else vfc
    ctl = CooperativeController(nominal, built.fatacs, law, grasp_feedback=feedback)
    return RigLoop(rig, io, ctl, factory.drive_model(cfg), Estimator(nominal, dt, **(estimator or {})),
                   Command(), dt)


__all__ = ["RigLoop", "build"]
