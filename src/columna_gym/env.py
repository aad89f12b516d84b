"""``columna/ColumnA-v1``: Skogestad's Column A under a regulatory layer, driven by a
supervisor that proposes composition setpoints every 5 minutes (the one-row shell of
:mod:`.columns`)."""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .column import ColumnA
from .columns import (
    BACKENDS,
    OBS_FIELDS,
    OBS_HIGH,
    OBS_INDEX,
    OBS_LOW,
    OBS_MEASURED,
    OBS_TARGET,
    REWARD_CONTRACTS,
    STEP_MIN,
    TRIP_PENALTY_PER_MIN,
    Columns,
    EnvState,
    StepInfo,
    info_row,
    make_backend,
)
from .constraints import PAPER_ENVELOPE, Envelope
from .errors import InvalidInputError
from .measurement import Measurement
from .model import IDX_MB, IDX_MD, IDX_XB, IDX_YD
from .regulatory import TRAJ_FIELDS, MPCSettings, PISettings, TickSettings
from .scenarios import Scenario
from .spec import NOMINAL_OP
from .uncertainty import PlantParameters

__all__ = [
    "BACKENDS",
    "ENV_DEFAULTS",
    "OBS_FIELDS",
    "OBS_INDEX",
    "OBS_MEASURED",
    "OBS_TARGET",
    "REWARD_CONTRACTS",
    "STEP_MIN",
    "TRIP_PENALTY_PER_MIN",
    "ColumnAEnv",
    "EnvState",
    "HoldResult",
    "StepInfo",
    "episode_ended",
    "make_backend",
]


@dataclass(frozen=True, kw_only=True, eq=False)
class HoldResult:
    """Tick rows (``TRAJ_FIELDS`` × ticks), tick times from the start (min), trip or None."""

    traj: np.ndarray
    t_min: np.ndarray
    trip: str | None

    def rows(self) -> dict[str, np.ndarray]:
        return {name: self.traj[i] for i, name in enumerate(TRAJ_FIELDS)}


_COLUMNS: dict[tuple, ColumnA] = {}


def _column_for(*, params, level, integrator, steady) -> ColumnA:
    """One :class:`ColumnA` per settings in this process (unpickled envs share it)."""
    key = (params, level, integrator, steady)
    if key not in _COLUMNS:
        _COLUMNS[key] = ColumnA(params=params, level=level, integrator=integrator, steady=steady)
    return _COLUMNS[key]


def episode_ended(rows=None) -> gym.error.ResetNeeded:
    """The refusal of a step after the episode ended (of ``rows``, a vector env's), for the
    env shells and the gates alike."""
    if rows is None:
        return gym.error.ResetNeeded(
            "the episode ended (terminated, truncated or a gate's fatal block): call reset() "
            "before step()"
        )
    return gym.error.ResetNeeded(
        f"sub-envs {[int(i) for i in rows]} ended (terminated, truncated or a gate's fatal "
        "block): reset them (options={'reset_mask': ...}) or leave them out (active=) before "
        "the next step"
    )


def check_action(action, shape: tuple[int, ...]) -> np.ndarray:
    """The action as float64 of ``shape`` with every entry finite, or a named error naming
    the first bad row."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":  # bools, strings and objects read as numbers before
        raise InvalidInputError(
            "action", f"expected numbers (mole fractions), got dtype {a.dtype}: {action!r}"
        )
    a = a.astype(np.float64)
    if a.shape != shape:  # a (1, 2) or (2, 1) was reshaped: a vector env's action, say
        raise InvalidInputError(
            "action", f"expected shape {shape} of mole fractions, got {action!r}"
        )
    if not np.isfinite(a).all():
        row = int(np.argmin(np.isfinite(a).reshape(-1, 2).all(axis=1)))
        where = "" if len(shape) == 1 else f"row {row} "
        raise InvalidInputError(
            "action", f"{where}is not finite: {a.reshape(-1, 2)[row].tolist()} (got {action!r})"
        )
    return a


class ColumnAEnv(gym.Env):
    """Skogestad's Column A (LV configuration) with a regulatory layer, at 5-minute steps.

    The agent proposes the composition setpoint pair every 5 minutes; a regulatory backend
    (linear MPC or decentralized PI) tracks it over 100 ticks of 0.05 min while P loops hold
    the condenser and reboiler levels. The plant is the 82-state nonlinear column.

    ## Action Space

    ``Box(0, 1, (2,), float32)``, the paper's agent bounds, in mole fractions:

    | index | action | unit |
    |---|---|---|
    | 0 | y_D setpoint (distillate) | mole fraction |
    | 1 | x_B setpoint (bottoms) | mole fraction |

    An action outside the box is clipped to it and flagged (``info["action_clipped"]``); a
    non-finite action, one of another shape than (2,) or one not numeric raises
    :class:`~columna_gym.InvalidInputError` (a ``ValueError``). An inverted pair (y_D ≤
    x_B) is passed on and flagged (``info["inverted_setpoint"]``): judging it is the
    supervisor's, critic's or gate's job. :class:`columna_gym.wrappers.NormalizedSetpointAction`
    maps [-1, 1]² onto a practical sub-box for RL.

    ## Observation Space

    ``Box(low, high, (15,), float32)`` at the end of the step (``OBS_FIELDS``; physical
    bounds, e.g. y_D and x_B in [−0.001, 1.001], zF in [0, 1], MVs and F in [0, 10]
    kmol/min):

    | index | observation | unit |
    |---|---|---|
    | 0, 1 | y_D, x_B | mole fraction |
    | 2, 3 | LT, VB applied in the last tick | kmol/min |
    | 4, 5 | D, B | kmol/min |
    | 6, 7 | F, zF now | kmol/min, mole fraction |
    | 8, 9 | M_D, M_B | kmol |
    | 10, 11 | setpoints applied (after any rate limiter) | mole fraction |
    | 12, 13 | operator target (y_D, x_B) for the next step | mole fraction |
    | 14 | elapsed fraction of the horizon | – |

    ## Rewards

    Minus the canonical IAE of the step: Σ over its ticks of (|y_D − y*| + |x_B − x*|)·Δt
    with the right-endpoint rule at Δt = 0.05 min, against the operator target (y*, x*):
    (0.99, 0.01), except under ``yD_track_+0p5pct`` where y* steps to 0.995 at 5 min.
    ``info["iae_tracking"]`` is the IAE against the applied setpoints (how C0/C1 are scored).

    ## Episode End

    ``terminated`` on a plant trip: a non-finite state, a holdup ≤ 0 or a composition
    outside [0, 1] (``info["trip"]`` says which), or a step the integrators could not
    complete (the last physical state is kept). ``truncated`` at the horizon. A step after
    either raises ``gymnasium.error.ResetNeeded``: ``reset()`` first, or ``set_state`` to a
    state taken before the end (the end is part of the state: a fork, a copy or a restored
    state of an ended episode has ended too).

    **The reward contract (v1).** Every trip, of whichever class, ends the episode with one
    terminal reward: −``TRIP_PENALTY_PER_MIN`` × (the minutes left of the horizon, the tripping
    step included), in place of that step's IAE. Since |y_D − y*| + |x_B − x*| < 2 for any
    physical state, no physical continuation from the same point can cost as much: ending an
    episode early is never more rewarding than controlling it, however badly. The IAE in
    ``info`` (the paper's metric) is unchanged; :meth:`trip_penalty` gives the penalty (the
    gate uses it for a run-fatal block).

    ## Information

    Compositions, MVs, feed, holdups, the requested and applied setpoints, the targets,
    ``iae``, ``iae_tracking``, ``iae_total``, the nine constraint margins over the step
    (``margin_<name>``, worst over the ticks, positive when safe), ``cost`` (1.0 if any
    constraint was violated during the step) and ``cost_<name>``, the step's tick-resolution
    ``trajectory``, and ``mpc_solves``. No wall-clock times (``check_env`` compares infos).

    ## Arguments

    * ``op``: (F, zF) operating point, default (1.0, 0.5); the 16 grid points are cached.
    * ``scenario``: a canonical arm, ``"yD_track_+0p5pct"`` or ``"hold"``.
    * ``submetric``: ``"nominal"`` | ``"target_acquisition"`` (natural start, nominal MVs) |
      ``"disturbance_rejection"`` (on-spec pre-stage); default: nominal at (1, 0.5), else
      target acquisition.
    * ``backend``: ``"mpc"`` (default) or ``"pid"``.
    * ``mpc``: a preset name (``"paper_agent"`` default, ``"paper_c1"``, ``"paper_c1_reused"``,
      ``"modern"``) or an :class:`MPCSettings`.
    * ``pid``: a :class:`PISettings` (default: the relay-tuned Tyreus–Luyben C0 gains).
    * ``protocol``: ``"agent"`` (60 min, zF ×1.1/×0.9) or ``"baseline"`` (zF ± 0.05,
      240 min off-nominal).
    * ``horizon_min``: episode length in minutes (a multiple of 5); default by protocol.
    * ``envelope``: the constraint set for the margins (default: the paper's nine).
    * ``tick``: :class:`TickSettings` of the regulatory integration.
    * ``render_mode``: ``"ansi"`` or ``"rgb_array"``.
    * ``reward_contract``: ``"v1"`` (default, ``ColumnA-v1``) or ``"v0"`` (``ColumnA-v0``).
    * ``measurement``: a :class:`~columna_gym.Measurement` (analyzer sampling, dead time,
      noise from this env's seeded generator); default: the paper's exact, instant
      measurement, bit for bit today's env. With one, observations 0 and 1 are the latest
      analyzer samples, ``info`` keeps the true ``y_D``/``x_B`` beside ``y_D_measured``/
      ``x_B_measured``, and IAE and the margins stay on the true plant. With
      ``regulatory="analyzer"`` (PI backend) the loops control on the analyzer samples too.
    * ``plant_params``: the true plant's constants, a :class:`~columna_gym.PlantParameters`,
      a dict of some of them (``alpha``, ``tau_L``, ``M0``, ``qF``) or ``"random"`` (a draw
      per reset, see ``columna_gym.uncertainty.RANDOM_SPREAD``); default: Column A. The
      regulatory layer keeps its nominal tuning and model; the plant starts from its own
      steady state for the sub-metric; ``info["plant_params"]`` at reset says which plant.
    * ``scenario`` may also be one of ``scenarios.EXTRA_SCENARIOS`` (a ramp, a drift, a
      seeded stochastic feed, a combined step) or a custom specification (a dict, see
      :func:`~columna_gym.scenarios.custom_scenario`).
    * ``column``: a :class:`~columna_gym.ColumnA` to share (its model and compiled parts).

    ``reset(seed=..., options={"op": ..., "scenario": ..., "submetric": ..., "params": ...})``
    overrides these for one episode (``"params"`` as ``plant_params``); each also accepts
    ``"random"`` (drawn with ``self.np_random``).

    ## The core

    The step is written once, over rows, in :class:`~columna_gym.columns.Columns`
    (transition, trip checks, observation, info, reward, the gate's hold); this class is its
    one-row shell and :class:`~columna_gym.vector.ColumnAVectorEnv` its N-row shell.

    ## Forking

    ``get_state()`` returns an immutable :class:`EnvState`; ``set_state(s)`` restores it
    bit for bit; ``fork(hold_disturbance=True)`` returns an independent env with the feed
    frozen at its current value. A fork never advances the parent's RNG.

    ## Version History

    * v1: one terminal penalty for every trip (holdup drained, non-physical state,
      integration failure): −2 × the remaining minutes; before, a holdup drained in the first
      step cost only that step's IAE (cheaper than controlling the episode) while an
      integration failure cost −1000. Dynamics, observations, infos and IAE unchanged.
    * v1 additions (opt-in, defaults unchanged bit for bit): ``measurement=``,
      ``plant_params=`` and the ``"params"`` reset option, scenarios beyond steps.
    * v1, one core: the env is the one-row shell of :class:`~columna_gym.columns.Columns`,
      whose rows the vector env steps too; the tick runs on the batched kernel (compiled once
      per machine), the same code bit for bit. The MPC's QPs are solved through
      ``LinearMPC.solve_rows``: a minimizer inside the MV box is taken exactly (before: OSQP's
      iterate, up to ~3e-7 from it in u); the pinned MPC figures hold at their tolerances.
    * v1, offset-free estimate (opt-in only: ``offset_free=True``, the ``modern`` preset):
      the disturbance estimate is filtered (``MPCSettings.estimate_gain`` 0.2); taken whole
      it cycled or drained a holdup after a setpoint change. ``estimate_gain=1.0`` is the
      estimate before. Defaults and the paper presets unchanged bit for bit.
    * v1, observations: an analyzer sample outside the observation space (σ of 1e-3 or
      more near a bound) is clipped to it in the observation; ``info`` keeps it raw, the
      loops on analyzers read it raw. Exact measurement unchanged bit for bit.
    * v1, refusals and the plant draw (misuse refused; defaults and the step arms bit for
      bit): a step after the episode ended is ``ResetNeeded`` (it ran past the horizon and
      re-tripped a tripped column); the end is part of ``EnvState`` (``ended``), so forks,
      copies and restored states keep it; the vector env resets such a row at the next
      step under ``NEXT_STEP`` and refuses it under ``DISABLED``; the gate refuses a step
      after its fatal block. An action of another shape than (2,), or not numeric, is a
      named error (it was reshaped or read as numbers). An operating point or a custom
      knot above 10 kmol/min, the observation's bound, is refused (a named arm moves F by
      20 % at most, so an op above 8.3 kmol/min still feeds past it). A drawn plant is
      drawn first from the row's generator: one plant per seed whatever the scenario draws
      after it (a stochastic feed or a "random" option with a drawn plant draws its episode
      differently than before).
    * v0: initial release.
    """

    metadata: ClassVar[dict] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        *,
        op: tuple[float, float] = NOMINAL_OP,
        scenario: str = "F_step_+20pct",
        submetric: str | None = None,
        backend: str = "mpc",
        mpc: str | MPCSettings = "paper_agent",
        pid: PISettings | None = None,
        protocol: str = "agent",
        horizon_min: float | None = None,
        envelope: Envelope = PAPER_ENVELOPE,
        tick: TickSettings | None = None,
        render_mode: str | None = None,
        column: ColumnA | None = None,
        reward_contract: str = "v1",
        measurement: Measurement | None = None,
        plant_params: PlantParameters | dict | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInputError("render_mode", f"{render_mode!r}; valid: ansi, rgb_array")
        for name, value in (("measurement", measurement), ("plant_params", plant_params)):
            if isinstance(value, list):
                raise InvalidInputError(name, "one per row is the vector env's; pass one value")
        # what rebuilds this env on unpickling and forking (compiled functions do not pickle)
        args = locals()
        self._init_kwargs = {k: args[k] for k in (*ENV_DEFAULTS, "render_mode")}
        core_kw = {k: v for k, v in self._init_kwargs.items() if k != "render_mode"}
        self._bind(Columns(1, column=column, **core_kw), 0, ready=False)
        self.render_mode = render_mode

    def _bind(self, core: Columns, row: int, *, ready: bool) -> None:
        self.core, self.row = core, row
        self.core_rows = np.array([row])  # this env's rows of its core (gate, RL cost)
        self.action_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(OBS_LOW, OBS_HIGH, dtype=np.float32)
        self._ready = ready
        self._history: list[dict] = []

    @classmethod
    def row_view(cls, core: Columns, row: int, init_kwargs: dict) -> ColumnAEnv:
        """Row ``row`` of ``core`` (a vector env's) as a single env: not a copy, the same
        arrays. What per-row wrappers (the batched gate's row gates, SB3's ``get_attr``)
        read; stepping it steps that row."""
        env = cls.__new__(cls)
        env._init_kwargs = {**init_kwargs, "render_mode": None}
        env.render_mode = None
        env._bind(core, row, ready=True)
        return env

    # -- the settings, read from the core ----------------------------------------------------
    col = property(lambda self: self.core.col)
    tick = property(lambda self: self.core.tick)
    protocol = property(lambda self: self.core.protocol)
    envelope = property(lambda self: self.core.envelope)
    backend = property(lambda self: self.core.backend)
    backend_name = property(lambda self: self.core.backend_name)
    reward_contract = property(lambda self: self.core.reward_contract)
    measurement = property(lambda self: self.core.measurements[self.row])
    horizon_min_arg = property(lambda self: self.core.horizon_min_arg)

    @property
    def np_random_seed(self) -> int:
        """Gymnasium's: the seed of the last seeded reset, -1 where the generator came
        another way (a copy, a fork, a vector row); reading it never replaces a generator
        that exists (Gymnasium's getter would, unseeded, for want of a seed)."""
        if getattr(self, "_np_random_seed", None) is None and self.core.rngs[self.row] is not None:
            return -1
        return super().np_random_seed

    @property
    def _np_random(self):  # Gymnasium's generator is the core's row 0
        return self.core.rngs[self.row]

    @_np_random.setter
    def _np_random(self, gen) -> None:
        self.core.rngs[self.row] = gen

    @property
    def scenario(self) -> Scenario:
        """This episode's scenario (feed and target schedules)."""
        return self.core.scenarios[self.row]

    @scenario.setter
    def scenario(self, value: Scenario) -> None:
        self.core.scenarios[self.row] = value

    @property
    def op(self) -> tuple[float, float]:
        return self.core.ops[self.row] if self._ready else self.core.defaults["op"]

    @property
    def submetric(self) -> str | None:
        return self.core.submetrics[self.row]

    @property
    def controller(self):
        """This env's MPC controller (linearization, condensed QP, memory); None for PI."""
        ctrls = getattr(self.core.backend, "controllers", None)
        return None if ctrls is None else ctrls[self.row]

    @property
    def plant(self) -> PlantParameters:
        """The true plant's constants this episode."""
        return self.core.plants[self.row]

    # -- Gymnasium API ---------------------------------------------------------------------
    def step(self, action):
        if not self._ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        if self.core.ended[self.row]:  # a step past the end stacked penalties, ran past it
            raise episode_ended()
        a = check_action(action, (2,))
        obs, reward, term, trunc, cols = self.core.step_rows(self.core_rows, a[None])
        info = info_row(cols, 0, self.tick.dt_min)
        if self.render_mode is not None and "y_D" in info:
            self._history.append({k: info[k] for k in ("t_min", "y_D", "x_B", "LT", "VB")})
        return obs[0], float(reward[0]), bool(term[0]), bool(trunc[0]), info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = Columns.check_options(options)
        self.np_random  # noqa: B018 -- create the generator now, as the step draws from it
        before = self.rng_state()
        try:
            info = self.core.reset_row(self.row, options)
        except Exception:  # a refused reset draws nothing (as the vector env's)
            self.core.rngs[self.row].bit_generator.state = before
            raise
        self._ready = True
        self._history = []
        return self.core.observe(self.core_rows)[0], info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode")
            return None
        if self.render_mode == "ansi":
            return self._render_ansi()
        from .rendering import dashboard

        return dashboard(
            self._history,
            op=self.op,
            scenario=self.scenario.name,
            horizon_min=self.scenario.horizon_min,
        )

    def close(self) -> None:
        self._history = []

    # -- pickling --------------------------------------------------------------------------
    def __getstate__(self) -> dict:
        """The constructor's arguments, the column's settings and the :class:`EnvState`: an
        unpickled env is rebuilt (its compiled functions come from this process's caches)
        and continues bit for bit."""
        col = self.col
        return {
            "init": self._init_kwargs,
            "column": {
                "params": col.params,
                "level": col.level,
                "integrator": col.simulator.settings,
                "steady": col.steady_settings,
            },
            "state": self.get_state() if self._ready else None,
            "np_random": self.rng_state(),
            "history": list(self._history),
            "spec": self.spec,
        }

    def __setstate__(self, d: dict) -> None:
        self.__init__(column=_column_for(**d["column"]), **d["init"])
        if d["state"] is not None:
            self.set_state(d["state"])
        if d["np_random"] is not None:
            gen = np.random.Generator(np.random.PCG64())
            gen.bit_generator.state = d["np_random"]
            self._np_random = gen
        self._history = d["history"]
        self.spec = d.get("spec")

    # -- forking ---------------------------------------------------------------------------
    def get_state(self) -> EnvState:
        """An immutable snapshot of everything that evolves (plant, regulator, clock, RNG)."""
        if not self._ready:
            raise gym.error.ResetNeeded("get_state() before reset()")
        return self.core.get_state(self.row)

    def set_state(self, state: EnvState) -> None:
        """Restore a snapshot taken by :meth:`get_state` (of this env or a compatible one)."""
        self.core.set_state(self.row, state)
        self._ready = True

    def fork(self, *, hold_disturbance: bool = True) -> ColumnAEnv:
        """An independent copy at the current state; its feed is frozen when asked."""
        state = self.get_state()
        kw = {**self._init_kwargs, "render_mode": None}
        twin = ColumnAEnv(column=self.col, **kw)
        twin.set_state(state)
        if hold_disturbance:
            twin.scenario = self.scenario.held(self.t_min)
        return twin

    def nominal_twin(self) -> ColumnAEnv:
        """What a supervisor's model of this env is: the same settings on the nominal plant,
        with analyzers of the same timing but no noise (a fresh env; reset it alongside this
        one and step it with the same actions to keep an open-loop estimate of the plant)."""
        m = self.measurement
        quiet = Measurement(
            sample_min=m.sample_min, dead_time_min=m.dead_time_min, regulatory=m.regulatory
        )
        kw = {**self._init_kwargs, "plant_params": None, "measurement": quiet, "render_mode": None}
        return ColumnAEnv(column=self.col, **kw)

    @property
    def knows_plant(self) -> bool:
        """Whether measuring this env tells the whole truth: exact, instant analyzers and the
        nominal plant in every episode (what a model-based supervisor assumes)."""
        arg = self.core.plant_args[self.row]
        nominal = isinstance(arg, PlantParameters) and arg.nominal
        return self.measurement.exact and nominal

    def applied_setpoint(self) -> tuple[float, float]:
        """The setpoints (y_D, x_B) the regulatory layer applies now (after any rate
        limiter), mole fraction."""
        if not self._ready:
            raise gym.error.ResetNeeded("applied_setpoint() before reset()")
        last = self.core.last[self.row]
        return (float(last[4]), float(last[5]))

    def measured(self) -> tuple[float, float]:
        """(y_D, x_B) as the supervisor sees them now: the latest analyzer samples, or the
        true compositions under exact measurement (mole fraction)."""
        if not self._ready:
            raise gym.error.ResetNeeded("measured() before reset()")
        meas = self.core.meas[self.row]
        if meas is None:
            return (float(self.core.x[self.row, IDX_YD]), float(self.core.x[self.row, IDX_XB]))
        return (float(meas[0]), float(meas[1]))

    def simulate_hold(self, setpoint: tuple[float, float], n_steps: int) -> HoldResult:
        """Simulate ``n_steps`` steps ahead with ``setpoint`` held, without moving this env
        or building infos (``Columns.hold``, the vector env's ``hold_batch`` of one row).

        What the counterfactual gate runs on a fork: the tick rows of every step stacked,
        their times (min from now) and the trip that ended the run early, if any.
        """
        constant = self.scenario.constant_feed
        traj, steps, trip = self.core.hold(
            self.core_rows, np.asarray([setpoint], float), n_steps, held=constant
        )
        n = int(steps[0]) * self.core.ticks
        t = self.tick.dt_min * np.arange(1, n + 1)
        return HoldResult(traj=traj[0, :, :n], t_min=t, trip=trip[0])

    # -- helpers ---------------------------------------------------------------------------
    @property
    def ticks_per_step(self) -> int:
        """Regulatory ticks in one 5-min step."""
        return self.core.ticks

    def rng_state(self) -> dict | None:
        """The generator's state (None before the first seeding), without creating one."""
        gen = self.core.rngs[self.row]
        return None if gen is None else gen.bit_generator.state

    @property
    def t_min(self) -> float:
        return float(self.core.k[self.row] * STEP_MIN)

    @property
    def state_vector(self) -> np.ndarray:
        """The plant state (82), read-only view."""
        v = self.core.x[self.row].view()
        v.flags.writeable = False
        return v

    def trip_penalty(self, t_min: float | None = None) -> float:
        """The v1 terminal penalty for an episode ending at ``t_min`` (default: now), in
        mole fraction·min: ``TRIP_PENALTY_PER_MIN`` × the minutes left of the horizon."""
        t = None if t_min is None else [t_min]
        return float(self.core.trip_penalty(self.core_rows, t)[0])

    def _render_ansi(self) -> str:
        x, last = self.core.x[self.row], self.core.last[self.row]
        t = self.t_min
        F, zF, _ = self.scenario.feed(t)
        tgt = self.scenario.target(t)
        lines = [
            f"Column A  t = {t:5.1f} / {self.scenario.horizon_min:g} min   "
            f"op (F, zF) = ({self.op[0]:g}, {self.op[1]:g})   scenario {self.scenario.name}",
            f"  distillate y_D = {x[IDX_YD]:.5f}  (target {tgt[0]:.4f})   "
            f"bottoms x_B = {x[IDX_XB]:.5f}  (target {tgt[1]:.4f})",
            f"  reflux LT = {last[0]:.3f}  boilup VB = {last[1]:.3f}  "
            f"D = {last[2]:.3f}  B = {last[3]:.3f} kmol/min",
            f"  feed F = {F:.3f} kmol/min, zF = {zF:.3f}   holdups M_D = {x[IDX_MD]:.3f}, "
            f"M_B = {x[IDX_MB]:.3f} kmol",
            f"  setpoints applied ({last[4]:.4f}, {last[5]:.4f})   "
            f"IAE so far {self.core.iae_total[self.row]:.5f} mole fraction·min",
        ]
        return "\n".join(lines)


#: the single env's keyword arguments and their defaults (``render_mode`` and ``column``
#: aside): what rebuilds an env, and what a vector env's row is built from
ENV_DEFAULTS = {
    name: p.default
    for name, p in inspect.signature(ColumnAEnv.__init__).parameters.items()
    if p.kind is p.KEYWORD_ONLY and name not in ("column", "render_mode")
}
