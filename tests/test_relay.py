"""Relay autotuning reproduces the C0 gains (SPEC §3.4, §3.5)."""

import numpy as np
import pytest

from columna_gym.regulatory import (
    C0_GAINS,
    c0_gains_from_relay,
    simc,
    simplified_decoupler,
    tyreus_luyben,
)


@pytest.fixture(scope="module")
def relay(col):
    return c0_gains_from_relay(col.model, col.nominal_state())


def test_relay_ultimate_gain_and_period_within_1_percent(relay):
    # SPEC §3.4 (c0_pid_tuning_shootout.json): top 122.6727 / 10.90698, bottom 121.4254 / 5.38768
    assert relay["top"].Ku == pytest.approx(122.6727, rel=0.01)
    assert relay["top"].Pu == pytest.approx(10.90698, rel=0.01)
    assert relay["bottom"].Ku == pytest.approx(121.4254, rel=0.01)
    assert relay["bottom"].Pu == pytest.approx(5.38768, rel=0.01)
    assert relay["top"].a == pytest.approx(0.0051896, rel=0.01)


def test_tyreus_luyben_gains_follow_and_match_the_defaults(relay):
    np.testing.assert_allclose(relay["Kp"], C0_GAINS["Kp"], rtol=0.01)
    np.testing.assert_allclose(relay["Ti"], C0_GAINS["Ti"], rtol=0.01)
    assert tyreus_luyben(122.6727, 10.90698) == pytest.approx((38.33522, 23.99536), rel=1e-5)


def test_simc_and_decoupler_formulas(col):
    # SPEC §3.5: top Kp 18.4647, bottom 14.7181, Ti = 48; Dmat [[1, 0.984410], [0.987573, 1]]
    assert simc(0.8754, 193.97, 12.0) == pytest.approx((18.4647, 48.0), rel=1e-4)
    assert simc(-1.09824, 193.97, 12.0) == pytest.approx((14.7181, 48.0), rel=1e-4)
    x0 = col.nominal_state()
    G = col.linearize(x0, LT=2.70629, VB=3.20629).G_mv  # effective gains need all digits
    D = simplified_decoupler(G)
    np.testing.assert_allclose(D, [[1, 0.984410], [0.987573, 1]], rtol=1e-5)
    np.testing.assert_allclose(np.diag(G @ D), [0.0243561, -0.0305561], rtol=1e-4)


def test_bad_loop_name(col):
    from columna_gym.regulatory import relay_test

    with pytest.raises(ValueError, match="top"):
        relay_test(col.model, col.nominal_state(), loop="middle")


def test_a_relay_that_never_oscillates_is_the_named_error(col):
    """A hysteresis wider than the output ever moves in 30 min: no zero crossing at all
    (an IndexError before the check)."""
    from columna_gym.regulatory import relay_test
    from columna_gym.regulatory.relay import RelaySettings

    wide = RelaySettings(hysteresis=0.2, duration_min=30.0)
    with pytest.raises(RuntimeError, match="sustained oscillation"):
        relay_test(col.model, col.nominal_state(), loop="top", settings=wide)
