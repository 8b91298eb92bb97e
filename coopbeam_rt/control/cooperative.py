"""The rig's composite control (Sections 4 and 6): per-manipulator FATAC in each arm's grasp-point
task space plus the VFC of the beam's vibration, down to joint torques.

Each arm i tracks its own grasp target, obtained from the midpoint trajectory through the beam's
rigid kinematics (eq. 16): g_i,d = grasp_pose_i(X_d), g_i,d' = R_i X_d', g_i,d'' = R_i X_d'' +
R_i' X_d'. Its FATAC (eq. 40 in the grasp coordinates, the update laws of docs/paper-checks.md)
gives a grasp wrench u_i; the VFC (eq. 52) adds f_f = -Phi F_ff^+ v', split between the two grasps
by F_ff^+; the joint torques are tau_i = J_i^T (u_i + f_f,i) (eq. 2's J^T f mapping).

Our changes for the rig (docs/rig-control.md has the reasons and the measurements):

* **Fused grasp feedback** (``grasp_feedback="ls"``, the default). The pose each FATAC compares
  with its target is not its own arm's forward kinematics but the grasp pose implied by one
  midpoint estimate fused from all six joint readings (:class:`MidpointFusion`: least squares
  over the closed chain, one Gauss-Newton step from the chord between the two FK grasps), and
  its rate likewise. The clamped beam makes the two grasps one 3-DOF rigid body; read
  separately, Hall noise and linearity error make the two arms' grasp errors disagree, and two
  integrating adaptive laws then fight through the clamp over an error neither can remove (the
  internal wrench winds up; measured: 13 % duty saturation and 19 mrad RMSE). Fused, both errors
  are functions of the same midpoint error: the internal direction carries nothing to
  integrate. Each arm still runs its own FATAC with its own gains and weights.
  ``"chord"`` fuses the grasp positions only (the chord; link-3 angles unused), ``"per_arm"``
  is the literal reading (each arm its own FK), both kept for comparison.
* ``internal_free=True`` (off by default: no gain once the feedback is fused) projects the
  stacked grasp wrenches on range(R_r), i.e. the same generalized force U = R_r^T w with no
  internal squeeze (the minimum-norm split).
* ``qd_des``: the joint rates of the desired motion at the measured configuration,
  q_i,d' = J_i^-1 R_i X_d'. Pass it as the ``speed`` of :meth:`DriveModel.duty`: the back-EMF
  is then fed forward along the reference and the motors' own back-EMF damping (~200-850 N s/m
  in the task space) acts on the tracking error with no delay and no noise. Passing the
  measured, filtered rates instead cancels that damping with a delayed, noisy copy of it and
  the loop chatters (measured: 21 % saturation).

The loop's call, :meth:`CooperativeController.update`, runs on plain floats (rows in, torque
rows out) except the FATACs' 7beta-wide products, which
:class:`~coopbeam_rt.control.fatac_bank.FatacBank` does for both arms in one set of numpy calls;
:meth:`~CooperativeController.step` wraps it with arrays for analysis and tests.
"""

from __future__ import annotations

import math

import numpy as np

from coopbeam_rt.control.fatac import Fatac
from coopbeam_rt.control.fatac_bank import FatacBank
from coopbeam_rt.control.vfc import VFC
from coopbeam_rt.model.params import SystemParams

_GRASP_FEEDBACK = ("ls", "chord", "per_arm")
_MODES = ("per_manipulator", "combined")
_TWO_PI = 2.0 * math.pi


def _wrap_near(a: float, ref: float) -> float:
    """a + 2 pi k closest to ref."""
    return ref + (a - ref + math.pi) % _TWO_PI - math.pi


def _inv3(m: list[float]) -> list[float]:
    """Inverse of a 3x3 matrix given row-major as 9 floats (cofactors)."""
    a, b, c, d, e, f, g, h, i = m
    c00, c01, c02 = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * c00 + b * c01 + c * c02
    r = 1.0 / det
    return [c00 * r, (c * h - b * i) * r, (b * f - c * e) * r,
            c01 * r, (a * i - c * g) * r, (c * d - a * f) * r,
            c02 * r, (b * g - a * h) * r, (a * e - b * d) * r]


class _Arm:
    """Forward kinematics, Jacobian and its inverse of one planar 3R arm, on floats."""

    __slots__ = ("l1", "l2", "l3", "bx", "by", "pose", "jac", "jinv")

    def __init__(self, lengths, base) -> None:
        self.l1, self.l2, self.l3 = (float(v) for v in lengths)
        self.bx, self.by = float(base[0]), float(base[1])
        self.pose = [0.0, 0.0, 0.0]
        self.jac = [0.0] * 9
        self.jinv = [0.0] * 9

    def update(self, q1: float, q2: float, q3: float) -> None:
        p1 = q1
        p2 = p1 + q2
        p3 = p2 + q3
        c1, s1, c2, s2, c3, s3 = math.cos(p1), math.sin(p1), math.cos(p2), math.sin(p2), math.cos(p3), math.sin(p3)
        x3, y3 = self.l3 * c3, self.l3 * s3
        x2, y2 = x3 + self.l2 * c2, y3 + self.l2 * s2
        x1, y1 = x2 + self.l1 * c1, y2 + self.l1 * s1
        self.pose[0], self.pose[1], self.pose[2] = self.bx + x1, self.by + y1, p3
        j = self.jac
        j[0], j[1], j[2] = -y1, -y2, -y3
        j[3], j[4], j[5] = x1, x2, x3
        j[6] = j[7] = j[8] = 1.0
        self.jinv = _inv3(j)


def _grasp_map(theta: float, h: float) -> tuple[list[float], list[float]]:
    """R_1, R_2 of eq. (16) (row-major 3x3): grasp_dot_i = R_i X_dot, h = L/2."""
    s, c = math.sin(theta), math.cos(theta)
    return ([1.0, 0.0, h * s, 0.0, 1.0, -h * c, 0.0, 0.0, 1.0],
            [1.0, 0.0, -h * s, 0.0, 1.0, h * c, 0.0, 0.0, 1.0])


def _min_norm_wrenches(theta: float, h: float, u0: float, u1: float, u2: float) -> list[float]:
    """The grasp wrenches w = R_r (R_r^T R_r)^-1 U (6 floats) with R_r^T w = U: the minimum-norm
    split of a midpoint force U (what SlowSubsystem.task_to_joint_torques does, eq. 15). With
    R_r = [R_1; R_2] of eq. (16), R_r^T R_r = diag(2, 2, 2 (1 + h^2)) for every theta, so the
    solve is three divisions: the load is shared equally, no internal squeeze."""
    v0, v1, v2 = 0.5 * u0, 0.5 * u1, u2 / (2.0 * (1.0 + h * h))
    r1, r2 = _grasp_map(theta, h)
    return [*_mat_vec(r1, v0, v1, v2), *_mat_vec(r2, v0, v1, v2)]


def _float_rows(*vectors) -> list[tuple[float, float, float]]:
    """3-vectors (arrays, lists) as tuples of Python floats: what ``update`` takes."""
    return [(float(v[0]), float(v[1]), float(v[2])) for v in vectors]


def _mat_vec_t(m: list[float], v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    """m^T v for a row-major 3x3 m."""
    return (m[0] * v0 + m[3] * v1 + m[6] * v2, m[1] * v0 + m[4] * v1 + m[7] * v2,
            m[2] * v0 + m[5] * v1 + m[8] * v2)


def _mat_vec(m: list[float], v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    return (m[0] * v0 + m[1] * v1 + m[2] * v2, m[3] * v0 + m[4] * v1 + m[5] * v2,
            m[6] * v0 + m[7] * v1 + m[8] * v2)


class MidpointFusion:
    """The beam midpoint pose X and rate X' from both arms' joint angles and rates.

    ``mode="ls"``: the least-squares pose over all six joints, min sum_i |q_i - q_i(X)|^2 (the
    maximum-likelihood estimate for independent, equal joint noise), linearised at the chord
    estimate X0: q_i(X0 + d) ~ q_i(X0) + A_i d with A_i = J_i^-1 R_i(theta0), so
    d = (sum A_i^T A_i)^-1 sum A_i^T J_i^-1 (g_i^FK - g_i(X0)) and, exactly for the rates,
    X' = (sum A_i^T A_i)^-1 sum A_i^T q_i'. One step suffices: the chord estimate is within a
    few mrad, and the neglected term is second order in that.
    ``mode="chord"``: X from the grasp positions only (midpoint of the chord and its angle, what
    ``beam_rigid.midpoint_from_grasps`` computes); X' from the same formula differentiated.

    On the emulated rig the LS pose is 2.5 / 2.8 mm / 1.1 mrad RMS from the truth along the
    circle against 2.7 / 2.8 mm / 3.3 mrad for the chord (the error is mostly the Hall
    sensors' 0.5 % linearity, which no fusion removes; the link-3 angles halve theta's share).
    """

    def __init__(self, params: SystemParams, mode: str = "ls") -> None:
        if mode not in ("ls", "chord"):
            raise ValueError(f"fusion mode must be 'ls' or 'chord', got {mode!r}")
        self.mode = mode
        self.arms = tuple(_Arm(a.lengths, b) for a, b in zip(params.arms, params.geometry.bases))
        self.h = 0.5 * float(params.beam.length)
        self.offsets = tuple(float(v) for v in params.geometry.grasp_offsets)
        self.x = [0.0, 0.0, 0.0]
        self.xd = [0.0, 0.0, 0.0]

    def update(self, q, qd, *, kinematics_done: bool = False) -> None:
        """Fill ``self.x`` and ``self.xd`` from joint angles and rates ((2, 3) arrays or nested
        lists). ``kinematics_done``: the arms were already updated with these angles (the
        controller shares them)."""
        a1, a2 = self.arms
        if not isinstance(qd, list):
            qd = np.asarray(qd, dtype=float).tolist()
        if not kinematics_done:
            ql = np.asarray(q, dtype=float).tolist()
            a1.update(*ql[0])
            a2.update(*ql[1])
        p1, p2 = a1.pose, a2.pose
        dx, dy = p2[0] - p1[0], p2[1] - p1[1]
        th = math.atan2(dy, dx)
        x0, y0 = 0.5 * (p1[0] + p2[0]), 0.5 * (p1[1] + p2[1])
        if self.mode == "chord":
            v1 = _mat_vec(a1.jac, *qd[0])
            v2 = _mat_vec(a2.jac, *qd[1])
            ddx, ddy = v2[0] - v1[0], v2[1] - v1[1]
            self.x[0], self.x[1], self.x[2] = x0, y0, th
            self.xd[0], self.xd[1] = 0.5 * (v1[0] + v2[0]), 0.5 * (v1[1] + v2[1])
            self.xd[2] = (dx * ddy - dy * ddx) / (dx * dx + dy * dy)
            return
        h = self.h
        s, c = math.sin(th), math.cos(th)
        hc, hs = h * c, h * s
        # residuals of the FK grasp poses against the rigid beam at the chord estimate
        o1, o2 = self.offsets
        res = ((p1[0] - (x0 - hc), p1[1] - (y0 - hs), _wrap_near(p1[2], th + o1) - th - o1),
               (p2[0] - (x0 + hc), p2[1] - (y0 + hs), _wrap_near(p2[2], th + o2) - th - o2))
        # normal equations sum_i A_i^T A_i d = sum_i A_i^T J_i^-1 r_i (and the same with q_i' for
        # X'), A_i = J_i^-1 R_i with R_i = [[1, 0, sign h s], [0, 1, -sign h c], [0, 0, 1]]:
        # A's first two columns are J^-1's, the third is J^-1 (sign h s, -sign h c, 1). Unrolled
        # on floats (symmetric H: 00 01 02 11 12 22).
        h00 = h01 = h02 = h11 = h12 = h22 = 0.0
        b0 = b1 = b2 = 0.0
        e0 = e1 = e2 = 0.0
        for arm, sign, r, w in ((a1, 1.0, res[0], qd[0]), (a2, -1.0, res[1], qd[1])):
            j0, j1, j2, j3, j4, j5, j6, j7, j8 = arm.jinv
            c0, c1 = sign * hs, -sign * hc
            a02, a12, a22 = j0 * c0 + j1 * c1 + j2, j3 * c0 + j4 * c1 + j5, j6 * c0 + j7 * c1 + j8
            r0, r1, r2 = r
            q0, q1, q2 = j0 * r0 + j1 * r1 + j2 * r2, j3 * r0 + j4 * r1 + j5 * r2, j6 * r0 + j7 * r1 + j8 * r2
            w0, w1, w2 = w
            h00 += j0 * j0 + j3 * j3 + j6 * j6
            h01 += j0 * j1 + j3 * j4 + j6 * j7
            h02 += j0 * a02 + j3 * a12 + j6 * a22
            h11 += j1 * j1 + j4 * j4 + j7 * j7
            h12 += j1 * a02 + j4 * a12 + j7 * a22
            h22 += a02 * a02 + a12 * a12 + a22 * a22
            b0 += j0 * q0 + j3 * q1 + j6 * q2
            b1 += j1 * q0 + j4 * q1 + j7 * q2
            b2 += a02 * q0 + a12 * q1 + a22 * q2
            e0 += j0 * w0 + j3 * w1 + j6 * w2
            e1 += j1 * w0 + j4 * w1 + j7 * w2
            e2 += a02 * w0 + a12 * w1 + a22 * w2
        hi = _inv3([h00, h01, h02, h01, h11, h12, h02, h12, h22])
        d = _mat_vec(hi, b0, b1, b2)
        self.x[0], self.x[1], self.x[2] = x0 + d[0], y0 + d[1], th + d[2]
        self.xd[0], self.xd[1], self.xd[2] = _mat_vec(hi, e0, e1, e2)


class CooperativeController:
    """Both arms' FATACs (stepped together by a :class:`FatacBank`) plus the VFC, to joint
    torques. The per-tick state is kept as plain floats; ``grasp``, ``grasp_des``, ``tau`` and
    the like are numpy copies of it, built on request (telemetry, analysis and tests)."""

    def __init__(self, params: SystemParams, fatacs: tuple[Fatac, ...], vfc: VFC | None, *,
                 grasp_feedback: str = "ls", internal_free: bool = False, mode: str = "per_manipulator") -> None:
        """``mode="per_manipulator"`` (Section 6): ``fatacs`` is one FATAC per arm, each in its
        grasp's task space. ``mode="combined"`` (Section 5's controller on the rig): one FATAC on
        the fused midpoint pose, its force U split to the grasps with the minimum norm
        (``_min_norm_wrenches``)."""
        if grasp_feedback not in _GRASP_FEEDBACK:
            raise ValueError(f"grasp_feedback must be one of {_GRASP_FEEDBACK}, got {grasp_feedback!r}")
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {mode!r}")
        if len(fatacs) != (2 if mode == "per_manipulator" else 1):
            raise ValueError(f"mode {mode!r} takes {2 if mode == 'per_manipulator' else 1} FATAC(s), "
                             f"got {len(fatacs)}")
        if mode == "combined" and grasp_feedback == "per_arm":
            raise ValueError("the combined FATAC needs a fused midpoint: grasp_feedback 'ls' or 'chord'")
        self.mode = mode
        self.params = params
        self.fatacs = tuple(fatacs)
        self.bank = FatacBank(self.fatacs)
        self.vfc = vfc
        self.grasp_feedback = grasp_feedback
        self.internal_free = bool(internal_free)
        #: s: predict the measured pose this far ahead (pose + rate x predict_s) before the
        #: FATACs compare it with their targets; the daemon sets it with the reference lead
        #: when delay compensation is on (docs/discrete-time.md, section 8). 0: off
        self.predict_s = 0.0
        self.lengths = tuple(np.array(a.lengths) for a in params.arms)
        self.L = params.beam.length
        self.beam_mass = params.beam.mass
        self.offsets = params.geometry.grasp_offsets
        self.bases = params.geometry.bases
        self.fusion = MidpointFusion(params, "chord" if grasp_feedback == "chord" else "ls")
        self._arms = self.fusion.arms
        self._h = 0.5 * float(self.L)
        self._off = tuple(float(v) for v in self.offsets)
        # the loop's outputs as floats (per arm 3 values): joint torques, and the joint rates of
        # the desired motion (the drive's feed-forward speed); numpy copies below
        self.tau_rows: list = [[0.0] * 3, [0.0] * 3]
        self.qd_des_rows: list = [[0.0] * 3, [0.0] * 3]
        self.f_vfc_rows = [0.0] * 6  # the VFC's grasp wrenches [F1x F1y M1 F2x F2y M2]
        self._midp, self._midp_rate = [0.0] * 3, [0.0] * 3  # the fused midpoint (not in "per_arm")
        # per grasp, 3 floats each: the poses and rates the FATACs saw, and their targets
        self._g = [[0.0] * 3 for _ in range(2)]
        self._gr = [[0.0] * 3 for _ in range(2)]
        self._gd = [[0.0] * 3 for _ in range(2)]
        self._gdr = [[0.0] * 3 for _ in range(2)]
        self._gda = [[0.0] * 3 for _ in range(2)]
        self._w = [0.0] * 6
        self._mid, self._mid_rate = [self._midp], [self._midp_rate]  # the combined FATAC's inputs

    # numpy copies of the float state, for telemetry, analysis and tests
    grasp = property(lambda self: np.array(self._g), doc="the grasp poses the FATACs saw (2, 3)")
    grasp_rate = property(lambda self: np.array(self._gr), doc="their rates (2, 3)")
    grasp_des = property(lambda self: np.array(self._gd), doc="the grasp targets (2, 3)")
    grasp_des_rate = property(lambda self: np.array(self._gdr))
    grasp_des_acc = property(lambda self: np.array(self._gda))
    u = property(lambda self: self.bank.u, doc="the FATACs' grasp wrenches (2, 3), N, N, N m")
    tau = property(lambda self: np.array(self.tau_rows), doc="the last joint torques (2, 3), N m")
    qd_des = property(lambda self: np.array(self.qd_des_rows),
                      doc="the joint rates of the desired motion (2, 3), rad/s")
    f_vfc = property(lambda self: np.array(self.f_vfc_rows), doc="the VFC's grasp wrenches (6,)")
    midpoint = property(lambda self: np.array(self._midp), doc="the fused midpoint pose (3,)")

    @property
    def weight_norms(self) -> list[float]:
        """Each FATAC's weight norm after the last step (the safety monitor bounds them)."""
        return self.bank.weight_norms

    def grasp_targets(self, x_des: np.ndarray, xd_des: np.ndarray, xdd_des: np.ndarray):
        """[(g_i,d, g_i,d', g_i,d'')] for both grasps (allocates; for analysis and tests)."""
        self._targets(*_float_rows(x_des, xd_des, xdd_des))
        return [(np.array(self._gd[i]), np.array(self._gdr[i]), np.array(self._gda[i])) for i in range(2)]

    def _targets(self, x_des, xd_des, xdd_des) -> None:
        """The grasp targets g_i,d and their first two derivatives from X_d through the rigid
        beam (eq. 16): g_i = X + s_i h (cos th, sin th, 0) + (0, 0, offset_i), s_1 = -1, s_2 = +1,
        so g_i' = R_i X' with R_i = [[1, 0, -s_i h sin], [0, 1, s_i h cos], [0, 0, 1]] and
        g_i'' = R_i X'' + R_i' X' (R_i' X' = -s_i h w^2 (cos, sin, 0)), written out. Floats in."""
        w = xd_des[2]
        ax, ay, al = xdd_des
        hs, hc = self._grasps(x_des, xd_des, self._gd, self._gdr)
        cen = w * w
        for i, sign in ((0, -1.0), (1, 1.0)):
            gdd = self._gda[i]
            shs, shc = sign * hs, sign * hc
            gdd[0], gdd[1], gdd[2] = ax - shs * al - shc * cen, ay + shc * al - shs * cen, al

    def _grasps(self, x, xd, g_rows, gd_rows) -> tuple[float, float]:
        """Both grasps' poses g_i and rates g_i' = R_i X' (eq. 16, see ``_targets``) from a
        midpoint pose and rate (floats), into ``g_rows`` and ``gd_rows``; returns (h sin th,
        h cos th)."""
        x0, y0, th = x
        vx, vy, w = xd
        hs, hc = self._h * math.sin(th), self._h * math.cos(th)
        for i, sign in ((0, -1.0), (1, 1.0)):
            g, gd = g_rows[i], gd_rows[i]
            shs, shc = sign * hs, sign * hc
            g[0], g[1], g[2] = x0 + shc, y0 + shs, th + self._off[i]
            gd[0], gd[1], gd[2] = vx - shs * w, vy + shc * w, w
        return hs, hc

    def step(self, t: float, q: np.ndarray, qd: np.ndarray, x_des: np.ndarray, xd_des: np.ndarray,
             xdd_des: np.ndarray, theta: float, vdot: float, dt: float, adapt: bool = True,
             prefused: bool = False) -> np.ndarray:
        """Joint torques (2, 3), N m. q, qd: joint angles and rates (2, 3); x_des, xd_des,
        xdd_des: X_d and its derivatives (3 values each); theta: the beam's measured angle;
        vdot: the vibration velocity at the gauge (m/s). ``prefused``: this controller's
        ``fusion`` was already updated with these q, qd this tick (the daemon shares the
        estimator's, so the kinematics and the least-squares fit run once per tick; q and qd
        are then not read)."""
        ql = qdl = None
        if not prefused or self.grasp_feedback == "per_arm":
            ql, qdl = np.asarray(q, dtype=float).tolist(), np.asarray(qd, dtype=float).tolist()
        self.update(t, ql, qdl, *_float_rows(x_des, xd_des, xdd_des), float(theta), float(vdot), dt,
                    adapt, prefused)
        return self.tau

    def update(self, t: float, ql: list | None, qdl: list | None, x_des, xd_des, xdd_des, theta: float,
               vdot: float, dt: float, adapt: bool = True, prefused: bool = False) -> list:
        """:meth:`step` for the loop, on floats: ``ql``, ``qdl`` the joint angles and rates as
        rows (per arm 3 floats; not read when ``prefused``, except in ``per_arm`` mode), X_d and
        its derivatives as 3 floats each. Returns the torques as ``tau_rows``."""
        self._targets(x_des, xd_des, xdd_des)
        arms = self._arms
        per_arm = self.grasp_feedback == "per_arm"
        if not prefused:
            arms[0].update(*ql[0])
            arms[1].update(*ql[1])
        th_des = x_des[2]
        if per_arm:
            for i in range(2):
                a = arms[i]
                g, gd = self._g[i], self._gr[i]
                g[0], g[1] = a.pose[0], a.pose[1]
                g[2] = _wrap_near(a.pose[2], self._gd[i][2])
                gd[0], gd[1], gd[2] = _mat_vec(a.jac, *qdl[i])
                p = self.predict_s
                g[0], g[1], g[2] = g[0] + gd[0] * p, g[1] + gd[1] * p, g[2] + gd[2] * p
        else:
            fu = self.fusion
            if not prefused:
                fu.update(ql, qdl, kinematics_done=True)
            x, y = fu.x[0], fu.x[1]
            th = _wrap_near(fu.x[2], th_des)
            xd0, xd1, xd2 = fu.xd
            m, mr = self._midp, self._midp_rate  # also the combined FATAC's inputs (_mid)
            p = self.predict_s  # the read-to-actuation lead (docs/discrete-time.md, section 8)
            m[0], m[1], m[2] = x + xd0 * p, y + xd1 * p, th + xd2 * p
            mr[0], mr[1], mr[2] = xd0, xd1, xd2
            self._grasps(m, mr, self._g, self._gr)
        w = self._w
        if self.mode == "combined":
            u = self.bank.step(t, self._mid, self._mid_rate, [x_des], [xd_des], [xdd_des], dt, adapt=adapt)[0]
            w[:] = _min_norm_wrenches(th, self._h, u[0], u[1], u[2])
        else:
            self.bank.step(t, self._g, self._gr, self._gd, self._gdr, self._gda, dt, adapt=adapt)
            u = self.bank.u_rows
            w[0:3], w[3:6] = u[0], u[1]
        if self.vfc is not None:
            f = self.vfc.forces(theta, self.beam_mass, vdot, out=self.f_vfc_rows)
            for k in range(6):
                w[k] += f[k]
        # the joint rates of the desired motion, J_i^-1 g_i,d' (the drive's feed-forward speed)
        self.qd_des_rows = [_mat_vec(arms[i].jinv, *self._gdr[i]) for i in range(2)]
        if self.internal_free:
            self._project_internal_free(th_des)
        tau = []
        for i in range(2):
            j = arms[i].jac
            w0, w1, w2 = w[3 * i], w[3 * i + 1], w[3 * i + 2]
            tau.append((j[0] * w0 + j[3] * w1 + j[6] * w2, j[1] * w0 + j[4] * w1 + j[7] * w2,
                        j[2] * w0 + j[5] * w1 + j[8] * w2))
        self.tau_rows = tau
        return tau

    def _project_internal_free(self, theta: float) -> None:
        """w <- R (R^T R)^-1 R^T w, R = [R_1; R_2] (6 x 3): keep the generalized force
        U = R^T w, drop the internal (squeezing) part."""
        w = self._w
        r1, r2 = _grasp_map(theta, self._h)
        u = [a + b for a, b in zip(_mat_vec_t(r1, w[0], w[1], w[2]), _mat_vec_t(r2, w[3], w[4], w[5]))]
        w[:] = _min_norm_wrenches(theta, self._h, *u)