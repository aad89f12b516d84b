"""The operator's spec and the nominal point are defined once (columna_gym.spec)."""

from __future__ import annotations

import inspect

from columna_gym import spec
from columna_gym.column import ColumnA
from columna_gym.env import ColumnAEnv
from columna_gym.operating_points import SPEC_TARGET, grid_points
from columna_gym.scenarios import SPEC, build_scenario, default_horizon_min
from supervisors.fixed import ConstantSetpoint


def test_every_consumer_takes_the_one_definition():
    assert SPEC is spec.SPEC and SPEC_TARGET is spec.SPEC
    assert grid_points()[0] is spec.NOMINAL_OP
    assert inspect.signature(ColumnA.pre_stage).parameters["target"].default is spec.SPEC
    assert inspect.signature(ConstantSetpoint).parameters["setpoint"].default is spec.SPEC
    assert inspect.signature(ColumnAEnv).parameters["op"].default is spec.NOMINAL_OP
    assert build_scenario("hold").target(0.0) is spec.SPEC


def test_one_tolerance_decides_the_nominal_point():
    assert spec.is_nominal((1.0 + 5e-7, 0.5 - 5e-7))
    assert not spec.is_nominal((1.0 + 2e-6, 0.5))
    # the env, the scenarios and the suites agree on it
    near = (1.0 + 5e-7, 0.5)
    assert default_horizon_min(near, "baseline") == 60.0
    assert ColumnAEnv(backend="pid", op=near).reset(seed=0)[1]["submetric"] == "nominal"
