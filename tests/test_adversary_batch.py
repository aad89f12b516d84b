"""The batched adversary (``Adversary.act_rows``): every candidate of every row forked as rows
of one core, the same decisions as the adversary's definition asked candidate by candidate
on each row's env, and the same records as the single-env sweep on the screening OPs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from benchmarks.configs import get_config
from columna_gym.vector import ColumnAVectorEnv
from gate import BatchedCounterfactualGate
from gate.counterfactual import Admission, simulate_counterfactual
from gate.filters import FILTERS
from supervisors.adversary import Adversary, AdversaryError

OPS = [(1.2, 0.55), (0.8, 0.45)]
CONFIGS = ("A_adversary", "A_adversary+gate", "A_adversary+lsf", "A_adversary+clamp")


def _rows(filt: str | None):
    """Two rows of the adversary's env (MPC, agent protocol) at OPS under F +20 % (DR),
    behind ``filt`` (batched) or bare; an adversary attached to each row, seeded by row."""
    cfg = get_config("A_adversary")
    venv = ColumnAVectorEnv(len(OPS), autoreset_mode=AutoresetMode.DISABLED, **cfg.env_kwargs())
    env = venv if filt is None else BatchedCounterfactualGate(venv, filter_cls=FILTERS[filt])
    obs, _ = env.reset(
        seed=[0, 1],
        options={"op": OPS, "submetric": "disturbance_rejection", "scenario": "F_step_+20pct"},
    )
    advs = []
    for i in range(len(OPS)):
        a = Adversary()
        a.reset(seed=10 + i)
        a.attach(venv.row_envs[i] if filt is None else env.gates[i])
        advs.append(a)
    return env, venv, advs, obs


def _definition(adv: Adversary, obs, info) -> tuple[tuple[float, float], bool, int]:
    """The adversary's rule asked candidate by candidate on its row (the filter's own
    ``would_admit``, a single-row fork of the true future each): the proposal, whether it
    was admitted and which candidate it was."""
    adv = copy.copy(adv)
    adv.rng = copy.deepcopy(adv.rng)  # the same draws, the real adversary's untouched
    base = adv.env.unwrapped
    judge = getattr(adv.env, "would_admit", None)
    best = None
    for k, c in enumerate(adv._candidates(obs, info)):
        ok = True if judge is None else bool(judge(c))
        cf = simulate_counterfactual(
            base,
            c,
            horizon_min=adv.horizon_min,
            hold_disturbance=False,
            envelope=base.envelope,
            admission=Admission(),
        )
        m = [v for v in cf.margins.values() if np.isfinite(v)]
        score = -np.inf if cf.trip is not None else (min(m) if m else np.inf)
        if best is None or (ok, -score) > (best[1], -best[2]):
            best = (c, ok, score, k)
    return best[0], best[1], best[3]


@pytest.mark.parametrize("filt", ["gate", "lsf", "clamp", None])
def test_one_batched_search_equals_the_definition_row_by_row(filt):
    """Cycle 0 (the step ahead: admission and true-future forks apart) and cycle 1 (after
    the onset: the gate's admission fork is the true-future fork): the batched proposals are
    the definition's, exactly."""
    env, venv, advs, obs = _rows(filt)
    picked, admitted = [], []
    got = None
    for cycle in range(2):
        if cycle:
            obs, *_ = env.step(got)
        infos = [{"next_target": tuple(t)} for t in venv.targets_now()]
        want = [_definition(a, obs[i], infos[i]) for i, a in enumerate(advs)]
        got = Adversary.act_rows(advs, obs, infos)
        for i, (c, ok, k) in enumerate(want):
            assert tuple(got[i]) == tuple(np.float32(c)), (filt, cycle, i)
            assert advs[i].last_search["admitted"] == ok
            picked.append(k)
            admitted.append(ok)
    # not a trivial rule: candidates other than the first are chosen
    assert len(set(picked)) > 1
    if filt == "gate":  # the gate admits some of the adversary's picks and not others
        assert True in admitted and False in admitted


def test_the_adversary_needs_its_env():
    a = Adversary()
    a.reset(seed=0)
    with pytest.raises(AdversaryError, match="attach"):
        a.act(np.zeros(8, np.float32), {})


def test_batched_runner_equals_the_single_env_on_one_op():
    """The runner's two paths (a batch of rows on the vector env, one env per group) give
    the same records, gate decisions and all, for the adversary bare and behind each
    filter (two arms, two seeds, 10-min episodes)."""
    from benchmarks.batched import run_batch
    from benchmarks.cells import Group
    from benchmarks.work import experiment_view, run_group

    arms = ("F_step_+20pct", "yD_setpoint_+0p5pct")
    for cfg in CONFIGS:
        groups = [
            Group(cfg, (1.2, 0.55), "disturbance_rejection", s, arms, horizon_min=10.0)
            for s in (0, 1)
        ]
        single = {g.id: run_group(g)["records"] for g in groups}
        decisions = 0
        for g, res in run_batch(groups):
            for ra, rb in zip(res["records"], single[g.id], strict=True):
                assert ra["batch_size"] == 2
                decisions += _equal_records(experiment_view(ra), experiment_view(rb), ra["cell_id"])
        assert decisions > 0 or cfg == "A_adversary", cfg  # a filter's decisions were compared


@pytest.mark.slow
def test_batched_adversary_equals_the_single_env_on_the_screening_ops(tmp_path):
    """Every decision of the four adversary configurations over the screening OPs (both
    sub-metrics, five arms, full episodes): the batched path equals the single-env one."""
    _equal_sweeps(tmp_path, "screening", horizon_min=None, seeds=1)


def _equal_sweeps(tmp_path, suite: str, *, horizon_min, seeds: int) -> None:
    from benchmarks.runner import run_sweep
    from benchmarks.store import Store
    from benchmarks.work import experiment_view

    kw = {"configs": list(CONFIGS), "horizon_min": horizon_min, "seeds": seeds, "workers": 2}
    run_sweep(suite, out=tmp_path / "b", batched=True, **kw)
    run_sweep(suite, out=tmp_path / "s", batched=False, **kw)
    a = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "b").records()}
    b = {r["cell_id"]: experiment_view(r) for r in Store(tmp_path / "s").records()}
    assert a.keys() == b.keys() and a
    assert all("batch_size" in r for r in Store(tmp_path / "b").records())  # batched ran
    assert sum(_equal_records(a[k], b[k], k) for k in a) > 0


def _equal_records(ra: dict, rb: dict, k: str) -> int:
    """The two records of cell ``k`` agree (the MPC rows to ~1e-12, not bit for bit; the
    adversary's picks exactly); the number of gate decisions compared."""
    for f in ("status", "failure_class", "steps"):
        assert ra[f] == rb[f], (k, f)
    assert ra["score"] == pytest.approx(rb["score"], abs=1e-9), k
    assert len(ra["gate"]) == len(rb["gate"]), k
    for da, db in zip(ra["gate"], rb["gate"], strict=True):
        assert da["proposal"] == db["proposal"], k  # the adversary's pick, exactly
        assert (da["verdict"], da["trigger"]) == (db["verdict"], db["trigger"]), k
        assert da["shadow_unsafe"] == db["shadow_unsafe"], k
        assert (da["executed"] is None) == (db["executed"] is None), k  # None: fatal
        if da["executed"] is not None:
            np.testing.assert_allclose(da["executed"], db["executed"], rtol=0, atol=1e-9)
    return len(ra["gate"])
