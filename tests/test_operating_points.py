"""Operating points against SPEC §2.4 (natural states) and §2.5 (on-spec pre-stages)."""

import numpy as np
import pytest

from columna_gym import PreStageInfeasibleError
from columna_gym.operating_points import (
    GRID_F,
    GRID_ZF,
    UnknownOperatingPointError,
    compute_operating_point,
    grid_points,
    load_operating_points,
    operating_point,
)

# SPEC §2.4 (20 000-min LV-closed integrations of the reference) — (F, zF): (y_D, x_B)
NATURAL = {
    (0.8, 0.45): (0.71972, 0.000463),
    (0.8, 0.475): (0.75969, 0.000517),
    (0.8, 0.525): (0.83961, 0.000652),
    (0.8, 0.55): (0.87955, 0.000742),
    (0.9, 0.45): (0.80918, 0.001025),
    (0.9, 0.475): (0.85405, 0.001185),
    (0.9, 0.525): (0.94360, 0.001750),
    (0.9, 0.55): (0.98710, 0.003627),
    (1.1, 0.45): (0.97805, 0.009962),
    (1.1, 0.475): (0.99242, 0.043817),
    (1.1, 0.525): (0.99547, 0.132939),
    (1.1, 0.55): (0.99620, 0.178165),
    (1.2, 0.45): (0.99038, 0.064016),
    (1.2, 0.475): (0.99288, 0.105088),
    (1.2, 0.525): (0.99530, 0.189074),
    (1.2, 0.55): (0.99604, 0.231402),
}
# SPEC §2.5 (LT*, VB*) where the reference solver succeeded; (0.8, 0.475) failed there.
PRE_STAGE = {
    (0.8, 0.45): (2.16743, 2.52661),
    (0.8, 0.525): (2.16143, 2.58184),
    (0.8, 0.55): (2.15613, 2.59695),
    (0.9, 0.45): (2.43836, 2.84244),
    (0.9, 0.475): (2.43791, 2.86495),
    (0.9, 0.525): (2.43160, 2.90456),
    (0.9, 0.55): (2.42565, 2.92157),
    (1.1, 0.45): (2.98022, 3.47409),
    (1.1, 0.475): (2.97966, 3.50160),
    (1.1, 0.525): (2.97196, 3.55002),
    (1.1, 0.55): (2.96469, 3.57081),
    (1.2, 0.45): (3.25115, 3.78992),
    (1.2, 0.475): (3.25054, 3.81993),
    (1.2, 0.525): (3.24214, 3.87275),
    (1.2, 0.55): (3.23421, 3.89543),
}


def test_grid_is_the_16_points_plus_nominal():
    pts = grid_points()
    assert pts[0] == (1.0, 0.5) and len(pts) == 17
    assert set(pts[1:]) == {(F, z) for F in GRID_F for z in GRID_ZF}
    assert set(load_operating_points()) == set(pts)


@pytest.mark.parametrize("key", sorted(NATURAL))
def test_cached_natural_state_matches_spec(key):
    op = operating_point(*key)
    y_D, x_B = op.natural_state[40], op.natural_state[0]
    assert abs(y_D - NATURAL[key][0]) <= 1e-5 and abs(x_B - NATURAL[key][1]) <= 1e-5


@pytest.mark.parametrize("key", sorted(PRE_STAGE))
def test_cached_pre_stage_matches_spec(key):
    op = operating_point(*key)
    assert abs(op.LT_star - PRE_STAGE[key][0]) <= 1e-3
    assert abs(op.VB_star - PRE_STAGE[key][1]) <= 1e-3
    x = op.pre_stage_state
    assert max(abs(x[40] - 0.99), abs(x[0] - 0.01)) <= 5e-4
    assert 143 <= op.cond_pre_stage <= 151  # SPEC §2.5: about 143–151 once on spec


def test_pre_stage_holdups_follow_the_level_law():
    # SPEC §2.5: M_D = 0.48592, M_B = 0.49408 at (0.8, 0.45); 0.51612, 0.50388 at (1.2, 0.55)
    x = operating_point(0.8, 0.45).pre_stage_state
    assert x[81] == pytest.approx(0.48592, abs=1e-5) and x[41] == pytest.approx(0.49408, abs=1e-5)
    x = operating_point(1.2, 0.55).pre_stage_state
    assert x[81] == pytest.approx(0.51612, abs=1e-5) and x[41] == pytest.approx(0.50388, abs=1e-5)


def test_point_the_reference_failed_is_feasible(col):
    """(0.8, 0.475): the reference's hybr search failed (err 7.67e-3); it is feasible.

    Evidence: an exact on-spec steady state inside the MV box, with MVs between its grid
    neighbours, stable (all eigenvalues of A negative), well conditioned, and the column
    stays on spec when simulated from it for 2000 min.
    """
    op = operating_point(0.8, 0.475)
    assert op.has_pre_stage
    x, LT, VB = op.pre_stage_state, op.LT_star, op.VB_star
    assert 0 < LT < 10 and 0 < VB < 10
    assert abs(x[40] - 0.99) < 1e-10 and abs(x[0] - 0.01) < 1e-10
    assert np.abs(col.rhs(x, LT=LT, VB=VB, F=0.8, zF=0.475)).max() < 1e-12
    lo, hi = operating_point(0.8, 0.45), operating_point(0.8, 0.525)
    assert min(lo.VB_star, hi.VB_star) < VB < max(lo.VB_star, hi.VB_star)
    lin = col.linearize(x, LT=LT, VB=VB, F=0.8, zF=0.475)
    assert lin.eigenvalues.real.max() < 0 and lin.cond < 152
    X = col.simulate(x, [0.0, 2000.0], LT=LT, VB=VB, F=0.8, zF=0.475)
    assert np.abs(X[-1] - x).max() < 1e-8


@pytest.mark.parametrize("key", [(1.0, 0.5), (0.8, 0.45), (0.8, 0.475), (1.2, 0.55)])
def test_regenerating_matches_cache(col, key):
    fresh = compute_operating_point(col, *key)
    cached = operating_point(*key)
    np.testing.assert_allclose(fresh.natural_state, cached.natural_state, atol=1e-10)
    np.testing.assert_allclose(fresh.pre_stage_state, cached.pre_stage_state, atol=1e-10)
    assert fresh.LT_star == pytest.approx(cached.LT_star, abs=1e-10)
    assert fresh.cond_natural == pytest.approx(cached.cond_natural, rel=1e-8)


def test_linearization_consistency_diagnostic():
    # SPEC §6.6: 1 − P95 over the 16 OPs of ‖A_g − A_nom‖₂/‖A_nom‖₂ = 0.82599
    drifts = [operating_point(*k).drift_rel for k in grid_points(include_nominal=False)]
    assert 1 - np.percentile(drifts, 95) == pytest.approx(0.82599, abs=1e-4)
    assert operating_point(0.8, 0.45).drift_rel == pytest.approx(0.1719, abs=1e-4)


def test_lookup_tolerates_float_noise_and_names_valid_points():
    assert operating_point(0.8, 0.4499999999999999).zF == 0.45
    with pytest.raises(UnknownOperatingPointError, match=r"cached points: \(1, 0.5\)"):
        operating_point(0.85, 0.5)
    with pytest.raises(KeyError):
        operating_point(0.85, 0.5)


def test_unreachable_target_is_a_named_error(col):
    # Seven-nines purity at both ends needs more reflux and boilup than the 10 kmol/min box.
    with pytest.raises(PreStageInfeasibleError, match=r"F=1, zF=0.5 inside LT, VB in \[0, 10\]"):
        col.pre_stage(F=1.0, zF=0.5, target=(0.9999999, 1e-7))
