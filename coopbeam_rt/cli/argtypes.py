"""argparse value types shared by the commands, so every option rejects bad input the same way."""

from __future__ import annotations

import argparse
import math
import os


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
