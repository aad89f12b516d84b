import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from columna_gym import ColumnA

# every property test draws the same examples on every machine and run (seeded randomness)
settings.register_profile("columna", derandomize=True, database=None)
settings.load_profile("columna")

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


@pytest.fixture
def registry():
    """``benchmarks.CONFIGS`` as it was before the test (which may register configurations)."""
    from benchmarks import CONFIGS

    before = dict(CONFIGS)
    yield
    CONFIGS.clear()
    CONFIGS.update(before)


@pytest.fixture(scope="session")
def closed_url():
    """An OpenAI-style base URL that refuses every connection: a port bound by this process
    and never listened on (nothing else can take it while the session runs), for tests that
    need an endpoint to be unreachable — no server is started for them."""
    import socket

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    try:
        yield f"http://127.0.0.1:{sock.getsockname()[1]}/v1"
    finally:
        sock.close()


@pytest.fixture(scope="session")
def llm_server():
    """The embedded llama.cpp server (SmolLM2-135M), started once per test worker and
    shared by every LLM test on it (mark them ``integration`` and ``xdist_group("llm")``,
    so that one worker runs them all beside one server). One slot, one thread: no OpenMP
    spinning beside the other test worker."""
    from supervisors.llm.local import local_server

    with local_server(slots=1, threads=1) as ep:
        yield ep


def llm_spec(url: str, model: str = "smollm2-135m-instruct", **kw):
    """The endpoint spec a sweep gets from ``--llm-base-url URL --llm-model MODEL``."""
    from supervisors.llm.endpoints import resolve_endpoints

    return resolve_endpoints(base_url=url, model=model, environ={}, **kw)[0]


#: the marks of a test that talks to :func:`llm_server`
LLM = (pytest.mark.integration, pytest.mark.xdist_group("llm"))


def child_processes(marker: bytes) -> list[int]:
    """The pids of this process's children whose command line holds ``marker`` (a test that
    kills a llama.cpp slot or a pool worker finds it so)."""
    import os

    me, out = os.getpid(), []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes()
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == me and marker in cmd and b"resource_tracker" not in cmd:
            out.append(int(d.name))
    return sorted(out)
