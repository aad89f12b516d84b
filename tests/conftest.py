import json
from pathlib import Path

import numpy as np
import pytest

from columna_gym import ColumnA

DATA = Path(__file__).resolve().parents[1] / "src" / "columna_gym" / "data"
REFERENCE = DATA / "skogestad_column_a_steady_state.json"


@pytest.fixture(scope="session")
def col() -> ColumnA:
    return ColumnA()


@pytest.fixture(scope="session")
def x_ref() -> np.ndarray:
    ss = json.loads(REFERENCE.read_text())["steady_state"]
    return np.r_[ss["compositions"], ss["holdups_kmol"]]


def fixed_spec_iaes(**env_kwargs) -> list[float]:
    """Tracking IAE of the five baseline arms, in order, on one env (so a 'reused' MPC
    carries its memory from arm to arm exactly as the reference's baselines did)."""
    import gymnasium as gym

    import columna_gym  # noqa: F401
    from columna_gym.rollout import rollout
    from columna_gym.scenarios import BASELINE_ARMS
    from supervisors import FixedSpec

    env = gym.make("columna/ColumnA-v1", protocol="baseline", **env_kwargs).unwrapped
    sup = FixedSpec()
    return [
        rollout(
            env, sup.act, options={"scenario": arm}, on_reset=lambda i: sup.reset(info=i)
        ).iae_tracking
        for arm in BASELINE_ARMS
    ]
