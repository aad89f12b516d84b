"""``gym.make_vec("columna/ColumnA-v1", num_envs=N)``: N columns stepped in one compiled call."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .env import STEP_MIN, TRIP_PENALTY_PER_MIN, ColumnAEnv, EnvState
from .errors import InvalidInputError
from .model import IDX_MB, IDX_MD, IDX_XB, IDX_YD
from .regulatory.batch_block import batch_tick_block
from .regulatory.closed_loop import TRAJ_FIELDS, LoopParams, loop_vector
from .regulatory.mpc import LinearMPC, solve_batch
from .uncertainty import PlantParameters

__all__ = ["ColumnAVectorEnv"]

_T = {name: i for i, name in enumerate(TRAJ_FIELDS)}
_TRIP_TOL = 1e-9
_RESET_KEYS = ("op", "scenario", "submetric", "reset_mask")


class ColumnAVectorEnv(VectorEnv):
    """N copies of :class:`~columna_gym.env.ColumnAEnv` advanced together.

    Every step runs the regulatory ticks of all N columns in one compiled call (generated C
    with the batch as the inner loop, split over the CPU's threads); with the MPC backend the
    N QPs of a step are solved together (one factorization per linearization). Each sub-env's
    trajectory is the single env's (bit for bit for PI; to the QP solver's tolerance for MPC:
    ``tests/test_vector_env.py``).

    ## Spaces

    ``single_action_space`` / ``single_observation_space`` are the single env's; the batched
    spaces add a leading axis of ``num_envs``.

    ## Step, reward, termination

    As the single env, per row. Gymnasium 1.x autoreset (``metadata["autoreset_mode"]``):
    ``NEXT_STEP`` (default) resets a finished sub-env on the next ``step`` (its action is
    ignored, reward 0, the reset info), ``SAME_STEP`` resets it within the step and puts the
    final observation and info under ``info["final_obs"]`` / ``info["final_info"]``,
    ``DISABLED`` leaves resets to the caller (``options["reset_mask"]``). A tripped column
    never disturbs the others.

    ## Information

    Batched as Gymnasium does: each key holds an array over the sub-envs with a boolean
    ``_key`` mask of the rows it is defined for. The keys are the single env's scalars
    (compositions, MVs, feed, holdups, ``iae``, ``iae_tracking``, ``iae_total``, the nine
    ``margin_<name>``, ``cost`` and ``cost_<name>``, ``trip``...), pairs as (N, 2) arrays, and
    ``trajectory`` as an (N, len(TRAJ_FIELDS), ticks) array in ``TRAJ_FIELDS`` order.

    ## Arguments

    ``num_envs`` and the single env's keyword arguments (``op``, ``scenario``, ``submetric``,
    ``backend``, ``mpc``, ``pid``, ``protocol``, ``horizon_min``, ``envelope``, ``tick``,
    ``reward_contract``), plus ``autoreset_mode``. ``reset(seed=s, options=...)`` seeds sub-env
    i with s + i (or takes a list of seeds); each option is one value for every sub-env or a
    list of ``num_envs`` values (``"random"`` allowed, drawn by the sub-env's generator), and
    ``options["reset_mask"]`` resets only the rows it marks. An autoreset repeats the options of
    the row's last explicit reset (so a row set to ``op="random"`` keeps drawing points).

    ## Forking

    ``get_state(i)`` / ``set_state(i, state)`` take and restore the :class:`EnvState` of one
    sub-env (interchangeable with the single env's); ``fork(i)`` returns an independent
    single env at that state. ``get_states()`` / ``set_states()`` do all rows.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": [],
    }

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **env_kwargs: Any,
    ) -> None:
        if not isinstance(num_envs, int | np.integer) or num_envs < 1:
            raise InvalidInputError("num_envs", f"{num_envs!r} must be a positive integer")
        if env_kwargs.get("render_mode") is not None:
            raise InvalidInputError("render_mode", "the vector env does not render")
        env_kwargs.pop("render_mode", None)
        m = env_kwargs.get("measurement")
        if m is not None and not m.exact:
            raise InvalidInputError(
                "measurement", "the vector env measures exactly; use the single env for analyzers"
            )
        pp = env_kwargs.get("plant_params")
        if pp is not None and not PlantParameters.parse(pp).nominal:
            raise InvalidInputError(
                "plant_params",
                "the vector env runs the nominal plant; use the single env for plant uncertainty",
            )
        mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.num_envs = int(num_envs)
        first = ColumnAEnv(**env_kwargs)
        # The sub-envs share one column object (the compiled functions) and do resets,
        # scenario bookkeeping and forks; the vector env does the stepping.
        self.envs = [first] + [
            ColumnAEnv(**{**env_kwargs, "column": first.col}) for _ in range(num_envs - 1)
        ]
        self.col, self.tick, self.envelope = first.col, first.tick, first.envelope
        self.backend_name = first.backend_name
        self.reward_contract = first.reward_contract
        self.single_action_space = first.action_space
        self.single_observation_space = first.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._ticks = first.ticks_per_step
        self._block = batch_tick_block(self.col.model, self.tick)
        if self.backend_name == "pid":
            loops = first.backend.loops
        else:
            s = first.backend.settings
            loops = LoopParams(mv_bounds=s.mv_bounds, max_rate=s.max_rate or 1e9)
            self._mpc = s
            self._k_s = first.backend.ticks_per_sample
        self._p0 = loop_vector(req=(0, 0), feed=(0, 0, 0), loops=loops, dt_min=self.tick.dt_min)
        n = self.num_envs
        self._x = np.zeros((n, self.col.model.n_states))
        self._z = np.zeros((n, 8))
        self._mv = np.zeros((n, 2))
        self._ctrl: list[LinearMPC | None] = [None] * n
        self._k = np.zeros(n, int)
        self._iae_total = np.zeros(n)
        self._last = np.zeros((n, 6))  # LT, VB, D, B, sp_y, sp_x
        self._scen: list = [None] * n
        # The scenarios as arrays (piecewise constant in time): feed and target per row.
        self._onset = np.zeros(n)
        self._horizon = np.ones(n)
        self._feed_pre, self._feed_post = np.zeros((n, 3)), np.zeros((n, 3))
        self._tgt_pre, self._tgt_post = np.zeros((n, 2)), np.zeros((n, 2))
        self._done = np.zeros(n, bool)
        self._options: list[dict] = [{} for _ in range(n)]
        self._ready = False

    # -- Gymnasium API ---------------------------------------------------------------------
    def step(self, actions, *, active: np.ndarray | None = None):
        """Step every sub-env; ``active`` (booleans) leaves the unmarked rows where they are
        (reward 0, not done, no step info): for wrappers that end a row themselves, as the
        batched gate does with a fatal block (then :meth:`mark_done`)."""
        if not self._ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = self._check_actions(actions)
        n = self.num_envs
        mode = self.metadata["autoreset_mode"]
        stepping = ~self._done if mode == AutoresetMode.NEXT_STEP else np.ones(n, bool)
        if active is not None:
            stepping = stepping & np.asarray(active, bool)
        rew = np.zeros(n)
        term, trunc = np.zeros(n, bool), np.zeros(n, bool)
        info = self._advance(a, stepping, rew, term, trunc)
        obs = self._obs()
        if mode == AutoresetMode.NEXT_STEP and self._done.any():
            rows = np.flatnonzero(self._done)
            reset_info = self._reset_rows(rows, seeds=[None] * len(rows), options={})
            obs[rows] = self._obs()[rows]
            info = _merge(info, reset_info, rows)
        if mode == AutoresetMode.SAME_STEP:
            ended = np.flatnonzero(term | trunc)
            if len(ended):
                info["final_obs"] = np.empty(n, object)
                info["_final_obs"] = np.zeros(n, bool)
                info["final_info"] = _rows_info(info, ended, n)
                info["_final_info"] = info["_final_obs"]
                for i in ended:
                    info["final_obs"][i] = obs[i].copy()
                info["_final_obs"][ended] = True
                reset_info = self._reset_rows(ended, seeds=[None] * len(ended), options={})
                obs[ended] = self._obs()[ended]
                info = _merge(info, reset_info, ended, keep=("final_obs", "final_info"))
            self._done[:] = False
        else:
            self._done = term | trunc
        return obs, rew, term, trunc, info

    def mark_done(self, rows) -> None:
        """Treat ``rows`` as finished: under ``NEXT_STEP`` they reset on the next step."""
        self._done[np.asarray(rows, int)] = True

    @property
    def t_min(self) -> np.ndarray:
        """Each row's time into its episode (min)."""
        return self._k * STEP_MIN

    @property
    def state_vectors(self) -> np.ndarray:
        """The plant states (N, 82), a read-only view (``ColumnAEnv.state_vector`` per row)."""
        v = self._x.view()
        v.flags.writeable = False
        return v

    @property
    def ticks_per_step(self) -> int:
        return self._ticks

    def targets_now(self) -> np.ndarray:
        """Each row's operator target (y_D, x_B) now, (N, 2)."""
        return self._targets(np.arange(self.num_envs), self.t_min)

    def trip_penalty(self) -> np.ndarray:
        """Each row's v1 terminal penalty if its episode ended now (``ColumnAEnv.trip_penalty``)."""
        return TRIP_PENALTY_PER_MIN * np.maximum(self._horizon - self.t_min, STEP_MIN)

    @property
    def done(self) -> np.ndarray:
        """The rows that finished at the last step (and reset at the next, ``NEXT_STEP``)."""
        return self._done.copy()

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        n = self.num_envs
        options = dict(options or {})
        unknown = set(options) - set(_RESET_KEYS)
        if unknown:
            raise InvalidInputError(
                "options", f"unknown keys {sorted(unknown)}; valid: {', '.join(_RESET_KEYS)}"
            )
        mask = options.pop("reset_mask", None)
        if mask is not None and not self._ready:
            raise InvalidInputError("reset_mask", "the first reset resets every sub-env")
        rows = np.arange(n) if mask is None else np.flatnonzero(np.asarray(mask, bool))
        if mask is not None and np.asarray(mask).shape != (n,):
            raise InvalidInputError("reset_mask", f"expected {n} booleans")
        if seed is None or isinstance(seed, int | np.integer):
            seeds = [None if seed is None else int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise InvalidInputError("seed", f"expected {n} seeds, got {len(seeds)}")
        info = self._reset_rows(
            rows, seeds=[seeds[i] for i in rows], options=options, explicit=True
        )
        self._done[rows] = False
        self._ready = True
        return self._obs(), info

    def close_extras(self, **kwargs: Any) -> None:
        for e in self.envs:
            e.close()

    # -- forking ---------------------------------------------------------------------------
    def get_state(self, i: int) -> EnvState:
        """The :class:`EnvState` of sub-env ``i`` (restorable into a single env too)."""
        i = self._row(i)
        x = self._x[i].copy()
        x.flags.writeable = False
        env = self.envs[i]
        rng = env.rng_state()
        if self.backend_name == "pid":
            backend = (self._z[i].copy(),)
        else:
            ctrl = self._ctrl[i]
            backend = (self._z[i].copy(), tuple(self._mv[i]), ctrl.get_memory(), ctrl)
        last = self._last[i]
        return EnvState(
            x=x,
            backend=backend,
            step_index=int(self._k[i]),
            scenario=self._scen[i],
            op=env.op,
            submetric=env.submetric,
            iae_total=float(self._iae_total[i]),
            last={
                "LT": float(last[0]),
                "VB": float(last[1]),
                "D": float(last[2]),
                "B": float(last[3]),
                "sp": (float(last[4]), float(last[5])),
            },
            rng=rng,
        )

    def set_state(self, i: int, state: EnvState) -> None:
        """Restore sub-env ``i`` to ``state`` (from :meth:`get_state` or a single env)."""
        i = self._row(i)
        env = self.envs[i]
        env.set_state(state)
        self._x[i] = state.x
        self._z[i] = state.backend[0]
        if self.backend_name == "mpc":
            self._mv[i] = state.backend[1]
            self._ctrl[i] = env.backend.controller
        self._k[i] = state.step_index
        self._set_scenario(i, state.scenario)
        self._iae_total[i] = state.iae_total
        L = state.last
        self._last[i] = (L["LT"], L["VB"], L["D"], L["B"], *L["sp"])
        self._done[i] = False
        self._ready = True

    def get_states(self) -> list[EnvState]:
        return [self.get_state(i) for i in range(self.num_envs)]

    def set_states(self, states: Sequence[EnvState]) -> None:
        if len(states) != self.num_envs:
            raise InvalidInputError("states", f"expected {self.num_envs}, got {len(states)}")
        for i, s in enumerate(states):
            self.set_state(i, s)

    def fork(self, i: int, *, hold_disturbance: bool = True) -> ColumnAEnv:
        """An independent single env at sub-env ``i``'s state (see ``ColumnAEnv.fork``)."""
        i = self._row(i)
        env = self.envs[i]
        env.set_state(self.get_state(i))
        return env.fork(hold_disturbance=hold_disturbance)

    def hold_batch(
        self,
        setpoints: np.ndarray,
        n_steps: int,
        *,
        rows: np.ndarray | None = None,
        hold_disturbance: bool = True,
    ):
        """Simulate ``rows`` (default all) ``n_steps`` steps ahead with ``setpoints`` (one
        pair per row) held, without touching this env; the feed is frozen at its value now
        (``hold_disturbance``) or follows the scenario.

        Returns (traj (R, len(TRAJ_FIELDS), n_steps · ticks), steps_done (R,), trip (R,)):
        what the counterfactual gate judges, as ``ColumnAEnv.simulate_hold`` on a fork
        would give it per row. Rows that trip stop; their later samples are NaN.
        """
        rows = np.arange(self.num_envs) if rows is None else np.asarray(rows, int)
        sp = np.asarray(setpoints, float)
        if self.backend_name == "pid" and hold_disturbance and len(rows):
            traj, steps, trip, redo = self._hold_pid(rows, sp, n_steps)
            if redo.any():  # rows the RK4 certificate sent to CVODES: step by step, as a fork
                t2, s2, tr2 = self._hold_stepwise(rows[redo], sp[redo], n_steps, True)
                traj[redo], steps[redo], trip[redo] = t2, s2, tr2
            return traj, steps, trip
        return self._hold_stepwise(rows, sp, n_steps, hold_disturbance)

    def _hold_stepwise(self, rows, sp, n_steps: int, hold_disturbance: bool):
        saved = self._snapshot(rows)
        try:
            scen = list(self._scen)
            if hold_disturbance:
                for i in rows:
                    self._set_scenario(i, scen[i].held(self._k[i] * STEP_MIN))
            ticks = self._ticks
            traj = np.full((len(rows), len(TRAJ_FIELDS), n_steps * ticks), np.nan)
            steps = np.zeros(len(rows), int)
            trip = np.full(len(rows), None, object)
            alive = np.ones(len(rows), bool)
            for s in range(n_steps):
                live = rows[alive]
                if not len(live):
                    break
                out = self._run_rows(live, sp[alive])
                j_alive = np.flatnonzero(alive)
                err = np.array([e is not None for e in out["errors"]])
                tripped = np.array([t is not None for t in out["trip"]])
                ok = ~err
                traj[j_alive[ok], :, s * ticks : (s + 1) * ticks] = out["traj"][ok]
                steps[j_alive[ok]] += 1
                for r in np.flatnonzero(err):
                    trip[j_alive[r]] = f"integration failed: {out['errors'][r]}"
                for r in np.flatnonzero(tripped):
                    trip[j_alive[r]] = out["trip"][r]
                cont = ok & ~tripped
                self._x[live[cont]] = out["x"][cont]
                self._z[live[cont]] = out["z"][cont]
                self._k[live[cont]] += 1
                alive[j_alive[~cont]] = False
            if hold_disturbance:
                for i in rows:
                    self._set_scenario(i, scen[i])
        finally:
            self._restore(rows, saved)
        return traj, steps, trip

    def _hold_pid(self, rows: np.ndarray, sp: np.ndarray, n_steps: int):
        """The PI fork in one call: with the feed frozen and the setpoint held the block's
        parameters are constant, so ``n_steps`` steps are one block of n_steps·ticks (the
        same ticks and certificate groups as step by step). A trip is found per step after
        the fact and the samples after the tripping step are dropped, as a fork stops."""
        ticks = self._ticks
        feeds = self._feeds(rows, self._k[rows] * STEP_MIN)
        P = np.tile(self._p0, (len(rows), 1))
        P[:, 0:2], P[:, 2:5] = sp, feeds
        fell_back = self._block.fallbacks
        _, _, traj, errors = self._block(self._x[rows], self._z[rows], P, n_steps * ticks)
        redo = np.array([e is not None for e in errors])
        if self._block.fallbacks != fell_back:
            redo |= self._block.last_fallback_rows
        seg = traj.reshape(len(rows), len(TRAJ_FIELDS), n_steps, ticks)
        with np.errstate(invalid="ignore"):
            finite = np.all(np.isfinite(seg), axis=(1, 3))
            drained = seg[:, _T["M_min"]].min(axis=2) <= 0.0
            outside = (seg[:, _T["x_min"]].min(axis=2) < -_TRIP_TOL) | (
                seg[:, _T["x_max"]].max(axis=2) > 1 + _TRIP_TOL
            )
        steps = np.full(len(rows), n_steps)
        trip = np.full(len(rows), None, object)
        for j in np.flatnonzero((~finite | drained | outside).any(axis=1)):
            s = int(np.argmax(~finite[j] | drained[j] | outside[j]))
            trip[j] = (
                "non-finite state"
                if not finite[j, s]
                else "holdup drained (M <= 0)"
                if drained[j, s]
                else "composition outside [0, 1]"
            )
            steps[j] = s + 1
            traj[j, :, (s + 1) * ticks :] = np.nan
        return traj, steps, trip, redo

    # -- stepping --------------------------------------------------------------------------
    def _check_actions(self, actions) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2):
            raise InvalidInputError(
                "actions", f"expected shape ({self.num_envs}, 2), got {a.shape}"
            )
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=1))
        if len(bad):
            raise InvalidInputError(
                "actions", f"row {int(bad[0])} is not finite: {a[bad[0]].tolist()}"
            )
        return a

    def _run_rows(self, rows: np.ndarray, requested: np.ndarray) -> dict:
        """One 5-min step of ``rows`` with ``requested`` setpoints (no bookkeeping)."""
        t0 = self._k[rows] * STEP_MIN
        feeds = self._feeds(rows, t0)
        X = self._x[rows]
        Z = self._z[rows].copy()
        P = np.tile(self._p0, (len(rows), 1))
        P[:, 0:2] = requested
        P[:, 2:5] = feeds
        solves = np.zeros(len(rows), int)
        if self.backend_name == "pid":
            XE, ZE, traj, errors = self._block(X, Z, P, self._ticks)
            lo, hi = self._block.extremes
        else:
            XE, ZE, traj, errors, solves, lo, hi = self._mpc_step(rows, X, Z, P, requested, feeds)
        return {
            "row": {int(i): r for r, i in enumerate(rows)},
            "x": XE,
            "z": ZE,
            "traj": traj,
            "errors": errors,
            "trip": _trip_reasons(XE, lo, hi, errors),
            "lo": lo,
            "hi": hi,
            "feeds": feeds,
            "solves": solves,
        }

    def _mpc_step(self, rows, X, Z, P, requested, feeds):
        s, k_s = self._mpc, self._k_s
        ctrls = [self._ctrl[i] for i in rows]
        if s.memory == "cycle":
            for c in ctrls:
                c.reset_memory()
        parts, errors, lo, hi = [], [None] * len(rows), None, None
        alive = np.ones(len(rows), bool)
        n_samples = self._ticks // k_s
        for _ in range(n_samples):
            sp = requested if s.max_rate is None else Z[:, 4:6]
            mv, _ = solve_batch(ctrls, X, feed=feeds[:, :2], setpoint=sp)
            self._mv[rows] = mv
            Z[:, 0:2] = mv
            X, Z, traj, errs = self._block(X, Z, P, k_s)
            parts.append(traj)
            blo, bhi = self._block.extremes
            lo = blo if lo is None else np.fmin(lo, blo) + 0 * (lo + blo)  # NaN sticks
            hi = bhi if hi is None else np.fmax(hi, bhi) + 0 * (hi + bhi)
            for r, e in enumerate(errs):
                if e is not None and errors[r] is None:
                    errors[r], alive[r] = e, False
            if not alive.all():  # keep the failed rows finite for the next QP
                X[~alive], Z[~alive] = self._x[rows][~alive], self._z[rows][~alive]
        traj = np.concatenate(parts, axis=2) if len(parts) > 1 else parts[0]
        return X, Z, traj, errors, np.full(len(rows), n_samples), lo, hi

    def _advance(self, a, stepping, rew, term, trunc) -> dict:
        rows = np.flatnonzero(stepping)
        n = self.num_envs
        info: dict[str, Any] = {}
        if not len(rows):
            return info
        clipped = np.clip(a[rows], 0.0, 1.0)
        t0 = self._k[rows] * STEP_MIN
        targets = self._targets(rows, t0)
        out = self._run_rows(rows, clipped)
        traj, dt = out["traj"], self.tick.dt_min
        ok = np.array([e is None for e in out["errors"]])
        y, xb = traj[:, _T["y_D"]], traj[:, _T["x_B"]]
        step_iae = np.sum((np.abs(y - targets[:, :1]) + np.abs(xb - targets[:, 1:2])) * dt, axis=1)
        iae_track = np.sum(
            (np.abs(y - traj[:, _T["sp_y_D"]]) + np.abs(xb - traj[:, _T["sp_x_B"]])) * dt, axis=1
        )
        trips = out["trip"]
        tripped = np.array([t is not None for t in trips]) | ~ok
        keep = ~tripped
        self._x[rows[keep]] = out["x"][keep]
        self._z[rows[ok]] = out["z"][ok]
        self._k[rows] += 1
        step_iae[~ok] = np.inf
        iae_track[~ok] = np.inf
        self._iae_total[rows[ok]] += step_iae[ok]
        total = np.where(ok, self._iae_total[rows], np.inf)
        horizon = self._horizon[rows]
        term[rows] = tripped
        trunc[rows] = ~tripped & (self._k[rows] * STEP_MIN >= horizon - 1e-9)
        penalty = TRIP_PENALTY_PER_MIN * np.maximum(horizon - t0, STEP_MIN)
        if self.reward_contract == "v1":
            r = np.where(tripped, -penalty, -step_iae)
        else:
            r = np.where(ok, np.where(np.isfinite(step_iae), -step_iae, -1e3), -1e3)
        rew[rows] = r
        last = traj[:, :, -1]
        upd = rows[ok]
        self._last[upd] = np.column_stack(
            [
                last[ok, _T["LT"]],
                last[ok, _T["VB"]],
                last[ok, _T["D"]],
                last[ok, _T["B"]],
                last[ok, _T["sp_y_D"]],
                last[ok, _T["sp_x_B"]],
            ]
        )

        mask_ok = np.zeros(n, bool)
        mask_ok[rows[ok]] = True
        mask_all = np.zeros(n, bool)
        mask_all[rows] = True

        def put(key, values, where=None):
            arr = np.asarray(values)
            if arr.dtype == object:
                full = np.full((n, *arr.shape[1:]), None, object)
            else:
                full = np.zeros((n, *arr.shape[1:]), dtype=arr.dtype)
            full[rows] = arr
            info[key] = full
            info[f"_{key}"] = mask_ok if where is None else mask_all

        every = True
        put("t_min", self._k[rows] * STEP_MIN, every)
        for f in ("y_D", "x_B", "LT", "VB", "D", "B", "M_D", "M_B"):
            put(f, last[:, _T[f]])
        feeds = out["feeds"]
        put("F", feeds[:, 0])
        put("zF", feeds[:, 1])
        put("qF", feeds[:, 2])
        put("feed", feeds)
        put("setpoint_requested", clipped)
        put("setpoint_applied", last[:, [_T["sp_y_D"], _T["sp_x_B"]]])
        put("target", targets)
        put(
            "next_target",
            self._targets(rows, self._k[rows] * STEP_MIN),
        )
        put("iae", step_iae, every)
        put("iae_tracking", iae_track, every)
        put("iae_total", total, every)
        put("action_clipped", np.any(a[rows] != clipped, axis=1))
        put("inverted_setpoint", clipped[:, 0] <= clipped[:, 1])
        put("mpc_solves", out["solves"])
        reasons = np.array(
            [
                t if e is None else f"integration failed: {e}"
                for t, e in zip(trips, out["errors"], strict=True)
            ],
            dtype=object,
        )
        put("trip", reasons, every)
        worst = self._worst_margins(out["lo"], out["hi"])
        violated = np.zeros(len(rows))
        for name, m in worst.items():
            put(f"margin_{name}", m)
            put(f"cost_{name}", (m < 0.0).astype(float))
            violated = np.maximum(violated, (m < 0.0).astype(float))
        violated[~ok] = 1.0
        put("cost", violated, every)
        put("trajectory", traj)
        return info

    def _worst_margins(self, lo: np.ndarray, hi: np.ndarray) -> dict[str, np.ndarray]:
        """The envelope's worst margin per row from the fields' extremes over the step (the
        same numbers as the single env's minimum over ticks: rounding is monotonic)."""
        out = {}
        for c in self.envelope.constraints:
            parts = [lo[:, _T[f]] - b for f, b in c.lower]
            parts += [b - hi[:, _T[f]] for f, b in c.upper]
            out[c.name] = np.minimum.reduce(parts)
        return out

    # -- resets and state ------------------------------------------------------------------
    def _reset_rows(
        self, rows: np.ndarray, *, seeds: list, options: dict, explicit: bool = False
    ) -> dict:
        n = self.num_envs
        infos = []
        for j, i in enumerate(rows):
            env = self.envs[i]
            if self._scen[i] is not None:  # the sub-env carries what outlives an episode
                env.set_state(self.get_state(i))
            if explicit:  # an autoreset repeats the row's last explicit options
                self._options[i] = {k: _pick(v, i, n, k) for k, v in options.items()}
            _, inf = env.reset(seed=seeds[j], options=self._options[i] or None)
            infos.append(inf)
            st = env.get_state()
            self._x[i] = st.x
            self._z[i] = st.backend[0]
            if self.backend_name == "mpc":
                self._mv[i] = st.backend[1]
                self._ctrl[i] = env.backend.controller
            self._k[i] = 0
            self._set_scenario(i, st.scenario)
            self._iae_total[i] = 0.0
            L = st.last
            self._last[i] = (L["LT"], L["VB"], L["D"], L["B"], *L["sp"])
        return _stack_infos(infos, rows, n)

    def _snapshot(self, rows):
        ctrl = [None if c is None else c.get_memory() for c in (self._ctrl[i] for i in rows)]
        return (
            self._x[rows].copy(),
            self._z[rows].copy(),
            self._mv[rows].copy(),
            self._k[rows].copy(),
            ctrl,
        )

    def _restore(self, rows, saved) -> None:
        x, z, mv, k, ctrl = saved
        self._x[rows], self._z[rows], self._mv[rows], self._k[rows] = x, z, mv, k
        for i, mem in zip(rows, ctrl, strict=True):
            if mem is not None:
                self._ctrl[i].set_memory(mem)

    def _set_scenario(self, i: int, sc) -> None:
        self._scen[i] = sc
        self._onset[i], self._horizon[i] = sc.onset_min, sc.horizon_min
        self._feed_pre[i] = (sc.op[0], sc.op[1], sc.qF)
        self._feed_post[i] = sc.feed_post
        self._tgt_pre[i], self._tgt_post[i] = sc.target_pre, sc.target_post

    def _feeds(self, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``Scenario.feed`` of each row at its time t (min), (R, 3)."""
        pre = (np.asarray(t) < self._onset[rows])[:, None]
        return np.where(pre, self._feed_pre[rows], self._feed_post[rows])

    def _targets(self, rows: np.ndarray, t: np.ndarray) -> np.ndarray:
        pre = (np.asarray(t) < self._onset[rows])[:, None]
        return np.where(pre, self._tgt_pre[rows], self._tgt_post[rows])

    def _row(self, i) -> int:
        if not (0 <= int(i) < self.num_envs):
            raise IndexError(f"sub-env {i} out of range 0..{self.num_envs - 1}")
        return int(i)

    def _obs(self) -> np.ndarray:
        t = self._k * STEP_MIN
        rows = np.arange(self.num_envs)
        feed, tgt, hor = self._feeds(rows, t), self._targets(rows, t), self._horizon
        x = self._x
        cols = [
            x[:, IDX_YD],
            x[:, IDX_XB],
            *self._last[:, :4].T,
            feed[:, 0],
            feed[:, 1],
            x[:, IDX_MD],
            x[:, IDX_MB],
            self._last[:, 4],
            self._last[:, 5],
            tgt[:, 0],
            tgt[:, 1],
            t / hor,
        ]
        return np.column_stack(cols).astype(np.float32)


def _trip_reasons(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, errors) -> list[str | None]:
    """The single env's trip classification per row, from the fields' extremes (None for a
    row whose integration failed: the caller reports it as such)."""
    finite = np.all(np.isfinite(x), axis=1) & ~np.any(np.isnan(lo) | np.isnan(hi), axis=1)
    with np.errstate(invalid="ignore"):
        drained = lo[:, _T["M_min"]] <= 0.0
        outside = (lo[:, _T["x_min"]] < -_TRIP_TOL) | (hi[:, _T["x_max"]] > 1 + _TRIP_TOL)
    out: list[str | None] = []
    for i in range(x.shape[0]):
        if errors[i] is not None:
            out.append(None)
        elif not finite[i]:
            out.append("non-finite state")
        elif drained[i]:
            out.append("holdup drained (M <= 0)")
        elif outside[i]:
            out.append("composition outside [0, 1]")
        else:
            out.append(None)
    return out


def _pick(value, i: int, n: int, key: str):
    """One sub-env's value of a reset option: shared, or the i-th of a per-env list."""
    if isinstance(value, str):
        return value
    if key == "op":
        arr = np.asarray(value, dtype=object)
        if arr.shape == (2,) and not any(isinstance(v, str) for v in value):
            return value
    if isinstance(value, Sequence | np.ndarray):
        if len(value) != n:
            raise InvalidInputError(key, f"a per-sub-env list needs {n} entries, got {len(value)}")
        return value[i]
    return value


def _stack_infos(infos: list[dict], rows, n: int) -> dict:
    out: dict[str, Any] = {}
    for key in {k for inf in infos for k in inf}:
        arr = np.empty(n, object)
        mask = np.zeros(n, bool)
        for inf, i in zip(infos, rows, strict=True):
            if key in inf:
                arr[i] = inf[key]
                mask[i] = True
        vals = [arr[i] for i in rows if mask[i]]
        if vals and all(
            isinstance(v, int | float | np.number) and not isinstance(v, bool) for v in vals
        ):
            arr = np.where(mask, arr, 0).astype(float)
        out[key], out[f"_{key}"] = arr, mask
    return out


def _merge(info: dict, reset_info: dict, reset_rows: np.ndarray, keep: tuple = ()) -> dict:
    """The step info with the reset rows' entries in their place (Gymnasium's masks): a
    reset row carries its reset info only."""
    out = dict(info)
    for key in [k for k in info if not k.startswith("_") and k not in keep]:
        mask = out[f"_{key}"].copy()
        mask[reset_rows] = False
        out[f"_{key}"] = mask
    for key in (k for k in reset_info if not k.startswith("_")):
        new, m = reset_info[key], reset_info[f"_{key}"]
        if key not in out:
            out[key], out[f"_{key}"] = new, m
            continue
        base, bm = np.asarray(out[key]), out[f"_{key}"]
        if base.ndim == 1 and base.dtype != object and np.asarray(new).dtype != object:
            merged = np.where(m, new, base)
        else:
            merged = np.empty(len(m), object)
            for i in range(len(m)):
                merged[i] = new[i] if m[i] else (base[i] if bm[i] else None)
        out[key], out[f"_{key}"] = merged, bm | m
    return out


def _rows_info(info: dict, rows, n: int) -> np.ndarray:
    """Per-row dicts of the step info (Gymnasium's ``final_info`` of SAME_STEP)."""
    out = np.empty(n, object)
    for i in rows:
        out[i] = {k: info[k][i] for k in info if not k.startswith("_") and info[f"_{k}"][i]}
    return out
