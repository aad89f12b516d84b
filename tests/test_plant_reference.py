"""The plant against Skogestad's published numbers (SPEC §1.5, §1.6, §2.4, §12)."""

import numpy as np
import pytest

from columna_gym import NOMINAL_INPUTS

L0, V0 = NOMINAL_INPUTS["LT"], NOMINAL_INPUTS["VB"]


def test_nominal_state_is_skogestads_cola_init(col):
    # SPEC §1.5: y_D = 0.9899999596076223, x_B = 0.010000040392367918, all holdups 0.5
    assert col.nominal_state()[40] == 0.9899999596076223
    assert col.nominal_state()[0] == 0.010000040392367918
    np.testing.assert_array_equal(col.nominal_state()[41:], 0.5)


def test_residual_at_reference_below_1e9(col, x_ref):
    # Issue 2: ‖f(ref)‖∞ ≤ 1e-9 (LV-closed, nominal MVs).
    assert np.abs(col.rhs(x_ref, LT=L0, VB=V0)).max() <= 1e-9


def test_own_steady_state_solve_from_flat_profile_matches_reference(col, x_ref):
    # cola_init integrated from x = 0.5 everywhere; we solve from the same flat start.
    flat = np.full(82, 0.5)
    xs = col.steady_state(F=1.0, zF=0.5, LT=L0, VB=V0, x0=flat)
    assert np.abs(xs - x_ref).max() <= 1e-8


@pytest.fixture(scope="module")
def lin_nom(col, x_ref):
    return col.linearize(x_ref, LT=L0, VB=V0, F=1.0, zF=0.5)


def test_gain_matrix_within_0p1_percent(lin_nom):
    # SPEC §1.6 port values of Skogestad (1997) Eq. 31.
    G_ref = np.array([[0.87540, -0.86176], [1.08460, -1.09824]])
    np.testing.assert_allclose(lin_nom.G_mv, G_ref, rtol=1e-3)


def test_disturbance_gains_within_0p5_percent(lin_nom):
    Gd_ref = np.array([[0.39394, 0.88125], [0.58606, 1.11875]])  # SPEC §1.6 [verified]
    np.testing.assert_allclose(lin_nom.G_d, Gd_ref, rtol=5e-3)


def test_time_constants_within_0p5_percent(lin_nom):
    # SPEC §1.6: 193.969, 12.051, 3.507 min (published 194, 12, 3.5).
    np.testing.assert_allclose(lin_nom.time_constants[:3], [193.97, 12.05, 3.51], rtol=5e-3)
    assert lin_nom.eigenvalues.real.min() == pytest.approx(-32.54, rel=1e-3)
    assert np.linalg.norm(lin_nom.A, 2) == pytest.approx(32.694, rel=1e-4)


def test_rga_and_condition_number_at_nominal(lin_nom):
    assert lin_nom.rga[0, 0] == pytest.approx(35.94, rel=5e-3)  # SPEC §1.6
    np.testing.assert_allclose(lin_nom.rga.sum(axis=0), [1.0, 1.0], atol=1e-10)
    assert lin_nom.cond == pytest.approx(145.5, rel=0.02)


def test_condition_number_at_worst_corner(col):
    xs = col.steady_state(F=0.8, zF=0.45)
    lin = col.linearize(xs, LT=L0, VB=V0, F=0.8, zF=0.45)
    assert lin.cond == pytest.approx(6755, rel=0.02)  # SPEC §2.4
    # SPEC §2.4: near rank 1, G_mv = [[1.4367, -1.4364], [0.00307, -0.00349]]
    np.testing.assert_allclose(lin.G_mv, [[1.4367, -1.4364], [0.00307, -0.00349]], rtol=5e-3)


def test_linearization_matches_finite_differences(col, x_ref):
    lin = col.linearize(x_ref, LT=L0, VB=V0)
    h = 1e-7
    rng = np.random.default_rng(0)
    for j in rng.choice(82, 6, replace=False):
        e = np.zeros(82)
        e[j] = h
        fd = (col.rhs(x_ref + e, LT=L0, VB=V0) - col.rhs(x_ref - e, LT=L0, VB=V0)) / (2 * h)
        np.testing.assert_allclose(lin.A[:, j], fd, atol=1e-6)
    fd = (col.rhs(x_ref, LT=L0 + h, VB=V0) - col.rhs(x_ref, LT=L0 - h, VB=V0)) / (2 * h)
    np.testing.assert_allclose(lin.B[:, 0], fd, atol=1e-6)
