"""Exceptions shared across the package.

Kept outside ``coopbeam_rt.cli`` so that lower layers (configuration, loop, daemon) can raise a
user error without importing the CLI, which sits at the top of the dependency graph.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake the operator can fix (bad file, bad argument, bad state).

    The CLI prints it as ``coopbeam-rt: error: <message>`` and exits 2, never with a traceback.
    Programming errors must not use this class: they should keep their traceback.
    """


def first_line(exc: BaseException) -> str:
    """The first meaningful line of an error's message (DAQmx messages run to many lines), or
    the exception's type name when it has none: what a one-line CLI error shows."""
    for line in str(exc).splitlines():
        line = line.strip()
        if line:
            return line
    return type(exc).__name__
