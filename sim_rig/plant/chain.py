"""The rigid closed chain (two arms + rigid beam) in the midpoint pose X, as plain floats.

The same physics as :meth:`coopbeam_rt.model.slow_subsystem.SlowSubsystem.dynamics` (M_cr and
C_cr X' + G_cr of eq. (15), in the arms' absolute link angles), fused with what the plant needs
at the same configuration and nowhere else cheaper:

* the six relative joint angles q(X) (IK on each arm's elbow branch),
* the six rows A_j = dq_j/dX (A_i = J_i^-1 R_i for arm i, eq. (16)), which map joint torques to
  generalized forces on X, U = sum_j tau_j A_j = R_r^T J^-T tau (the transpose of
  ``SlowSubsystem.task_to_joint_torques``' mapping) and give the joint rates q' = A X'.

The arms carry no armature here: in the emulator the rotor is a separate DOF behind the
backlash (see sim_rig.actuators). ``tests/sim_rig/test_plant_chain.py`` checks everything
against ``SlowSubsystem.matrices`` and ``kinematics.jacobian``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from coopbeam_rt.model import kinematics
from coopbeam_rt.model.arm_dynamics import ArmDynamics
from coopbeam_rt.model.params import SystemParams
from coopbeam_rt.model.slow_subsystem import add_arm_terms

__all__ = ["ClosedChain", "task_forces"]

_TWO_PI = 2.0 * math.pi


class ClosedChain:
    """Precomputed float constants of both arms and the rigid beam."""

    def __init__(self, params: SystemParams) -> None:
        self.params = params
        arms = tuple(ArmDynamics(a, params.gravity) for a in params.arms)
        self.arm_dynamics = arms
        self._l = tuple(tuple(float(v) for v in a.lengths) for a in params.arms)
        self._b = tuple((float(b[0]), float(b[1])) for b in params.geometry.bases)
        self._off = tuple(float(o) for o in params.geometry.grasp_offsets)
        # mu (symmetric) and gravity levers; the armature term is deliberately not used
        self._mu = tuple(tuple(float(v) for v in a.mu.ravel()) for a in arms)
        self._nu = tuple(tuple(float(v) for v in a.nu) for a in arms)
        self._g = float(params.gravity)
        self._mb = float(params.beam.mass)
        self._jb = float(params.beam.mass * params.beam.length**2 / 12.0)
        self._hl = 0.5 * float(params.beam.length)
        self.elbow_signs = tuple(
            kinematics.branch_sign(self._l[i], self._b[i], self._b[1 - i], params.geometry.elbows[i])
            for i in range(2)
        )

    # ------------------------------------------------------------------------------------------
    def _ik(self, i: int, x0: float, y0: float, cth: float, sth: float, th: float
            ) -> tuple[float, float, float]:
        """Absolute link angles (phi1, phi2, phi3) of arm i holding the beam at (x0, y0, th)."""
        l1, l2, l3 = self._l[i]
        bx, by = self._b[i]
        sign = -1.0 if i == 0 else 1.0
        gphi = th + self._off[i]
        wx = x0 + sign * self._hl * cth - bx - l3 * math.cos(gphi)
        wy = y0 + sign * self._hl * sth - by - l3 * math.sin(gphi)
        c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if not -1.0 < c2 < 1.0:
            raise kinematics.UnreachableError(
                f"arm {i + 1}: wrist at {math.hypot(wx, wy):.4f} m from its base is out of reach "
                f"(midpoint pose {x0:.4f}, {y0:.4f}, {th:.4f})"
            )
        q2 = math.acos(c2) * self.elbow_signs[i]
        p1 = math.atan2(wy, wx) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        return p1, p1 + q2, gphi

    def joint_angles(self, x0: float, y0: float, th: float) -> list[float]:
        """Relative joint angles [q11, q12, q13, q21, q22, q23] (principal branch, not wrapped)."""
        cth, sth = math.cos(th), math.sin(th)
        out = []
        for i in (0, 1):
            p1, p2, p3 = self._ik(i, x0, y0, cth, sth, th)
            out += [p1, p2 - p1, p3 - p2]
        return out

    def configure(self, x0: float, y0: float, th: float):
        """Configuration-dependent terms at X: (m00, m01, m02, m11, m12, m22, g0, g1, g2, A).

        m.. is M_cr (upper triangle), g = G_cr (gravity of arms and rigid beam), A a flat list
        of 18 floats, A[3 j + a] = dq_j / dX_a for joints j = 0..5 (arm 1 joints 1-3, arm 2
        joints 1-3). Also caches what :meth:`coriolis` needs at this configuration.
        """
        hl = self._hl
        cth, sth = math.cos(th), math.sin(th)
        mb = self._mb
        acc = [mb, 0.0, 0.0, mb, 0.0, self._jb, 0.0, mb * self._g, 0.0]  # M_cr, G_cr: the beam's own
        g = self._g
        A = []
        cache = []
        for i in (0, 1):
            sign = -1.0 if i == 0 else 1.0
            l1, l2, l3 = self._l[i]
            # IK (as _ik), with the link directions as cos/sin pairs
            p3 = th + self._off[i]
            c3, s3 = math.cos(p3), math.sin(p3)
            bx_, by_ = self._b[i]
            wx = x0 + sign * hl * cth - bx_ - l3 * c3
            wy = y0 + sign * hl * sth - by_ - l3 * s3
            cq2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
            if not -1.0 < cq2 < 1.0:
                raise kinematics.UnreachableError(
                    f"arm {i + 1}: wrist at {math.hypot(wx, wy):.4f} m from its base is out of reach "
                    f"(midpoint pose {x0:.4f}, {y0:.4f}, {th:.4f})")
            sq2 = math.sqrt(1.0 - cq2 * cq2) * self.elbow_signs[i]
            p1 = math.atan2(wy, wx) - math.atan2(l2 * sq2, l1 + l2 * cq2)
            c1, s1 = math.cos(p1), math.sin(p1)
            c2, s2 = c1 * cq2 - s1 * sq2, s1 * cq2 + c1 * sq2  # phi2 = phi1 + q2
            r02, r12 = -sign * hl * sth, sign * hl * cth
            inv = 1.0 / (l1 * l2 * (s2 * c1 - s1 * c2))
            ra, rb = r02 + l3 * s3, r12 - l3 * c3
            # B = K^-1 R_i (d phi / dX): column a = (b0a, b1a, b2a); b20 = b21 = 0, b22 = 1
            l1c1, l1s1, l2c2, l2s2 = l1 * c1, l1 * s1, l2 * c2, l2 * s2
            b00, b10 = l2c2 * inv, -l1c1 * inv
            b01, b11 = l2s2 * inv, -l1s1 * inv
            b02, b12 = (l2c2 * ra + l2s2 * rb) * inv, (-l1c1 * ra - l1s1 * rb) * inv
            mu = self._mu[i]
            d00, d11, d22 = mu[0], mu[4], mu[8]
            # cos / sin of the link angle differences by the addition theorems
            d01 = mu[1] * (c1 * c2 + s1 * s2)
            d02 = mu[2] * (c1 * c3 + s1 * s3)
            d12 = mu[5] * (c2 * c3 + s2 * s3)
            e01 = mu[1] * (s1 * c2 - c1 * s2)
            e02 = mu[2] * (s1 * c3 - c1 * s3)
            e12 = mu[5] * (s2 * c3 - c2 * s3)
            nu = self._nu[i]
            gb0, gb1, gb2 = g * nu[0] * c1, g * nu[1] * c2, g * nu[2] * c3
            # M += B^T D B, G += B^T gb (the slow subsystem's congruence)
            add_arm_terms(acc, b00, b10, b01, b11, b02, b12, d00, d01, d02, d11, d12, d22, gb0, gb1, gb2)
            # dq/dX: q1 = phi1, q2 = phi2 - phi1, q3 = phi3 - phi2
            A += (b00, b01, b02, b10 - b00, b11 - b01, b12 - b02, -b10, -b11, 1.0 - b12)
            cache.append((b00, b10, b01, b11, b02, b12, -sign * hl, cth, sth, inv,
                          l1c1, l1s1, l2c2, l2s2, l3 * c3, l3 * s3,
                          d00, d01, d02, d11, d12, e01, e02, e12))
        self._cache = cache
        return (*acc, A)

    def coriolis(self, vx: float, vy: float, vth: float) -> tuple[float, float, float]:
        """C_cr(X, X') X' at the X of the last :meth:`configure` call."""
        h0 = h1 = h2 = 0.0
        vt2 = vth * vth
        for (b00, b10, b01, b11, b02, b12, shl, cth, sth, inv, l1c1, l1s1, l2c2, l2s2, l3c3, l3s3,
             d00, d01, d02, d11, d12, e01, e02, e12) in self._cache:
            # absolute link rates w = B X'
            w1 = b00 * vx + b01 * vy + b02 * vth
            w2 = b10 * vx + b11 * vy + b12 * vth
            w11, w22 = w1 * w1, w2 * w2
            # beta = K^-1 (R' X' - K' w), R' X' = -sign hl th'^2 (cos, sin)
            qq = shl * vt2
            ka = qq * cth + l1c1 * w11 + l2c2 * w22 + l3c3 * vt2
            kb = qq * sth + l1s1 * w11 + l2s2 * w22 + l3s3 * vt2
            be1 = (l2c2 * ka + l2s2 * kb) * inv
            be2 = (-l1c1 * ka - l1s1 * kb) * inv
            hb0 = d00 * be1 + d01 * be2 + e01 * w22 + e02 * vt2
            hb1 = d01 * be1 + d11 * be2 - e01 * w11 + e12 * vt2
            hb2 = d02 * be1 + d12 * be2 - e02 * w11 - e12 * w22
            h0 += b00 * hb0 + b10 * hb1
            h1 += b01 * hb0 + b11 * hb1
            h2 += b02 * hb0 + b12 * hb1 + hb2
        return h0, h1, h2

    def evaluate(self, x0: float, y0: float, th: float, vx: float, vy: float, vth: float):
        """(m00, m01, m02, m11, m12, m22, h0, h1, h2, A) with h = C_cr X' + G_cr (see configure)."""
        m00, m01, m02, m11, m12, m22, g0, g1, g2, A = self.configure(x0, y0, th)
        c0, c1, c2 = self.coriolis(vx, vy, vth)
        return m00, m01, m02, m11, m12, m22, g0 + c0, g1 + c1, g2 + c2, A

    # --- numpy conveniences (tests, read-outs; not the hot path) ------------------------------
    def matrices(self, x: Sequence[float], xd: Sequence[float] = (0.0, 0.0, 0.0)
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M_cr 3x3, C_cr X' + G_cr (3,), A (6, 3))."""
        m00, m01, m02, m11, m12, m22, h0, h1, h2, a = self.evaluate(
            float(x[0]), float(x[1]), float(x[2]), float(xd[0]), float(xd[1]), float(xd[2]))
        m = np.array([[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]])
        return m, np.array([h0, h1, h2]), np.array(a).reshape(6, 3)

    def potential_energy(self, x: Sequence[float]) -> float:
        """Gravity potential of the arms and the rigid beam (zero at y = 0)."""
        q = self.joint_angles(float(x[0]), float(x[1]), float(x[2]))
        pot = self._mb * self._g * float(x[1])
        for i in range(2):
            pot += self.arm_dynamics[i].potential_energy(self._b[i][1], np.array(q[3 * i:3 * i + 3]))
        return pot


def task_forces(chain: ClosedChain, x: Sequence[float], tau: Sequence[float]) -> np.ndarray:
    """U = R_r^T J^-T tau = sum_i A_i^T tau_i: generalized force on X of six joint torques.

    The transpose of the mapping in ``SlowSubsystem.task_to_joint_torques`` (which picks one
    of the many tau giving a U); here tau is any (6,) or (2, 3) joint torque vector.
    """
    _, _, a = chain.matrices(x)
    return a.T @ np.asarray(tau, dtype=float).ravel()


def unwrap_to(prev: float, value: float) -> float:
    """value + 2 pi k closest to prev (keeps joint angles continuous across atan2's cut)."""
    return value + _TWO_PI * math.floor((prev - value) / _TWO_PI + 0.5)
