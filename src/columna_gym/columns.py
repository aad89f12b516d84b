"""The step of N ≥ 1 Column A envs, written once over rows.

:class:`Columns` holds everything that evolves in N envs as row arrays (plant states, clocks,
IAE, the last applied MVs and setpoints) beside one object per row for what is a value per
episode (scenario, drawn plant, analyzers, generator), and a regulatory backend over rows.
Its functions are the env: :meth:`Columns.reset_row`, :meth:`Columns.step_rows` (transition,
trip checks, reward, info), :meth:`Columns.observe` and :meth:`Columns.hold` (the gate's
fork-and-hold). :class:`~columna_gym.env.ColumnAEnv` is its one-row shell and
:class:`~columna_gym.vector.ColumnAVectorEnv` its N-row shell, so a row of the vector env is
the single env by construction: the same kernel, the same solves, the same checks.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
from gymnasium.utils import seeding

from .column import ColumnA
from .constraints import PAPER_ENVELOPE, Envelope
from .errors import InvalidInputError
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
    TickSettings,
    mpc_preset,
)
from .regulatory.batch_block import extremes
from .regulatory.mpc import MPC_PRESETS
from .scenarios import (
    AGENT_ARMS,
    BASELINE_ARMS,
    F_MAX_KMOL_MIN,
    SUBMETRICS,
    Scenario,
    build_scenario,
)
from .spec import STEP_MIN, is_nominal, is_whole_steps
from .tolerances import COMPOSITION_TOL, TIME_TOL_MIN, is_whole
from .uncertainty import PlantParameters

__all__ = [
    "BACKENDS",
    "F_MAX_KMOL_MIN",
    "RESET_KEYS",
    "REWARD_CONTRACTS",
    "STEP_MIN",
    "TRIP_PENALTY_PER_MIN",
    "Columns",
    "EnvState",
    "StepInfo",
    "info_row",
    "info_value",
    "make_backend",
    "trip_reasons",
]

BACKENDS = ("mpc", "pid")
REWARD_CONTRACTS = ("v0", "v1")
RESET_KEYS = ("op", "scenario", "submetric", "params")
#: mole fraction·min per minute no physical state reaches: |y_D − y*| + |x_B − x*| < 2
TRIP_PENALTY_PER_MIN = 2.0
#: the v0 contract's reward of an integration failure or a non-finite IAE
V0_FAILURE_REWARD = -1e3
_T = {name: i for i, name in enumerate(TRAJ_FIELDS)}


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
#: each observation field's index in the observation vector
OBS_INDEX = {name: i for i, name in enumerate(OBS_FIELDS)}
#: the measured (y_D, x_B) and the spec's target (y_D, x_B) pairs, as slices of an observation
OBS_MEASURED = slice(OBS_INDEX["y_D"], OBS_INDEX["x_B"] + 1)
OBS_TARGET = slice(OBS_INDEX["target_y_D"], OBS_INDEX["target_x_B"] + 1)
# Physical bounds of OBS_FIELDS; a trip keeps the last physical state, and analyzer samples
# are clipped to them, so observations stay inside.
OBS_LOW = np.array([-1e-3, -1e-3, 0, 0, -100, -100, 0, 0, 0, 0, 0, 0, 0, 0, 0], np.float32)
OBS_HIGH = np.array(
    [1.001, 1.001, 10, 10, 100, 100, F_MAX_KMOL_MIN, 1, 10, 10, 1, 1, 1, 1, 1], np.float32
)


def at_horizon(t_min, horizon_min):
    """Whether the clock (min; arrays too) has reached the horizon: the episode truncates."""
    return t_min >= horizon_min - TIME_TOL_MIN


@dataclass(frozen=True, kw_only=True, eq=False)
class EnvState:
    """Everything that evolves in one env (a row): see ``ColumnAEnv.get_state``."""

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
    #: the episode had ended (a trip, or the horizon): a restored state steps no further
    ended: bool = False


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


@dataclass(frozen=True, kw_only=True, eq=False)
class Advance:
    """Rows after one 5-min step of the regulatory layer and plant (nothing committed)."""

    x: np.ndarray
    traj: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    errors: list
    trips: list


def make_backend(
    name: str,
    col: ColumnA,
    *,
    tick: TickSettings,
    mpc: str | MPCSettings = "paper_agent",
    pid: PISettings | None = None,
    n_rows: int = 1,
):
    """The regulatory backend ``name`` (``BACKENDS``) over ``n_rows`` columns on ``col``'s
    model: a linear MPC from a preset name or :class:`MPCSettings`, or the PI loops."""
    if name not in BACKENDS:
        raise RegulatoryBackendError(f"unknown backend {name!r}; valid: {', '.join(BACKENDS)}")
    if name == "pid":
        return PIBackend(col.model, settings=pid, tick=tick, n_rows=n_rows)
    settings = mpc_preset(mpc) if isinstance(mpc, str) else mpc
    if not isinstance(settings, MPCSettings):
        raise RegulatoryBackendError(
            f"mpc must be a preset name ({', '.join(MPC_PRESETS)}) or MPCSettings"
        )
    return MPCBackend(
        col.model, settings=settings, tick=tick, nominal_state=col.nominal_state(), n_rows=n_rows
    )


def trip_reasons(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, errors) -> list[str | None]:
    """Each row's trip from its end state (R, 82), its fields' extremes over the ticks
    (R, len(TRAJ_FIELDS), NaN where not finite) and its integration error (or None)."""
    finite = np.isfinite(x).all(axis=1) & ~np.isnan(lo).any(axis=1) & ~np.isnan(hi).any(axis=1)
    drained = lo[:, _T["M_min"]] <= 0.0  # a NaN compares False (no warning in numpy 2)
    outside = (lo[:, _T["x_min"]] < -COMPOSITION_TOL) | (hi[:, _T["x_max"]] > 1 + COMPOSITION_TOL)
    out: list[str | None] = [None] * x.shape[0]
    tripped = ~finite | drained | outside
    if not tripped.any() and all(e is None for e in errors):  # the usual step
        return out
    for i in np.flatnonzero(tripped | np.array([e is not None for e in errors], bool)):
        if errors[i] is not None:
            out[i] = f"integration failed: {errors[i]}"
        elif not finite[i]:
            out[i] = "non-finite state"
        elif drained[i]:
            out[i] = "holdup drained (M <= 0)"
        else:
            out[i] = "composition outside [0, 1]"
    return out


def per_row(value: Any, n: int, name: str) -> list:
    """One value per row: a list of ``n`` values, or one value for every row."""
    if isinstance(value, list):
        if len(value) != n:
            raise InvalidInputError(name, f"a per-row list needs {n} entries, got {len(value)}")
        return list(value)
    return [value] * n


class Columns:
    """N Column A envs as rows (see the module docstring); the constructor takes the env's
    keyword arguments, ``measurement`` and ``plant_params`` also as one value per row."""

    def __init__(
        self,
        n_rows: int,
        *,
        op: tuple[float, float],
        scenario: str | dict,
        submetric: str | None,
        backend: str,
        mpc: str | MPCSettings,
        pid: PISettings | None,
        protocol: str,
        horizon_min: float | None,
        envelope: Envelope = PAPER_ENVELOPE,
        tick: TickSettings | None = None,
        column: ColumnA | None = None,
        reward_contract: str = "v1",
        measurement: Measurement | list | None = None,
        plant_params: PlantParameters | dict | str | list | None = None,
    ) -> None:
        _check_settings(horizon_min, reward_contract)
        n = self.n = int(n_rows)
        self.col = column or ColumnA()
        self.tick = tick or TickSettings()
        self.protocol, self.horizon_min_arg = protocol, horizon_min
        self.envelope, self.reward_contract = envelope, reward_contract
        self._margin_keys = [(f"margin_{c}", f"cost_{c}") for c in envelope.names]
        self.backend_name = backend
        self.backend = make_backend(backend, self.col, tick=self.tick, mpc=mpc, pid=pid, n_rows=n)
        self.defaults = {"op": op, "scenario": scenario, "submetric": submetric}
        self.check_choice(self.defaults)  # fail at construction, not at the first reset
        if not (isinstance(op, str) and op == "random"):  # "random": drawn at every reset
            self.defaults["op"] = tuple(map(float, op))
        self.ticks = round(STEP_MIN / self.tick.dt_min)
        self.measurements = [_measurement(m) for m in per_row(measurement, n, "measurement")]
        self.analyzers = [
            None if m.exact else Analyzer(m, dt_min=self.tick.dt_min, step_min=STEP_MIN)
            for m in self.measurements
        ]
        # fixed per row: which rows have analyzers, and ticks per loop sample (0: the truth)
        self.sampled = np.array([a is not None for a in self.analyzers], bool)
        self.any_sampled = bool(self.sampled.any())
        self.loop_per = np.array([self._loop_sample_ticks(i) or 0 for i in range(n)], int)
        self.plant_args = [_plant_arg(p) for p in per_row(plant_params, n, "plant_params")]
        self.plants = [PlantParameters()] * n
        self.tick_plants: list[np.ndarray | None] = [None] * n  # G_FIELDS of a drawn plant
        self.x = np.zeros((n, self.col.model.n_states))
        self.k = np.zeros(n, int)
        self.iae_total = np.zeros(n)
        # the episode ended (a trip, or the horizon reached): the shells refuse a step
        self.ended = np.zeros(n, bool)
        self.last = np.zeros((n, 6))  # LT, VB, D, B, sp_y_D, sp_x_B applied last
        self.scenarios: list[Scenario | None] = [None] * n
        self.ops: list = [None] * n
        self.submetrics: list = [None] * n
        self.meas: list[tuple[float, float] | None] = [None] * n
        self.rngs: list[np.random.Generator | None] = [None] * n

    # -- generators ------------------------------------------------------------------------
    def rng(self, i: int) -> np.random.Generator:
        """Row i's generator (created unseeded on first use, as Gymnasium's ``np_random``)."""
        if self.rngs[i] is None:
            self.rngs[i], _ = seeding.np_random()
        return self.rngs[i]

    # -- choices and resets ----------------------------------------------------------------
    def check_choice(self, choice: dict) -> None:
        """Raise a named error for an unknown scenario, sub-metric or an invalid op."""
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
            try:
                arr = np.asarray(op, dtype=float)
            except (TypeError, ValueError):
                arr = np.full(1, np.nan)  # not two numbers
            bad = arr.shape != (2,) or not np.all(np.isfinite(arr))
            if bad or not (0 < arr[0] <= F_MAX_KMOL_MIN) or not (0 < arr[1] < 1):
                raise InvalidInputError(
                    "op",
                    f"expected (0 < F <= {F_MAX_KMOL_MIN:g} kmol/min, the observation's bound; "
                    f"0 < zF < 1), got {op!r}",
                )
        if sm == "nominal" and (isinstance(op, str) or not is_nominal(tuple(arr))):
            # every reset (a vector row's autoreset too, mid-step) would raise
            where = "a random op" if isinstance(op, str) else f"op={op!r}"
            raise InvalidInputError(
                "submetric",
                f"'nominal' is the nominal point (1, 0.5) only, not {where}: use "
                "'target_acquisition', 'disturbance_rejection' or 'random'",
            )

    @staticmethod
    def check_options(options: dict | None, valid: tuple[str, ...] = RESET_KEYS) -> dict:
        options = dict(options or {})
        unknown = set(options) - set(valid)
        if unknown:
            raise InvalidInputError(
                "options", f"unknown keys {sorted(unknown)}; valid: {', '.join(valid)}"
            )
        return options

    def _draw_random(self, choice: dict, rng: np.random.Generator) -> dict:
        out = dict(choice)
        if isinstance(out["op"], str) and out["op"] == "random":
            pts = grid_points()
            out["op"] = pts[int(rng.integers(len(pts)))]
        if isinstance(out["scenario"], str) and out["scenario"] == "random":
            arms = AGENT_ARMS if self.protocol == "agent" else BASELINE_ARMS
            out["scenario"] = arms[int(rng.integers(len(arms)))]
        if out["submetric"] == "random":
            if _default_submetric(out["op"]) == "nominal":
                out["submetric"] = "nominal"
            else:
                out["submetric"] = ("target_acquisition", "disturbance_rejection")[
                    int(rng.integers(2))
                ]
        return out

    def reset_row(self, i: int, options: dict) -> dict:
        """Start row i's episode with the defaults updated by ``options`` (``RESET_KEYS``),
        drawing what is random from the row's generator; returns the reset info."""
        return self.start_row(i, self.draw_start(i, options))

    def draw_start(self, i: int, options: dict) -> tuple:
        """Row i's next episode (scenario, op, sub-metric, plant, start state), drawn from its
        generator and checked; of the row only the generator moves (the vector env's reset
        restores it on a bad row): a bad option raises here, before any row of a reset
        starts (:meth:`start_row`)."""
        rng = self.rng(i)
        asked = {**self.defaults, **options}
        # the plant first: a seed meets the same drawn plant whatever its scenario and
        # "random" options draw after it (a stochastic feed drew before it, so it did not)
        plant = PlantParameters.parse(asked.get("params", self.plant_args[i]), rng)
        choice = self._draw_random(asked, rng)
        self.check_choice(choice)
        op = tuple(map(float, choice["op"]))
        submetric = choice["submetric"] or _default_submetric(op)
        scen = build_scenario(
            choice["scenario"],
            op=op,
            protocol=self.protocol,
            horizon_min=self.horizon_min_arg,
            rng=rng,  # drawn from only by a stochastic scenario
        )
        x0, mv0 = start_state(self.col, op, submetric)  # also checks the sub-metric at op
        if not plant.nominal:  # the true plant starts from its own steady state
            x0, mv0 = plant_start_state(plant, op, submetric)
        return scen, op, submetric, plant, x0, mv0

    def start_row(self, i: int, start: tuple) -> dict:
        """Start row i's episode from :meth:`draw_start`'s draw; returns the reset info."""
        scen, op, submetric, plant, x0, mv0 = start
        rng = self.rng(i)
        self.scenarios[i], self.ops[i], self.submetrics[i] = scen, op, submetric
        self._set_plant(i, plant)
        self.x[i], self.k[i], self.iae_total[i] = x0, 0, 0.0
        self.ended[i] = False
        feed, sp0 = scen.feed(0.0), scen.target(0.0)
        self.backend.reset_row(i, x0=x0, mv0=mv0, setpoint=sp0, feed=feed)
        D, B = (float(v) for v in self.col.model.level_flows(x0))
        self.last[i] = (mv0[0], mv0[1], D, B, *sp0)
        info = {
            "t_min": 0.0,
            "op": op,
            "scenario": scen.name,
            "submetric": submetric,
            "backend": self.backend_name,
            "target": sp0,
            "next_target": sp0,
            "feed": feed,
            "y_D": float(x0[IDX_YD]),
            "x_B": float(x0[IDX_XB]),
            "LT": mv0[0],
            "VB": mv0[1],
            "iae_total": 0.0,
        }
        if self.analyzers[i] is not None:
            self.meas[i] = self.analyzers[i].reset(x0[IDX_YD], x0[IDX_XB], rng)
            info["y_D_measured"], info["x_B_measured"] = self.meas[i]
        if not plant.nominal:
            info["plant_params"] = plant.as_dict()
        return info

    # -- the step --------------------------------------------------------------------------
    def feeds(self, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Each row's (F, zF, qF) at its time t (min), from its scenario (R, 3)."""
        s = self.scenarios
        return np.array([s[i].feed(ti) for i, ti in zip(rows.tolist(), t.tolist(), strict=True)])

    def targets(self, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Each row's operator target (y_D, x_B) at its time t (min), (R, 2)."""
        s = self.scenarios
        return np.array([s[i].target(ti) for i, ti in zip(rows.tolist(), t.tolist(), strict=True)])

    def horizons(self, rows: np.ndarray) -> np.ndarray:
        return np.array([self.scenarios[i].horizon_min for i in rows])

    def trip_penalty(self, rows: np.ndarray, t_min=None, *, horizons=None) -> np.ndarray:
        """The v1 terminal penalty of each row's episode ending at ``t_min`` (default: now),
        mole fraction·min: ``TRIP_PENALTY_PER_MIN`` × the minutes left of the horizon."""
        t = self.k[rows] * STEP_MIN if t_min is None else np.asarray(t_min, float)
        h = self.horizons(rows) if horizons is None else horizons
        return TRIP_PENALTY_PER_MIN * np.maximum(h - t, STEP_MIN)

    def step_rows(self, rows: np.ndarray, actions: np.ndarray):
        """One step of ``rows`` with ``actions`` (R, 2 finite mole fractions; clipped to
        [0, 1] here): (obs (R, 15), reward (R,), terminated, truncated, info columns: see
        :meth:`_info_columns`)."""
        rows = np.asarray(rows, int)
        raw = np.asarray(actions, float)
        clipped = raw.clip(0.0, 1.0)
        t0 = self.k[rows] * STEP_MIN
        feeds, targets = self.feeds(rows, t0), self.targets(rows, t0)
        adv = self.advance(rows, clipped, feeds)
        dt, traj = self.tick.dt_min, adv.traj
        y, xb = traj[:, _T["y_D"]], traj[:, _T["x_B"]]
        step_iae = iae(y, xb, targets[:, :1], targets[:, 1:], dt)
        track = iae(y, xb, traj[:, _T["sp_y_D"]], traj[:, _T["sp_x_B"]], dt)
        ok = np.array([e is None for e in adv.errors])
        tripped = np.array([t is not None for t in adv.trips])
        self._commit(rows, adv, ok, tripped, step_iae, track)
        horizons, t_end = self.horizons(rows), self.k[rows] * STEP_MIN
        reward = self._reward(rows, t0, step_iae, tripped, horizons)
        truncated = ~tripped & at_horizon(t_end, horizons)
        self.ended[rows] = tripped | truncated
        now = {"feeds": self.feeds(rows, t_end), "targets": self.targets(rows, t_end)}
        every = np.ones(len(rows), bool)
        cols = self._info_columns(rows, adv, ok, every, t_end, raw, clipped, feeds, targets, now)
        cols["iae"], cols["iae_tracking"] = (step_iae, every), (track, every)
        obs = self.observe(rows, **now, horizons=horizons, t=t_end)
        return obs, reward, tripped, truncated, cols

    def _commit(self, rows, adv: Advance, ok, tripped, step_iae, track) -> None:
        """The clock of ``rows`` on; the plant state of those that did not trip, the IAE total
        and last MVs of those whose step was integrated (a failed step's IAEs become inf)."""
        self.k[rows] += 1
        if not tripped.any():  # the usual step (a failed step trips): every row, no masks
            self.x[rows] = adv.x
            self.iae_total[rows] += step_iae
            self.last[rows] = adv.traj[:, _LAST, -1]
            return
        self.x[rows[~tripped]] = adv.x[~tripped]
        step_iae[~ok], track[~ok] = np.inf, np.inf
        self.iae_total[rows[ok]] += step_iae[ok]
        self.last[rows[ok]] = adv.traj[:, _LAST, -1][ok]

    def _reward(self, rows, t0, step_iae, tripped, horizons) -> np.ndarray:
        if not tripped.any():  # every step integrated and physical: its IAE is finite
            return -step_iae
        if self.reward_contract == "v1":  # one terminal penalty for every trip
            return np.where(tripped, -self.trip_penalty(rows, t0, horizons=horizons), -step_iae)
        return np.where(np.isfinite(step_iae), -step_iae, V0_FAILURE_REWARD)

    def _info_columns(
        self, rows, adv: Advance, ok, every, t_end, raw, clipped, feeds, targets, now
    ):
        """The step's info as columns: {key: (values (R, ...), rows that have the key)}.
        A row whose step could not be integrated has only ``t_min``, ``trip``, the IAEs and
        ``cost`` (its last physical state is kept). :func:`info_row` reads one row."""
        last = adv.traj[:, :, -1]
        cols = {"t_min": (t_end, every)}
        for f in ("y_D", "x_B", "LT", "VB", "D", "B", "M_D", "M_B"):
            cols[f] = (last[:, _T[f]], ok)
        named = {
            "F": feeds[:, 0],
            "zF": feeds[:, 1],
            "qF": feeds[:, 2],
            "feed": feeds,
            "setpoint_requested": clipped,
            "setpoint_applied": last[:, _T["sp_y_D"] : _T["sp_x_B"] + 1].copy(),
            "target": targets,
            "next_target": now["targets"],
            "action_clipped": (raw != clipped).any(axis=1),
            "inverted_setpoint": clipped[:, 0] <= clipped[:, 1],
            "mpc_solves": np.full(len(rows), self.solves_per_step()),
        }
        cols |= {k: (v, ok) for k, v in named.items()}
        cols["iae_total"] = (np.where(ok, self.iae_total[rows], np.inf), every)
        cols["trip"] = (np.array(adv.trips, object), every)
        worst = self.envelope.worst_from_extremes(adv.lo, adv.hi)
        costs = (worst < 0.0).astype(float)
        for k, (margin, cost) in enumerate(self._margin_keys):
            cols[margin], cols[cost] = (worst[:, k], ok), (costs[:, k], ok)
        cols["cost"] = (np.where(ok, costs.max(axis=1, initial=0.0), 1.0), every)
        seen = ok & self.sampled[rows] if self.any_sampled else None
        if seen is not None and seen.any():  # the analyzers' latest samples, where there are
            meas = np.array(
                [self.meas[i] if s else (np.nan, np.nan) for i, s in zip(rows, seen, strict=True)]
            )
            cols["y_D_measured"], cols["x_B_measured"] = (meas[:, 0], seen), (meas[:, 1], seen)
        cols["trajectory"] = (adv.traj, ok)
        return cols

    def solves_per_step(self) -> int:
        """QP solves in one step (0 for PI)."""
        return 0 if self.backend_name == "pid" else self.ticks // self.backend.ticks_per_sample

    def advance(self, rows: np.ndarray, setpoints: np.ndarray, feeds: np.ndarray) -> Advance:
        """One 5-min step of the regulatory layer and plant for ``rows`` from their states
        (committing only the regulator's state and the analyzers, which sample along it
        where it stays physical); the caller moves the plant state and the clock."""
        n_r = len(rows)
        per_row = self.loop_per[rows]
        kinds = sorted(set(per_row.tolist()))
        if len(kinds) == 1:  # one kind of row (the usual case): no gathering
            x, traj, lo, hi, errors = self._advance_group(rows, setpoints, feeds, kinds[0])
        else:
            x = np.full((n_r, self.x.shape[1]), np.nan)
            traj = np.full((n_r, len(TRAJ_FIELDS), self.ticks), np.nan)
            lo, hi = (
                np.full((n_r, len(TRAJ_FIELDS)), np.nan),
                np.full((n_r, len(TRAJ_FIELDS)), np.nan),
            )
            errors: list = [None] * n_r
            for per in kinds:
                idx = np.flatnonzero(per_row == per)
                part = self._advance_group(rows[idx], setpoints[idx], feeds[idx], per)
                x[idx], traj[idx], lo[idx], hi[idx] = part[:4]
                for j, e in zip(idx, part[4], strict=True):
                    errors[j] = e
        trips = trip_reasons(x, lo, hi, errors)
        for j in np.flatnonzero(self.sampled[rows] & (per_row == 0)) if self.any_sampled else ():
            if trips[j] is None:  # loops on the truth: the analyzers sample after
                self._sample(rows[j], traj[j], 0)
        return Advance(x=x, traj=traj, lo=lo, hi=hi, errors=errors, trips=trips)

    def _advance_group(self, rows, setpoints, feeds, per: int):
        """The step of rows whose loops see the truth (``per`` 0) or analyzer samples every
        ``per`` ticks: (x, traj, lo, hi, errors)."""
        if per:
            return self._advance_on_analyzers(rows, setpoints, feeds, per)
        g = [self.tick_plants[i] for i in rows.tolist()]
        out = self.backend.step(
            rows, self.x[rows], requested=setpoints, feeds=feeds, n_ticks=self.ticks, plant=g
        )
        return out.x, out.traj, out.lo, out.hi, out.errors

    def _sample(self, i: int, traj: np.ndarray, first_tick: int) -> None:
        """Row i's analyzers take in tick rows ``traj`` starting at ``first_tick`` of the
        step now (times from the episode start)."""
        n = traj.shape[1]
        t = self.k[i] * STEP_MIN + self.tick.dt_min * (first_tick + np.arange(1, n + 1))
        self.meas[i] = self.analyzers[i].advance(t, traj[_T["y_D"]], traj[_T["x_B"]], self.rng(i))

    def _advance_on_analyzers(self, rows, setpoints, feeds, per: int):
        """The step of rows whose loops see the latest analyzer sample, held until the next:
        one block per sample period. A row that trips keeps its analyzers as they were."""
        snaps = [(self.analyzers[i].state(), self.meas[i]) for i in rows]
        n_r, T = len(rows), self.ticks
        X = self.x[rows].copy()
        traj = np.full((n_r, len(TRAJ_FIELDS), T), np.nan)
        errors: list = [None] * n_r
        alive = np.arange(n_r)
        for b in range(T // per):
            r = rows[alive]
            g = [np.array([*self.plants[i].tick_vector(), 1.0, *self.meas[i]]) for i in r]
            out = self.backend.step(
                r, X[alive], requested=setpoints[alive], feeds=feeds[alive], n_ticks=per, plant=g
            )
            traj[alive, :, b * per : (b + 1) * per] = out.traj
            ok = np.array([e is None for e in out.errors])
            for pos, j in enumerate(alive):
                errors[j] = out.errors[pos]
                if ok[pos]:
                    self._sample(rows[j], out.traj[pos], b * per)
            X[alive[ok]] = out.x[ok]
            X[alive[~ok]] = np.nan
            alive = alive[ok]
            if not len(alive):
                break
        lo, hi = extremes(traj)
        for j, trip in enumerate(trip_reasons(X, lo, hi, errors)):
            if trip is not None:
                i = rows[j]
                self.analyzers[i].set_state(snaps[j][0])
                self.meas[i] = snaps[j][1]
        return X, traj, lo, hi, errors

    # -- the gate's hold ---------------------------------------------------------------------
    def hold(
        self, rows: np.ndarray, setpoints: np.ndarray, n_steps: int, *, held: bool
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Simulate ``rows`` ``n_steps`` steps ahead with ``setpoints`` (one pair per row)
        held, the feed frozen at its value now (``held``) or following the scenario, and
        restore them: (traj (R, len(TRAJ_FIELDS), n_steps · ticks), steps done (R,), trip
        (R,)). A row stops at its trip (the tripping step counts); later samples are NaN."""
        rows = np.asarray(rows, int)
        sp = np.asarray(setpoints, float).reshape(len(rows), 2)
        saved = [self.get_state(i) for i in rows]
        try:
            if held:
                for i in rows:
                    self.scenarios[i] = self.scenarios[i].held(self.k[i] * STEP_MIN)
            traj = np.full((len(rows), len(TRAJ_FIELDS), n_steps * self.ticks), np.nan)
            steps = np.zeros(len(rows), int)
            trip = np.full(len(rows), None, object)
            todo = np.arange(len(rows))
            constant = held or all(self.scenarios[i].constant_feed for i in rows)
            if constant and self.backend_name == "pid" and len(rows):
                todo = self._hold_one_block(rows, sp, n_steps, traj, steps, trip)
                for j in todo:  # back to the start for the step-by-step run
                    self.set_state(rows[j], saved[j])
                    if held:
                        t = saved[j].step_index * STEP_MIN
                        self.scenarios[rows[j]] = saved[j].scenario.held(t)
            if len(todo):
                self._hold_stepwise(rows[todo], sp[todo], n_steps, traj, steps, trip, todo)
        finally:
            for i, s in zip(rows, saved, strict=True):
                self.set_state(i, s)
        return traj, steps, trip

    def _hold_stepwise(self, rows, sp, n_steps, traj, steps, trip, slots) -> None:
        T = self.ticks
        alive = np.arange(len(rows))
        for s in range(n_steps):
            if not len(alive):
                break
            r = rows[alive]
            adv = self.advance(r, sp[alive], self.feeds(r, self.k[r] * STEP_MIN))
            ok = np.array([e is None for e in adv.errors])
            cont = np.array([t is None for t in adv.trips])
            for j, a in enumerate(alive):
                if ok[j]:
                    traj[slots[a], :, s * T : (s + 1) * T] = adv.traj[j]
                    steps[slots[a]] += 1
                if not cont[j]:
                    trip[slots[a]] = adv.trips[j]
            self.x[r[cont]] = adv.x[cont]
            self.k[r[cont]] += 1
            alive = alive[cont]

    def _hold_one_block(self, rows, sp, n_steps, traj, steps, trip) -> np.ndarray:
        """The PI hold in one call: with the feed frozen and the setpoint held the block's
        parameters are constant, so ``n_steps`` steps are one block of n_steps · ticks (the
        same ticks and certificate groups as step by step). Rows on analyzers, rows that
        needed CVODES and rows whose run failed are returned to be run step by step."""
        T = self.ticks
        quick = self.loop_per[rows] == 0
        idx = np.flatnonzero(quick)
        if not len(idx):
            return np.arange(len(rows))
        r = rows[idx]
        g = [self.tick_plants[i] for i in r.tolist()]
        out = self.backend.step(
            r,
            self.x[r],
            requested=sp[idx],
            feeds=self.feeds(r, self.k[r] * STEP_MIN),
            n_ticks=n_steps * T,
            plant=g,
        )
        redo = out.redone | np.array([e is not None for e in out.errors])
        seg = out.traj.reshape(len(r), len(TRAJ_FIELDS), n_steps, T).transpose(0, 2, 1, 3)
        lo, hi = extremes(seg)  # (R, n_steps, fields)
        for j in np.flatnonzero(~redo):
            reasons = trip_reasons(np.zeros((n_steps, 1)), lo[j], hi[j], [None] * n_steps)
            s = next((k for k, t in enumerate(reasons) if t is not None), None)
            done = n_steps if s is None else s + 1
            traj[idx[j], :, : done * T] = out.traj[j, :, : done * T]
            steps[idx[j]] = done
            trip[idx[j]] = None if s is None else reasons[s]
        return np.concatenate([np.flatnonzero(~quick), idx[redo]]).astype(int)

    # -- observation -------------------------------------------------------------------------
    def observe(
        self, rows: np.ndarray, *, feeds=None, targets=None, horizons=None, t=None
    ) -> np.ndarray:
        """The observation (``OBS_FIELDS``) of each row now, (R, 15) float32 (``feeds``,
        ``targets``, ``horizons`` and the time ``t`` now, when the caller has them)."""
        rows = np.asarray(rows, int)
        t = self.k[rows] * STEP_MIN if t is None else t
        feed = self.feeds(rows, t) if feeds is None else feeds
        tgt = self.targets(rows, t) if targets is None else targets
        x, last = self.x[rows], self.last[rows]
        obs = np.empty((len(rows), 15), np.float32)
        obs[:, 0], obs[:, 1] = x[:, IDX_YD], x[:, IDX_XB]
        for j in np.flatnonzero(self.sampled[rows]) if self.any_sampled else ():
            # a noisy sample can leave [0, 1]: clipped to the space (info keeps it raw)
            obs[j, :2] = np.clip(self.meas[rows[j]], OBS_LOW[:2], OBS_HIGH[:2])
        obs[:, 2:6] = last[:, :4]
        obs[:, 6:8] = feed[:, :2]
        obs[:, 8], obs[:, 9] = x[:, IDX_MD], x[:, IDX_MB]
        obs[:, 10:12], obs[:, 12:14] = last[:, 4:6], tgt
        obs[:, 14] = t / (self.horizons(rows) if horizons is None else horizons)
        return obs

    # -- state -------------------------------------------------------------------------------
    def get_state(self, i: int) -> EnvState:
        x = self.x[i].copy()
        x.flags.writeable = False
        rng = self.rngs[i]
        last = self.last[i]
        analyzer = self.analyzers[i]
        return EnvState(
            x=x,
            backend=self.backend.get_row(i),
            step_index=int(self.k[i]),
            scenario=self.scenarios[i],
            op=self.ops[i],
            submetric=self.submetrics[i],
            iae_total=float(self.iae_total[i]),
            last={
                "LT": float(last[0]),
                "VB": float(last[1]),
                "D": float(last[2]),
                "B": float(last[3]),
                "sp": (float(last[4]), float(last[5])),
            },
            rng=None if rng is None else rng.bit_generator.state,
            analyzer=None if analyzer is None else analyzer.state(),
            plant=self.plants[i],
            ended=bool(self.ended[i]),
        )

    def set_state(self, i: int, state: EnvState) -> None:
        self.backend.set_row(i, state.backend)  # first: it refuses another backend's state
        self.x[i] = state.x
        self.k[i], self.scenarios[i] = state.step_index, state.scenario
        self.ops[i], self.submetrics[i] = state.op, state.submetric
        self.iae_total[i] = state.iae_total
        # a state of an earlier version carries no ``ended``: the horizon is what it tells
        self.ended[i] = state.ended or bool(
            at_horizon(state.step_index * STEP_MIN, state.scenario.horizon_min)
        )
        L = state.last
        self.last[i] = (L["LT"], L["VB"], L["D"], L["B"], *L["sp"])
        self._set_plant(i, state.plant if state.plant is not None else PlantParameters())
        if self.analyzers[i] is not None and state.analyzer is not None:
            self.analyzers[i].set_state(state.analyzer)
            self.meas[i] = self.analyzers[i].latest
        if state.rng is not None:  # in place: a reference to the row's generator stays live
            if self.rngs[i] is None:
                self.rngs[i] = np.random.Generator(np.random.PCG64())
            self.rngs[i].bit_generator.state = state.rng

    def _set_plant(self, i: int, plant: PlantParameters) -> None:
        """Row i's true plant, and the general tick's ``G_FIELDS`` for it with the loops on
        the truth (None for Column A: the default tick, the paper's path)."""
        self.plants[i] = plant
        self.tick_plants[i] = (
            None if plant.nominal else np.array([*plant.tick_vector(), 0.0, 0.0, 0.0])
        )

    def _loop_sample_ticks(self, i: int) -> int | None:
        """Ticks per analyzer sample for a row whose loops see the analyzers, else None."""
        m = self.measurements[i]
        if m.regulatory != "analyzer":
            return None
        if self.backend_name != "pid":
            raise InvalidInputError(
                "measurement",
                "regulatory='analyzer' needs backend='pid': the MPC controls on the full plant "
                "state (an MPC on analyzers needs a state estimator, which is not built)",
            )
        period = self.analyzers[i].period / self.tick.dt_min
        per = round(period)
        if not is_whole(period) or per < 1 or self.ticks % per:
            raise InvalidInputError(
                "measurement",
                f"regulatory='analyzer' needs a sample period that divides the {STEP_MIN:g}-min "
                f"step in whole ticks, got {self.analyzers[i].period:g} min",
            )
        return per


#: the trajectory rows of the MVs and setpoints an env holds as applied last
_LAST = np.array([_T[f] for f in ("LT", "VB", "D", "B", "sp_y_D", "sp_x_B")])


def _default_submetric(op) -> str:
    return "nominal" if is_nominal(op) else "target_acquisition"


def info_row(cols: dict, j: int, dt_min: float) -> StepInfo:
    """Row j of :meth:`Columns._info_columns` as the single env's info (see
    :func:`info_value`)."""
    t0 = cols["t_min"][0].item(j) - STEP_MIN
    return {
        # a scalar column's entry as a Python object (what info_value gives), read directly
        key: values.item(j)
        if values.ndim == 1
        else info_value(key, values[j], t0=t0, dt_min=dt_min)
        for key, (values, has) in cols.items()
        if has[j]
    }


def info_value(key: str, v, *, t0: float, dt_min: float):
    """One row's info value as the single env gives it: Python scalars, tuples for pairs,
    the trajectory as {"t_min": tick times from ``t0`` (min), field: values}."""
    if key == "trajectory":
        t = t0 + dt_min * np.arange(1, v.shape[1] + 1)
        return {"t_min": t, **dict(zip(TRAJ_FIELDS, v, strict=True))}
    if isinstance(v, np.ndarray):
        return tuple(v.astype(float).tolist())
    if isinstance(v, np.generic):
        return v.item()
    return v


def _measurement(m) -> Measurement:
    m = m or Measurement()
    if not isinstance(m, Measurement):
        raise InvalidInputError("measurement", "expected a columna_gym.Measurement")
    return m


def _plant_arg(p):
    """A row's default episode plant: a :class:`PlantParameters` or ``"random"``."""
    if p is None:
        return PlantParameters()
    if isinstance(p, str) and p == "random":
        return p
    return PlantParameters.parse(p)


def _check_settings(horizon_min: float | None, reward_contract: str) -> None:
    if horizon_min is not None:
        if not is_whole_steps(horizon_min):
            raise InvalidInputError(
                "horizon_min", f"{horizon_min!r} must be a positive multiple of 5"
            )
    if reward_contract not in REWARD_CONTRACTS:
        raise InvalidInputError(
            "reward_contract", f"{reward_contract!r}; valid: {', '.join(REWARD_CONTRACTS)}"
        )
