"""The float symmetric 3x3 inverse of the hot paths against numpy."""

from __future__ import annotations

import numpy as np
import pytest

from coopbeam_rt.model.sym3 import sym3_inverse


def test_it_is_the_inverse_of_random_spd_matrices():
    rng = np.random.default_rng(4)
    for _ in range(50):
        a = rng.normal(size=(3, 3))
        m = a @ a.T + 0.1 * np.eye(3)
        i00, i01, i02, i11, i12, i22 = sym3_inverse(m[0, 0], m[0, 1], m[0, 2], m[1, 1], m[1, 2], m[2, 2])
        inv = np.array([[i00, i01, i02], [i01, i11, i12], [i02, i12, i22]])
        np.testing.assert_allclose(inv @ m, np.eye(3), atol=1e-9)


def test_a_singular_matrix_raises():
    with pytest.raises(ZeroDivisionError):
        sym3_inverse(1.0, 1.0, 0.0, 1.0, 0.0, 1.0)
