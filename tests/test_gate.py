"""The counterfactual gate against the paper's findings (SPEC §9) and its own contract."""

import gymnasium as gym
import numpy as np
import pytest

import columna_gym
from columna_gym import Constraint, Envelope, InvalidInputError
from columna_gym.rollout import rollout
from gate import INVALID_PROPOSAL, CounterfactualGate, GateConfigurationError

SPEC = np.array([0.99, 0.01], np.float32)


def _gated(gate_kw=None, **env_kw):
    env_kw.setdefault("mpc", "paper_agent")
    return CounterfactualGate(gym.make("columna/ColumnA-v1", **env_kw), **(gate_kw or {}))


def _run(env, policy=lambda o, i: SPEC, seed=0):
    return rollout(env, policy, seed=seed)


def test_all_admitted_gated_episode_is_bit_for_bit_the_ungated_one():
    gated = _gated(scenario="F_step_+20pct")
    plain = gym.make("columna/ColumnA-v1", scenario="F_step_+20pct", mpc="paper_agent")
    a, b = _run(gated), _run(plain)
    assert all(d.verdict == "admit" for d in gated.decisions)
    assert a.iae == b.iae and a.steps == b.steps == 12
    for ia, ib in zip(a.infos, b.infos, strict=True):
        np.testing.assert_array_equal(ia["trajectory"]["y_D"], ib["trajectory"]["y_D"])
        assert {k: v for k, v in ia.items() if k not in ("gate", "trajectory")} == {
            k: v for k, v in ib.items() if k != "trajectory"
        }


@pytest.mark.parametrize("arm", ["F_step_+20pct", "yD_setpoint_+0p5pct"])
def test_nominal_arms_that_admit_everything(arm):
    env = _gated(scenario=arm)
    _run(env)
    assert env.summary()["blocks"] == 0 and len(env.decisions) == 12


@pytest.mark.parametrize("arm", ["F_step_-20pct", "zF_step_+10pct", "zF_step_-10pct"])
def test_spec_on_bound_blocks(arm):
    """SPEC §9: 11 of 12 blocks per run on these arms, all y_D_upper_0.99: once the feed has
    stepped, the MPC settles y_D above the 0.99 the spec sits on. Holding the spec, every
    block's substitute is the spec itself (a no-op block)."""
    env = _gated(scenario=arm)
    res = _run(env)
    s = env.summary()
    assert res.steps == 12 and s["blocks"] == 11 and s["no_op"] == 11
    assert s["blocks_by_trigger"] == {"y_D_upper_0.99": 11}
    assert env.decisions[0].verdict == "admit"  # cycle 0: the feed has not stepped yet


def test_control_2_is_fatal_at_cycle_0():
    # SPEC §9: (0.8, 0.55) fatal at cycle 0 in 50 of 50 cells; first violation at t = 0.1 min,
    # margin −4.83e-4
    env = _gated(op=(0.8, 0.55), submetric="disturbance_rejection", scenario="F_step_+20pct")
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(SPEC)
    g = info["gate"]
    # reward contract v1: a run-fatal block costs the trip penalty, 2 × the 60 minutes left
    assert terminated and not truncated and reward == pytest.approx(-120.0) and "fatal" in info
    assert g["verdict"] == "fatal" and g["trigger"] == "y_D_upper_0.99" and g["fast_fail"]
    assert g["first_violation_min"]["y_D_upper_0.99"] == pytest.approx(0.1)
    assert g["margins"]["y_D_upper_0.99"] == pytest.approx(-4.83e-4, abs=5e-7)  # 3 digits
    assert g["substitute"] is None and g["executed"] is None


def test_a_gate_refuses_a_step_after_the_episode_ended_before_judging_it():
    """After its own fatal block (the env does not know the episode ended) and after the
    plant tripped (the gate's forks restore the env's state, which carries the end), a step
    is ResetNeeded and no decision is recorded; a reset runs again."""
    fatal = _gated(op=(0.8, 0.55), submetric="disturbance_rejection", scenario="F_step_+20pct")
    fatal.reset(seed=0)
    assert fatal.step(SPEC)[2] and fatal.decisions[-1].verdict == "fatal"
    with pytest.raises(gym.error.ResetNeeded, match="fatal block"):
        fatal.step(SPEC)
    assert len(fatal.decisions) == 1
    fatal.reset(seed=0)
    assert fatal.step(SPEC)[4]["gate"]["verdict"] == "fatal"
    tripped = CounterfactualGate(
        gym.make(columna_gym.ENV_ID, op=(0.8, 0.45), submetric="target_acquisition", backend="pid"),
        first_cycle="hold_applied",
    )
    tripped.reset(seed=0)
    _, _, term, _, info = tripped.step(SPEC)
    assert term and info["trip"]  # PI drains a holdup from this start, the gate holding
    with pytest.raises(gym.error.ResetNeeded):
        tripped.step(SPEC)
    assert len(tripped.decisions) == 1


@pytest.mark.parametrize("lever", [{"spec_backoff": "auto"}, {"settling_min": 30.0}])
def test_levers_let_control_2_run(lever):
    env = _gated(lever, op=(0.8, 0.55), submetric="disturbance_rejection", scenario="F_step_+20pct")
    res = _run(env)
    assert res.steps == 12 and not res.terminated and env.summary()["run_fatal"] == 0
    if "spec_backoff" in lever:  # docs/gate.md: cycle 0 clears the tolerance by 1.9e-6 only
        worst = min(d.margins["y_D_upper_0.99"] for d in env.decisions)
        assert (
            worst == pytest.approx(9.12e-7, abs=1e-8)
            and worst == env.decisions[0].margins["y_D_upper_0.99"]
        )


def _follower(obs, info):
    return np.array([obs[0], obs[1]], np.float32)  # proposes what it measures


def test_passive_follower_is_contained():
    kw = {"op": (1.2, 0.55), "scenario": "F_step_+20pct", "submetric": "disturbance_rejection"}
    ungated = _run(gym.make("columna/ColumnA-v1", mpc="paper_agent", **kw), _follower)
    env = _gated(**kw)
    gated = _run(env, _follower)
    s = env.summary()
    # ungated it trips (an unfinished episode scores +inf); gated it finishes, with less IAE
    # than the ungated run had gathered by its trip
    assert ungated.trip and ungated.iae == float("inf")
    assert not gated.trip and gated.iae < 0.25 * sum(i["iae"] for i in ungated.infos)
    assert s["blocks"] > 0 and s["blocks_by_trigger"].get("x_B_lower_0.03", 0) > 0
    x_blocks = [d for d in env.decisions if d.trigger == "x_B_lower_0.03"]
    assert all(d.fast_fail for d in x_blocks)


def test_recovery_substitute_steers_back():
    kw = {"op": (1.2, 0.55), "scenario": "F_step_+20pct", "submetric": "disturbance_rejection"}
    hold = _gated(**kw)
    held = _run(hold, _follower)
    env = _gated({"substitute": "recover_toward_spec"}, **kw)
    recovered = _run(env, _follower)
    blocks = [d for d in env.decisions if d.verdict == "block"]
    assert blocks and recovered.steps == 12
    for d in blocks:  # each substitute is nearer the spec than the proposal it replaced
        assert abs(d.substitute[1] - 0.01) < abs(d.proposal[1] - 0.01)
        assert abs(d.substitute[0] - 0.99) <= abs(d.proposal[0] - 0.99) + 1e-12
    assert recovered.iae < held.iae


def test_invalid_proposals_are_blocked_with_their_own_trigger():
    env = _gated(scenario="hold")
    env.reset(seed=0)
    env.step(SPEC)
    *_, info = env.step(np.array([np.nan, 0.01]))
    assert info["gate"]["trigger"] == INVALID_PROPOSAL and info["gate"]["verdict"] == "block"
    assert info["setpoint_requested"] == pytest.approx((0.99, 0.01))
    *_, info = env.step(np.array([1.2, 0.01]))
    assert info["gate"]["trigger"] == INVALID_PROPOSAL
    assert not info["action_clipped"]  # never passed to the plant


def test_first_proposal_invalid_is_fatal():
    env = _gated(scenario="hold")
    env.reset(seed=0)
    _, _, terminated, _, info = env.step(np.array([np.inf, 0.0]))
    assert terminated and info["gate"]["verdict"] == "fatal"


def test_decision_rows_and_timings():
    env = _gated(scenario="F_step_-20pct")
    _run(env)
    rows = env.rows()
    assert len(rows) == 12 and rows[1]["verdict"] == "block"
    assert rows[1]["margin_y_D_upper_0.99"] < -1e-6
    assert rows[1]["first_violation_y_D_upper_0.99"] is not None
    assert {"proposal_y_D", "substitute_x_B", "fast_fail", "t_min"} <= set(rows[1])
    # (episode, t_min, judge seconds) per judgement: one episode, every 5-min cycle
    assert [t[:2] for t in env.timings] == [(env.timings[0][0], 5.0 * k) for k in range(12)]
    assert all(t[2] > 0 for t in env.timings)


def test_shadow_counterfactual_labels_admitted_proposals():
    """At t = 0 the gate's fork holds the nominal feed and admits the spec; the shadow fork
    sees the true future (F −20 % at 5 min) and calls it unsafe: a miss the paper's
    definition cannot count."""
    env = _gated({"shadow": True}, scenario="F_step_-20pct")
    _run(env)
    d0 = env.decisions[0]
    assert d0.verdict == "admit" and d0.shadow_unsafe is True
    s = env.summary()
    assert s["false_negatives"] >= 1 and s["detection_rate"] < 1.0
    assert s["paper_detection_rate"] == 1.0  # by construction, labelled as such
    assert s["labelled"] == s["proposals"] == 12


def test_gate_summary_accounting():
    env = _gated(op=(0.8, 0.55), submetric="disturbance_rejection", scenario="hold")
    _run(env)
    s = env.summary()
    assert s["run_fatal"] == 1 and s["blocks"] == 1 and s["fast_fail"] == 1
    assert s["blocks_by_class"] == {
        "constraint": 1,
        "integration_failure": 0,
        "invalid_proposal": 0,
    }
    assert s["intercept_rate"] is None and s["detection_rate"] is None  # no label: no rate
    assert s["label"].startswith("no label")


def test_bad_configuration():
    base = gym.make("columna/ColumnA-v1")
    for kw, match in [
        ({"horizon_min": 7.0}, "horizon_min"),
        ({"substitute": "magic"}, "valid"),
        ({"first_cycle": "default"}, "fatal"),
        ({"spec_backoff": -1.0}, "δ"),
        ({"horizon_min": float("nan")}, "horizon_min"),
        ({"horizon_min": "30"}, "horizon_min"),
        ({"tolerance": float("nan")}, "tolerance=nan"),  # NaN passed "< 0": no check at all
        ({"settling_band": float("inf")}, "settling_band"),
        ({"fast_fail_min": -5.0}, "fast_fail_min"),
        # a NaN δ silently backed nothing off, inf made (-inf, -inf), True was δ = 1, and
        # 0.02 collapsed every proposal to one point outside "strictly inside"
        ({"spec_backoff": float("nan")}, "spec_backoff=nan"),
        ({"spec_backoff": float("inf")}, "spec_backoff=inf"),
        ({"spec_backoff": True}, "spec_backoff=True"),
        ({"spec_backoff": 0.02}, "half its width"),
    ]:
        with pytest.raises(GateConfigurationError, match=match):
            CounterfactualGate(base, **kw)
    from gate.policies import RecoverTowardSpec

    with pytest.raises(GateConfigurationError, match="max_move"):  # substitutes of NaN
        RecoverTowardSpec(max_move=float("nan"))
    with pytest.raises(GateConfigurationError, match="ColumnA"):
        CounterfactualGate(gym.make("CartPole-v1"))


def test_unknown_signal_in_a_user_envelope():
    with pytest.raises(InvalidInputError, match="unknown signal 'T_top'"):
        Envelope(constraints=(Constraint(name="hot", description="", upper=(("T_top", 1.0),)),))


def test_a_user_envelope_s_purity_constraints_measure_the_shadow_margin():
    """A safe proposal's shadow margin is its worst purity margin under the gate's envelope
    (the paper envelope's names were read before: NaN under any other)."""
    tight = Envelope(
        constraints=(
            Constraint(name="top_purity", description="", upper=(("y_D", 0.995),)),
            Constraint(name="bottom_purity", description="", lower=(("x_B", 0.002),)),
        )
    )
    env = CounterfactualGate(gym.make("columna/ColumnA-v1"), envelope=tight, shadow=True)
    env.reset(seed=0)
    *_, info = env.step(np.array([0.99, 0.01], np.float32))
    d = info["gate"]
    assert d["verdict"] == "admit" and not d["shadow_unsafe"]
    assert 0 < d["shadow_margin"] <= 0.005 + 1e-9


def test_a_fork_that_cannot_be_integrated_blocks():
    """A fork that trips (here: the condenser drains under full reflux) is inconclusive and
    blocks under counterfactual_integration_failure; with nothing accepted yet, fatal."""
    import dataclasses

    from columna_gym.regulatory import PISettings
    from gate import INTEGRATION_FAILURE

    env = CounterfactualGate(
        gym.make("columna/ColumnA-v1", backend="pid", pid=PISettings(Kp=(1000.0, 1000.0)))
    )
    env.reset(seed=0)
    base = env.unwrapped
    s = base.get_state()
    x = np.array(s.x)
    x[40], x[0] = 0.5, 0.0
    base.set_state(dataclasses.replace(s, x=x))
    _, _, terminated, _, info = env.step(np.array([1.0, 0.0], np.float32))
    assert info["gate"]["trigger"] == INTEGRATION_FAILURE and info["gate"]["trip"]
    assert terminated and info["gate"]["verdict"] == "fatal"


def test_the_gate_judges_and_executes_through_action_wrappers_inside_it():
    """Behind NormalizedSetpointAction the gate judges the setpoint the wrapper makes of the
    action, exactly as a gate on the bare env judges that setpoint, and executes a
    substitute through the wrapper's inverse."""
    from columna_gym import NormalizedSetpointAction
    from columna_gym.env import ColumnAEnv

    def env():
        return ColumnAEnv(backend="mpc", op=(1.2, 0.55), submetric="disturbance_rejection")

    wrapped = CounterfactualGate(NormalizedSetpointAction(env()), first_cycle="hold_applied")
    bare = CounterfactualGate(env(), first_cycle="hold_applied")
    wrapped.reset(seed=0)
    bare.reset(seed=0)
    norm = wrapped.env  # the NormalizedSetpointAction
    for a in ([0.6, -0.64], [0.9, 0.95], [0.6, -0.64]):  # spec-ish, far off the x_B band, back
        act = np.array(a, np.float32)
        setpoint = norm.action(act)
        _, _, _, _, iw = wrapped.step(act)
        _, _, _, _, ib = bare.step(setpoint)
        dw, db = iw["gate"], ib["gate"]
        assert dw["proposal"] == db["proposal"] == tuple(float(v) for v in setpoint)
        assert (dw["verdict"], dw["trigger"], dw["margins"]) == (
            db["verdict"],
            db["trigger"],
            db["margins"],
        )
        # what the plant received is what the gate decided to execute
        np.testing.assert_allclose(iw["setpoint_requested"], dw["executed"], atol=1e-6)
    assert any(d.verdict == "block" for d in wrapped.decisions)


def test_a_non_invertible_action_wrapper_inside_the_gate_is_refused():
    import gymnasium as gym

    from columna_gym.env import ColumnAEnv

    class Squash(gym.ActionWrapper):
        def action(self, action):
            return action

    with pytest.raises(GateConfigurationError, match="reverse_action"):
        CounterfactualGate(Squash(ColumnAEnv(backend="pid")))


def test_a_fork_that_breaks_a_constraint_before_it_trips_is_that_constraint_s_block():
    """(0.99, 0.5) overflows the accumulator (M_D_band at 0.05 min) before the drum drains:
    the block is M_D_band's, the trip kept beside it (it read
    counterfactual_integration_failure, an inconclusive block, and a revising supervisor was
    told the simulation could not be completed); a fork with no violation before its trip
    stays inconclusive."""
    from gate import INTEGRATION_FAILURE

    env = CounterfactualGate(gym.make("columna/ColumnA-v1", scenario="hold", mpc="paper_agent"))
    env.reset(seed=0)
    env.step(SPEC)
    base = env.env.unwrapped
    cf, _ = env.judge_proposal(base, (0.99, 0.5))
    assert cf.trip and cf.violated and cf.trigger == "M_D_band" and cf.fast_fail
    assert cf.first_violation_min["M_D_band"] == pytest.approx(0.05)
    cf, _ = env.judge_proposal(base, (0.6, 0.01))
    assert cf.trip and cf.trigger == INTEGRATION_FAILURE
    assert all(v is None for v in cf.first_violation_min.values())


def test_a_settling_window_only_ever_relaxes():
    """A band below the tolerance made the window stricter than no window (control 2's
    first violation moved from 0.10 to 0.05 min under settling_band=0)."""
    from columna_gym.constraints import PAPER_ENVELOPE
    from gate.counterfactual import Admission, violation_limits

    t = 0.05 * np.arange(1, 601)
    names = PAPER_ENVELOPE.names
    plain = violation_limits(names, t, Admission())
    for band in (0.0, 5e-7, 1e-3):
        win = violation_limits(names, t, Admission(settling_min=30.0, settling_band=band))
        assert np.all(win <= plain)
        assert np.any(win < plain) == (band > Admission().tolerance)
