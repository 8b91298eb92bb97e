"""argparse value types shared by the commands, so every option rejects bad input the same way."""

from __future__ import annotations

import argparse
import math
import os
import re
from typing import Optional

#: ``grpc://HOST:PORT`` (HOST a name, an IPv4 address or a bracketed IPv6 one); the port's
#: range is checked apart, so that "port 70000" gets its own message
_DAQ_URL = re.compile(r"^grpc://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>[0-9]+)/?$")


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, rates, scale factors)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return v


def cpu_list(text: str) -> list[int]:
    """``--cpus``: CPU numbers this process may run on, e.g. ``1`` or ``2,3``."""
    try:
        cpus = sorted({int(c) for c in text.split(",")})
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPU numbers like 1 or 2,3, got {text!r}") from None
    allowed = os.sched_getaffinity(0)
    bad = [c for c in cpus if c not in allowed]
    if bad:
        raise argparse.ArgumentTypeError(f"CPU {bad[0]} is not one this process may use "
                                         f"(allowed: {','.join(map(str, sorted(allowed)))})")
    return cpus


def seed(text: str) -> int:
    """``--seed``: the emulator's seed, a non-negative integer (numpy's SeedSequence takes no
    negative entropy)."""
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return v


def add_daq_argument(p: argparse.ArgumentParser, help: str) -> None:
    """``--daq grpc://HOST:PORT`` on a command, checked after parsing by :func:`daq_error`
    (the check needs ``--backend`` too, so it cannot be an argparse ``type``)."""
    p.add_argument("--daq", default=None, metavar="grpc://HOST:PORT", help=help)
    p.set_defaults(_daq_prog=p.prog)


def daq_problem(daq: Optional[str], backend: Optional[str]) -> Optional[str]:
    """What is wrong with ``--daq`` given ``--backend``, or None: not ``grpc://HOST:PORT``, a
    port outside 1-65535, or any ``--daq`` on a backend other than ni."""
    if daq is None:
        return None
    if backend != "ni":
        return (f"--daq applies to --backend ni only (--backend {backend} runs the emulated "
                "rig in this process; for the emulator server use --backend ni --daq grpc://HOST:PORT)")
    m = _DAQ_URL.match(daq)
    if m is None:
        return f"argument --daq: expected grpc://HOST:PORT (e.g. grpc://127.0.0.1:31763), got {daq!r}"
    port = int(m["port"])
    if not 1 <= port <= 65535:
        return f"argument --daq: port {port} in {daq!r} is outside 1-65535"
    return None


def daq_error(args: argparse.Namespace) -> Optional[str]:
    """The one argparse-style line (``coopbeam-rt run: error: ...``) for a bad ``--daq`` on a
    parsed command line, or None. Run before the command does anything: nothing is opened."""
    prog = getattr(args, "_daq_prog", None)
    if prog is None:
        return None
    problem = daq_problem(getattr(args, "daq", None), getattr(args, "backend", None))
    return None if problem is None else f"{prog}: error: {problem}"
