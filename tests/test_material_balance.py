"""Property tests: for random admissible input steps the column conserves material.

Balances are closed on quadratures of the product flows integrated alongside the model
(same symbolic equations, independent accumulation), and ``ColumnA.simulate`` must land on the
same end state.
"""

import casadi as ca
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from columna_gym import ColumnA

L0, V0 = 2.70629, 3.20629
HORIZON = 30.0  # min


def _balance_integrator(col: ColumnA):
    m = col.model
    D, B = m.level_law(m.X)
    F, zF = m.P[2], m.P[3]
    quad = ca.vertcat(F - D - B, F * zF - D * m.X[40] - B * m.X[0])
    dae = {"x": m.X, "p": m.P, "ode": m.ode_lv, "quad": quad}
    return ca.integrator(
        "balance",
        "cvodes",
        dae,
        0.0,
        HORIZON,
        {"reltol": 1e-10, "abstol": 1e-12, "quad_err_con": True},
    )


_COL = ColumnA()
_BAL = _balance_integrator(_COL)

inputs = st.fixed_dictionaries(
    {
        "LT": st.floats(0.8 * L0, 1.2 * L0),
        "VB": st.floats(0.8 * V0, 1.2 * V0),
        "F": st.floats(0.8, 1.2),
        "zF": st.floats(0.35, 0.65),
        "qF": st.floats(0.7, 1.0),
    }
)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(u=inputs)
def test_material_balances_close(u):
    n = 41
    x0 = _COL.nominal_state()
    P = [u["LT"], u["VB"], u["F"], u["zF"], u["qF"]]
    out = _BAL(x0=x0, p=P)
    xf = np.asarray(out["xf"]).ravel()
    acc_total = xf[n:].sum() - x0[n:].sum()
    acc_light = (xf[n:] * xf[:n]).sum() - (x0[n:] * x0[:n]).sum()
    in_out_total, in_out_light = np.asarray(out["qf"]).ravel()
    assert abs(acc_total - in_out_total) <= 1e-7
    assert abs(acc_light - in_out_light) <= 1e-7

    X = _COL.simulate(x0, np.linspace(0, HORIZON, 61), **u)
    assert np.abs(X[-1] - xf).max() <= 1e-6  # simulate is the same plant at its defaults
    assert X[:, :n].min() >= 0.0 and X[:, :n].max() <= 1.0
    assert X[:, n:].min() > 0.0


@settings(max_examples=50, deadline=None)
@given(u=inputs, seed=st.integers(0, 2**32 - 1))
def test_rhs_conserves_exactly_at_random_states(u, seed):
    rng = np.random.default_rng(seed)
    x = np.r_[np.sort(rng.uniform(0.001, 0.999, 41)), rng.uniform(0.3, 0.7, 41)]
    dx = _COL.rhs(x, **u)
    M, xs = x[41:], x[:41]
    dM = dx[41:]
    dMx = M * dx[:41] + xs * dM
    D = 0.5 + 10 * (x[81] - 0.5)
    B = 0.5 + 10 * (x[41] - 0.5)
    assert abs(dM.sum() - (u["F"] - D - B)) < 1e-12
    assert abs(dMx.sum() - (u["F"] * u["zF"] - D * x[40] - B * x[0])) < 1e-12


def test_the_simulator_leaves_no_generated_source_in_the_working_directory(tmp_path, monkeypatch):
    """CasADi's JIT integrators also write their generated C into the working directory;
    the simulator removes it (once, 51 stray ``jit_tmp*.c`` piled up in the repository)."""
    from columna_gym import ColumnA

    cwd, cache = tmp_path / "cwd", tmp_path / "cache"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    monkeypatch.setenv("COLUMNA_CACHE_DIR", str(cache))  # an empty cache: a build must run
    col = ColumnA()
    t = np.linspace(0.0, 7.3, 4)  # a grid no other test uses: a new integrator is built here
    X = col.simulate(col.nominal_state(), t, LT=2.70629, VB=3.20629)
    assert X.shape == (4, 82) and np.all(np.isfinite(X))
    assert col.simulator._use_jit  # the JIT path ran (gcc is on the machine)
    assert list(cache.glob("integrator_*.so")), "no integrator was compiled"
    assert list(cwd.iterdir()) == []
