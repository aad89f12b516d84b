"""Open-loop LV-closed step responses against Skogestad's MATLAB code (SPEC §1.6).

The table holds Octave ode15s values (rtol 1e-10, atol 1e-12) rounded to six decimals, so the
comparison allows the 1e-6 the issue asks for plus the 5e-7 of rounding.
"""

import numpy as np
import pytest

from columna_gym import ColumnA, IntegratorSettings

L0, V0 = 2.70629, 3.20629
T_CHECK = [10, 50, 100, 200, 500]
CASES = {
    "LT+1%": (
        dict(LT=L0 * 1.01, VB=V0, F=1.0, zF=0.5),
        [
            (0.991094, 0.011400),
            (0.993899, 0.019732),
            (0.995208, 0.033849),
            (0.995760, 0.051610),
            (0.995824, 0.055090),
        ],
    ),
    "zF-10%": (
        dict(LT=L0, VB=V0, F=1.0, zF=0.45),
        [
            (0.989392, 0.008833),
            (0.973537, 0.003721),
            (0.930983, 0.002617),
            (0.898666, 0.002439),
            (0.897565, 0.002435),
        ],
    ),
    "F+10%": (
        dict(LT=L0, VB=V0, F=1.1, zF=0.5),
        [
            (0.990096, 0.016390),
            (0.992953, 0.046166),
            (0.994198, 0.077303),
            (0.994423, 0.087718),
            (0.994428, 0.087977),
        ],
    ),
}
T = np.arange(0.0, 501.0)  # 501 samples as the reference runs


@pytest.mark.parametrize("case", CASES)
def test_default_settings_match_matlab_table(col, case):
    inputs, ref = CASES[case]
    X = col.simulate(col.nominal_state(), T, **inputs)
    got = X[T_CHECK][:, [40, 0]]
    assert np.abs(got - np.array(ref)).max() <= 1e-6 + 5e-7


@pytest.fixture(scope="module")
def tight():
    return ColumnA(integrator=IntegratorSettings(rtol=1e-12, atol=1e-14))


@pytest.mark.parametrize("case", CASES)
def test_default_settings_within_1e7_of_a_validation_run(col, tight, case):
    # A much tighter run stands in for the MATLAB check we do not have: the defaults
    # (rtol 1e-8, atol 1e-10) must sit an order of magnitude inside its 1e-6.
    inputs, _ = CASES[case]
    X = col.simulate(col.nominal_state(), T, **inputs)
    Xt = tight.simulate(tight.nominal_state(), T, **inputs)
    assert np.abs(X[:, [40, 0]] - Xt[:, [40, 0]]).max() <= 1e-7


def test_time_varying_inputs_equal_piecewise_calls(col):
    x0 = col.nominal_state()
    t = np.array([0.0, 5.0, 10.0])
    X = col.simulate(x0, t, LT=[L0, 1.02 * L0], F=lambda tk: 1.0 if tk < 5 else 1.2)
    X1 = col.simulate(x0, t[:2], LT=L0, F=1.0)
    X2 = col.simulate(X1[-1], t[1:], LT=1.02 * L0, F=1.2)
    np.testing.assert_allclose(X[-1], X2[-1], atol=1e-8)


def test_steady_state_is_invariant_under_simulation(col):
    x0 = col.nominal_state()
    X = col.simulate(x0, np.linspace(0, 100, 11))
    assert np.abs(X - x0).max() < 1e-9
