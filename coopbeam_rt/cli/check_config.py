"""``coopbeam-rt check-config FILE [FILE...]``: validate config files without running anything.

Operators run it before a session (and CI runs it on the shipped files), so it reports every
problem of every file in one pass rather than stopping at the first.

A rig config (per-manipulator FATACs, with actuation and wiring) is also checked against the
discrete-time limits of its gains (``control.rate_limits``, docs/discrete-time.md) at its own
default rate, 1 / simulation.dt_s on the emulator, over the poses of its own trajectory; the
daemon checks the rate it is actually started at, over the planned motion, at configure.
"""

from __future__ import annotations

import argparse
import sys

from coopbeam_rt.configuration import ConfigError, load_config
from coopbeam_rt.errors import UserError


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add the check-config parser."""
    parser = subparsers.add_parser(
        "check-config",
        help="validate configuration files",
        description="Validate configuration files: print 'FILE: ok' for each valid file, "
        "every problem of each invalid one; exit 2 if any file is invalid.",
    )
    parser.add_argument("files", nargs="+", metavar="FILE", help="YAML config file")
    parser.set_defaults(func=run)


def rate_problems(cfg) -> list[str]:
    """The discrete-time limits the config's gains violate at its own default rate (the sim
    backend's, 1 / simulation.dt_s, with the compute as the delay); [] for configs the limits
    do not cover (the combined FATAC, no actuation or wiring section)."""
    from coopbeam_rt.control import rate_limits

    if cfg.fatac.mode != "per_manipulator" or cfg.actuation is None or cfg.wiring is None:
        return []
    dt = float(cfg.simulation.dt_s)
    params = rate_limits.rate_params(cfg, rate_limits.config_joint_poses(cfg))
    bad = rate_limits.check_rate(params, 1.0 / dt, rate_limits.expected_delay_s("sim", dt))
    return [f"simulation.dt_s: {lim.message(1.0 / dt)}" for lim in bad]


def run(args: argparse.Namespace) -> int:
    """Check every file; raise UserError (exit 2) after printing all problems if any failed."""
    failed = 0
    for name in args.files:
        try:
            cfg = load_config(name)
        except ConfigError as exc:
            failed += 1
            for message in exc.errors:
                print(message, file=sys.stderr)
            continue
        problems = rate_problems(cfg)
        if problems:
            failed += 1
            for message in problems:
                print(f"{name}: {message}", file=sys.stderr)
        else:
            print(f"{name}: ok")
    if failed:
        raise UserError(f"{failed} of {len(args.files)} config file(s) invalid")
    return 0
