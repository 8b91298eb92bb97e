"""Velocity feedback control of the fast subsystem, eq. (52).

    U_f = f_f = -Phi F_ff^+ v_f'        (52)
    Phi = K Omega lambda,  Omega = lambda^sigma   =>   Phi = K lambda^(1 + sigma)

``F_ff`` is eq. (10), the 1x6 row that maps the grasp forces/moments
``f = [F1x F1y M1 F2x F2y M2]`` to the transverse acceleration on the right of eq. (9):
``F_ff = (1/m) [-sin th, cos th, 0, -sin th, cos th, 0]``. Its Moore-Penrose pseudo-inverse
is ``F_ff^+ = F_ff^T / (F_ff F_ff^T) = (m/2) [-sin th, cos th, 0, -sin th, cos th, 0]^T``, so
``F_ff F_ff^+ = 1`` for every theta: the commanded force is split equally between the two
grasps, purely transverse to the beam, no moments (the minimum-norm f giving that
acceleration).

Reading implemented ("operator" reading): closing (52) on (17) gives
``v_f'' + Phi v_f' + A v_f = 0`` because ``F_ff F_ff^+ = 1``, i.e. every mode gets the same
extra damping coefficient Phi (1/s). With the paper's scalar lambda = diag{80}, K = 1,
sigma = -1/2, Phi = sqrt(80) = 8.94 1/s, an envelope decay rate of Phi/2 = 4.47 1/s: 2 %
after ln(50)/4.47 = 0.87 s, matching Fig. 12's "suppressed at around 0.8 s". This treats Phi
as acting in physical seconds (not in the fast time h = t/mu, in which case the physical
damping would be Phi/mu with an unstated mu); that is the reading that reproduces Fig. 12.

What a rig can actually do is different: the two end forces enter (9) as one *uniform*
acceleration ``F_ff f``, and the controller knows v' at one point only (the strain gauge). That
"uniform_load" realisation gives modal force ``gamma_uniform_n * (-Phi v'(x_probe))``, not
``-Phi a_n'`` per mode; see :func:`coopbeam_rt.simulation.fast.simulate_fast` and
docs/fast-subsystem.md for what it does to the higher modes.

This class only computes the law; it does not check that K > 0 (a non-positive K removes or
reverses the damping). Limits on gains belong to the configuration schema and the safety
layer; the tests use a negative K on purpose to show that a flipped sign is caught.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["VFC", "ClampedVFC", "split_normal_force"]


def split_normal_force(total: float, theta: float, out: np.ndarray) -> np.ndarray:
    """``total`` (N) along the beam normal (-sin th, cos th), half at each grasp, no moments,
    into ``out`` = [F1x F1y M1 F2x F2y M2]: the minimum-norm split F_ff^+ gives (eq. 10)."""
    half = 0.5 * total
    fx, fy = -math.sin(theta) * half, math.cos(theta) * half
    out[0], out[1], out[2], out[3], out[4], out[5] = fx, fy, 0.0, fx, fy, 0.0
    return out


class VFC:
    """Velocity feedback controller (eq. 52) with scalar lambda, K, sigma.

    ``forces()`` runs every control tick: it writes into a preallocated (6,) buffer and does
    scalar math only.
    """

    __slots__ = ("lam", "gain", "sigma", "phi", "_out")

    def __init__(self, lam: float, gain: float, sigma: float) -> None:
        lam, gain, sigma = float(lam), float(gain), float(sigma)
        if not (math.isfinite(lam) and lam > 0.0):
            raise ValueError(f"lambda must be a positive finite number, got {lam}")
        if not math.isfinite(gain):
            raise ValueError(f"K must be finite, got {gain}")
        if not math.isfinite(sigma):
            raise ValueError(f"sigma must be finite, got {sigma}")
        self.lam = lam
        self.gain = gain
        self.sigma = sigma
        #: Phi = K * Omega * lambda = K * lambda^(1 + sigma), 1/s (eq. 52).
        self.phi = gain * lam ** (1.0 + sigma)
        self._out = np.zeros(6)

    def __repr__(self) -> str:
        return f"VFC(lam={self.lam}, gain={self.gain}, sigma={self.sigma}, phi={self.phi:.6g})"

    def accel_command(self, vdot: float) -> float:
        """The transverse acceleration the law asks for, ``-Phi v'`` (m/s^2)."""
        return -self.phi * vdot

    def forces(
        self, theta: float, beam_mass: float, vdot: float, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Grasp forces/moments ``f_f = -Phi F_ff^+ v'`` = [F1x F1y M1 F2x F2y M2] (N, N m).

        ``F_ff^+ = (m/2) [-sin th, cos th, 0, -sin th, cos th, 0]^T`` (pseudo-inverse of eq. 10).
        Writes into ``out`` if given, else into an internal buffer that the next call
        overwrites (copy it if you keep it).
        """
        return split_normal_force(beam_mass * (-self.phi * vdot), theta, self._out if out is None else out)

    @staticmethod
    def f_ff(theta: float, beam_mass: float) -> np.ndarray:
        """The 1x6 row F_ff of eq. (10) (allocates; for analysis and tests)."""
        s, c = math.sin(theta), math.cos(theta)
        return np.array([[-s, c, 0.0, -s, c, 0.0]]) / beam_mass

    @staticmethod
    def f_ff_pinv(theta: float, beam_mass: float) -> np.ndarray:
        """F_ff^+ = F_ff^T (F_ff F_ff^T)^-1, 6x1 (allocates; for analysis and tests)."""
        row = VFC.f_ff(theta, beam_mass)
        return row.T / float((row @ row.T)[0, 0])

    @staticmethod
    def transverse_accel(theta: float, beam_mass: float, f: np.ndarray) -> float:
        """``F_ff f`` (m/s^2): the uniform transverse acceleration grasp forces f put on the
        right of eq. (9). Scalar math, no allocation."""
        s, c = math.sin(theta), math.cos(theta)
        return (-s * (f[0] + f[3]) + c * (f[1] + f[4])) / beam_mass


class ClampedVFC:
    """Vibration control for a beam *clamped* at both grasps (docs/vfc-clamped.md).

    Drop-in for :class:`VFC` (same ``forces(theta, beam_mass, vdot, out)``; ``beam_mass`` is not
    used), but a different law, re-derived for the rig's boundary conditions:

        F_n = -(k_w w~ + k_v v'),   w~ = HP(w) = integral of v' with a leak at ``highpass_hz``

    ``F_n`` (N) is the total force normal to the beam, split half to each grasp along
    ``n = (-sin th, cos th)``, no moments (the same split as eq. (52)'s ``F_ff^+``); ``v'`` is
    the estimator's vibration velocity at the gauge (m/s), ``w~`` the deflection about its slow
    mean, rebuilt here from ``v'`` (so the static sag and the slow trajectory-induced bending
    give no force).

    Why. With the grasps clamped, grasp forces reach the vibration only through the frame:
    mode 1 obeys ``a1'' + 2 zeta w1 a1' + w1^2 a1 = -gamma_1 a_N`` (a_N the beam frame's normal
    acceleration). Boundary damping needs ``a_N = c w'``, i.e. a grasp *velocity* proportional
    to the *deflection*. The arms do not move where they are pushed at 33 Hz: the normal
    mobility ``H = v_N / F_n`` of the held chain (motor torque -> rotor -> gear contact -> link,
    non-collocated) was measured on the emulator at arg H = -150..-160 deg (28-38 Hz), so
    closing ``F_n = C(s) w`` on the modal equation adds the damping coefficient

        d = gamma_1 phi_1(x_g) Re{H(i w1) C(i w1)}      (gamma_1 phi_1(0) = 1.32)

    which is largest for arg C ~ 180 deg - arg H - (filter lag): a force *against the
    deflection* (``k_w > 0``), not against its rate. The paper's ``-Phi F_ff^+ v'`` has
    arg C = -90 deg, in quadrature with that: it shifts the frequency and hardly damps (measured
    decay rate 2.06 -> 2.07 1/s at Section 7's gains). ``k_v`` trims the phase (default 0: the
    measured optimum is broad, 150-240 deg, and 180 deg had the best tail).

    Scalar math, one leaky integrator; ``forces`` must be called exactly once per control
    tick (it advances the integrator by ``dt``). ``force_limit`` (N, total) clips F_n.
    """

    __slots__ = ("k_w", "k_v", "dt", "highpass_hz", "force_limit", "_leak", "w_hp", "force", "_out")

    def __init__(self, k_w: float, dt: float, *, k_v: float = 0.0, highpass_hz: float = 3.0,
                 force_limit: float = math.inf) -> None:
        k_w, k_v, dt, fh = float(k_w), float(k_v), float(dt), float(highpass_hz)
        flim = float(force_limit)
        if not (math.isfinite(k_w) and math.isfinite(k_v)):
            raise ValueError(f"gains must be finite, got k_w={k_w}, k_v={k_v}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be a positive finite number, got {dt}")
        if not (math.isfinite(fh) and 0.0 < fh < 0.5 / dt):
            raise ValueError(f"highpass_hz must lie in (0, Nyquist = {0.5 / dt} Hz), got {fh}")
        if not flim > 0.0:
            raise ValueError(f"force_limit must be > 0, got {flim}")
        self.k_w = k_w  #: N/m on the high-passed deflection
        self.k_v = k_v  #: N s/m on the vibration velocity
        self.dt = dt
        self.highpass_hz = fh
        self.force_limit = flim
        self._leak = math.exp(-2.0 * math.pi * fh * dt)
        self.w_hp = 0.0  #: the high-passed deflection w~ (m), after the last call
        self.force = 0.0  #: the last total normal force F_n (N)
        self._out = np.zeros(6)

    def __repr__(self) -> str:
        return (f"ClampedVFC(k_w={self.k_w}, k_v={self.k_v}, dt={self.dt}, "
                f"highpass_hz={self.highpass_hz}, force_limit={self.force_limit})")

    def reset(self) -> None:
        """Forget the integrator (call when the estimator is reset)."""
        self.w_hp = 0.0
        self.force = 0.0

    def normal_force(self, vdot: float) -> float:
        """Advance w~ by one tick with ``vdot`` and return F_n (N), clipped to the limit."""
        w = self._leak * self.w_hp + self.dt * vdot
        self.w_hp = w
        f = -(self.k_w * w + self.k_v * vdot)
        lim = self.force_limit
        if f > lim:
            f = lim
        elif f < -lim:
            f = -lim
        self.force = f
        return f

    def forces(self, theta: float, beam_mass: float, vdot: float,
               out: np.ndarray | None = None) -> np.ndarray:
        """Grasp wrenches [F1x F1y M1 F2x F2y M2] (N, N m): F_n / 2 along the beam normal at
        each grasp. Same signature as :meth:`VFC.forces` (``beam_mass`` unused). Advances the
        integrator: once per tick."""
        return split_normal_force(self.normal_force(vdot), theta, self._out if out is None else out)
