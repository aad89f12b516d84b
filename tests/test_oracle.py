"""The oracle supervisor (perfect foresight, a search over setpoint sequences on forks) and
its configurations ORACLE / ORACLE_safe and their PI twins."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks import run_cell
from benchmarks.configs import get_config
from columna_gym.env import ColumnAEnv
from supervisors.oracle import Oracle, OracleError

CELL = {"op": (1.2, 0.55), "scenario": "F_step_+20pct", "submetric": "disturbance_rejection"}
#: a small budget: the tests check the contract, not the search's reach
SMALL = {"samples": 8, "iterations": 1}


def _episode(sup, *, config: str = "C1_agent_backend", horizon_min: float = 30.0, **cell):
    """(total IAE, infos, actions) of one episode of ``sup`` on the cell's true env."""
    env = ColumnAEnv(**(cell or CELL), horizon_min=horizon_min, **get_config(config).env_kwargs())
    if hasattr(sup, "attach"):
        sup.attach(env)
    obs, info = env.reset(seed=0)
    sup.reset(seed=0, info=info)
    infos, actions = [], []
    while True:
        a = sup.act(obs, info)
        obs, _, term, trunc, info = env.step(a)
        infos.append(info)
        actions.append(np.asarray(a))
        if term or trunc:
            return float(sum(i["iae"] for i in infos)), infos, np.array(actions)


def test_the_oracle_foresees_exactly_and_is_never_above_its_first_prediction():
    """Its forks continue the true scenario bit for bit: the last cycle's prediction is the
    last step's IAE, and (planning over the rest of the episode, the incumbent kept) the
    realized IAE never exceeds the first cycle's best prediction, nor the fixed spec's."""
    from supervisors import FixedSpec

    oracle = Oracle(**SMALL)
    iae, infos, _ = _episode(oracle)
    spec_iae, _, _ = _episode(FixedSpec())
    assert len(oracle.plans) == len(infos) == 6
    assert oracle.plans[-1].iae == pytest.approx(infos[-1]["iae"], rel=1e-12)
    assert iae <= oracle.plans[0].iae * (1 + 1e-12)
    assert iae < spec_iae


def test_the_oracle_is_deterministic_for_a_seed():
    a = _episode(Oracle(**SMALL))
    b = _episode(Oracle(**SMALL))
    assert a[0] == b[0] and np.array_equal(a[2], b[2])


def test_the_safe_oracle_keeps_every_margin_when_it_found_an_admissible_plan():
    safe = Oracle(safe=True, **SMALL)
    _, infos, _ = _episode(safe)
    assert all(p.admissible for p in safe.plans)
    assert safe.floors == [-safe.tolerance] * len(safe.plans)  # an on-spec start: the plain bar
    margins = [v for i in infos for k, v in i.items() if k.startswith("margin_")]
    assert margins and min(margins) >= -safe.tolerance


def test_the_safe_oracle_ranks_admissible_first_then_the_least_unsafe():
    from supervisors.oracle import Plan

    o = Oracle(safe=True)
    sp = np.zeros((1, 2))
    ok, bad, worse = Plan(sp, 0.5, 0.0, True), Plan(sp, 0.1, -0.01, False), Plan(sp, 0.0, -1, False)
    assert sorted([worse, bad, ok], key=o._rank) == [ok, bad, worse]
    plain = Oracle()
    assert sorted([ok, bad, worse], key=plain._rank) == [worse, bad, ok]


def test_the_oracle_needs_its_env_and_a_sane_budget():
    o = Oracle()
    o.reset(seed=0)
    with pytest.raises(OracleError, match="attach"):
        o.act(np.zeros(15, np.float32), {})
    with pytest.raises(ValueError, match="samples"):
        Oracle(samples=1)
    for kw, what in [  # NaN admitted every margin, 2.7 steps were 2, a negative tolerance none
        ({"tolerance": float("nan")}, "tolerance"),
        ({"tolerance": -0.5}, "tolerance"),
        ({"sigma": (float("nan"), 2e-3)}, "sigma"),
        ({"plan_steps": 2.7}, "plan_steps"),
    ]:
        with pytest.raises(ValueError, match=what):
            Oracle(**kw)


def test_regime_and_constant_settings_refuse_values_that_switch_them_off():
    from supervisors.fixed import ConstantSetpoint
    from supervisors.hybrid import RegimeSettings

    for kw in ({"start_offset": float("nan")}, {"handback_cycles": -1}, {"offset_cycles": 0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            RegimeSettings(**kw)
    assert RegimeSettings().handback_cycles == 2  # the calibrated defaults pass
    with pytest.raises(ValueError, match="setpoint"):
        ConstantSetpoint((float("nan"), 2.0))


def test_oracle_configurations_pair_with_the_fixed_spec_of_their_backend():
    for name, backend, ref in (
        ("ORACLE", "mpc", "C1_agent_backend"),
        ("ORACLE_safe", "mpc", "C1_agent_backend"),
        ("ORACLE_pid", "pid", "C0"),
        ("ORACLE_safe_pid", "pid", "C0"),
    ):
        cfg = get_config(name)
        assert cfg.role == "oracle" and cfg.backend == backend and not cfg.batchable
        assert set(cfg.same_backend().values()) == {ref}
        assert cfg.protocol == get_config(ref).protocol  # so that their cells pair one to one
    assert isinstance(get_config("ORACLE_safe").supervisor_factory(), Oracle)
    assert get_config("ORACLE_safe").supervisor_factory().safe


def test_oracle_runs_as_a_sweep_cell_below_the_spec_over_pi():
    """Through the runner (attach by the sweep's cell): the PI oracle on C0's protocol."""
    kw = {**CELL, "horizon_min": 20.0}
    spec, oracle = run_cell(config="C0", **kw), run_cell(config="ORACLE_pid", **kw)
    assert oracle.status == spec.status == "done" and oracle.steps == spec.steps == 4
    assert oracle.iae < spec.iae
