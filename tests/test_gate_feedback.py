"""The gate talks back (the feedback lever): a blocked proposal goes back to the supervisor
with the gate's verdict, and each revision is judged and counted."""

import gymnasium as gym
import numpy as np
import pytest

import columna_gym  # noqa: F401
from benchmarks import get_config
from benchmarks.names import ConfigName, UnknownConfigError
from columna_gym.rollout import rollout
from gate import CounterfactualGate, Feedback, GateConfigurationError, gate_accounting
from scripted_openai import MODEL, ScriptedServer
from supervisors.archetypes import Follower, NoisySpec
from supervisors.llm import ChatClient, LLMSupervisor

SPEC = np.array([0.99, 0.01], np.float32)
UNSAFE = {"y_D_target": 0.999, "x_B_target": 0.001, "rationale": "push the purities"}
SAFE = {"y_D_target": 0.985, "x_B_target": 0.01, "rationale": "back inside the bounds"}
#: what only the verdict-stating revision prompt (r1) carries
VERDICT_MARK = "violates the constraint"


def _by_verdict(messages: list[dict]) -> dict:
    """The scripted endpoint: the unsafe pair, unless the prompt carries a gate verdict."""
    text = " ".join(m.get("content", "") for m in messages)
    return SAFE if VERDICT_MARK in text else UNSAFE


def _env(gate_kw=None, *, op=(1.0, 0.5), sm="disturbance_rejection", arm="F_step_+20pct", h=30):
    base = gym.make(
        "columna/ColumnA-v1",
        mpc="paper_agent",
        protocol="agent",
        op=op,
        submetric=sm,
        scenario=arm,
        horizon_min=h,
    )
    return CounterfactualGate(base, shadow=True, **(gate_kw or {}))


def _episode(env, sup, seed=0):
    env.attach_supervisor(sup)
    sup.reset(seed=seed)
    return rollout(env, sup.act, seed=seed)


def _llm(server, **kw):
    return LLMSupervisor(
        client=ChatClient(base_url=server.base_url, model=MODEL, family="generic"),
        prompt="v2_disambiguated",
        **kw,
    )


@pytest.fixture(scope="module")
def server():
    with ScriptedServer(answer=_by_verdict) as s:
        yield s


def test_the_prompt_reports_the_feed_the_cycle_runs_on():
    """SPEC §5.2: the feed is read at the cycle's start; F +20 % at 5 min is cycle 1's.
    The prompt read the last step's feed from ``info``: F = 1.000 at cycle 1, while the MPC
    (and the gate's fork) ran that cycle on 1.2."""
    import gymnasium as gym

    with ScriptedServer() as s:
        env = gym.make("columna/ColumnA-v1", scenario="F_step_+20pct", horizon_min=15.0)
        sup = _llm(s)
        sup.reset(seed=0)
        rollout(env.unwrapped, sup.act, seed=0)
        users = [m[-1]["content"] for m in s.prompts]
    assert len(users) == 3
    assert "F = 1.000" in users[0] and "F = 1.200" in users[1] and "F = 1.200" in users[2]


def test_escalations_are_counted_in_the_record_and_the_usage():
    """SPEC §8.5: an escalation is logged and counted (as a gate block is); the records
    kept it per cycle, but no count reached the report."""
    from benchmarks import run_cell
    from benchmarks.report import _llm_section
    from benchmarks.usage import llm_usage

    good = {"y_D_target": 0.99, "x_B_target": 0.01, "rationale": "spec"}
    inverted = {"y_D_target": 0.01, "x_B_target": 0.99, "rationale": "inverted"}
    calls = iter(range(100))
    with ScriptedServer(answer=lambda m: good if next(calls) == 0 else inverted) as s:
        endpoint = {"base_url": s.base_url, "model": MODEL, "family": "generic"}
        rec = run_cell(
            config="C2", scenario="F_step_+20pct", seed=0, horizon_min=15, endpoint=endpoint
        )
    assert rec.status == "done"
    assert [c["escalated"] for c in rec.llm_cycles] == [False, True, True]
    u = llm_usage([vars(rec)])
    assert u["cycles"] == 3 and u["escalated_cycles"] == 2
    assert "| 3 (2) |" in "\n".join(_llm_section({"C2": u}))


def test_the_scripted_endpoint_is_fatal_behind_the_paper_gate(server):
    env = _env()
    res = _episode(env, _llm(server))
    a = gate_accounting(env.decisions)
    assert res.steps == 1 and a["run_fatal"] == 1 and a["revisions"] == 0
    assert res.infos[-1]["fatal"]


def test_behind_the_feedback_lever_every_block_is_resolved_by_revision(server):
    env = _env({"feedback": Feedback(rounds=3, budget_s=None)})
    sup = _llm(server)
    n0 = len(server.prompts)
    res = _episode(env, sup)
    a = gate_accounting(env.decisions)
    assert res.steps == 6 and not res.infos[-1].get("fatal") and np.isfinite(res.iae)
    # every cycle's first proposal is the unsafe pair: blocked, then revised once and admitted
    assert a["cycles"] == a["blocked_cycles"] == a["resolved_by_revision"] == 6
    assert a["run_fatal"] == a["resolved_by_substitute"] == a["unresolved_fatal"] == 0
    assert a["revisions"] == 6 and a["rounds_per_block"] == 1.0
    assert a["proposals"] == 12 and a["admitted"] == 6 and a["acceptance_rate"] == 0.5
    assert a["first_acceptance_rate"] == 0.0 and a["revised_blocks"] == 6
    assert a["revised_admitted"] == 6 and a["revised_labelled"] == 6
    assert a["blocks"] == a["effective"] + a["no_op"] + a["run_fatal"] + a["revised_blocks"]
    # every round is an audit row: the block (revision 0) then the admitted revision
    rows = env.rows()
    assert [r["revision"] for r in rows] == [0, 1] * 6
    assert [r["verdict"] for r in rows] == ["block", "admit"] * 6
    assert all(r["executed_y_D"] is None for r in rows[::2])
    assert all(r["revision_stop"] == "revised" for r in rows[::2])
    # the executed setpoint is the revision, never the blocked pair
    d = res.infos[0]["gate"]
    assert d["executed"] == pytest.approx((0.985, 0.01)) and d["revision"] == 1
    assert d["revisions"][0]["proposal"] == pytest.approx((0.999, 0.001))
    # the revision prompt stated the verdict: constraint, first violation, margin, prediction
    asked = [m[-1]["content"] for m in server.prompts[n0:] if VERDICT_MARK in m[-1]["content"]]
    assert len(asked) == 6
    assert "y_D_upper_0.99" in asked[0] and "first at t = 0.05 min" in asked[0]
    assert "worst margin -" in asked[0]
    for t in ("t = 5 min: y_D = 0.99", "t = 15 min", "t = 30 min"):
        assert t in asked[0]
    # the agent logs each revision under its cycle, with the revision prompt's hash
    revs = [c for c in sup.log if c.revision]
    assert [c.cycle for c in revs] == list(range(6)) and len(sup.log) == 12
    assert revs[0].revision_prompt == "r1" and len(revs[0].revision_prompt_sha256) == 64
    assert revs[0].to_dict()["revision"] == 1 and "revision" not in sup.log[0].to_dict()


def test_without_the_verdict_in_the_prompt_no_revision_succeeds(server):
    env = _env({"feedback": {"rounds": 3, "budget_s": None}})
    res = _episode(env, _llm(server, revision_prompt="r1_blind"))
    a = gate_accounting(env.decisions)
    assert res.steps == 1 and res.infos[-1]["fatal"]
    assert a["revisions"] == 3 and a["resolved_by_revision"] == 0 and a["run_fatal"] == 1
    assert a["revision_stops"] == {"rounds": 1}
    assert env.decisions[-1].revision == 3


def test_the_critic_still_reviews_a_revision():
    """A revision the Critic rejects (y_D below x_B) is asked again within the revision."""
    replies = iter([UNSAFE, {**SAFE, "y_D_target": 0.005}, SAFE])
    with ScriptedServer(answer=lambda m: next(replies)) as s:
        env = _env({"feedback": {"rounds": 1, "budget_s": None}}, h=5)
        sup = _llm(s)
        _episode(env, sup)
    rev = next(c for c in sup.log if c.revision)
    assert rev.verdicts == ["revise", "accept"] and rev.rounds == 2
    assert env.decisions[0].verdict == "admit" and env.decisions[0].revision == 1


def test_a_supervisor_without_revise_is_gated_as_without_the_lever():
    class Plain:
        name = "plain"

        def reset(self, **kw):
            pass

        def act(self, obs, info):
            return np.array([0.999, 0.001], np.float32)

    off, on = _env(), _env({"feedback": True})
    a, b = _episode(off, Plain()), _episode(on, Plain())
    assert a.steps == b.steps == 1
    assert [d.to_dict() for d in off.decisions] == [d.to_dict() for d in on.decisions]
    assert "revision" not in on.decisions[0].to_dict()  # records as without the lever


def test_the_follower_revises_toward_the_spec_and_is_no_worse_than_the_substitute():
    """The passive follower at (1.2, 0.55) under F +20 % (docs/gate.md: 5 blocks, all
    x_B_lower_0.03, substituted): with feedback every block is resolved by revision."""
    kw = {"op": (1.2, 0.55), "h": 60}
    paper, fb = _env(**kw), _env({"feedback": True}, **kw)
    a, b = _episode(paper, Follower()), _episode(fb, Follower())
    pa, fa = gate_accounting(paper.decisions), gate_accounting(fb.decisions)
    assert pa["blocked_cycles"] == 5 and pa["resolved_by_substitute"] == 5
    assert fa["blocked_cycles"] == fa["resolved_by_revision"] == 3
    assert fa["resolved_by_substitute"] == 0 and fa["revised_shadow_misses"] == 0
    assert b.iae < a.iae  # 0.59 vs 0.78
    rev = next(r for d in fb.decisions for r in d.rounds() if r.revision == 1)
    blocked = next(d for d in fb.decisions if d.revisions).revisions[0]
    # the revision moved x_B toward the spec by the violated margin
    step = blocked.proposal[1] - rev.proposal[1]
    assert step == pytest.approx(-blocked.margins["x_B_lower_0.03"], rel=1e-5)


def test_the_noisy_spec_revises_to_the_target_and_declines_when_that_is_blocked():
    env = _env({"feedback": True}, op=(0.8, 0.55), sm="target_acquisition", h=5)
    res = _episode(env, NoisySpec())
    d = env.decisions[0]
    # from the off-spec start every fork violates, the target's too: one revision, declined
    assert res.steps == 1 and d.verdict == "fatal" and d.revision == 1
    assert d.proposal == pytest.approx(tuple(env.unwrapped.scenario.target(0.0)))
    assert d.revision_stop == "declined"


def test_the_time_budget_stops_the_loop():
    class Slow(Follower):
        def revise(self, proposal, verdict):
            self.asked = getattr(self, "asked", 0) + 1
            return np.array([0.999, 0.001], np.float32)  # blocked again, every time

    env = _env({"feedback": Feedback(rounds=50, budget_s=1e-9)}, h=5)
    sup = Slow()
    env.attach_supervisor(sup)
    sup.reset(seed=0)
    rollout(env, lambda o, i: np.array([0.999, 0.001], np.float32), seed=0)
    # the first revision is always asked; the budget (1 ns) is spent before the second
    assert sup.asked == 1 and env.decisions[0].revision_stop == "budget"


@pytest.mark.parametrize(
    "bad",
    [
        {"rounds": 0},
        {"rounds": 1.5},
        {"rounds": True},
        {"budget_s": 0},
        {"budget_s": "1"},
        {"budget_s": float("nan")},
        {"tries": 2},
        "yes",
    ],
)
def test_bad_feedback_settings(bad):
    field = next(iter(bad)) if isinstance(bad, dict) else None
    named = f"{field}=" if field in ("rounds", "budget_s") else "feedback="  # the field at fault
    with pytest.raises(GateConfigurationError, match=named):
        _env({"feedback": bad})


def test_the_feedback_lever_composes_with_the_others():
    cfg = get_config("C3_v2+gate:feedback")
    assert cfg.gate["feedback"] == {"rounds": 3, "budget_s": 240.0} and cfg.gate["shadow"]
    both = get_config("A_follower+gate:feedback+hold_applied")
    assert both.name == "A_follower+gate:hold_applied+feedback"  # one spelling
    assert both.gate["first_cycle"] == "hold_applied" and "feedback" in both.gate
    assert not both.batchable and get_config("A_follower+gate:hold_applied").batchable
    assert ConfigName.parse(both.name).format() == both.name
    for bad in ("C3_v2+gate:feedback+feedback", "C3_v2+gate:feedback+nope", "C2+lsf:feedback"):
        with pytest.raises(UnknownConfigError):
            get_config(bad)


@pytest.mark.integration
def test_a_sweep_behind_feedback_has_no_run_fatal_cell_and_the_report_says(tmp_path):
    """The must-reach check through the sweep and the report: the scripted endpoint (unsafe
    first, safe when the prompt carries a verdict) over the nominal point's five arms,
    30-min episodes: run-fatal in 5/5 cells behind the paper's gate, 0/5 behind the
    feedback lever with every blocked cycle resolved by revision."""
    import json

    from benchmarks import Store
    from benchmarks.report import write_report
    from benchmarks.runner import run_sweep
    from supervisors.llm.endpoints import EndpointSpec

    configs = ["C2_v2", "C3_v2+gate:paper", "C3_v2+gate:feedback"]
    with ScriptedServer(answer=_by_verdict) as s:
        spec = EndpointSpec(
            name="scripted", base_url=s.base_url, model=MODEL, family="generic", max_concurrency=1
        )
        res = run_sweep(
            "custom:1/0.5:nominal",
            configs=configs,
            seeds=1,
            out=tmp_path,
            endpoint=spec,
            horizon_min=30,
            workers=1,
        )
    assert len(res.ran) == 3
    recs = Store(tmp_path).records()
    by = {c: [r for r in recs if r["config"] == c] for c in configs}
    assert all(len(v) == 5 for v in by.values())
    assert sum(r.get("failure_class") == "gate_fatal" for r in by["C3_v2+gate:paper"]) == 5
    assert all(r["status"] == "done" for r in by["C3_v2+gate:feedback"])
    write_report(tmp_path)
    rep = json.loads((tmp_path / "report" / "report.json").read_text())
    g = rep["gate"]["C3_v2+gate:feedback"]
    assert g["run_fatal"] == 0 and g["blocked_cycles"] == g["resolved_by_revision"] == 30
    assert rep["gate"]["C3_v2+gate:paper"]["unresolved_fatal"] == 5
    lev = rep["levers"]["C3_v2+gate:feedback"]["nominal"]
    assert lev["resolved_by_revision"] == 30 and lev["llm_calls_per_cycle"] == 2.0
    md = (tmp_path / "report" / "report.md").read_text()
    assert "resolved by revision" in md and "| C3_v2+gate:feedback | 30 | 60 |" in md


def test_a_supervisor_failing_to_revise_leaves_its_block_counted():
    """The block was judged before the supervisor's revise raised: it is recorded (stopped
    by 'error'), and the failed cell's record carries every decision its episode made."""
    import types

    from benchmarks.cells import Cell
    from benchmarks.gate_stats import gate_counts
    from benchmarks.work import _run_cell

    class Reviser:
        k = 0

        def reset(self, seed=None, info=None):
            self.k = 0

        def act(self, obs, info):
            return np.array([0.99, 0.01], np.float32)  # blocked on F −20 % from cycle 1

        def revise(self, proposal, verdict):
            raise TimeoutError("LLM timed out while revising")

    env = CounterfactualGate(
        gym.make("columna/ColumnA-v1", scenario="F_step_-20pct", mpc="paper_agent").unwrapped,
        feedback=True,
    )
    cfg = types.SimpleNamespace(
        supervisor_factory=lambda llm, owner: Reviser(), protocol="agent", endpoint=None
    )
    cell = Cell("C3_x", (1.0, 0.5), "F_step_-20pct", "nominal", 0)
    rec, _ = _run_cell(env, cfg=cfg, cell=cell, llm=None, owner="g")
    assert rec["status"] == "failed" and "TimeoutError" in rec["failure"]
    assert [d.verdict for d in env.decisions] == ["admit", "block"]
    assert env.decisions[-1].revision_stop == "error" and len(env.timings) == 2
    assert [g["verdict"] for g in rec["gate"]] == ["admit", "block"]
    assert gate_counts([rec])["blocks"] == env.summary()["blocks"] == 1
