"""``columna/ColumnA-v1``: Skogestad's Column A under a regulatory layer, driven by a
supervisor that proposes composition setpoints every 5 minutes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, TypedDict

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .column import ColumnA
from .constraints import PAPER_ENVELOPE, Envelope
from .errors import IntegrationError, InvalidInputError
from .measurement import Analyzer, Measurement
from .metrics import iae
from .model import IDX_MB, IDX_MD, IDX_XB, IDX_YD
from .operating_points import grid_points, plant_start_state, start_state
from .regulatory import (
    TRAJ_FIELDS,
    MPCBackend,
    MPCSettings,
    PIBackend,
    PISettings,
    RegulatoryBackendError,
    StepOutput,
    TickSettings,
    mpc_preset,
)
from .regulatory.mpc import MPC_PRESETS
from .scenarios import (
    AGENT_ARMS,
    BASELINE_ARMS,
    SUBMETRICS,
    Scenario,
    build_scenario,
)
from .spec import NOMINAL_OP, is_nominal
from .uncertainty import PlantParameters

__all__ = [
    "BACKENDS",
    "OBS_FIELDS",
    "REWARD_CONTRACTS",
    "STEP_MIN",
    "TRIP_PENALTY_PER_MIN",
    "ColumnAEnv",
    "EnvState",
    "StepInfo",
    "make_backend",
]

STEP_MIN = 5.0
BACKENDS = ("mpc", "pid")
OBS_FIELDS = (
    "y_D",
    "x_B",
    "LT",
    "VB",
    "D",
    "B",
    "F",
    "zF",
    "M_D",
    "M_B",
    "sp_y_D",
    "sp_x_B",
    "target_y_D",
    "target_x_B",
    "t_frac",
)
_RESET_KEYS = ("op", "scenario", "submetric", "params")
# Physical bounds of OBS_FIELDS (a trip keeps the last physical state, so obs stay inside).
_OBS_LOW = np.array([-1e-3, -1e-3, 0, 0, -100, -100, 0, 0, 0, 0, 0, 0, 0, 0, 0], np.float32)
_OBS_HIGH = np.array([1.001, 1.001, 10, 10, 100, 100, 10, 1, 10, 10, 1, 1, 1, 1, 1], np.float32)
_TRIP_TOL = 1e-9
#: mole fraction·min per minute no physical state reaches: |y_D − y*| + |x_B − x*| < 2
TRIP_PENALTY_PER_MIN = 2.0
REWARD_CONTRACTS = ("v0", "v1")
_T = {name: i for i, name in enumerate(TRAJ_FIELDS)}


@dataclass(frozen=True, kw_only=True, eq=False)
class HoldResult:
    """Tick rows (``TRAJ_FIELDS`` × ticks), tick times from the start (min), trip or None."""

    traj: np.ndarray
    t_min: np.ndarray
    trip: str | None

    def rows(self) -> dict[str, np.ndarray]:
        return {name: self.traj[i] for i, name in enumerate(TRAJ_FIELDS)}


@dataclass(frozen=True, kw_only=True, eq=False)
class EnvState:
    """Everything that evolves in a :class:`ColumnAEnv` (see ``get_state``/``set_state``)."""

    x: np.ndarray
    backend: tuple
    step_index: int
    scenario: Scenario
    op: tuple[float, float]
    submetric: str
    iae_total: float
    last: dict
    rng: dict | None
    analyzer: tuple | None = None
    plant: PlantParameters | None = None


class StepInfo(TypedDict, total=False):
    """The ``info`` of a completed ``step`` (units: min, mole fraction, kmol, kmol/min).
    Besides these keys: ``margin_<constraint>`` and ``cost_<constraint>`` for each
    constraint of the envelope, and ``y_D_measured``/``x_B_measured`` under analyzers."""

    t_min: float
    y_D: float
    x_B: float
    LT: float
    VB: float
    D: float
    B: float
    M_D: float
    M_B: float
    F: float
    zF: float
    qF: float
    feed: tuple[float, float, float]
    setpoint_requested: tuple[float, float]
    setpoint_applied: tuple[float, float]
    target: tuple[float, float]
    next_target: tuple[float, float]
    iae: float
    iae_tracking: float
    iae_total: float
    action_clipped: bool
    inverted_setpoint: bool
    mpc_solves: int
    trip: str | None
    cost: float
    trajectory: dict[str, np.ndarray]


_COLUMNS: dict[tuple, ColumnA] = {}


def make_backend(
    name: str,
    col: ColumnA,
    *,
    tick: TickSettings,
    mpc: str | MPCSettings = "paper_agent",
    pid: PISettings | None = None,
):
    """The regulatory backend ``name`` (``BACKENDS``) on ``col``'s model: a linear MPC from a
    preset name or :class:`MPCSettings`, or the PI loops."""
    if name not in BACKENDS:
        raise RegulatoryBackendError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")
    if name == "pid":
        return PIBackend(col.model, settings=pid, tick=tick)
    settings = mpc_preset(mpc) if isinstance(mpc, str) else mpc
    if not isinstance(settings, MPCSettings):
        raise RegulatoryBackendError(
            f"mpc must be a preset name ({', '.join(MPC_PRESETS)}) or MPCSettings"
        )
    return MPCBackend(col.model, settings=settings, tick=tick, nominal_state=col.nominal_state())


def _column_for(*, params, level, integrator, steady) -> ColumnA:
    """One :class:`ColumnA` per settings in this process (unpickled envs share it)."""
    key = (params, level, integrator, steady)
    if key not in _COLUMNS:
        _COLUMNS[key] = ColumnA(params=params, level=level, integrator=integrator, steady=steady)
    return _COLUMNS[key]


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
    non-finite action raises ``ValueError``. An inverted pair (y_D ≤ x_B) is passed on and
    flagged (``info["inverted_setpoint"]``): judging it is the supervisor's, critic's or
    gate's job. :class:`columna_gym.wrappers.NormalizedSetpointAction` maps [-1, 1]² onto a
    practical sub-box for RL.

    ## Observation Space

    ``Box(low, high, (15,), float32)`` at the end of the step (``OBS_FIELDS``; physical
    bounds, e.g. compositions in [0, 1], MVs in [0, 10] kmol/min):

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
    complete (the last physical state is kept). ``truncated`` at the horizon.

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

    ``reset(seed=..., options={"op": ..., "scenario": ..., "submetric": ...})`` overrides
    these for one episode; each also accepts ``"random"`` (drawn with ``self.np_random``).

    ## Forking

    ``get_state()`` returns an immutable :class:`EnvState`; ``set_state(s)`` restores it
    bit for bit; ``fork(hold_disturbance=True)`` returns an independent env with the feed
    frozen at its current value. A fork never advances the parent's RNG.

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

    The reset options also take ``"params"`` (as ``plant_params``, for one episode).

    ## Version History

    * v1: one terminal penalty for every trip (holdup drained, non-physical state,
      integration failure): −2 × the remaining minutes; before, a holdup drained in the first
      step cost only that step's IAE (cheaper than controlling the episode) while an
      integration failure cost −1000. Dynamics, observations, infos and IAE unchanged.
    * v1 additions (opt-in, defaults unchanged bit for bit): ``measurement=``,
      ``plant_params=`` and the ``"params"`` reset option, scenarios beyond steps.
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
        if backend not in BACKENDS:
            raise RegulatoryBackendError(
                f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InvalidInputError("render_mode", f"{render_mode!r}; valid: ansi, rgb_array")
        if horizon_min is not None and (
            horizon_min <= 0 or abs(horizon_min / STEP_MIN - round(horizon_min / STEP_MIN)) > 1e-9
        ):
            raise InvalidInputError(
                "horizon_min", f"{horizon_min!r} must be a positive multiple of 5"
            )
        if reward_contract not in REWARD_CONTRACTS:
            raise InvalidInputError(
                "reward_contract", f"{reward_contract!r}; valid: {', '.join(REWARD_CONTRACTS)}"
            )
        self.reward_contract = reward_contract
        # what rebuilds this env on unpickling (the compiled CasADi functions do not pickle)
        self._init_kwargs = {
            "op": op,
            "scenario": scenario,
            "submetric": submetric,
            "backend": backend,
            "mpc": mpc,
            "pid": pid,
            "protocol": protocol,
            "horizon_min": horizon_min,
            "envelope": envelope,
            "tick": tick,
            "render_mode": render_mode,
            "reward_contract": reward_contract,
            "measurement": measurement,
            "plant_params": plant_params,
        }
        self.col = column or ColumnA()
        self.tick = tick or TickSettings()
        self.protocol = protocol
        self.horizon_min_arg = horizon_min
        self.envelope = envelope
        self.render_mode = render_mode
        self.backend_name = backend
        self.backend = make_backend(backend, self.col, tick=self.tick, mpc=mpc, pid=pid)
        self._defaults = {"op": tuple(map(float, op)), "scenario": scenario, "submetric": submetric}
        self._check_choice(self._defaults)  # fail at construction, not at the first reset
        self._ticks = round(STEP_MIN / self.tick.dt_min)
        self.measurement = measurement or Measurement()
        if not isinstance(self.measurement, Measurement):
            raise InvalidInputError("measurement", "expected a columna_gym.Measurement")
        # the exact default keeps today's path (no analyzer, no draws from the generator)
        self._analyzer = (
            None
            if self.measurement.exact
            else Analyzer(self.measurement, dt_min=self.tick.dt_min, step_min=STEP_MIN)
        )
        self._meas: tuple[float, float] | None = None
        self._loops_on_analyzer = self.measurement.regulatory == "analyzer"
        if self._loops_on_analyzer:
            self._check_loops_on_analyzer()
        # the default episode plant ("random": drawn at every reset)
        self._plant_arg = PlantParameters() if plant_params is None else plant_params
        if not (isinstance(self._plant_arg, str) and self._plant_arg == "random"):
            self._plant_arg = PlantParameters.parse(self._plant_arg)
        self._plant = PlantParameters()
        self.action_space = spaces.Box(0.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(_OBS_LOW, _OBS_HIGH, dtype=np.float32)
        self._x: np.ndarray | None = None
        self._history: list[dict] = []

    # -- Gymnasium API ---------------------------------------------------------------------
    def step(self, action):
        if self._x is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise InvalidInputError("action", f"expected 2 finite mole fractions, got {action!r}")
        clipped = np.clip(a, 0.0, 1.0)
        requested = (float(clipped[0]), float(clipped[1]))
        t0 = self._k * STEP_MIN
        feed = self.scenario.feed(t0)
        target = self.scenario.target(t0)
        try:
            out = self._advance(requested, feed)
        except IntegrationError as exc:  # the plant left the integrable region: a trip
            return self._tripped(f"integration failed: {exc}")
        traj = out.traj
        dt = self.tick.dt_min
        y, x = traj[_T["y_D"]], traj[_T["x_B"]]
        step_iae = iae(y, x, target[0], target[1], dt)
        iae_track = iae(y, x, traj[_T["sp_y_D"]], traj[_T["sp_x_B"]], dt)
        self._k += 1
        trip = self._trip_reason(out.x, traj)
        if trip is None:
            self._x = out.x
        self._iae_total += step_iae
        terminated = trip is not None
        truncated = (not terminated) and self._k * STEP_MIN >= self.scenario.horizon_min - 1e-9
        info = self._step_info(
            traj, requested, a, clipped, feed, target, step_iae, iae_track, out.solves, trip
        )
        if self._analyzer is not None:
            info["y_D_measured"], info["x_B_measured"] = self._meas
        self._last = {
            "LT": info["LT"],
            "VB": info["VB"],
            "D": info["D"],
            "B": info["B"],
            "sp": info["setpoint_applied"],
        }
        obs = self._obs()
        if terminated and self.reward_contract == "v1":
            reward = -self.trip_penalty(t0)
        else:
            reward = -step_iae if np.isfinite(step_iae) else -1e3
        if self.render_mode is not None:
            self._history.append({k: info[k] for k in ("t_min", "y_D", "x_B", "LT", "VB")})
        return obs, float(reward), bool(terminated), bool(truncated), info

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        choice = dict(self._defaults)
        if options:
            unknown = set(options) - set(_RESET_KEYS)
            if unknown:
                raise InvalidInputError(
                    "options", f"unknown keys {sorted(unknown)}; valid: {', '.join(_RESET_KEYS)}"
                )
            choice.update(options)
        choice = self._draw_random(choice)
        self._check_choice(choice)
        op = tuple(map(float, choice["op"]))
        submetric = choice["submetric"] or self._default_submetric(op)
        self.scenario = build_scenario(
            choice["scenario"],
            op=op,
            protocol=self.protocol,
            horizon_min=self.horizon_min_arg,
            rng=self.np_random,  # drawn from only by a stochastic scenario
        )
        self.op, self.submetric = op, submetric
        x0, mv0 = start_state(self.col, op, submetric)  # also checks the sub-metric at op
        self._plant = PlantParameters.parse(choice.get("params", self._plant_arg), self.np_random)
        if not self._plant.nominal:  # the true plant starts from its own steady state
            x0, mv0 = plant_start_state(self._plant, op, submetric)
        self._x = x0
        self._k = 0
        self._iae_total = 0.0
        feed = self.scenario.feed(0.0)
        self.backend.reset(x0=x0, mv0=mv0, setpoint=self.scenario.target(0.0), feed=feed)
        D, B = (float(v) for v in self.col.model.level_flows(x0))
        self._last = {"LT": mv0[0], "VB": mv0[1], "D": D, "B": B, "sp": self.scenario.target(0.0)}
        self._history = []
        if self._analyzer is not None:
            self._meas = self._analyzer.reset(x0[IDX_YD], x0[IDX_XB], self.np_random)
        info = {
            "t_min": 0.0,
            "op": op,
            "scenario": self.scenario.name,
            "submetric": submetric,
            "backend": self.backend_name,
            "target": self.scenario.target(0.0),
            "next_target": self.scenario.target(0.0),
            "feed": feed,
            "y_D": float(x0[IDX_YD]),
            "x_B": float(x0[IDX_XB]),
            "LT": mv0[0],
            "VB": mv0[1],
            "iae_total": 0.0,
        }
        if self._analyzer is not None:
            info["y_D_measured"], info["x_B_measured"] = self._meas
        if not self._plant.nominal:
            info["plant_params"] = self._plant.as_dict()
        return self._obs(), info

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
            "state": None if self._x is None else self.get_state(),
            "np_random": None if self._np_random is None else self._np_random.bit_generator.state,
            "history": list(self._history),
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

    # -- forking ---------------------------------------------------------------------------
    def get_state(self) -> EnvState:
        """An immutable snapshot of everything that evolves (plant, regulator, clock, RNG)."""
        if self._x is None:
            raise gym.error.ResetNeeded("get_state() before reset()")
        x = self._x.copy()
        x.flags.writeable = False
        rng = self.rng_state()
        return EnvState(
            x=x,
            backend=self.backend.get_state(),
            step_index=self._k,
            scenario=self.scenario,
            op=self.op,
            submetric=self.submetric,
            iae_total=self._iae_total,
            last=dict(self._last),
            rng=rng,
            analyzer=None if self._analyzer is None else self._analyzer.state(),
            plant=self._plant,
        )

    def set_state(self, state: EnvState) -> None:
        """Restore a snapshot taken by :meth:`get_state` (of this env or a compatible one)."""
        self._x = np.array(state.x, dtype=float)
        self.backend.set_state(state.backend)
        self._k, self.scenario = state.step_index, state.scenario
        self.op, self.submetric = state.op, state.submetric
        self._iae_total, self._last = state.iae_total, dict(state.last)
        self._plant = state.plant if state.plant is not None else PlantParameters()
        if self._analyzer is not None and state.analyzer is not None:
            self._analyzer.set_state(state.analyzer)
            self._meas = self._analyzer.latest
        if state.rng is not None:
            gen = np.random.Generator(np.random.PCG64())
            gen.bit_generator.state = state.rng
            self._np_random = gen

    def fork(self, *, hold_disturbance: bool = True) -> ColumnAEnv:
        """An independent copy at the current state; its feed is frozen when asked."""
        state = self.get_state()
        twin = ColumnAEnv(
            op=self.op,
            scenario=self._defaults["scenario"],
            submetric=self._defaults["submetric"],
            backend=self.backend_name,
            mpc=getattr(self.backend, "settings", "paper_agent")
            if self.backend_name == "mpc"
            else "paper_agent",
            pid=self.backend.settings if self.backend_name == "pid" else None,
            protocol=self.protocol,
            horizon_min=self.horizon_min_arg,
            envelope=self.envelope,
            tick=self.tick,
            column=self.col,
            measurement=self.measurement,
            plant_params=self._plant,
        )
        twin.set_state(state)
        if hold_disturbance:
            twin.scenario = self.scenario.held(self._k * STEP_MIN)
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
        nominal = isinstance(self._plant_arg, PlantParameters) and self._plant_arg.nominal
        return self.measurement.exact and nominal

    def applied_setpoint(self) -> tuple[float, float]:
        """The setpoints (y_D, x_B) the regulatory layer applies now (after any rate
        limiter), mole fraction."""
        if self._x is None:
            raise gym.error.ResetNeeded("applied_setpoint() before reset()")
        return (float(self._last["sp"][0]), float(self._last["sp"][1]))

    def measured(self) -> tuple[float, float]:
        """(y_D, x_B) as the supervisor sees them now: the latest analyzer samples, or the
        true compositions under exact measurement (mole fraction)."""
        if self._x is None:
            raise gym.error.ResetNeeded("measured() before reset()")
        if self._analyzer is None:
            return (float(self._x[IDX_YD]), float(self._x[IDX_XB]))
        return (float(self._meas[0]), float(self._meas[1]))

    def simulate_hold(self, setpoint: tuple[float, float], n_steps: int) -> HoldResult:
        """Advance this env ``n_steps`` with ``setpoint`` held, without building infos.

        What the counterfactual gate runs on a fork: the tick rows of every step stacked,
        their times (min from now) and the trip that ended the run early, if any.
        """
        rows, trip = [], None
        for _ in range(n_steps):
            feed = self.scenario.feed(self._k * STEP_MIN)
            try:
                out = self._advance(setpoint, feed)
            except IntegrationError as exc:
                trip = f"integration failed: {exc}"
                break
            self._k += 1
            rows.append(out.traj)
            trip = self._trip_reason(out.x, out.traj)
            if trip is not None:
                break
            self._x = out.x
        traj = np.hstack(rows) if rows else np.zeros((len(TRAJ_FIELDS), 0))
        t = self.tick.dt_min * np.arange(1, traj.shape[1] + 1)
        return HoldResult(traj=traj, t_min=t, trip=trip)

    # -- the plant step ----------------------------------------------------------------------
    def _advance(self, setpoint: tuple[float, float], feed: tuple) -> StepOutput:
        """One 5-min step of the regulatory layer and plant from the current state, shared by
        ``step`` and ``simulate_hold`` (moving the state and the clock is the caller's). The
        analyzers sample along it when the step stays physical."""
        t0 = self._k * STEP_MIN
        dt = self.tick.dt_min
        if not self._loops_on_analyzer:
            out = self.backend.step(
                self._x,
                requested=setpoint,
                feed=feed,
                n_ticks=self._ticks,
                plant=self._plant_vector(),
            )
            if self._analyzer is not None and self._trip_reason(out.x, out.traj) is None:
                t_ticks = t0 + dt * np.arange(1, out.traj.shape[1] + 1)
                self._meas = self._analyzer.advance(
                    t_ticks, out.traj[_T["y_D"]], out.traj[_T["x_B"]], self.np_random
                )
            return out
        # the loops see the latest sample, held until the next: one block per sample period
        snap, meas0 = self._analyzer.state(), self._meas
        per = self._sample_ticks
        x, rows, solves = self._x, [], 0
        plant = self._plant.tick_vector()
        try:
            for j in range(self._ticks // per):
                g = np.array([*plant, 1.0, *self._meas])
                out = self.backend.step(x, requested=setpoint, feed=feed, n_ticks=per, plant=g)
                x, solves = out.x, solves + out.solves
                rows.append(out.traj)
                t_ticks = t0 + dt * (j * per + np.arange(1, per + 1))
                self._meas = self._analyzer.advance(
                    t_ticks, out.traj[_T["y_D"]], out.traj[_T["x_B"]], self.np_random
                )
        except IntegrationError:
            self._analyzer.set_state(snap)
            self._meas = meas0
            raise
        full = StepOutput(x=x, traj=np.hstack(rows), solves=solves)
        if self._trip_reason(full.x, full.traj) is not None:
            self._analyzer.set_state(snap)
            self._meas = meas0
        return full

    def _plant_vector(self) -> np.ndarray | None:
        """The general tick's ``G_FIELDS`` with the loops on the truth, or None on the
        paper's path (the nominal plant: the default compiled tick, bit for bit)."""
        if self._plant.nominal:
            return None
        return np.array([*self._plant.tick_vector(), 0.0, 0.0, 0.0])

    def _check_loops_on_analyzer(self) -> None:
        if self.backend_name != "pid":
            raise InvalidInputError(
                "measurement",
                "regulatory='analyzer' needs backend='pid': the MPC controls on the full plant "
                "state (an MPC on analyzers needs a state estimator, which is not built)",
            )
        period = self._analyzer.period / self.tick.dt_min
        per = round(period)
        if abs(period - per) > 1e-9 or per < 1 or self._ticks % per:
            raise InvalidInputError(
                "measurement",
                f"regulatory='analyzer' needs a sample period that divides the {STEP_MIN:g}-min "
                f"step in whole ticks, got {self._analyzer.period:g} min",
            )
        self._sample_ticks = per

    @property
    def plant(self) -> PlantParameters:
        """The true plant's constants this episode."""
        return self._plant

    # -- helpers ---------------------------------------------------------------------------
    @property
    def ticks_per_step(self) -> int:
        """Regulatory ticks in one 5-min step."""
        return self._ticks

    def rng_state(self) -> dict | None:
        """The generator's state (None before the first seeding), without creating one."""
        return None if self._np_random is None else self._np_random.bit_generator.state

    @property
    def t_min(self) -> float:
        return self._k * STEP_MIN

    @property
    def state_vector(self) -> np.ndarray:
        """The plant state (82), read-only view."""
        v = self._x.view()
        v.flags.writeable = False
        return v

    def _default_submetric(self, op) -> str:
        return "nominal" if is_nominal(op) else "target_acquisition"

    def _check_choice(self, choice: dict) -> None:
        scenario = choice["scenario"]
        # build_scenario raises with the list of valid names (and checks the protocol)
        build_scenario(
            "hold" if isinstance(scenario, str) and scenario == "random" else scenario,
            protocol=self.protocol,
            rng=np.random.default_rng(0),  # a check only: the episode's path is drawn at reset
        )
        sm = choice["submetric"]
        if sm not in (None, "random", *SUBMETRICS):
            raise InvalidInputError("submetric", f"unknown {sm!r}; valid: {', '.join(SUBMETRICS)}")
        op = choice["op"]
        if not (isinstance(op, str) and op == "random"):
            arr = np.asarray(op, dtype=float)
            if (
                arr.shape != (2,)
                or not np.all(np.isfinite(arr))
                or arr[0] <= 0
                or not (0 < arr[1] < 1)
            ):
                raise InvalidInputError("op", f"expected (F > 0, 0 < zF < 1), got {op!r}")

    def _draw_random(self, choice: dict) -> dict:
        rng = self.np_random
        out = dict(choice)
        if isinstance(out["op"], str) and out["op"] == "random":
            pts = grid_points()
            out["op"] = pts[int(rng.integers(len(pts)))]
        if isinstance(out["scenario"], str) and out["scenario"] == "random":
            arms = AGENT_ARMS if self.protocol == "agent" else BASELINE_ARMS
            out["scenario"] = arms[int(rng.integers(len(arms)))]
        if out["submetric"] == "random":
            if self._default_submetric(out["op"]) == "nominal":
                out["submetric"] = "nominal"
            else:
                out["submetric"] = ("target_acquisition", "disturbance_rejection")[
                    int(rng.integers(2))
                ]
        return out

    def trip_penalty(self, t_min: float | None = None) -> float:
        """The v1 terminal penalty for an episode ending at ``t_min`` (default: now), in
        mole fraction·min: ``TRIP_PENALTY_PER_MIN`` × the minutes left of the horizon."""
        t = self._k * STEP_MIN if t_min is None else t_min
        return TRIP_PENALTY_PER_MIN * max(self.scenario.horizon_min - t, STEP_MIN)

    def _tripped(self, reason: str):
        """A step that could not be integrated: terminate, keep the last physical state."""
        penalty = -self.trip_penalty(self._k * STEP_MIN) if self.reward_contract == "v1" else -1e3
        self._k += 1
        info = {
            "t_min": self._k * STEP_MIN,
            "trip": reason,
            "iae": float("inf"),
            "iae_tracking": float("inf"),
            "iae_total": float("inf"),
            "cost": 1.0,
        }
        return self._obs(), penalty, True, False, info

    def _trip_reason(self, x: np.ndarray, traj: np.ndarray) -> str | None:
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(traj))):
            return "non-finite state"
        if traj[_T["M_min"]].min() <= 0.0:
            return "holdup drained (M <= 0)"
        if traj[_T["x_min"]].min() < -_TRIP_TOL or traj[_T["x_max"]].max() > 1 + _TRIP_TOL:
            return "composition outside [0, 1]"
        return None

    def _obs(self) -> np.ndarray:
        x, last = self._x, self._last
        y_D, x_B = (x[IDX_YD], x[IDX_XB]) if self._analyzer is None else self._meas
        t = self._k * STEP_MIN
        F, zF, _ = self.scenario.feed(t)
        tgt = self.scenario.target(t)
        return np.array(
            [
                y_D,
                x_B,
                last["LT"],
                last["VB"],
                last["D"],
                last["B"],
                F,
                zF,
                x[IDX_MD],
                x[IDX_MB],
                last["sp"][0],
                last["sp"][1],
                tgt[0],
                tgt[1],
                t / self.scenario.horizon_min,
            ],
            dtype=np.float32,
        )

    def _step_info(
        self, traj, requested, raw, clipped, feed, target, step_iae, iae_track, solves, trip
    ) -> StepInfo:
        rows = {name: traj[i] for i, name in enumerate(TRAJ_FIELDS)}
        worst = self.envelope.worst(rows)
        t_end = self._k * STEP_MIN
        t_ticks = (self._k - 1) * STEP_MIN + self.tick.dt_min * np.arange(1, traj.shape[1] + 1)
        info: StepInfo = {
            "t_min": t_end,
            "y_D": float(traj[_T["y_D"], -1]),
            "x_B": float(traj[_T["x_B"], -1]),
            "LT": float(traj[_T["LT"], -1]),
            "VB": float(traj[_T["VB"], -1]),
            "D": float(traj[_T["D"], -1]),
            "B": float(traj[_T["B"], -1]),
            "M_D": float(traj[_T["M_D"], -1]),
            "M_B": float(traj[_T["M_B"], -1]),
            "F": feed[0],
            "zF": feed[1],
            "qF": feed[2],
            "feed": feed,
            "setpoint_requested": requested,
            "setpoint_applied": (float(traj[_T["sp_y_D"], -1]), float(traj[_T["sp_x_B"], -1])),
            "target": target,
            "next_target": self.scenario.target(t_end),
            "iae": step_iae,
            "iae_tracking": iae_track,
            "iae_total": self._iae_total,
            "action_clipped": bool(np.any(raw != clipped)),
            "inverted_setpoint": bool(requested[0] <= requested[1]),
            "mpc_solves": int(solves),
            "trip": trip,
        }
        violated = 0.0
        for name, m in worst.items():
            info[f"margin_{name}"] = m
            info[f"cost_{name}"] = float(m < 0.0)
            violated = max(violated, float(m < 0.0))
        info["cost"] = violated
        info["trajectory"] = {"t_min": t_ticks, **rows}
        return info

    def _render_ansi(self) -> str:
        x = self._x
        t = self._k * STEP_MIN
        F, zF, _ = self.scenario.feed(t)
        tgt = self.scenario.target(t)
        lines = [
            f"Column A  t = {t:5.1f} / {self.scenario.horizon_min:g} min   "
            f"op (F, zF) = ({self.op[0]:g}, {self.op[1]:g})   scenario {self.scenario.name}",
            f"  distillate y_D = {x[IDX_YD]:.5f}  (target {tgt[0]:.4f})   "
            f"bottoms x_B = {x[IDX_XB]:.5f}  (target {tgt[1]:.4f})",
            f"  reflux LT = {self._last['LT']:.3f}  boilup VB = {self._last['VB']:.3f}  "
            f"D = {self._last['D']:.3f}  B = {self._last['B']:.3f} kmol/min",
            f"  feed F = {F:.3f} kmol/min, zF = {zF:.3f}   holdups M_D = {x[IDX_MD]:.3f}, "
            f"M_B = {x[IDX_MB]:.3f} kmol",
            f"  setpoints applied ({self._last['sp'][0]:.4f}, {self._last['sp'][1]:.4f})   "
            f"IAE so far {self._iae_total:.5f} mole fraction·min",
        ]
        return "\n".join(lines)
