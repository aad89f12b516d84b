"""Bad input gets a named error that says which argument; failures carry t and state."""

import numpy as np
import pytest

from columna_gym import (
    ColumnA,
    ColumnaError,
    IntegrationError,
    IntegratorSettings,
    InvalidInputError,
    NonPhysicalStateError,
)

T = [0.0, 5.0]


@pytest.mark.parametrize(
    ("kwargs", "argument"),
    [
        ({"LT": float("nan")}, "LT"),
        ({"VB": float("inf")}, "VB"),
        ({"VB": -0.1}, "VB"),
        ({"F": -1.0}, "F"),
        ({"zF": 1.2}, "zF"),
        ({"zF": -0.01}, "zF"),
        ({"qF": float("nan")}, "qF"),
        ({"LT": [2.7, 2.7, 2.7]}, "LT"),
    ],
)
def test_bad_inputs_name_the_argument(col, kwargs, argument):
    with pytest.raises(InvalidInputError, match=rf"^{argument}:") as exc:
        col.simulate(col.nominal_state(), T, **kwargs)
    assert exc.value.argument == argument
    assert isinstance(exc.value, ValueError) and isinstance(exc.value, ColumnaError)


def test_bad_states_name_x0(col):
    x = col.nominal_state()
    for bad, what in [
        (x[:81], "shape"),
        (np.r_[np.nan, x[1:]], "NaN"),
        (np.r_[1.2, x[1:]], "outside"),
        (np.r_[x[:41], -x[41:]], "positive"),
    ]:
        with pytest.raises(InvalidInputError, match=rf"^x0: .*{what}"):
            col.simulate(bad, T)
    # what the simulator itself may return (a pure product's rounding, within
    # COMPOSITION_TOL) is a state it takes back
    from columna_gym.tolerances import COMPOSITION_TOL

    edge = np.r_[x[:40], 1 + COMPOSITION_TOL / 2, x[41:]]
    assert np.all(np.isfinite(col.simulate(edge, T)))
    with pytest.raises(InvalidInputError, match="outside"):
        col.simulate(np.r_[x[:40], 1 + 2 * COMPOSITION_TOL, x[41:]], T)


def test_a_steady_state_no_plant_can_hold_is_an_error(col):
    """Converged roots the plant cannot be in (a drained reboiler, a product flowing back)
    were returned as steady states; so was a pre-stage needing D < 0."""
    from columna_gym import SteadyStateError
    from columna_gym.errors import PreStageInfeasibleError

    with pytest.raises(SteadyStateError, match="holdup"):
        col.steady_state(LT=0.0, VB=6.0)
    with pytest.raises(SteadyStateError, match="negative product flow"):
        col.steady_state(LT=3.8, VB=3.2)
    with pytest.raises(PreStageInfeasibleError, match="negative product flow"):
        col.pre_stage(F=1.0, zF=0.5, target=(0.999, 0.9))


def test_bad_time_grid(col):
    for bad in ([0.0], [0.0, 0.0], [5.0, 1.0], [0.0, np.nan]):
        with pytest.raises(InvalidInputError, match=r"^t_eval:"):
            col.simulate(col.nominal_state(), bad)


def test_steady_state_and_linearize_validate(col):
    with pytest.raises(InvalidInputError, match=r"^zF:"):
        col.steady_state(zF=2.0)
    with pytest.raises(InvalidInputError, match=r"^xs:"):
        col.linearize(np.zeros(10), LT=2.7, VB=3.2)


def test_solver_failure_carries_time_and_last_good_state():
    col = ColumnA(integrator=IntegratorSettings(max_num_steps=3))
    x0 = col.nominal_state()
    with pytest.raises(IntegrationError, match="CV_TOO_MUCH_WORK") as exc:
        col.simulate(x0, [0.0, 10.0, 20.0], LT=3.0)
    assert exc.value.t == 0.0
    np.testing.assert_array_equal(exc.value.state, x0)


def test_leaving_physics_is_an_error_not_a_silent_state(col):
    # Full reflux with no boilup drains the condenser: M_D goes negative with finite numbers.
    x0 = col.nominal_state()
    t = [0.0, 0.01, 0.02, 10.0]
    with pytest.raises(NonPhysicalStateError, match=r"holdup M\[40\]") as exc:
        col.simulate(x0, t, LT=10.0, VB=0.0)
    assert exc.value.t == 0.02 and exc.value.state[81] > 0
    X = col.simulate(x0, t, LT=10.0, VB=0.0, check_physics=False)  # opt-out is explicit
    assert X[-1, 81] < 0


def test_one_physics_check_for_a_state_and_a_trajectory():
    """The trajectory check (every sample at once) and the state check agree row by row, on
    rows broken every way: NaN, inf, a drained tray, a composition just past either bound."""
    from columna_gym.tolerances import COMPOSITION_TOL
    from columna_gym.validation import state_problem, unphysical_rows

    rng = np.random.default_rng(7)
    X = np.c_[rng.uniform(0, 1, (40, 41)), rng.uniform(0.1, 1, (40, 41))]
    breaks = [np.nan, np.inf, -np.inf, 0.0, -1e-9, -2 * COMPOSITION_TOL, 1 + 2 * COMPOSITION_TOL]
    for k in range(0, 40, 2):
        X[k, rng.integers(82)] = breaks[k % len(breaks)]
    X[1, 3] = -COMPOSITION_TOL / 2  # inside the tolerance: physical
    mask = unphysical_rows(X)
    assert mask.sum() >= 10 and not mask[1]
    assert list(mask) == [state_problem(row) is not None for row in X]


@pytest.mark.parametrize(
    "kw", [{"dt_min": 0.03}, {"dt_min": 0.0}, {"dt_min": float("nan")}, {"substeps": 0}]
)
def test_a_tick_that_does_not_divide_the_step_is_refused(kw):
    """0.03 min made 167 ticks of a '5-min' step: 5.01 min integrated while the clock said 5."""
    from columna_gym.regulatory.closed_loop import TickSettings

    with pytest.raises(InvalidInputError, match="tick"):
        TickSettings(**kw)
    assert TickSettings(dt_min=0.1, substeps=4).dt_min == 0.1  # the relay test's: divides


def test_analyzer_and_plant_settings_of_the_wrong_type_get_named_errors():
    """A bare number for the two stds, a string dead time: named errors (bare TypeErrors
    before); a numpy scalar plant constant is a number like any other (it was 'outside its
    physical range')."""
    from columna_gym.measurement import Measurement
    from columna_gym.uncertainty import PlantParameters

    for kw, arg in (({"noise_std": 0.001}, "noise_std"), ({"dead_time_min": "2"}, "dead_time")):
        with pytest.raises(InvalidInputError, match=arg):
            Measurement(**kw)
    p = PlantParameters(alpha=np.float32(1.5))
    assert p.nominal and type(p.alpha) is float
    with pytest.raises(InvalidInputError, match=r"params\.qF"):
        PlantParameters(qF=True)


@pytest.mark.parametrize("op", [(1.2, 0.55), "random"])
def test_a_nominal_submetric_off_the_nominal_point_is_refused_at_construction(op):
    """It constructed, then every reset raised; in the vector env the autoreset raised
    mid-step, after other rows had advanced (their truncation lost)."""
    import gymnasium as gym

    import columna_gym

    with pytest.raises(InvalidInputError, match="nominal point"):
        columna_gym.ColumnAEnv(op=op, submetric="nominal")
    with pytest.raises(InvalidInputError, match="nominal point"):
        gym.make_vec(
            columna_gym.ENV_ID,
            num_envs=2,
            vectorization_mode="vector_entry_point",
            op=op,
            submetric="nominal",
        )
