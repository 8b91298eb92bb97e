"""The rig's plant: two 3R arms clamping a flexible beam, six geared motors behind backlash.

Generalized coordinates (docs/sim-rig-plant.md has the derivation):

* X = (x0, y0, theta): the beam chord's midpoint pose. The grasps are the chord's ends and the
  clamped-clamped modes have zero slope there, so the grasp poses are exactly
  ``beam_rigid.grasp_poses(X)`` and the arms' joint angles follow from X by IK;
* a (N): amplitudes of the mass-normalised clamped-clamped modes (``BeamModes``) in the moving
  frame, deflection eta(x) = sum_n phi_n(x) a_n;
* psi (6): gearbox output angles (rotor angle / N), each with the reflected rotor inertia.

Kinetic energy ``T = 1/2 X'^T (M_cr(X) + dM(theta, a)) X' + X'^T B(theta) a' + 1/2 |a'|^2
+ 1/2 sum J_r psi'^2`` with the floating-frame beam terms ``dM_02 = -cos(th) G``,
``dM_12 = -sin(th) G``, ``dM_22 = |a|^2``, ``B_n = (-sin th g_n, cos th g_n, l_n)``, G = g . a,
g = gamma_uniform, l = gamma_linear. Potential: arms and beam in gravity (incl.
``g cos(th) G`` of the deflection), ``1/2 sum omega_n^2 a_n^2``, and the backlash contacts
``V(psi_j - q_j(X))``.

Time stepping (one substep per millisecond by default): a linearly implicit midpoint scheme.
Configuration-dependent terms (M, Coriolis, gravity, A = dq/dX) are evaluated once per substep
at a predicted midpoint; the stiff parts are implicit: the gear contacts by a discrete gradient
(exact energy balance of the contact), back-EMF, friction and damping at the midpoint velocity,
the gearbox's dry friction as a set-valued law of the midpoint speed (stuck: psi' = 0 and the
friction holds whatever torque it must up to the breakaway; slipping: Coulomb against the motion),
and the beam modes by a time-warped midpoint rule that is the exact rotation of each mode when
the frame does not move. Motors and modes are condensed out, leaving a 3x3 solve for X'.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from coopbeam_rt.model import kinematics
from coopbeam_rt.model.beam_modes import BeamModes
from coopbeam_rt.model.params import SystemParams
from coopbeam_rt.model.sym3 import sym3_inverse
from sim_rig.actuators.gearbox import BacklashParams, GearBank, backlash_torque
from sim_rig.actuators.motor import MotorBank, MotorParams, motors_from_armature
from sim_rig.plant.chain import ClosedChain, unwrap_to

__all__ = ["Plant", "PlantState", "PlantEnergies", "PlantError"]


_CLOSED = (False,) * 6


class PlantError(RuntimeError):
    """The plant cannot continue (e.g. the beam pose left both arms' workspace)."""


@dataclass(frozen=True)
class PlantState:
    """A complete, restorable plant state (restoring it reproduces a run bit for bit)."""

    t: float
    midpoint: tuple[float, float, float]
    velocity: tuple[float, float, float]
    modes: tuple[float, ...]
    mode_rates: tuple[float, ...]
    motor_angles: tuple[float, ...]  # gearbox output angles psi, 6
    motor_rates: tuple[float, ...]
    joint_angles: tuple[float, ...]  # q(X) on the continuous branch, 6
    acceleration: tuple[float, float, float]  # last step's mean X'' (the midpoint predictor's)
    # solver warm start per motor: (current regime, friction regime, contact clipped); () = derive.
    # Friction regime: +1 / -1 slipping forwards / backwards (Coulomb + viscous), 0 stuck (the
    # gearbox output at rest, static friction holding it up to the breakaway torque).
    regimes: tuple = ()


@dataclass(frozen=True)
class PlantEnergies:
    """Energies in J. ``total`` = kinetic + motor_kinetic + gravity + elastic + gear."""

    kinetic: float  # arms + beam, incl. the beam's vibration and its coupling to the frame
    motor_kinetic: float  # rotors, 1/2 J_m N^2 psi'^2
    gravity: float  # arms + beam (incl. deflection), zero at y = 0
    elastic: float  # beam bending, 1/2 sum omega_n^2 a_n^2
    gear: float  # backlash contact potential

    @property
    def total(self) -> float:
        return self.kinetic + self.motor_kinetic + self.gravity + self.elastic + self.gear


def _six(value, name: str) -> list[float]:
    arr = np.asarray(value, dtype=float).ravel()
    if arr.shape != (6,):
        raise ValueError(f"{name} needs 6 values (or a 2x3 array), got shape {np.shape(value)}")
    return arr.tolist()


class Plant:
    """Lockstep plant of the rig emulator.

    Parameters
    ----------
    params : the TRUE SystemParams (``system_params(cfg, "plant")``). The arms' armature is
        moved onto the motor side: the plant's arms get armature 0 and, unless ``motors`` is
        given, each motor's rotor inertia is set so that J_m N^2 equals that joint's armature.
    motors : one MotorParams for all joints, or six (arm 1 j1-j3, arm 2 j1-j3), used as given
        (``motors_from_armature(params.arms, base)`` keeps the config's reflected inertia).
    backlash : dead bands and contact law, BacklashParams.
    n_modes, n_elements : beam modes (0 gives a rigid beam) and the FEM mesh for them.
    max_substep : the internal step is dt / ceil(dt / max_substep); 1 ms by default, so the
        1 kHz lockstep runs one substep per tick. It is shortened automatically so that
        omega_max * h <= 2.5 (the time-warped mode update needs omega h < pi).
    lock_frame : hold X fixed (a clamped test fixture: beam clamped in a fixed frame, arms
        held); the motors then push against fixed joints.
    max_iterations : cap on the regime passes per substep (current limit, stick/slip, gear
        contact); a substep that hits it keeps its last linear solution and is counted in
        ``unconverged_substeps``.
    """

    def __init__(self, params: SystemParams, motors: MotorParams | Sequence[MotorParams] | None = None,
                 backlash: BacklashParams | None = None, *, n_modes: int = 3, n_elements: int = 40,
                 max_substep: float = 1e-3, lock_frame: bool = False, max_iterations: int = 8) -> None:
        self.params = params
        if motors is None:
            motors = motors_from_armature(params.arms)
        elif isinstance(motors, MotorParams):
            motors = (motors,) * 6
        self.motor_params: tuple[MotorParams, ...] = tuple(motors)
        self.backlash = backlash if backlash is not None else BacklashParams()
        self.rigid_params = replace(
            params, arms=tuple(replace(a, armature=(0.0, 0.0, 0.0)) for a in params.arms))
        self.chain = ClosedChain(self.rigid_params)
        self.motors = MotorBank(self.motor_params)
        self.gears = GearBank(self.backlash)
        self.lock_frame = bool(lock_frame)
        self.max_iterations = int(max_iterations)
        if not max_substep > 0.0:
            raise ValueError(f"max_substep must be > 0, got {max_substep}")
        self.n_modes = int(n_modes)
        if self.n_modes > 0:
            self.modes: BeamModes | None = BeamModes.from_fem(params.beam, self.n_modes, n_elements)
            self._om = [float(w) for w in self.modes.omega]
            self._gu = [float(v) for v in self.modes.gamma_uniform]
            self._gl = [float(v) for v in self.modes.gamma_linear]
            max_substep = min(max_substep, 2.5 / max(self._om))
        else:
            self.modes = None
            self._om, self._gu, self._gl = [], [], []
        self._zeta = float(params.beam.damping_ratio)
        self.max_substep = float(max_substep)
        self._g = float(params.gravity)
        self._h_cache: dict[float, tuple] = {}
        self._n_cache: dict[float, tuple[int, float]] = {}
        self._shape_cache: dict[tuple[float, int], list[float]] = {}
        self.supply_voltage: list[float] = list(self.motors.supply)
        mb = self.motors
        gb = self.gears
        self._mconst = []
        for j in range(6):
            tc, ts = mb.tc[j], mb.ts[j]
            sticks = ts > 0.0 or tc > 0.0  # without any dry friction there is no stick regime
            kn, r, imax = mb.kn[j], mb.r[j], mb.imax[j]
            kr = mb.ken[j] / r
            g = gb.g[j]
            # (e at +limit, e at -limit, d (viscous), breakaway torque, has a stick regime,
            #  Coulomb torque, -, 1/R, i_max, k_e N/R, k_t N, linear d, region threshold, k, c,
            #  spring, 2 J_r)
            self._mconst.append((kn * imax, -kn * imax, mb.bv[j], ts, sticks, tc, 0.0, 1.0 / r, imax,
                                 kr, kn, mb.bv[j] + kn * kr, g if g > 0.0 else math.inf,
                                 gb.k[j], gb.c[j], g == 0.0, 2.0 * mb.jr[j]))
        self._thr = [(m[3], m[4], m[12]) for m in self._mconst]
        self.rng = np.random.default_rng(0)
        self._state_set = False

    # ------------------------------------------------------------------------------------------
    # reset / state
    def reset(self, state: PlantState | Sequence[float], seed: int | None = 0, *,
              velocity: Sequence[float] = (0.0, 0.0, 0.0), modes: Sequence[float] | None = None,
              mode_rates: Sequence[float] | None = None, motor_offsets="center",
              preload: Sequence[float] | None = None) -> None:
        """Start from a PlantState (exact restore) or from a midpoint pose (x0, y0, theta).

        ``motor_offsets``: where each motor sits in its dead band, delta = psi - q: "center"
        (0), "random" (uniform in the band, from ``seed``), or six values in rad. ``preload``:
        six gear torques (N m) the contacts transmit at the start (overrides motor_offsets),
        e.g. the static holding torques. Rotors start with their joints' rates.
        The plant is deterministic; ``seed`` only feeds ``self.rng`` (random offsets).
        """
        self.rng = np.random.default_rng(seed)
        self.supply_voltage = list(self.motors.supply)
        n = self.n_modes
        if isinstance(state, PlantState):
            if len(state.modes) != n:
                raise ValueError(f"state has {len(state.modes)} modes, the plant {n}")
            self._t = float(state.t)
            self._x = [float(v) for v in state.midpoint]
            self._v = [float(v) for v in state.velocity]
            self._a = [float(v) for v in state.modes]
            self._w = [float(v) for v in state.mode_rates]
            self._psi = [float(v) for v in state.motor_angles]
            self._om_m = [float(v) for v in state.motor_rates]
            self._q = [float(v) for v in state.joint_angles]
            self._acc = [float(v) for v in state.acceleration]
            self._mreg = [[int(r[0]), int(r[1]), bool(r[2])] for r in state.regimes] or self._initial_regimes()
        else:
            x = [float(v) for v in state]
            if len(x) != 3:
                raise ValueError(f"initial midpoint pose needs 3 values, got {len(x)}")
            self._t = 0.0
            self._x = x
            self._v = [0.0, 0.0, 0.0] if self.lock_frame else [float(v) for v in velocity]
            self._a = [0.0] * n if modes is None else [float(v) for v in modes]
            self._w = [0.0] * n if mode_rates is None else [float(v) for v in mode_rates]
            if len(self._a) != n or len(self._w) != n:
                raise ValueError(f"modes and mode_rates need {n} values")
            self._q = self._initial_joint_angles(x)
            _, _, a = self.chain.matrices(x, (0.0, 0.0, 0.0))
            qd = (a @ np.array(self._v)).tolist()
            if preload is not None:
                tau = _six(preload, "preload")
                k, g = self.gears.k, self.gears.g
                delta = [math.copysign(g[j] + abs(tau[j]) / k[j], tau[j]) if tau[j] != 0.0 else 0.0
                         for j in range(6)]
            elif isinstance(motor_offsets, str):
                if motor_offsets == "center":
                    delta = [0.0] * 6
                elif motor_offsets == "random":
                    u = self.rng.uniform(-1.0, 1.0, 6)
                    delta = [float(u[j]) * self.gears.g[j] for j in range(6)]
                else:
                    raise ValueError(f"motor_offsets must be 'center', 'random' or 6 values, got {motor_offsets!r}")
            else:
                delta = _six(motor_offsets, "motor_offsets")
            self._psi = [self._q[j] + delta[j] for j in range(6)]
            self._om_m = [float(v) for v in qd]
            self._acc = [0.0, 0.0, 0.0]
            self._mreg = self._initial_regimes()
        self._tau_g = [self._static_gear_torque(j) for j in range(6)]
        self._wbar = list(self._om_m)
        self._volts = [0.0] * 6
        self._open = [False] * 6
        self._iters_max = 0
        self.unconverged_substeps = 0
        self._state_set = True

    def _initial_regimes(self) -> list[list]:
        """A motor at rest starts stuck, a moving one slipping in its direction of motion (a
        frictionless motor keeps regime 0, which then means "no dry friction")."""
        out = []
        for j in range(6):
            w = self._om_m[j]
            fr = 0 if not self._mconst[j][4] else (1 if w > 0.0 else (-1 if w < 0.0 else 0))
            out.append([0, fr, False])
        return out

    def _initial_joint_angles(self, x: list[float]) -> list[float]:
        """IK in kinematics.inverse's convention (q3 wrapped into (-pi, pi])."""
        q = self.chain.joint_angles(*x)
        try:
            for i in range(2):
                qi = kinematics.inverse(self.chain._l[i], self.chain._b[i],
                                        self._grasp(x, i), self.chain.elbow_signs[i])
                for k in range(3):
                    q[3 * i + k] = unwrap_to(float(qi[k]), q[3 * i + k])
        except kinematics.UnreachableError as exc:
            raise PlantError(str(exc)) from exc
        return q

    def _grasp(self, x: Sequence[float], i: int) -> tuple[float, float, float]:
        hl = 0.5 * self.params.beam.length
        sign = -1.0 if i == 0 else 1.0
        return (x[0] + sign * hl * math.cos(x[2]), x[1] + sign * hl * math.sin(x[2]),
                x[2] + self.params.geometry.grasp_offsets[i])

    def _static_gear_torque(self, j: int) -> float:
        return backlash_torque(self._psi[j] - self._q[j], self.gears.g[j], self.gears.k[j])

    def state(self) -> PlantState:
        self._check()
        return PlantState(
            t=self._t, midpoint=tuple(self._x), velocity=tuple(self._v), modes=tuple(self._a),
            mode_rates=tuple(self._w), motor_angles=tuple(self._psi), motor_rates=tuple(self._om_m),
            joint_angles=tuple(self._q), acceleration=tuple(self._acc),
            regimes=tuple(tuple(r) for r in self._mreg))

    def set_supply_voltage(self, volts: float | Sequence[float]) -> None:
        """Driver supply per motor (V): e-stop relay (0), brownout, ... Commands are clipped to it."""
        if isinstance(volts, (int, float)):
            vals = [float(volts)] * 6
        else:
            vals = _six(volts, "supply voltage")
        if min(vals) < 0.0:
            raise ValueError("supply voltage must be >= 0")
        self.supply_voltage = vals

    def _check(self) -> None:
        if not self._state_set:
            raise RuntimeError("call Plant.reset(...) first")

    # ------------------------------------------------------------------------------------------
    # stepping
    def substeps(self, dt: float) -> tuple[int, float]:
        """(number of internal substeps, substep length) used for a step of dt."""
        hit = self._n_cache.get(dt)
        if hit is None:
            if not (dt > 0.0 and math.isfinite(dt)):
                raise ValueError(f"dt must be positive and finite, got {dt}")
            n = max(1, math.ceil(dt / self.max_substep - 1e-9))
            hit = (n, dt / n)
            self._n_cache[dt] = hit
        return hit

    def _constants(self, h: float) -> tuple:
        c = self._h_cache.get(h)
        if c is None:
            ht, dn, kap, chh, shh = [], [], [], [], []
            for w in self._om:
                tau = math.tan(0.5 * w * h) / (0.5 * w * h)
                hti = h * tau
                d = 1.0 + (0.5 * hti * w) ** 2 + hti * self._zeta * w
                ht.append(hti)
                dn.append(d)
                kap.append(1.0 / d)
                # endpoint average of the free rotation over h: ((1 + cos) a + sin/w w) / 2
                chh.append(0.5 * (1.0 + math.cos(w * h)))
                shh.append(0.5 * math.sin(w * h) / w)
            # per mode: omega^2, 1/omega^2 (x gamma_u, gamma_l), h tau g, h tau omega^2,
            # h tau (h tau omega^2 / 2 + 2 zeta omega)
            mpre = [(w * w, gu / (w * w), gl / (w * w), hti * self._g, hti * w * w,
                     hti * (0.5 * hti * w * w + 2.0 * self._zeta * w))
                    for w, gu, gl, hti in zip(self._om, self._gu, self._gl, ht)]
            c = (ht, dn, kap, chh, shh, mpre)
            self._h_cache[h] = c
        return c

    def step(self, dt: float, joint_voltages, open_circuit=None) -> None:
        """Advance exactly dt with the motor terminal voltages held (zero-order hold).

        ``joint_voltages``: 6 values (or 2x3) in V, clipped to each driver's supply.
        ``open_circuit``: None, or 6 booleans: True means the driver's outputs float (coast, no
        current); False (default) means the driver holds the terminals at the voltage, so a
        0 V command brakes through the back-EMF.
        """
        if not self._state_set:
            raise RuntimeError("call Plant.reset(...) first")
        volts = joint_voltages.tolist() if isinstance(joint_voltages, np.ndarray) else list(joint_voltages)
        if len(volts) != 6:
            volts = _six(joint_voltages, "joint_voltages")
        if open_circuit is None:
            opened = _CLOSED
        else:
            opened = [bool(b) for b in np.asarray(open_circuit).ravel()]
            if len(opened) != 6:
                raise ValueError("open_circuit needs 6 values")
        # voltage-dependent part of each motor law: (wlo, whi, e_lin, d_lin); the current is
        # unsaturated for wlo <= w <= whi
        inf = math.inf
        drv = []
        clipped = []
        for v, sj, op, mc in zip(volts, self.supply_voltage, opened, self._mconst):
            v = float(v)
            v = sj if v > sj else (-sj if v < -sj else v)
            clipped.append(v)
            if op:
                drv.append((-inf, inf, 0.0, mc[2]))
            else:
                vr = v * mc[7]
                drv.append(((vr - mc[8]) / mc[9], (vr + mc[8]) / mc[9], mc[10] * vr, mc[11]))
        self._volts, self._open = clipped, opened
        n, h = self.substeps(dt)
        consts = self._constants(h)
        for _ in range(n):
            self._substep(h, consts, drv)
        self._t += dt

    def _substep(self, h: float, consts: tuple, drv: list[tuple]) -> None:
        """One substep of the linearly implicit midpoint scheme (docs/sim-rig-plant.md).

        Unknowns are the midpoint velocities Vbar = (V0 + V1)/2 (rigid) and wbar (motors); the
        modes are condensed as Delta w_n = (r_n - B_n . Delta V) / d_n and the motors as
        wbar_j = alpha_j + beta_j (A_j . Vbar), leaving a 3x3 solve. The passes of the loop
        below: solve with the regimes assumed; if the solution contradicts a regime, move it
        and solve again; once consistent, one last pass re-evaluates the velocity-dependent
        (Coriolis) terms at the solved midpoint velocity instead of the predicted one.
        """
        ht, dn, kap, chh, shh, mpre = consts
        nm = self.n_modes
        om, gu, gl = self._om, self._gu, self._gl
        zeta, grav = self._zeta, self._g
        x0, y0, th0 = self._x
        vx0, vy0, vt0 = self._v
        a0, w0 = self._a, self._w
        hh = 0.5 * h
        lock = self.lock_frame
        chain = self.chain

        # --- configuration terms at the predicted midpoint (X0 + X1)/2 ------------------------
        if lock:
            thm = th0
            vxm = vym = vtm = ax = ay = at = 0.0
        else:
            ax, ay, at = self._acc
            q4 = 0.25 * h * h
            thm = th0 + hh * vt0 + q4 * at
            try:
                m00, m01, m02, m11, m12, m22, g0, g1, g2, A = chain.configure(
                    x0 + hh * vx0 + q4 * ax, y0 + hh * vy0 + q4 * ay, thm)
            except kinematics.UnreachableError as exc:
                raise PlantError(str(exc)) from exc
            vxm, vym, vtm = vx0 + hh * ax, vy0 + hh * ay, vt0 + hh * at
        cm, sm = math.cos(thm), math.sin(thm)
        # modes at the midpoint: endpoint average of the rotation about the quasi-static
        # deflection (gravity and the frame acceleration); constant parts of the modal rhs
        am, wm, r_const, bx, by = [], [], [], [], []
        G = aa = 0.0
        fx = sm * ax - cm * ay - grav * cm  # normal frame acceleration felt by the beam + gravity
        for n in range(nm):
            a_, v_, g_u = a0[n], w0[n], gu[n]
            w2, qu, ql, c0, c1, c2 = mpre[n]
            da = a_ - (fx * qu - ql * at)  # from the quasi-static deflection
            amn = a_ - da + chh[n] * da + shh[n] * v_
            am.append(amn)
            wm.append(chh[n] * v_ - w2 * shh[n] * da)
            r_const.append(-c0 * cm * g_u - c1 * a_ - c2 * v_)
            bx.append(-sm * g_u)
            by.append(cm * g_u)
            G += g_u * amn
            aa += amn * amn
        if not lock:
            m02 -= cm * G
            m12 -= sm * G
            m22 += aa
            g2 -= grav * sm * G
            # condensed modal inertia Meff = M - sum B B^T / d_n
            e00, e01, e02, e11, e12, e22 = m00, m01, m02, m11, m12, m22
            for n in range(nm):
                k, b0, b1, b2 = kap[n], bx[n], by[n], gl[n]
                kb0, kb1 = k * b0, k * b1
                e00 -= kb0 * b0
                e01 -= kb0 * b1
                e02 -= kb0 * b2
                e11 -= kb1 * b1
                e12 -= kb1 * b2
                e22 -= k * b2 * b2
            mv0 = 2.0 * (e00 * vx0 + e01 * vy0 + e02 * vt0) - h * g0
            mv1 = 2.0 * (e01 * vx0 + e11 * vy0 + e12 * vt0) - h * g1
            mv2 = 2.0 * (e02 * vx0 + e12 * vy0 + e22 * vt0) - h * g2

        # --- motors and gears ------------------------------------------------------------------
        # Each motor's law is piecewise linear: current (limit +, linear, limit -), dry friction
        # (slip -, stuck, slip +; stuck fixes the midpoint speed wbar = 0), gear (contact -, gap, contact +, or crossing between
        # them in this step) and a compressive-only clip. The regimes are guessed (warm start:
        # the previous step's), the condensed linear system solved, and any regime the
        # solution contradicts is moved one piece towards it (neighbour stepping converges
        # for monotone piecewise-linear laws; jumping straight to the solution's regime can
        # cycle over a narrow piece such as the stick zone).
        gears = self.gears
        psi0, om0, q0 = self._psi, self._om_m, self._q
        mconst = self._mconst
        thr = self._thr
        mreg = self._mreg
        d0 = []
        reg0 = []
        ub = []
        dstar = []
        greg = []
        for j in range(6):
            dj = psi0[j] - q0[j]
            g_ = mconst[j][12]
            if lock:
                u = 0.0
            else:
                j3 = 3 * j
                u = A[j3] * vx0 + A[j3 + 1] * vy0 + A[j3 + 2] * vt0
            ds = dj + h * (om0[j] - u)
            d0.append(dj)
            reg0.append(1 if dj > g_ else (-1 if dj < -g_ else 0))
            ub.append(u)
            dstar.append(ds)
            greg.append(1 if ds > g_ else (-1 if ds < -g_ else 0))
        vbx = vby = vbt = 0.0
        need = True
        final = False
        rr = r_const
        alpha = [0.0] * 6
        beta = [0.0] * 6
        cc = [0.0] * 6
        sig = [0.0] * 6
        side = [0] * 6
        unclip = [None] * 6
        wbar = [0.0] * 6
        hold = [0.0] * 6  # stuck motors: the friction torque holding them, less its sig u part
        ih = 1.0 / h
        maxit = self.max_iterations
        for it in range(maxit + 2):
            if need:
                for j in range(6):
                    cr, fr, cl = mreg[j]
                    ep, en, bv, _, sticks, tc, _, _, _, _, _, _, g_, kgj, cgj, spr, j2 = mconst[j]
                    # motor: tau_em + tau_fr = e - d w
                    if cr < 0:
                        e, d = ep, bv
                    elif cr > 0:
                        e, d = en, bv
                    else:
                        _, _, e, d = drv[j]
                    if fr > 0:
                        e -= tc
                    elif fr < 0:
                        e += tc
                    # gear: discrete gradient (exact and linear within one region)
                    rs, r_0 = greg[j], reg0[j]
                    if rs == r_0:
                        if rs:
                            t = kgj * (d0[j] - rs * g_)
                            sj = 0.5 * kgj * h + cgj
                        elif spr:  # no backlash: both flanks engaged, a plain spring
                            t = kgj * d0[j]
                            sj = 0.5 * kgj * h + cgj
                        else:
                            t = sj = 0.0
                    else:
                        t, sj = gears.linearize(j, d0[j], dstar[j], h)
                    sd = rs if rs else r_0
                    side[j] = sd
                    if cl and sd:
                        # flanks separating faster than the damping allows: no tension
                        unclip[j] = (t, sj)
                        t = sj = 0.0
                    if fr == 0 and sticks:
                        # stuck: wbar = 0; from j2 (wbar - w0) = h (e - d wbar + f - tau_gear),
                        # tau_gear = t + sj (wbar - u), the friction that holds it is
                        # f = t - e - j2 w0 / h - sj u (checked against the breakaway below)
                        alpha[j] = beta[j] = 0.0
                        cc[j] = t
                        sig[j] = sj
                        hold[j] = t - e - j2 * om0[j] * ih
                        continue
                    iD = 1.0 / (j2 + h * (d + sj))
                    al = (j2 * om0[j] + h * (e - t)) * iD
                    be = h * sj * iD
                    alpha[j] = al
                    beta[j] = be
                    cc[j] = t + sj * al
                    sig[j] = sj * (1.0 - be)
                if not lock:
                    # [2 Meff + h sum sig A A^T] Vbar = rhs: matrix and its cofactors
                    k00, k01, k02, k11, k12, k22 = 2.0 * e00, 2.0 * e01, 2.0 * e02, 2.0 * e11, 2.0 * e12, 2.0 * e22
                    rc0 = mv0
                    rc1 = mv1
                    rc2 = mv2
                    for j in range(6):
                        j3 = 3 * j
                        a_0, a_1, a_2 = A[j3], A[j3 + 1], A[j3 + 2]
                        hs = h * sig[j]
                        ha0, ha1 = hs * a_0, hs * a_1
                        k00 += ha0 * a_0
                        k01 += ha0 * a_1
                        k02 += ha0 * a_2
                        k11 += ha1 * a_1
                        k12 += ha1 * a_2
                        k22 += hs * a_2 * a_2
                        hc = h * cc[j]
                        rc0 += hc * a_0
                        rc1 += hc * a_1
                        rc2 += hc * a_2
                    c00, c01, c02, c11, c12, c22 = sym3_inverse(k00, k01, k02, k11, k12, k22)
            if not lock:
                # velocity-dependent terms at the current midpoint-velocity estimate, solve
                f0, f1, f2 = chain.coriolis(vxm, vym, vtm)
                Gd = aw = 0.0
                for n in range(nm):
                    Gd += gu[n] * wm[n]
                    aw += am[n] * wm[n]
                vt2 = vtm * vtm
                r0 = rc0 - h * (f0 + vt2 * sm * G - 2.0 * vtm * cm * Gd)
                r1 = rc1 - h * (f1 - vt2 * cm * G - 2.0 * vtm * sm * Gd)
                r2 = rc2 - h * (f2 + 2.0 * vtm * aw)
                rr = []
                for n in range(nm):
                    rn = r_const[n] + ht[n] * vt2 * am[n]
                    rr.append(rn)
                    rd = rn / dn[n]
                    r0 -= bx[n] * rd
                    r1 -= by[n] * rd
                    r2 -= gl[n] * rd
                vbx = c00 * r0 + c01 * r1 + c02 * r2  # c..: the inverse's upper triangle
                vby = c01 * r0 + c11 * r1 + c12 * r2
                vbt = c02 * r0 + c12 * r1 + c22 * r2
            if final:
                for j in range(6):
                    j3 = 3 * j
                    ub[j] = u = A[j3] * vbx + A[j3 + 1] * vby + A[j3 + 2] * vbt
                    wbar[j] = alpha[j] + beta[j] * u
                break
            need = False
            for j in range(6):
                if lock:
                    u = 0.0
                else:
                    j3 = 3 * j
                    ub[j] = u = A[j3] * vbx + A[j3 + 1] * vby + A[j3 + 2] * vbt
                wb = alpha[j] + beta[j] * u
                wbar[j] = wb
                dj = d0[j] + h * (wb - u)
                # is the solution in the regimes assumed for it? (all checks, all updates)
                mj = mreg[j]
                wlo, whi, _, _ = drv[j]
                ts, sticks, g_ = thr[j]
                crs = -1 if wb < wlo else (1 if wb > whi else 0)
                if crs != mj[0]:
                    mj[0] += 1 if crs > mj[0] else -1
                    need = True
                if sticks:
                    # stick/slip (the warm start decides between the overlapping solutions of
                    # Coulomb < |holding torque| <= breakaway: a stuck motor stays stuck, a
                    # slipping one keeps slipping until its speed would pass through zero)
                    fr = mj[1]
                    if fr == 0:
                        f = hold[j] - sig[j] * u
                        if f > ts:  # the rest pushes backwards beyond the breakaway
                            mj[1] = -1
                            need = True
                        elif f < -ts:
                            mj[1] = 1
                            need = True
                    elif (wb < 0.0) if fr > 0 else (wb > 0.0):
                        mj[1] = 0  # the speed would pass through zero: try stuck
                        need = True
                grs = 1 if dj > g_ else (-1 if dj < -g_ else 0)
                rs = greg[j]
                if grs != rs:
                    rs += 1 if grs > rs else -1
                    greg[j] = rs
                    dstar[j] = max(dj, g_) if rs > 0 else (min(dj, -g_) if rs < 0 else min(max(dj, -g_), g_))
                    need = True
                elif rs != reg0[j] and abs(dj - dstar[j]) > 1e-9:
                    dstar[j] = dj  # Newton on the crossing discrete gradient
                    need = True
                sd = side[j]
                if mj[2]:
                    if not sd:
                        mj[2] = False
                    else:
                        tu, su = unclip[j]
                        if (tu + su * (wb - u)) * sd > 0.0:
                            mj[2] = False
                            need = True
                elif sd and (cc[j] - sig[j] * u) * sd < 0.0:
                    mj[2] = True
                    need = True
            if need and it >= maxit:
                self.unconverged_substeps += 1  # accept the last linear solution
                need = False
            if not need:
                if lock:
                    break
                final = True  # regimes settled: correction pass, no regime checks
            # next pass: velocity-dependent terms at this solution's midpoint velocities
            vxm, vym, vtm = vbx, vby, vbt
            dvx, dvy, dvt = 2.0 * (vbx - vx0), 2.0 * (vby - vy0), 2.0 * (vbt - vt0)
            wm = [w0[n] + 0.5 * (rr[n] - (bx[n] * dvx + by[n] * dvy + gl[n] * dvt)) / dn[n]
                  for n in range(nm)]
        if it >= self._iters_max:
            self._iters_max = it + 1

        # --- commit --------------------------------------------------------------------------
        if not lock:
            dvx, dvy, dvt = 2.0 * (vbx - vx0), 2.0 * (vby - vy0), 2.0 * (vbt - vt0)
            x1, y1, th1 = x0 + h * vbx, y0 + h * vby, th0 + h * vbt
            self._x = [x1, y1, th1]
            self._v = [vx0 + dvx, vy0 + dvy, vt0 + dvt]
            ih = 1.0 / h
            self._acc = [dvx * ih, dvy * ih, dvt * ih]
        else:
            dvx = dvy = dvt = 0.0
        w1, a1 = [], []
        for n in range(nm):
            wn = w0[n] + (rr[n] - (bx[n] * dvx + by[n] * dvy + gl[n] * dvt)) / dn[n]
            w1.append(wn)
            a1.append(a0[n] + 0.5 * ht[n] * (w0[n] + wn))
        self._a, self._w = a1, w1
        self._psi = [p_ + h * w_ for p_, w_ in zip(psi0, wbar)]
        # a stuck rotor ends at rest (its momentum at the stop goes into the friction impulse)
        self._om_m = [0.0 if r_[1] == 0 and t_[1] else 2.0 * w_ - o_
                      for w_, o_, r_, t_ in zip(wbar, om0, mreg, thr)]
        self._tau_g = [c_ - s_ * u_ for c_, s_, u_ in zip(cc, sig, ub)]
        self._wbar = wbar
        if not lock:
            try:
                qn = chain.joint_angles(x1, y1, th1)
            except kinematics.UnreachableError as exc:
                raise PlantError(str(exc)) from exc
            # keep q continuous across atan2's cut: only phi1 = q1 can jump (q2 = +-acos,
            # phi3 = theta + offset), and q3 = phi3 - phi1 - q2 jumps with it
            for j in (0, 3):
                dq = qn[j] - q0[j]
                if dq > 3.0 or dq < -3.0:
                    k = unwrap_to(q0[j], qn[j]) - qn[j]
                    qn[j] += k
                    qn[j + 2] -= k
            if qn[2] - q0[2] > 3.0 or qn[2] - q0[2] < -3.0 or qn[5] - q0[5] > 3.0 or qn[5] - q0[5] < -3.0:
                qn = [unwrap_to(a_, b_) for a_, b_ in zip(q0, qn)]
            self._q = qn

    # ------------------------------------------------------------------------------------------
    # read-outs
    @property
    def t(self) -> float:
        return self._t

    def midpoint(self) -> np.ndarray:
        return np.array(self._x)

    def midpoint_velocity(self) -> np.ndarray:
        return np.array(self._v)

    def joint_angles(self) -> np.ndarray:
        """True joint angles q, (2, 3), rad (relative, continuous from the reset's IK branch)."""
        return np.array(self._q).reshape(2, 3)

    def joint_velocities(self) -> np.ndarray:
        """q' = A(X) X', (2, 3), rad/s."""
        _, _, a = self.chain.matrices(self._x)
        return (a @ np.array(self._v)).reshape(2, 3)

    def motor_angles(self) -> np.ndarray:
        """Gearbox output angles psi (joint side of the gearbox, before the backlash), (2, 3)."""
        return np.array(self._psi).reshape(2, 3)

    def motor_velocities(self) -> np.ndarray:
        return np.array(self._om_m).reshape(2, 3)

    def rotor_angles(self) -> np.ndarray:
        """Motor shaft angles N psi, (2, 3), rad."""
        n = np.array([m.gear_ratio for m in self.motor_params])
        return (n * np.array(self._psi)).reshape(2, 3)

    def backlash_positions(self) -> np.ndarray:
        """delta = psi - q, (2, 3): inside +-dead_band/2 the gear is out of contact."""
        return (np.array(self._psi) - np.array(self._q)).reshape(2, 3)

    def gear_torques(self) -> np.ndarray:
        """Torque each gearbox transmitted to its joint over the last substep (N m), (2, 3)."""
        return np.array(self._tau_g).reshape(2, 3)

    def motor_currents(self) -> np.ndarray:
        """Armature currents over the last substep (A), (2, 3), at its midpoint speed."""
        mot = self.motors
        return np.array([mot.current(j, self._volts[j], self._wbar[j], self._open[j])
                         for j in range(6)]).reshape(2, 3)

    def modal_coordinates(self) -> np.ndarray:
        return np.array(self._a)

    def modal_velocities(self) -> np.ndarray:
        return np.array(self._w)

    def _shape(self, x: float, deriv: int) -> list[float]:
        key = (x, deriv)
        s = self._shape_cache.get(key)
        if s is None:
            if self.modes is None:
                s = []
            else:
                f = (self.modes.shape, self.modes.slope, self.modes.curvature)[deriv]
                s = [float(v) for v in f(float(x))]
            if len(self._shape_cache) < 256:
                self._shape_cache[key] = s
        return s

    def deflection(self, x: float) -> float:
        """Beam deflection eta(x) (m) normal to the chord, x in [-L/2, L/2] from the midpoint."""
        return math.fsum(c * a for c, a in zip(self._shape(x, 0), self._a))

    def slope(self, x: float) -> float:
        return math.fsum(c * a for c, a in zip(self._shape(x, 1), self._a))

    def curvature(self, x: float) -> float:
        """eta''(x), 1/m (what a strain gauge at x follows)."""
        return math.fsum(c * a for c, a in zip(self._shape(x, 2), self._a))

    def surface_strain(self, x: float, side: float = 1.0) -> float:
        """Bending strain at the surface on the +normal side (side=+1) or the other (-1)."""
        return -side * 0.5 * self.params.beam.thickness * self.curvature(x)

    def deflection_rate(self, x: float) -> float:
        return math.fsum(c * w for c, w in zip(self._shape(x, 0), self._w))

    def energies(self) -> PlantEnergies:
        """Physical energies at the current state (exact expressions, not the scheme's)."""
        self._check()
        x, v = self._x, np.array(self._v)
        a, w = np.array(self._a), np.array(self._w)
        m, _, _ = self.chain.matrices(x)
        c, s = math.cos(x[2]), math.sin(x[2])
        grav = self.chain.potential_energy(x)
        kin = 0.5 * float(v @ m @ v)
        el = 0.0
        if self.n_modes:
            gu, gl = np.array(self._gu), np.array(self._gl)
            G = float(gu @ a)
            dm = np.zeros((3, 3))
            dm[0, 2] = dm[2, 0] = -c * G
            dm[1, 2] = dm[2, 1] = -s * G
            dm[2, 2] = float(a @ a)
            b = np.stack([-s * gu, c * gu, gl])  # (3, N)
            kin += 0.5 * float(v @ dm @ v) + float(v @ b @ w) + 0.5 * float(w @ w)
            grav += self._g * c * G
            el = 0.5 * float(np.sum((np.array(self._om) * a) ** 2))
        mk = 0.5 * sum(self.motors.jr[j] * self._om_m[j] ** 2 for j in range(6))
        gear = sum(self.gears.potential(j, self._psi[j] - self._q[j]) for j in range(6))
        return PlantEnergies(kinetic=kin, motor_kinetic=mk, gravity=grav, elastic=el, gear=gear)

    def grasp_wrenches(self) -> np.ndarray:
        """(2, 3): force (x, y) and moment each gripper exerts on the beam, from eq. (2).

        From the last substep's mean accelerations: f_i = J_i^-T (tau_i - M_i q_i'' - C_i q_i' - G_i)
        with tau_i the gear torques, M_i etc. of the arm (no armature). Diagnostic, not hot path.
        """
        self._check()
        x, v, acc = np.array(self._x), np.array(self._v), np.array(self._acc)
        _, _, a = self.chain.matrices(x)
        out = np.zeros((2, 3))
        th, thd = float(x[2]), float(v[2])
        hl = 0.5 * self.params.beam.length
        # grasp accelerations: R_i X'' + R_i' X'
        for i in range(2):
            qi = np.array(self._q[3 * i:3 * i + 3])
            ai = a[3 * i:3 * i + 3]
            qd = ai @ v
            jac = kinematics.jacobian(self.chain._l[i], qi)
            jd = kinematics.jacobian_dot(self.chain._l[i], qi, qd)
            sign = -1.0 if i == 0 else 1.0
            gacc = np.array([acc[0] - sign * hl * (math.sin(th) * acc[2] + math.cos(th) * thd * thd),
                             acc[1] + sign * hl * (math.cos(th) * acc[2] - math.sin(th) * thd * thd),
                             acc[2]])
            qdd = np.linalg.solve(jac, gacc - jd @ qd)
            arm = self.chain.arm_dynamics[i]
            rhs = (arm.mass_matrix(qi) @ qdd + arm.coriolis(qi, qd) @ qd + arm.gravity_vector(qi)
                   - np.array(self._tau_g[3 * i:3 * i + 3]))
            f_on_arm = np.linalg.solve(jac.T, rhs)  # eq. (2): M q'' + C q' + G = tau + J^T f
            out[i] = -f_on_arm
        return out

    @property
    def last_iterations(self) -> int:
        """Largest number of solver passes (3x3 solves) any substep needed since the last reset:
        1 in lock_frame mode without regime changes, 2 otherwise (solve + Coriolis correction),
        one more per round of regime changes."""
        return self._iters_max
