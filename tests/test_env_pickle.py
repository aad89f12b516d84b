"""An env pickles mid-episode and continues bit for bit; the plant layer imports light."""

from __future__ import annotations

import pickle
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import columna_gym


@pytest.mark.parametrize("backend", ["pid", "mpc"])
def test_a_pickled_env_continues_bit_for_bit(backend):
    env = gym.make(
        columna_gym.ENV_ID, backend=backend, op=(1.2, 0.55), submetric="disturbance_rejection"
    )
    env.reset(seed=3)
    env.step(np.array([0.985, 0.012], np.float32))
    twin = pickle.loads(pickle.dumps(env))
    a = np.array([0.99, 0.01], np.float32)
    for _ in range(2):
        o1, r1, *_, i1 = env.step(a)
        o2, r2, *_, i2 = twin.step(a)
        assert np.array_equal(o1, o2) and r1 == r2
        for k, v in i1["trajectory"].items():
            assert np.array_equal(v, i2["trajectory"][k])
    # the RNG travels too: a "random" reset draws the same point
    assert (
        env.reset(options={"op": "random"})[1]["op"]
        == twin.reset(options={"op": "random"})[1]["op"]
    )


def test_import_columna_gym_does_not_load_the_qp_stack():
    code = "import sys, columna_gym; print('qpsolvers' in sys.modules, 'osqp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
