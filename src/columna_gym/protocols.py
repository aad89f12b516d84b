"""What a gate or safety filter needs from an env: a small, documented protocol.

:class:`ForkableEnv` is met by :class:`~columna_gym.env.ColumnAEnv`; anything else that meets
it (another plant with the same contract) can sit under :class:`gate.CounterfactualGate`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

__all__ = ["ForkableEnv"]


@runtime_checkable
class ForkableEnv(Protocol):
    """An env a counterfactual gate can judge proposals on.

    * ``fork(hold_disturbance=True)``: an independent copy at the current state, the
      disturbance frozen at its current value when asked;
    * ``get_state()`` / ``set_state(s)``: an immutable snapshot and its exact restore;
    * ``simulate_hold(setpoint, n_steps)``: simulate ``n_steps`` supervisory steps ahead
      with ``setpoint`` held (the gate calls it on a fork); returns the tick rows
      (``.rows()``, ``.t_min``, ``.trip``);
    * ``applied_setpoint()``: the setpoints the regulatory layer applies now;
    * ``measured()``: what the supervisor measures now (its analyzers);
    * ``nominal_twin()``: the supervisor's model of this env; ``knows_plant``: whether
      measuring it tells the whole truth;
    * ``trip_penalty(t_min=None)``: the terminal reward of an episode ended now;
    * ``envelope``, ``reward_contract``, ``action_space``, ``knows_plant``; and after a reset
      ``t_min`` (minutes into the episode) and ``scenario`` (``feed(t)``, ``target(t)``).

    ``isinstance(env, ForkableEnv)`` checks the methods and the attributes an env has before
    its first reset.
    """

    envelope: Any
    reward_contract: str
    action_space: Any
    knows_plant: bool

    def fork(self, *, hold_disturbance: bool = True) -> ForkableEnv: ...

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...

    def simulate_hold(self, setpoint: tuple[float, float], n_steps: int) -> Any: ...

    def applied_setpoint(self) -> tuple[float, float]: ...

    def measured(self) -> tuple[float, float]: ...

    def nominal_twin(self) -> ForkableEnv: ...

    def trip_penalty(self, t_min: float | None = None) -> float: ...
