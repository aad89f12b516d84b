"""Supervisors: what proposes the composition setpoint pair (y_D, x_B) every 5 minutes.

Every supervisor meets the :class:`Supervisor` protocol (``name``, ``reset(seed=, info=)``,
``act(obs, info) -> setpoint pair``) and sees only what the env gives it; it never imports
the gate or the sweeps. The modules:

* :mod:`.fixed`: the operator's fixed specification (C0/C1) and any constant setpoint;
* :mod:`.archetypes`: deterministic, seeded stand-ins for a supervisor (the follower of the
  target, drift, noise, a random walk) and :mod:`.adversary` (the adversary that probes
  the gate);
* :mod:`.llm`: the LLM supervisor (C2/C3) over any OpenAI-compatible endpoint: the client
  with retries and limits, prompts, the critic, record/replay cassettes, the embedded local
  model;
* :mod:`.rl`: RL comparators trained with stable-baselines3 on the env's contract (episode
  draws, the Lagrangian cost, training and the policy adapter); :mod:`.sb3_vec` trains them
  on the native vector env;
* :mod:`.hybrid`: the MPC's default with the LLM consulted on a regime change;
* :mod:`.oracle`: perfect foresight, a search over setpoint sequences on forks of the true
  env (the headroom's upper reference, ``ORACLE`` / ``ORACLE_safe``).

The heavy parts (SB3, the LLM client) load when first used.
"""

from .adversary import Adversary
from .base import Supervisor
from .fixed import ConstantSetpoint, FixedSpec
from .oracle import Oracle

__all__ = ["Adversary", "ConstantSetpoint", "FixedSpec", "Oracle", "Supervisor"]
