"""FatacBank steps several FATACs as one stacked computation: it must be the same law as
Fatac.step (eq. 40 and the re-derived update laws), arm by arm, to rounding; a bank with a
flipped update sign or a dropped K_d term must not pass the same comparison."""

from __future__ import annotations

import numpy as np
import pytest

from coopbeam_rt.control.fatac import Fatac, FatacGains
from coopbeam_rt.control.fatac_bank import FatacBank

DT = 1e-3


def _gains(lam, kd, q=(1.0, 0.5, 2.0), sigma=0.0, scale=(1.0, 1.0, 1.0), beta=10, period=20.0):
    return FatacGains(lam=np.asarray(lam, float), kd=np.asarray(kd, float), q_m=q[0], q_c=q[1], q_g=q[2],
                      n_basis=beta, period=period, sigma_mod=sigma, output_scale=scale)


def _two_arms():
    """Different gains per arm, sigma-modification on one, output scaling on the other."""
    return (_gains(np.diag([40.0, 50.0, 60.0]), np.diag([3.0, 4.0, 0.5]), sigma=0.05),
            _gains(np.diag([30.0, 30.0, 20.0]), np.diag([2.0, 2.5, 0.2]), q=(3.0, 1.0, 0.7),
                   scale=(16.7, 16.7, 2.0)))


def _max_deviation(bank: FatacBank, refs: list[Fatac], steps: int = 300, seed: int = 3) -> float:
    """Largest |u_bank - u_ref| and |W_bank - W_ref| over a run on random signals."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for k in range(steps):
        sig = rng.normal(size=(5, len(refs), 3)) * np.array([0.05, 0.2, 0.05, 0.2, 1.0])[:, None, None]
        t = k * DT
        u = bank.step(t, *[sig[j].tolist() for j in range(5)], DT)
        for i, f in enumerate(refs):
            u_ref = f.step(t, *[sig[j, i] for j in range(5)], DT)
            worst = max(worst, float(np.abs(u[i] - u_ref).max()))
            worst = max(worst, float(np.abs(bank.fatacs[i].weights - f.weights).max()))
    return worst


def test_bank_is_the_per_arm_law_to_rounding():
    gains = _two_arms()
    bank = FatacBank([Fatac(g) for g in gains])
    assert bank.stacked
    refs = [Fatac(g) for g in gains]
    assert _max_deviation(bank, refs) < 1e-9
    # the weights advanced (the comparison is not between two idle controllers)
    assert min(f.weight_norm() for f in bank.fatacs) > 1e-3
    # the norms the safety monitor reads are the Fatacs' own
    np.testing.assert_allclose(bank.weight_norms, [f.weight_norm() for f in refs], rtol=1e-12)
    np.testing.assert_allclose(bank.u_rows, bank.u, rtol=0, atol=0)


def test_bank_weights_are_the_fatacs_weights():
    """Each Fatac's weights are a view of the bank's: estimates and resets keep working."""
    bank = FatacBank([Fatac(g) for g in _two_arms()])
    f = bank.fatacs[1]
    f.set_estimates_constant(np.eye(3), np.zeros((3, 3)), np.array([1.0, 2.0, 3.0]))
    assert bank.weights[1, 2, 6 * f.beta] == 3.0
    bank.step(0.0, [[0.01] * 3] * 2, [[0.0] * 3] * 2, [[0.0] * 3] * 2, [[0.0] * 3] * 2, [[0.0] * 3] * 2, DT)
    assert f.weights.base is not None and np.shares_memory(f.weights, bank.weights)


@pytest.mark.parametrize("wrong", ["flipped update sign", "dropped K_d", "dropped sigma-modification"])
def test_a_wrong_bank_fails_the_comparison(wrong):
    gains = _two_arms()
    bank = FatacBank([Fatac(g) for g in gains])
    if wrong == "flipped update sign":
        bank.fatacs[0].gamma *= -1.0  # in place: the bank reads gamma through the view
    elif wrong == "dropped K_d":
        bank._kd = [[0.0] * 3 for _ in bank._kd]
    else:
        bank._any_sigma = False
    assert _max_deviation(bank, [Fatac(g) for g in gains]) > 1e-6


def test_non_diagonal_gains_fall_back_to_per_arm_steps():
    lam = np.array([[40.0, 5.0, 0.0], [5.0, 40.0, 0.0], [0.0, 0.0, 30.0]])
    gains = (_gains(lam, np.diag([3.0, 3.0, 1.0])), _two_arms()[1])
    bank = FatacBank([Fatac(g) for g in gains])
    assert not bank.stacked
    assert _max_deviation(bank, [Fatac(g) for g in gains]) < 1e-12


def test_different_bases_fall_back_too():
    gains = (_two_arms()[0], _gains(np.diag([30.0] * 3), np.diag([2.0] * 3), beta=6))
    bank = FatacBank([Fatac(g) for g in gains])
    assert not bank.stacked
    assert _max_deviation(bank, [Fatac(g) for g in gains], steps=50) < 1e-12


def test_an_empty_bank_is_refused():
    with pytest.raises(ValueError, match="at least one"):
        FatacBank([])


def test_a_frozen_arm_does_not_adapt_and_the_other_does():
    """Anti-windup (the daemon freezes an arm whose command saturated): a frozen arm's weights
    stay exactly as they were while its output still follows the law; the other arm's weights
    move as an unfrozen reference's do."""
    gains = _two_arms()
    bank = FatacBank([Fatac(g) for g in gains])
    ref = Fatac(gains[1])
    _max_deviation(bank, [Fatac(g) for g in gains], steps=20)  # some weights first
    ref.weights[:] = bank.fatacs[1].weights
    w0 = bank.fatacs[0].weights.copy()
    bank.frozen[0] = True
    rng = np.random.default_rng(9)
    for k in range(50):
        sig = rng.normal(size=(5, 2, 3)) * 0.1
        u = bank.step(0.02 + k * DT, *[sig[j].tolist() for j in range(5)], DT)
        u_ref = ref.step(0.02 + k * DT, *[sig[j, 1] for j in range(5)], DT)
        np.testing.assert_allclose(u[1], u_ref, rtol=1e-10, atol=1e-12)
    assert np.array_equal(bank.fatacs[0].weights, w0)
    assert not np.array_equal(bank.fatacs[1].weights, w0)
    bank.frozen[0] = False
    bank.step(0.1, *[sig[j].tolist() for j in range(5)], DT)
    assert not np.array_equal(bank.fatacs[0].weights, w0), "unfrozen, the arm adapts again"
