"""The inverse of a symmetric 3x3 matrix on plain floats, for the hot paths that solve with an
inertia matrix every step (the slow subsystem's X'', the emulator's chain): by the adjugate,
which for an SPD matrix needs no pivoting, and as floats because a numpy solve on 3x3 costs
about a microsecond."""

from __future__ import annotations


def sym3_inverse(m00: float, m01: float, m02: float, m11: float, m12: float,
                 m22: float) -> tuple[float, float, float, float, float, float]:
    """Upper triangle (i00, i01, i02, i11, i12, i22) of the inverse of the symmetric matrix
    with upper triangle m.. (singular: ZeroDivisionError)."""
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    r = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
    return (c00 * r, c01 * r, c02 * r, (m00 * m22 - m02 * m02) * r, (m01 * m02 - m00 * m12) * r,
            (m00 * m11 - m01 * m01) * r)
