"""The slow subsystem, eqs. (14)-(16): both arms and the rigid beam as one 3-DOF system in the
beam midpoint's pose X = (x0, y0, theta):

    M_cr(X) X'' + C_cr(X, X') X' + G_cr(X) = U_cr,    U_cr = R_r^T J^-T tau.

Re-derived rather than copied. With the grasps clamped, q_i' = J_i^-1 R_i X' =: A_i X', so
q_i'' = A_i X'' + A_i' X' with A_i' = J_i^-1 (R_i' - J_i' A_i). Eliminating the grasp wrench
between eq. (2) (arm) and eq. (7) (beam, rigid part) gives

    M_cr = sum_i A_i^T M_i A_i + M_br
    C_cr = sum_i A_i^T (M_i A_i' + C_i A_i)          (+ C_br = 0: the midpoint is the beam's CoM)
    G_cr = sum_i A_i^T G_i + G_br

The paper's eqs. (12) and (15) print "M_m J^-1 R'" twice inside C_cr; the second copy must be
-M_m J^-1 J' J^-1 R (the arms' own Jacobian rate). With that term, M_cr' - 2 C_cr =
A^T (M_m' - 2 C_m) A + (A'^T M A - A^T M A') is skew-symmetric, which the FATAC's Lyapunov
argument (eq. 50) needs; the tests check it.

Numerically everything runs in the arms' absolute link angles (see ``arm_dynamics``), where
J = K S with K the tip Jacobian in phi; A_i = S^-1 B_i with B_i = K_i^-1 R_i.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.arm_dynamics import S, ArmDynamics
from coopbeam_rt.model.params import SystemParams
from coopbeam_rt.model.sym3 import sym3_inverse


@dataclass(frozen=True)
class ArmState:
    q: np.ndarray
    qd: np.ndarray


def add_arm_terms(acc: list[float], b00: float, b10: float, b01: float, b11: float, b02: float,
                  b12: float, d00: float, d01: float, d02: float, d11: float, d12: float, d22: float,
                  hb0: float, hb1: float, hb2: float) -> None:
    """One arm's share of eq. (15) in the midpoint coordinates, in place: acc[0:6] (M_cr's
    m00 m01 m02 m11 m12 m22) += B^T D B and acc[6:9] += B^T hb, with B = d phi / dX =
    [[b00 b01 b02], [b10 b11 b12], [0 0 1]] (the arm's absolute link rates per midpoint rate), D
    its symmetric inertia in link angles and hb its generalized force there. Shared by this
    model and the emulator's plant (sim_rig/plant/chain.py): one congruence, written once."""
    t00 = d00 * b00 + d01 * b10
    t10 = d01 * b00 + d11 * b10
    t01 = d00 * b01 + d01 * b11
    t11 = d01 * b01 + d11 * b11
    t02 = d00 * b02 + d01 * b12 + d02
    t12 = d01 * b02 + d11 * b12 + d12
    t22 = d02 * b02 + d12 * b12 + d22
    acc[0] += b00 * t00 + b10 * t10
    acc[1] += b00 * t01 + b10 * t11
    acc[2] += b00 * t02 + b10 * t12
    acc[3] += b01 * t01 + b11 * t11
    acc[4] += b01 * t02 + b11 * t12
    acc[5] += b02 * t02 + b12 * t12 + t22
    acc[6] += b00 * hb0 + b10 * hb1
    acc[7] += b01 * hb0 + b11 * hb1
    acc[8] += b02 * hb0 + b12 * hb1 + hb2


class SlowSubsystem:
    """Evaluates eqs. (14)-(16) for one set of parameters (true for a plant, nominal for CTC)."""

    def __init__(self, params: SystemParams) -> None:
        self.params = params
        self.arms = tuple(ArmDynamics(a, params.gravity) for a in params.arms)
        self.lengths = tuple(np.array(a.lengths, dtype=float) for a in params.arms)
        self.bases = tuple(np.array(b, dtype=float) for b in params.geometry.bases)
        self.elbows = params.geometry.elbows
        self.offsets = params.geometry.grasp_offsets
        self.beam_length = params.beam.length
        self.beam_mass = params.beam.mass
        self.m_br = beam_rigid.rigid_inertia(self.beam_mass, self.beam_length)
        self.g_br = beam_rigid.rigid_gravity(self.beam_mass, params.gravity)
        # plain-float copies for the scalar hot path
        self._l = tuple(tuple(float(v) for v in lv) for lv in self.lengths)
        self._b = tuple((float(b[0]), float(b[1])) for b in self.bases)
        self._mu = tuple(a.mu.tolist() for a in self.arms)
        self._da = tuple(a.d_armature.tolist() for a in self.arms)
        self._nu = tuple(a.nu.tolist() for a in self.arms)
        self._g = float(params.gravity)
        self._mb = float(self.beam_mass)
        self._jb = float(self.m_br[2, 2])
        self._elbow_sign = self._branch_signs()

    def _branch_signs(self) -> tuple[float, float]:
        """q2 sign of each arm's elbow branch, each arm reaching toward the other's base."""
        return tuple(
            kinematics.branch_sign(self.lengths[i], self.bases[i], self.bases[1 - i], self.elbows[i])
            for i in range(2)
        )

    # --- configuration --------------------------------------------------------------------
    def joint_angles(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both arms' joint angles holding the beam at midpoint pose x (IK on each elbow branch)."""
        g1, g2 = beam_rigid.grasp_poses(x, self.beam_length, self.offsets)
        return (
            kinematics.inverse(self.lengths[0], self.bases[0], g1, self._elbow_sign[0]),
            kinematics.inverse(self.lengths[1], self.bases[1], g2, self._elbow_sign[1]),
        )

    def arm_states(self, x: np.ndarray, xd: np.ndarray) -> tuple[ArmState, ArmState]:
        qs = self.joint_angles(x)
        r = beam_rigid.grasp_map(float(x[2]), self.beam_length)
        out = []
        for i in range(2):
            jac = kinematics.jacobian(self.lengths[i], qs[i])
            out.append(ArmState(qs[i], np.linalg.solve(jac, r[i] @ xd)))
        return out[0], out[1]

    # --- the hot path: M_cr and C_cr X' + G_cr -------------------------------------------
    def dynamics(self, x: np.ndarray, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M_cr, C_cr X' + G_cr) at the state (x, xd).

        ``matrices`` is the literal eq. (15) form; this one wraps the scalar core ``terms``
        and the tests require both to agree to rounding.
        """
        m00, m01, m02, m11, m12, m22, h0, h1, h2 = self.terms(
            float(x[0]), float(x[1]), float(x[2]), float(xd[0]), float(xd[1]), float(xd[2]))
        return (np.array([[m00, m01, m02], [m01, m11, m12], [m02, m12, m22]]),
                np.array([h0, h1, h2]))

    def acceleration(self, x: np.ndarray, xd: np.ndarray, u: np.ndarray) -> np.ndarray:
        """X'' = M_cr^-1 (U_cr - C_cr X' - G_cr), eq. (14)."""
        return np.array(self.accel(float(x[0]), float(x[1]), float(x[2]), float(xd[0]),
                                   float(xd[1]), float(xd[2]), float(u[0]), float(u[1]), float(u[2])))

    def accel(self, x0: float, y0: float, th: float, vx: float, vy: float, vth: float,
              u0: float, u1: float, u2: float) -> tuple[float, float, float]:
        """Eq. (14) solved for X'' on plain floats (the simulator's inner loop)."""
        m00, m01, m02, m11, m12, m22, h0, h1, h2 = self.terms(x0, y0, th, vx, vy, vth)
        r0, r1, r2 = u0 - h0, u1 - h1, u2 - h2
        i00, i01, i02, i11, i12, i22 = sym3_inverse(m00, m01, m02, m11, m12, m22)  # M_cr is SPD
        return (i00 * r0 + i01 * r1 + i02 * r2, i01 * r0 + i11 * r1 + i12 * r2,
                i02 * r0 + i12 * r1 + i22 * r2)

    def terms(self, x0: float, y0: float, th: float, vx: float, vy: float, vth: float):
        """The six distinct entries of M_cr and the three of C_cr X' + G_cr, as floats.

        This runs several times per simulated millisecond, so it is scalar arithmetic on the
        closed forms of the phi-coordinates, unrolled (a 3x3 numpy op costs about a
        microsecond, a float op tens of nanoseconds).
        """
        hl = 0.5 * self.beam_length
        cth, sth = math.cos(th), math.sin(th)
        g = self._g
        # M_cr (m00 m01 m02 m11 m12 m22) and C_cr X' + G_cr (h0 h1 h2): the rigid beam's own
        # terms, then each arm's (add_arm_terms)
        acc = [self._mb, 0.0, 0.0, self._mb, 0.0, self._jb, 0.0, self._mb * g, 0.0]
        for i in (0, 1):
            sign = -1.0 if i == 0 else 1.0
            l1, l2, l3 = self._l[i]
            bx, by = self._b[i]
            # third column of R_i (eq. 16); the grasp is at (x0 + r12, y0 - r02)
            gphi = th + self.offsets[i]
            r02, r12 = -sign * hl * sth, sign * hl * cth
            # IK on the configured elbow branch
            p1, p2, p3 = self._ik(i, x0 + r12 - bx, y0 - r02 - by, gphi)
            c1, s1 = math.cos(p1), math.sin(p1)
            c2, s2 = math.cos(p2), math.sin(p2)
            c3, s3 = math.cos(p3), math.sin(p3)
            # B = K^-1 R (K: tip Jacobian in phi; its row 3 is (0 0 1), so w3 = row 3 of R,
            # then a 2x2 solve of [-l1 s1, -l2 s2; l1 c1, l2 c2] (w1, w2) = (ra, rb))
            inv = 1.0 / (l1 * l2 * (s2 * c1 - s1 * c2))
            a11, a12 = l2 * c2 * inv, l2 * s2 * inv
            a21, a22 = -l1 * c1 * inv, -l1 * s1 * inv
            ra, rb = r02 + l3 * s3, r12 - l3 * c3
            b00, b10, b20 = a11, a21, 0.0  # column for x0
            b01, b11, b21 = a12, a22, 0.0  # column for y0
            b02, b12, b22 = a11 * ra + a12 * rb, a21 * ra + a22 * rb, 1.0  # column for theta
            w1 = b00 * vx + b01 * vy + b02 * vth
            w2 = b10 * vx + b11 * vy + b12 * vth
            w3 = vth
            # beta = K^-1 (R' X' - K' w); R_i' X' = -sign hl th'^2 (cos th, sin th, 0)
            q = -sign * hl * vth * vth
            ww1, ww2, ww3 = w1 * w1, w2 * w2, w3 * w3
            ka = q * cth + l1 * c1 * ww1 + l2 * c2 * ww2 + l3 * c3 * ww3
            kb = q * sth + l1 * s1 * ww1 + l2 * s2 * ww2 + l3 * s3 * ww3
            beta1 = a11 * ka + a12 * kb
            beta2 = a21 * ka + a22 * kb
            # D(phi), Cbar w and gravity in phi (arm_dynamics)
            mu0, mu1, mu2 = self._mu[i]
            da0, da1, da2 = self._da[i]
            c12, c13, c23 = math.cos(p1 - p2), math.cos(p1 - p3), math.cos(p2 - p3)
            s12, s13, s23 = math.sin(p1 - p2), math.sin(p1 - p3), math.sin(p2 - p3)
            d00, d11, d22 = mu0[0] + da0[0], mu1[1] + da1[1], mu2[2] + da2[2]
            d01 = mu0[1] * c12 + da0[1]
            d02 = mu0[2] * c13 + da0[2]
            d12 = mu1[2] * c23 + da1[2]
            nu0, nu1, nu2 = self._nu[i]
            hb0 = d00 * beta1 + d01 * beta2 + mu0[1] * s12 * ww2 + mu0[2] * s13 * ww3 + g * nu0 * c1
            hb1 = d01 * beta1 + d11 * beta2 - mu0[1] * s12 * ww1 + mu1[2] * s23 * ww3 + g * nu1 * c2
            hb2 = d02 * beta1 + d12 * beta2 - mu0[2] * s13 * ww1 - mu1[2] * s23 * ww2 + g * nu2 * c3
            add_arm_terms(acc, b00, b10, b01, b11, b02, b12, d00, d01, d02, d11, d12, d22, hb0, hb1, hb2)
        return tuple(acc)

    def _ik(self, i: int, wx: float, wy: float, gphi: float) -> tuple[float, float, float]:
        """Absolute link angles of arm i for a grasp at (wx, wy) from its base, angle gphi."""
        l1, l2, l3 = self._l[i]
        wx -= l3 * math.cos(gphi)
        wy -= l3 * math.sin(gphi)
        c2 = (wx * wx + wy * wy - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
        if not -1.0 < c2 < 1.0:
            raise kinematics.UnreachableError(
                f"arm {i + 1}: wrist at {math.hypot(wx, wy):.4f} m from its base is out of reach"
            )
        q2 = math.acos(c2) * self._elbow_sign[i]
        p1 = math.atan2(wy, wx) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        return p1, p1 + q2, gphi

    # --- full matrices (tests, analysis, CTC) ---------------------------------------------
    def matrices(self, x: np.ndarray, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M_cr, C_cr, G_cr) of eq. (15) in joint-space form, term by term."""
        th = float(x[2])
        qs = self.joint_angles(x)
        rs = beam_rigid.grasp_map(th, self.beam_length)
        rds = beam_rigid.grasp_map_dot(th, float(xd[2]), self.beam_length)
        m = self.m_br.copy()
        cmat = np.zeros((3, 3))
        g = self.g_br.copy()
        for i in range(2):
            jac = kinematics.jacobian(self.lengths[i], qs[i])
            a = np.linalg.solve(jac, rs[i])
            qd = a @ xd
            jdot = kinematics.jacobian_dot(self.lengths[i], qs[i], qd)
            adot = np.linalg.solve(jac, rds[i] - jdot @ a)
            arm = self.arms[i]
            mi = arm.mass_matrix(qs[i])
            m += a.T @ mi @ a
            cmat += a.T @ (mi @ adot + arm.coriolis(qs[i], qd) @ a)
            g += a.T @ arm.gravity_vector(qs[i])
        return m, cmat, g

    def mass_matrix_dot(self, x: np.ndarray, xd: np.ndarray, eps: float = 1e-6) -> np.ndarray:
        """dM_cr/dt along xd by a central difference (M_cr depends on x only)."""
        return (self.matrices(x + eps * xd, xd)[0] - self.matrices(x - eps * xd, xd)[0]) / (2 * eps)

    def energy(self, x: np.ndarray, xd: np.ndarray) -> float:
        """Kinetic + gravitational potential energy of arms and rigid beam (zero at y = 0)."""
        m, _ = self.dynamics(x, np.zeros(3))
        kin = 0.5 * float(xd @ m @ xd)
        qs = self.joint_angles(x)
        pot = sum(self.arms[i].potential_energy(float(self.bases[i][1]), qs[i]) for i in range(2))
        pot += self.beam_mass * self.params.gravity * float(x[1])
        return kin + pot

    def task_to_joint_torques(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A minimum-norm split of U_cr into joint torques: tau = J^T R_r (R_r^T R_r)^-1 U_cr.

        U_cr = R_r^T J^-T tau (eq. 15) has 6 unknowns and 3 equations; this choice shares the
        load equally between the grasps and applies no internal squeezing force.
        """
        th = float(x[2])
        qs = self.joint_angles(x)
        r1, r2 = beam_rigid.grasp_map(th, self.beam_length)
        r = np.vstack([r1, r2])
        f = r @ np.linalg.solve(r.T @ r, u)  # grasp wrenches with R^T f = U
        return tuple(
            kinematics.jacobian(self.lengths[i], qs[i]).T @ f[3 * i: 3 * i + 3] for i in range(2)
        )
