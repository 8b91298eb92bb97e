"""FAT-based adaptive controller (FATAC), Section 4.1, for any 3-DOF task space.

Control law, eqs. (18), (30), (31), (40), with e = X - X_d:

    s = e' + Lambda e,   v = X_d' - Lambda e,   v' = X_d'' - Lambda e'
    U = M^ v' + C^ v + G^ - K_d s,   M^_ij = w^M_ij . z(t),  C^_ij = w^C_ij . z(t),  G^_i = w^G_i . z(t)

Update laws re-derived from the Lyapunov function (45) (see docs/paper-checks.md):

    d/dt w^M_ij = -(1/q_M) s_i v'_j z,   d/dt w^C_ij = -(1/q_C) s_i v_j z,   d/dt w^G_i = -(1/q_G) s_i z

which make V' = -s^T K_d s. The printed eq. (51) has the opposite sign (it holds for
e = X_d - X) and a stray z-dot in the G law. With the weights stacked into one 3 x 7beta matrix W
and the regressor phi = kron((v', v, 1), z), the law is U = W phi - K_d s and the update is
W' = -(s outer phi) Gamma, Gamma = diag(1/q per block): one matrix-vector product and one
rank-1 update per tick, which is what ``step`` computes.

An optional sigma-modification (leakage -sigma_mod W, Ioannou) bounds the weights under
unmodelled dynamics or noise; it is off (0) for the paper reproduction. An optional dead zone
per task axis (``dead_zone``, in the units of s) stops an axis's update while |s_i| is below it
(Peterson & Narendra's dead zone): V' = -s^T K_d s still holds outside it, and inside it the
weights are constant, so the sensing noise and the stick band of dry friction do not drive them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from coopbeam_rt.control.basis import FourierBasis


@dataclass(frozen=True)
class FatacGains:
    lam: np.ndarray  # 3x3 Lambda
    kd: np.ndarray  # 3x3 K_d
    q_m: float
    q_c: float
    q_g: float
    n_basis: int = 10
    period: float = 20.0
    sigma_mod: float = 0.0
    output_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)  # gain unit -> N, N, N m
    dead_zone: tuple[float, float, float] = (0.0, 0.0, 0.0)  # per axis, |s| below: no update


class Fatac:
    """One FAT-based adaptive controller; state = the weights. Not thread-safe (one per loop)."""

    n = 3

    def __init__(self, gains: FatacGains) -> None:
        self.gains = gains
        self.basis = FourierBasis(gains.n_basis, gains.period)
        beta = gains.n_basis
        self.beta = beta
        self.lam = np.asarray(gains.lam, dtype=float)
        self.kd = np.asarray(gains.kd, dtype=float)
        diagonal = all(np.count_nonzero(g - np.diag(np.diag(g))) == 0 for g in (self.lam, self.kd))
        if diagonal:
            self._gain_op, self._lam_op, self._kd_op = np.multiply, np.diag(self.lam).copy(), np.diag(self.kd).copy()
        else:
            self._gain_op, self._lam_op, self._kd_op = np.matmul, self.lam, self.kd
        self._kd_s = np.empty(3)
        self._scale = np.asarray(gains.output_scale, dtype=float)
        self._scaled = bool(np.any(self._scale != 1.0))
        # regressor blocks: 3 (M, by v'_j) + 3 (C, by v_j) + 1 (G) groups of beta each
        self.n_phi = 7 * beta
        self.gamma = np.concatenate(
            [np.full(3 * beta, 1.0 / gains.q_m), np.full(3 * beta, 1.0 / gains.q_c),
             np.full(beta, 1.0 / gains.q_g)]
        )
        self.weights = np.zeros((3, self.n_phi))
        self._weights_flat = self.weights.reshape(-1)
        self._psi = np.empty(7)
        self._psi[6] = 1.0
        self._phi = np.empty(self.n_phi)
        self._phi2d = self._phi.reshape(7, beta)  # a view: kron(psi, z) written in place
        self._ed = np.empty(3)
        self._lam_e = np.empty(3)
        self._lam_ed = np.empty(3)
        self._gamma_dt = np.empty(self.n_phi)
        self._gamma_dt_for = float("nan")
        self._z = np.empty(beta)
        self._dw = np.empty((3, self.n_phi))
        self._gphi = np.empty(self.n_phi)
        # last tick's signals, kept for telemetry and tests
        self.s = np.zeros(3)
        self.e = np.zeros(3)
        self.u = np.zeros(3)

    # --- views of the weights as the paper's matrices ------------------------------------
    def estimates(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M^, C^, G^) at time t, eq. (38)."""
        z = self.basis.evaluate(t, np.empty(self.beta))
        b = self.beta
        w = self.weights
        m_hat = w[:, : 3 * b].reshape(3, 3, b) @ z
        c_hat = w[:, 3 * b: 6 * b].reshape(3, 3, b) @ z
        g_hat = w[:, 6 * b:] @ z
        return m_hat, c_hat, g_hat

    def set_estimates_constant(self, m: np.ndarray, c: np.ndarray, g: np.ndarray) -> None:
        """Start from constant M^, C^, G^ (the constant basis function carries them)."""
        b = self.beta
        self.weights[:] = 0.0
        for j in range(3):
            self.weights[:, j * b] = np.asarray(m)[:, j]
            self.weights[:, (3 + j) * b] = np.asarray(c)[:, j]
        self.weights[:, 6 * b] = np.asarray(g)

    def weight_norm(self) -> float:
        """Frobenius norm of all weights (a safety monitor bounds it)."""
        w = self._weights_flat
        return math.sqrt(float(w @ w))

    def reset(self) -> None:
        self.weights[:] = 0.0

    # --- one tick ---------------------------------------------------------------------------
    def step(
        self,
        t: float,
        x: np.ndarray,
        xd: np.ndarray,
        x_des: np.ndarray,
        xd_des: np.ndarray,
        xdd_des: np.ndarray,
        dt: float,
        adapt: bool = True,
    ) -> np.ndarray:
        """U_cr for this tick (eq. 40); then the weights advance by dt (forward Euler of the
        update laws, so the output of this tick used the weights the previous tick left).

        About 20 small numpy operations and no allocation beyond the returned U: this runs
        once per manipulator per tick.
        """
        gain = self._gain_op  # diagonal gains (all of the paper's): elementwise, else matmul
        e = np.subtract(x, x_des, out=self.e)
        ed = np.subtract(xd, xd_des, out=self._ed)
        lam_e = gain(self._lam_op, e, out=self._lam_e)
        s = np.add(ed, lam_e, out=self.s)
        psi = self._psi
        np.subtract(xdd_des, gain(self._lam_op, ed, out=self._lam_ed), out=psi[0:3])  # v'
        np.subtract(xd_des, lam_e, out=psi[3:6])  # v
        z = self.basis.evaluate(t, self._z)
        np.multiply.outer(psi, z, out=self._phi2d)
        u = self.weights @ self._phi
        u -= gain(self._kd_op, s, out=self._kd_s)
        if self._scaled:
            u *= self._scale
        self.u = u
        if adapt:
            if dt != self._gamma_dt_for:
                np.multiply(self.gamma, dt, out=self._gamma_dt)
                self._gamma_dt_for = dt
            np.multiply(self._phi, self._gamma_dt, out=self._gphi)
            if self.gains.sigma_mod:
                self.weights *= 1.0 - self.gains.sigma_mod * dt
            dz = self.gains.dead_zone
            s_upd = s if not any(dz) else np.where(np.abs(s) > np.asarray(dz), s, 0.0)
            self.weights -= np.multiply.outer(s_upd, self._gphi, out=self._dw)
        return u

    def lyapunov_weight_term(self, w_true: np.ndarray) -> float:
        """1/2 Tr(W~^T Q W~) of eq. (45) for a known true weight matrix (tests)."""
        wt = w_true - self.weights
        return 0.5 * float(np.sum(wt * wt / self.gamma[None, :]))
