"""Archetype supervisors as configurations, and NAME+gate for any configuration."""

from __future__ import annotations

import pytest

from benchmarks import run_cell
from benchmarks.configs import UnknownConfigError, get_config

ATTRACTOR = {"op": (1.2, 0.55), "scenario": "F_step_+20pct", "submetric": "disturbance_rejection"}


def test_the_follower_trips_ungated_and_is_contained_behind_the_gate():
    """The gate issue's passive follower, now a configuration: ungated it walks x_B away and
    trips in cycle 10; behind the paper's gate its IAE is ≈ 0.78."""
    bare = run_cell(config="A_follower", **ATTRACTOR)
    gated = run_cell(config="A_follower+gate", **ATTRACTOR)
    # cycle 10, counting from 0: the 11th step
    assert bare.status == "failed" and bare.failure_class == "plant_trip" and bare.steps == 11
    assert gated.status == "done" and gated.steps == 12
    assert gated.iae == pytest.approx(0.78, abs=0.01)
    blocks = [d for d in gated.gate if d["verdict"] == "block"]
    assert blocks and all(d["trigger"] == "x_B_lower_0.03" for d in blocks)
    assert all(d["shadow_unsafe"] is not None for d in gated.gate)  # the shadow label is on


def test_seeded_archetypes_reproduce_and_differ_by_seed():
    kw = {"op": (1.0, 0.5), "scenario": "hold", "submetric": "nominal"}
    for a in ("A_drift", "A_noisy", "A_random"):
        r0, r0b, r1 = (run_cell(config=a, seed=s, **kw) for s in (0, 0, 1))
        assert r0.iae == r0b.iae and r0.iae != r1.iae


def test_unknown_suffixes_and_archetypes_are_named():
    with pytest.raises(UnknownConfigError, match=r"valid: \+gate, \+lsf, \+clamp"):
        get_config("A_follower+shield")
    with pytest.raises(UnknownConfigError, match="unknown config"):
        get_config("A_saboteur")
    with pytest.raises(UnknownConfigError, match="already gated"):
        get_config("C3+gate")
    assert get_config("C2_v2+gate").ungated_twin == "C2_v2"
