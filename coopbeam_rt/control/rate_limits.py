"""Is the loop rate right for the gains? The discrete-time limits of the rig's control
(docs/discrete-time.md has the derivation and the numbers; issue 10 item 5).

The gains of ``config/rig.yaml`` were tuned at 1 kHz in lockstep. Over NI's gRPC protocol the
loop runs at 100-250 Hz, the command reaches the drivers a fraction of a period after the read
(tau, up to a third of a period) and the plant runs on between ticks under a zero-order hold
(ZOH) of the duty. This module turns that into checks that configure runs before anything
moves. Everything here is pure (numpy and the model): no HAL, no emulator.

The loop, linearised about a planned pose (eq. 40 with e = X - X_d, s = e' + Lambda e, in each
arm's grasp space; gravity and the slow adaptation left out). Both arms are clamped to the
beam, so the two grasps move as one rigid body, g_i' = R_i X' (eq. 16), and the plant is the
closed chain in the midpoint coordinates (the slow subsystem, eqs. 12-15):

    M_cr e'' + B_cr e' = U(t),   U_k = sum_i R_i^T u_i,k,   u_i,k = -K_i (R_i r_k + Lambda_i R_i e_k),
    U(t) = U_(k-1) on [t_k, t_k + tau),   U_k on [t_k + tau, t_(k+1))   (ZOH with the delay)

with M_cr = sum_i R_i^T J_i^-T M_i(q) J_i^-1 R_i + the beam (nominal model, armature included),
B_cr = sum_i R_i^T J_i^-T (k_t k_e N^2 / R) J_i^-1 R_i the motors' back-EMF damping (continuous:
the reference speed is fed forward, docs/rig-control.md), K_i = K_d,i x output_scale (N s/m,
N m s/rad) and r_k the estimator's rate: the backward difference (e_k - e_(k-1)) / dt through
the rate filter (``estimation.RateFilter``: 2nd-order Butterworth at min(30 Hz, 0.6 Nyquist)).
One arm alone is not the plant: its grasp is held by the beam and the other arm (alone, the
theta axis of either arm would see ~0.016 kg m^2 and 1.3 N m s/rad; in the chain 0.33-0.45 and
36-110), which is why the limits are taken on the chain.

The limits (each a :class:`Limit`, ``ok`` when inside):

1. ``K_d dt / M``: the eigenvalues of dt M_cr^-1 K_cr (each counted on the midpoint axis its
   eigenvector moves most) against the Schur bound of the ZOH integrator with a fractional
   delay delta = tau / dt (:func:`integrator_gain_bound`):
   2 / (1 - 2 delta) for delta < 1/4, 1 / delta for 1/4 <= delta <= 1 (2 with no delay, 3 at
   delta = 1/3, 1 at one period).
2. ``Lambda dt``: the sliding surface e' = -Lambda e that a dominant K_d enforces, sampled the
   same way: Lambda_i dt against the same bound. It is also limit 1 for the adapted FATAC: once
   M^ -> M (what the update laws drive it to, eq. 45), M^ v' = M^ (X_d'' - Lambda e') holds a rate
   feedback M Lambda e', whose K dt / M is Lambda dt.
3. ``sampled-data loop``: the spectral radius of the exact discrete closed loop above (plant
   discretised exactly through the ZOH with the fractional delay, the rate filter's own
   difference equation, all three axes coupled through M_cr and B_cr), max over the planned
   poses, as started (M^ = 0) and adapted (M^ = M): must be < 1. This is the decisive one; 1
   and 2 are its textbook bounds.
4. ``rate-filter lag``: per midpoint axis (the diagonal of M_cr, B_cr, K_cr: the other axes
   held by their own loops), the phase margin of the loop's frequency response at its crossover
   (the closed-loop bandwidth), with the rate filter, the backward difference, the ZOH and tau
   in it: >= 30 degrees (a design rule: what the filter's lag may cost).
5. ``beam mode 1 / Nyquist``: the first bending mode (the VFC's target, read through the strain
   channel) below rate / 2, else the gauge aliases it and the VFC (eq. 52) feeds back a false
   low-frequency vibration.
6. ``VFC mode-1 damping``: the paper's law (52) closes through the clamped chain (docs/
   rig-control.md, docs/vfc-clamped.md): it adds d = gamma_1 phi_1 Re{H C} to mode 1's
   damping coefficient, C = -Phi m D F e^(-i w tau) ZOH at w_1 (the filter, difference, hold and
   delay all in it), H the chain's normal mobility (|H| <= 1 / Z_min, arg H in a band). The
   structural 2 zeta w_1 plus the worst d over the band must stay > 0.
7. ``trajectory / Nyquist``: the trajectory's fundamental below rate / 2.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopbeam_rt.model import beam_rigid, kinematics
from coopbeam_rt.model.arm_dynamics import ArmDynamics

__all__ = [
    "ChainPose", "Limit", "RateParams", "VfcParams", "chain_pose", "check_rate", "closed_loop_matrix",
    "config_joint_poses", "crossover", "expected_delay_s", "filter_cutoffs_hz", "grasp_maps",
    "integrator_gain_bound", "integrator_gain_bound_numeric", "integrator_poly", "limits",
    "plan_joint_poses", "rate_params", "schur_stable", "spectral_radius",
]

AXES = ("x", "y", "theta")
#: the estimator's design cut-offs (docs/rig-control.md "Velocity filter cut-offs"), and the
#: fractions of Nyquist they are capped at on slow (HIL) rates
JOINT_CUTOFF_HZ, JOINT_NYQ_FRACTION = 30.0, 0.6
VIBRATION_CUTOFF_HZ, VIBRATION_NYQ_FRACTION = 150.0, 0.8
#: the ni backend's read-to-write delay as a fraction of the period: the HAL round is ~2.5-4 ms
#: of a 10 ms tick (docs/daemon.md), the write lands at most a third of a period after the read
NI_DELAY_FRACTION = 1.0 / 3.0
#: the sim backend's read-to-write time: the tick's compute (p99 ~ 100 us, docs/daemon.md); in
#: plant time the in-process emulator does not advance between read and write, so this is an
#: upper bound
SIM_DELAY_S = 1.0e-4
#: design rule of limit 4: the phase margin the filter's lag, the hold and the delay may leave
MIN_PHASE_MARGIN_DEG = 30.0


def filter_cutoffs_hz(dt: float) -> tuple[float, float]:
    """(joint rate, vibration rate) filter cut-offs the daemon uses at period ``dt``: the design
    values, capped below Nyquist for slow rates."""
    nyq = 0.5 / dt
    return min(JOINT_CUTOFF_HZ, JOINT_NYQ_FRACTION * nyq), min(VIBRATION_CUTOFF_HZ, VIBRATION_NYQ_FRACTION * nyq)


def expected_delay_s(backend: str, dt: float) -> float:
    """The read-to-actuation delay to check against: a third of a period on ``ni``, the
    compute on ``sim`` (never more than the period)."""
    return NI_DELAY_FRACTION * dt if backend == "ni" else min(SIM_DELAY_S, dt)


# --- 1, 2: the ZOH integrator with an input delay ---------------------------------------------
def integrator_poly(k: float, delay_periods: float) -> np.ndarray:
    """Characteristic polynomial (highest power first) of v_(k+1) = v_k - k u-bar_k, where
    u-bar_k is the feedback v held through a ZOH and delayed by ``delay_periods`` = n + delta
    periods: over period k the plant sees v_(k-n-1) for delta dt, then v_(k-n):

        z^(n+2) - z^(n+1) + k (1 - delta) z + k delta.
    """
    if delay_periods < 0:
        raise ValueError(f"delay must be >= 0, got {delay_periods}")
    n = int(math.floor(delay_periods))
    delta = delay_periods - n
    p = np.zeros(n + 3)
    p[0], p[1] = 1.0, -1.0
    p[-2] += k * (1.0 - delta)
    p[-1] += k * delta
    return p


def schur_stable(poly: np.ndarray) -> bool:
    """All roots strictly inside the unit circle."""
    roots = np.roots(np.trim_zeros(np.asarray(poly, dtype=float), "b") if poly[-1] == 0 else poly)
    return bool(np.all(np.abs(roots) < 1.0 - 1e-12))


def integrator_gain_bound(delay_fraction: float) -> float:
    """The largest stable k for :func:`integrator_poly` with a delay of ``delay_fraction``
    (0..1) periods, from Jury's conditions on z^2 - (1 - k(1 - d)) z + k d:
    P(1) = k > 0, P(-1) = 2 - k (1 - 2d) > 0, |k d| < 1; so 2 / (1 - 2d) for d < 1/4 (the
    z = -1 limit: part of the hold comes from the previous sample, which lowers the gain at
    Nyquist) and 1 / d for 1/4 <= d <= 1 (a complex pair leaves the unit circle)."""
    d = float(delay_fraction)
    if not 0.0 <= d <= 1.0:
        raise ValueError(f"the closed form covers delays of 0..1 period, got {d}")
    if d < 0.25:
        return 2.0 / (1.0 - 2.0 * d)
    return 1.0 / d


def integrator_gain_bound_numeric(delay_periods: float, k_hi: float = 10.0) -> float:
    """The same bound found by bisection on the roots (any delay; tests hold the closed form to
    it; integer n delays give 2 sin(pi / (2 (2n + 1))))."""
    lo, hi = 0.0, k_hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if schur_stable(integrator_poly(mid, delay_periods)):
            lo = mid
        else:
            hi = mid
    return lo


# --- 3: the exact sampled-data loop -----------------------------------------------------------
def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring of a Taylor series (small matrices; numpy has
    none and scipy is not a dependency)."""
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    s = max(0, int(math.ceil(math.log2(norm / 0.25)))) if norm > 0.25 else 0
    b = a / (2.0 ** s)
    out = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for j in range(1, 16):
        term = term @ b / j
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def _zoh(a: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^(A h), integral_0^h e^(A s) ds B)."""
    n, m = b.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n], aug[:n, n:] = a * h, b * h
    e = _expm(aug)
    return e[:n, :n], e[:n, n:]


def _rate_filter_ss(dt: float, cutoff_hz: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """State space (A, B, C, D) from a sampled signal y to the estimator's rate of it: the
    backward difference d = (y_k - y_(k-1)) / dt through ``estimation.RateFilter``'s low-pass
    (the same coefficients: order 1, a = exp(-2 pi f_c dt); order 2, the bilinear Butterworth
    pre-warped to f_c). States: order 1 (y1, o1); order 2 (y1, d1, d2, o1, o2)."""
    if order == 1:
        a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        c = np.array([-(1.0 - a) / dt, a])
        d = (1.0 - a) / dt
        am = np.array([[0.0, 0.0], c])
        bm = np.array([1.0, d])
        return am, bm, c, d
    k = math.tan(math.pi * cutoff_hz * dt)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    a1 = 2.0 * (k * k - 1.0) * norm
    a2 = (1.0 - math.sqrt(2.0) * k + k * k) * norm
    c = np.array([-b0 / dt, 2.0 * b0, b0, -a1, -a2])
    d = b0 / dt
    am = np.array([[0.0] * 5, [-1.0 / dt, 0, 0, 0, 0], [0, 1.0, 0, 0, 0], c, [0, 0, 0, 1.0, 0]])
    bm = np.array([1.0, 1.0 / dt, 0.0, d, 0.0])
    return am, bm, c, d


def _rate_filter_response(w: float, dt: float, cutoff_hz: float, order: int) -> complex:
    """The rate estimate per unit of signal at angular frequency w (rad/s): D(z) F(z) at
    z = e^(i w dt) (i w when the estimate is perfect)."""
    z = cmath.exp(1j * w * dt)
    diff = (1.0 - 1.0 / z) / dt
    if order == 1:
        a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        return diff * (1.0 - a) / (1.0 - a / z)
    k = math.tan(math.pi * cutoff_hz * dt)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0, a1, a2 = k * k * norm, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm
    return diff * b0 * (1.0 + 2.0 / z + 1.0 / z**2) / (1.0 + a1 / z + a2 / z**2)


def _hold_response(w: float, dt: float, tau: float) -> complex:
    """The ZOH (normalised to unit DC gain) and the delay tau at w: the hold's average lag of
    dt / 2, plus tau."""
    x = w * dt
    zoh = 1.0 if x == 0 else (1.0 - cmath.exp(-1j * x)) / (1j * x)
    return zoh * cmath.exp(-1j * w * tau)


@dataclass(frozen=True)
class ChainPose:
    """The closed chain (both arms clamped to the rigid beam) at one planned pose, in the
    midpoint coordinates X = (x, y, theta): the slow subsystem's inertia (eqs. 12-15),
    M_cr = sum_i R_i^T M_x,i R_i + beam, the back-EMF damping B_cr = sum_i R_i^T B_x,i R_i, and
    each grasp's map R_i of eq. (16) (g_i' = R_i X'), through which each arm's FATAC acts:
    U = sum_i R_i^T u_i with u_i = -K_i (R_i r + Lambda_i R_i e)."""

    m_cr: np.ndarray  # 3x3 (kg, kg m, kg m^2)
    b_cr: np.ndarray  # 3x3 (N s/m, N s, N m s/rad)
    r: tuple[np.ndarray, ...]  # R_1, R_2 (3x3 each)
    m_x: tuple[np.ndarray, ...]  # each arm's own grasp-space inertia J^-T M J^-1 (for the report)

    def gains(self, kd: Sequence[Sequence[float]], lam: Sequence[Sequence[float]],
              m_hat: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(K_cr, (K Lambda)_cr) = sum_i R_i^T K_i R_i, sum_i R_i^T K_i Lambda_i R_i. ``m_hat``:
        the fraction of each arm's M_x the FATAC's M^ has learned; its M^ v' term carries
        -M^ Lambda e', a rate feedback that adds sum_i R_i^T m_hat M_x,i Lambda_i R_i to K_cr."""
        k = sum(r.T @ (np.diag(kd[i]) + m_hat * self.m_x[i] @ np.diag(lam[i])) @ r for i, r in enumerate(self.r))
        kl = sum(r.T @ np.diag(np.asarray(kd[i]) * np.asarray(lam[i])) @ r for i, r in enumerate(self.r))
        return k, kl


def closed_loop_matrix(pose: ChainPose, kd: Sequence[Sequence[float]], lam: Sequence[Sequence[float]], dt: float,
                       tau: float, cutoff_hz: float, filter_order: int = 2, m_hat: float = 0.0) -> np.ndarray:
    """The one-period map of the sampled-data loop of limit 3 (module docstring), on the
    closed chain: M_cr e'' + B_cr e' = U(t), U_k = -K_cr r_k - (K Lambda)_cr e_k (the fused
    midpoint error e and its filtered rate r: every grasp error is R_i of them). State: the
    plant (e, e'), the rate filter per axis, and the previous command (the one still held for
    tau after a read). ``kd``: per arm K_d x output_scale per axis; ``tau`` in [0, dt]."""
    if not 0.0 <= tau <= dt:
        raise ValueError(f"delay {tau} s outside [0, dt = {dt}] s")
    k_cr, kl_cr = pose.gains(kd, lam, m_hat)
    m_inv = np.linalg.inv(pose.m_cr)
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)
    a[3:, 3:] = -m_inv @ pose.b_cr
    b = np.zeros((6, 3))
    b[3:, :] = m_inv
    c = np.hstack([np.eye(3), np.zeros((3, 3))])
    # over [t_k, t_k + tau): U_(k-1); over [t_k + tau, t_(k+1)): U_k
    phi_late, gam_late = _zoh(a, b, dt - tau)
    phi_early, gam_early = _zoh(a, b, tau)
    phi = phi_late @ phi_early
    g1 = phi_late @ gam_early
    g0 = gam_late
    af, bf, cf, df = _rate_filter_ss(dt, cutoff_hz, filter_order)
    nf = af.shape[0]
    i3 = np.eye(3)
    ad, bd, cd0 = np.kron(i3, af), np.kron(i3, bf[:, None]), np.kron(i3, cf[None, :])
    cd = -k_cr @ cd0
    dd = -(df * k_cr + kl_cr)
    n, nc = 6, 3 * nf
    out = np.zeros((n + nc + 3, n + nc + 3))
    out[:n, :n] = phi + g0 @ dd @ c
    out[:n, n:n + nc] = g0 @ cd
    out[:n, n + nc:] = g1
    out[n:n + nc, :n] = bd @ c
    out[n:n + nc, n:n + nc] = ad
    out[n + nc:, :n] = dd @ c
    out[n + nc:, n:n + nc] = cd
    return out


def spectral_radius(m: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(m))))


# --- 4: the rate filter's lag at the closed-loop bandwidth -----------------------------------
def _loop_response(w: float, m: float, b: float, k: float, kl: float, dt: float, tau: float,
                   cutoff_hz: float, order: int) -> complex:
    """One axis's loop gain L(i w) = (K R(w) + K Lambda) H(w) / (i w (i w m + b)): R the rate
    estimate (difference + filter), H the hold and delay."""
    r = _rate_filter_response(w, dt, cutoff_hz, order)
    return (k * r + kl) * _hold_response(w, dt, tau) / (1j * w * (1j * w * m + b))


def crossover(m: float, b: float, k: float, kl: float, dt: float, tau: float, cutoff_hz: float,
              order: int) -> tuple[float, float]:
    """(w_c in rad/s, phase margin in degrees) of one axis: |L(i w_c)| = 1 found by bisection
    on log w below Nyquist; (nan, 180) when |L| < 1 there throughout (no crossover)."""
    def mag(w: float) -> float:
        return abs(_loop_response(w, m, b, k, kl, dt, tau, cutoff_hz, order))

    w_hi = math.pi / dt * 0.999
    w_lo = 1e-6 * w_hi
    if mag(w_lo) < 1.0:
        return math.nan, 180.0
    if mag(w_hi) >= 1.0:
        return w_hi, -180.0  # gain above 1 up to Nyquist: no margin to speak of
    lo, hi = math.log(w_lo), math.log(w_hi)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if mag(math.exp(mid)) >= 1.0:
            lo = mid
        else:
            hi = mid
    wc = math.exp(0.5 * (lo + hi))
    pm = 180.0 + math.degrees(cmath.phase(_loop_response(wc, m, b, k, kl, dt, tau, cutoff_hz, order)))
    return wc, pm


# --- parameters from the config -----------------------------------------------------------
@dataclass(frozen=True)
class VfcParams:
    """What limits 5 and 6 need of the VFC (eq. 52) and the beam."""

    law: str  # "paper" (eq. 52) or "clamped" (docs/vfc-clamped.md: limit 5 only)
    phi: float  # Phi = K lambda^(1 + sigma), 1/s
    beam_mass: float  # kg
    omega_1: float  # first bending mode, rad/s (model.beam_modes)
    zeta: float  # structural damping ratio
    modal_gain: float  # gamma_1 phi_1(x_gauge), 1 (the frame acceleration's reach on mode 1)
    #: the held chain's normal impedance at mode 1, lower bound (N s/m): 500-1200 measured on the
    #: emulator (docs/rig-control.md "The VFC on the emulated beam")
    chain_impedance_min: float = 500.0
    #: arg of its mobility H = v_N / F_n near mode 1 (deg): -150..-160 measured (docs/vfc-clamped.md)
    chain_phase_deg: tuple[float, float] = (-160.0, -150.0)


@dataclass(frozen=True)
class RateParams:
    """Everything the limits need, derived from a config (:func:`rate_params`)."""

    #: per arm: K_d x output_scale per axis, Lambda per axis; the chain at each planned pose
    kd: tuple[tuple[float, float, float], ...]
    lam: tuple[tuple[float, float, float], ...]
    poses: tuple[ChainPose, ...]
    vfc: VfcParams | None
    trajectory_hz: float  # the trajectory's fundamental (0: a hold)
    beam_length: float = 0.486  # m (names limit 1's modes)
    joint_filter_order: int = 2


def grasp_maps(theta: float, h: float) -> tuple[np.ndarray, np.ndarray]:
    """R_1, R_2 of eq. (16): g_i' = R_i X' for grasps at X -/+ h (cos th, sin th)."""
    sn, cs = math.sin(theta), math.cos(theta)
    return (np.array([[1.0, 0.0, h * sn], [0.0, 1.0, -h * cs], [0.0, 0.0, 1.0]]),
            np.array([[1.0, 0.0, -h * sn], [0.0, 1.0, h * cs], [0.0, 0.0, 1.0]]))


def chain_pose(params, dyns: Sequence[ArmDynamics], x: Sequence[float], qs: Sequence[Sequence[float]],
               b_joint: float) -> ChainPose:
    """The chain at midpoint pose ``x`` with the arms at joint angles ``qs``."""
    h = 0.5 * float(params.beam.length)
    rs = grasp_maps(float(x[2]), h)
    m_b = float(params.beam.mass)
    m_cr = np.diag([m_b, m_b, m_b * float(params.beam.length) ** 2 / 12.0])
    b_cr = np.zeros((3, 3))
    m_xs = []
    for i in range(2):
        ji = np.linalg.inv(kinematics.jacobian(params.arms[i].lengths, qs[i]))
        m_x = ji.T @ dyns[i].mass_matrix(np.asarray(qs[i], dtype=float)) @ ji
        m_xs.append(m_x)
        m_cr = m_cr + rs[i].T @ m_x @ rs[i]
        b_cr = b_cr + b_joint * (rs[i].T @ ji.T @ ji @ rs[i])
    return ChainPose(m_cr, b_cr, rs, tuple(m_xs))


def plan_joint_poses(midpoints: Sequence[Sequence[float]], params, elbow_signs: Sequence[float]) -> list:
    """[(x, (q_1, q_2))] at each midpoint pose both arms reach (inverse kinematics on each
    arm's branch; the others are skipped: the reachability check reports them)."""
    out = []
    for x in midpoints:
        g = beam_rigid.grasp_poses(x, params.beam.length, params.geometry.grasp_offsets)
        try:
            qs = tuple(kinematics.inverse(params.arms[m].lengths, params.geometry.bases[m], g[m], elbow_signs[m])
                       for m in range(2))
        except kinematics.UnreachableError:
            continue
        out.append((tuple(float(v) for v in x), qs))
    return out


def _diag(gain) -> np.ndarray:
    """A config gain (3 values or a 3x3 matrix) as its 3 diagonal values (the limits are per
    axis; the rig's gains are all diagonal)."""
    g = np.asarray(gain, dtype=float)
    return np.diag(g) if g.ndim == 2 else g


def rate_params(cfg, planned: Sequence) -> RateParams:
    """The limits' inputs for ``cfg`` (a RigConfig with per-manipulator FATACs) at the
    ``planned`` poses (:func:`plan_joint_poses`): the nominal model (what the controller knows; its inertias are the
    CAD estimate's, 20 % under the plant's, so K dt / M errs on the safe side), the drive's
    back-EMF damping, the gains, the beam's first mode and the trajectory's frequency."""
    from coopbeam_rt.configuration import system_params
    from coopbeam_rt.control.actuation import DriveModel
    from coopbeam_rt.model.beam_modes import BeamModes

    params = system_params(cfg, "nominal")
    gains = cfg.fatac.manipulators
    if not gains:
        raise ValueError("the rate check covers fatac.mode per_manipulator")
    a = cfg.actuation
    b_joint = DriveModel(a.resistance_ohm, a.torque_constant_n_m_per_a, a.back_emf_v_s_per_rad, a.gear_ratio,
                         cfg.wiring.calibration.drivers.supply_v, a.duty_limit).back_emf_damping
    kd, lam = [], []
    for m in range(2):
        g = gains[m]
        kd.append(tuple(float(k) * float(s) for k, s in zip(_diag(g.kd), g.output_scale)))
        lam.append(tuple(float(v) for v in _diag(g.lambda_)))
    dyns = [ArmDynamics(params.arms[m], params.gravity) for m in range(2)]
    poses = tuple(chain_pose(params, dyns, x, qs, b_joint) for x, qs in planned)
    vfc = None
    if cfg.vfc is not None:
        modes = BeamModes.from_fem(params.beam, n_modes=1, n_elements=cfg.beam_model.n_elements)
        probe = float(cfg.simulation.probe_x_m)
        v = cfg.vfc
        vfc = VfcParams(law=v.law, phi=float(v.gain) * float(v.lambda_) ** (1.0 + float(v.sigma)),
                        beam_mass=float(params.beam.mass), omega_1=float(modes.omega[0]),
                        zeta=float(params.beam.damping_ratio),
                        modal_gain=float(modes.gamma_uniform[0] * modes.shape(probe)[0]))
    t = cfg.trajectory
    kind = getattr(t, "kind", None)
    if kind == "circle":
        f_traj = 1.0 / float(t.period_s)
    elif kind == "sinusoid":
        f_traj = float(t.omega_rad_s) / (2.0 * math.pi)
    else:
        f_traj = 0.0
    return RateParams(tuple(kd), tuple(lam), poses, vfc, f_traj, float(params.beam.length))


def config_joint_poses(cfg, n: int = 24) -> list[list[np.ndarray]]:
    """Per arm, the joint angles along the config's own trajectory (``n`` samples over one
    period or the run), on the configured elbows: check-config's poses (the daemon uses the
    planned motion from the measured start instead)."""
    from coopbeam_rt import factory
    from coopbeam_rt.configuration import system_params

    params = system_params(cfg, "nominal")
    trajectory = factory.trajectory(cfg)
    span = float(getattr(cfg.trajectory, "period_s", cfg.simulation.duration_s))
    mids = [trajectory.sample_rows(span * i / n)[0] for i in range(n)]
    g0 = beam_rigid.grasp_poses(mids[0], params.beam.length, params.geometry.grasp_offsets)
    signs = [kinematics.branch_sign(params.arms[m].lengths, params.geometry.bases[m], g0[m],
                                    cfg.geometry.elbows[m]) for m in range(2)]
    return plan_joint_poses(mids, params, signs)


# --- the checks ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Limit:
    """One limit at one rate: ``value`` against ``bound`` (``upper``: value must stay below)."""

    name: str
    where: str  # e.g. "arm 1 axis x"
    value: float
    bound: float
    upper: bool = True
    unit: str = ""

    @property
    def ok(self) -> bool:
        return bool(self.value < self.bound) if self.upper else bool(self.value > self.bound)

    @property
    def margin(self) -> float:
        """bound / value for an upper limit, value / bound for a lower one (> 1: inside)."""
        num, den = (self.bound, self.value) if self.upper else (self.value, self.bound)
        if den == 0:
            return math.inf
        return num / den

    def message(self, rate_hz: float) -> str:
        rel = "above" if self.upper else "below"
        unit = f" {self.unit}" if self.unit else ""
        return (f"at {rate_hz:g} Hz, {self.name} on {self.where} is {self.value:.3g}{unit}, {rel} the "
                f"bound {self.bound:.3g}{unit} (docs/discrete-time.md)")


def limits(p: RateParams, rate_hz: float, delay_s: float) -> list[Limit]:
    """Every limit of the module docstring at ``rate_hz`` with a read-to-actuation delay
    ``delay_s`` (0 <= delay_s <= 1 / rate_hz), worst case over the planned poses."""
    if not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise ValueError(f"rate must be positive and finite, got {rate_hz}")
    dt = 1.0 / rate_hz
    if not 0.0 <= delay_s <= dt:
        raise ValueError(f"the delay {delay_s} s must lie within one period ({dt} s)")
    frac = delay_s / dt
    k_bound = integrator_gain_bound(frac)
    f_joint, f_vib = filter_cutoffs_hz(dt)
    out: list[Limit] = []
    if p.poses:
        # 1: the chain's velocity-feedback modes, dt eig(M_cr^-1 K_cr) (real: similar to the
        # symmetric K^1/2 M^-1 K^1/2), each counted on the midpoint axis its eigenvector moves
        # most (theta scaled by the beam's half-length, so that all three read in m)
        scale = np.array([1.0, 1.0, 0.5 * p.beam_length])
        worst_k = [0.0, 0.0, 0.0]
        for ps in p.poses:
            k_cr, _ = ps.gains(p.kd, p.lam)
            vals, vecs = np.linalg.eig(np.linalg.solve(ps.m_cr, k_cr))
            for j in range(3):
                i = int(np.argmax(np.abs(vecs[:, j].real) * scale))
                worst_k[i] = max(worst_k[i], float(vals[j].real) * dt)
        for i, ax in enumerate(AXES):
            out.append(Limit("K_d dt / M", f"the midpoint axis {ax}", worst_k[i], k_bound))
    for m in range(len(p.kd)):
        for i, ax in enumerate(AXES):
            out.append(Limit("Lambda dt", f"arm {m + 1} axis {ax}", p.lam[m][i] * dt, k_bound))
    if p.poses:
        # as started (M^ = 0) and adapted (M^ = M: the M^ v' term's -M Lambda e' feedback)
        rho = max(spectral_radius(closed_loop_matrix(ps, p.kd, p.lam, dt, delay_s, f_joint, p.joint_filter_order,
                                                     m_hat)) for ps in p.poses for m_hat in (0.0, 1.0))
        out.append(Limit("the sampled-data loop's spectral radius", "the chain", rho, 1.0))
        for i, ax in enumerate(AXES):
            worst = 180.0
            for ps in p.poses:
                k_cr, kl_cr = ps.gains(p.kd, p.lam)
                _, pm = crossover(ps.m_cr[i, i], ps.b_cr[i, i], k_cr[i, i], kl_cr[i, i], dt, delay_s, f_joint,
                                  p.joint_filter_order)
                worst = min(worst, pm)
            out.append(Limit("the phase margin with the rate filter's lag", f"the midpoint axis {ax}", worst,
                             MIN_PHASE_MARGIN_DEG, upper=False, unit="deg"))
    v = p.vfc
    if v is not None:
        f1 = v.omega_1 / (2.0 * math.pi)
        out.append(Limit("the beam's first mode", "the strain channel", f1, 0.5 * rate_hz, unit="Hz"))
        if v.law == "paper" and f1 < 0.5 * rate_hz:
            w = v.omega_1
            c = -v.phi * v.beam_mass * _rate_filter_response(w, dt, f_vib, 1) * _hold_response(w, dt, delay_s)
            worst = math.inf
            for arg_h in np.linspace(v.chain_phase_deg[0], v.chain_phase_deg[1], 11):
                h = cmath.rect(1.0 / v.chain_impedance_min, math.radians(float(arg_h)))
                worst = min(worst, v.modal_gain * (h * c).real)
            out.append(Limit("mode 1's damping coefficient with the VFC", "the beam",
                             2.0 * v.zeta * v.omega_1 + worst, 0.0, upper=False, unit="1/s"))
    if p.trajectory_hz > 0:
        out.append(Limit("the trajectory's frequency", "the midpoint", p.trajectory_hz, 0.5 * rate_hz, unit="Hz"))
    return out


def check_rate(p: RateParams, rate_hz: float, delay_s: float) -> list[Limit]:
    """The limits that ``rate_hz`` with ``delay_s`` violates (empty: the rate suits the gains)."""
    return [lim for lim in limits(p, rate_hz, delay_s) if not lim.ok]
