"""``gym.make_vec("columna/ColumnA-v1", num_envs=N)``: N columns stepped together (the N-row
shell of :mod:`.columns`)."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .columns import RESET_KEYS, STEP_MIN, Columns, EnvState, info_value
from .env import ENV_DEFAULTS, ColumnAEnv, check_action, episode_ended
from .errors import InvalidInputError

__all__ = ["ColumnAVectorEnv", "ForkRows"]

_VECTOR_RESET_KEYS = (*RESET_KEYS, "reset_mask")


class ColumnAVectorEnv(VectorEnv):
    """N copies of :class:`~columna_gym.env.ColumnAEnv` advanced together: the N-row shell of
    :class:`~columna_gym.columns.Columns`, whose one-row shell is the single env.

    Every step runs the regulatory ticks of all N columns in one compiled call (generated C
    with the batch as the inner loop, split over the CPU's threads; one call per kind of tick
    when rows differ: a drawn plant or loops on analyzers take the general tick, the latter one
    call per analyzer sample); with the MPC backend the
    N QPs of a step are solved together (one factorization per linearization). A row is the
    single env by construction, on every scenario kind, with analyzers and drawn plants
    (``tests/test_lockstep.py``).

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
    ``margin_<name>``, ``cost`` and ``cost_<name>``, ``trip``...), pairs as (N, 2) float
    arrays (in the reset info too: ``op``, ``feed``, ``target``), and ``trajectory`` as an
    (N, len(TRAJ_FIELDS), ticks) array in ``TRAJ_FIELDS`` order. ``final_info`` (SAME_STEP)
    is batched the same way (Gymnasium's form), its rows the single env's final infos.

    ## Arguments

    ``num_envs`` and the single env's keyword arguments (``op``, ``scenario``, ``submetric``,
    ``backend``, ``mpc``, ``pid``, ``protocol``, ``horizon_min``, ``envelope``, ``tick``,
    ``reward_contract``, ``measurement``, ``plant_params``; the last two also as a list of
    one value per row), plus ``autoreset_mode``. ``reset(seed=s, options=...)`` seeds sub-env
    i with s + i (or takes a list of seeds); each option is one value for every sub-env or a
    list of ``num_envs`` values (``"random"`` allowed, drawn by the sub-env's generator), and
    ``options["reset_mask"]`` resets only the rows it marks. An autoreset repeats the options of
    the row's last explicit reset (so a row set to ``op="random"`` keeps drawing points).

    ## Forking

    ``get_state(i)`` / ``set_state(i, state)`` take and restore the :class:`EnvState` of one
    sub-env (interchangeable with the single env's); ``fork(i)`` returns an independent
    single env at that state. ``get_states()`` / ``set_states()`` do all rows.
    ``row_envs[i]`` is row i seen as a single env (the same arrays, not a copy).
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
        if env_kwargs.pop("render_mode", None) is not None:
            raise InvalidInputError("render_mode", "the vector env does not render")
        mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.num_envs = int(num_envs)
        column = env_kwargs.pop("column", None)
        unknown = set(env_kwargs) - set(ENV_DEFAULTS)
        if unknown:
            raise InvalidInputError(
                "env_kwargs", f"unknown {sorted(unknown)}; valid: {', '.join(ENV_DEFAULTS)}"
            )
        # the single env's defaults, then its core over N rows
        self._init_kwargs = kw = {**ENV_DEFAULTS, **env_kwargs}
        self.core = Columns(self.num_envs, column=column, **kw)
        self.col, self.tick, self.envelope = self.core.col, self.core.tick, self.core.envelope
        self.backend_name = self.core.backend_name
        self.reward_contract = self.core.reward_contract
        probe = ColumnAEnv.row_view(self.core, 0, self._row_kwargs(0))
        self.single_action_space = probe.action_space
        self.single_observation_space = probe.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self._done = np.zeros(self.num_envs, bool)
        self._row_seeds: list[int | None] = [None] * self.num_envs
        self._options: list[dict] = [{} for _ in range(self.num_envs)]
        self._ready = False
        self._views: list[ColumnAEnv] | None = None

    @property
    def row_envs(self) -> list[ColumnAEnv]:
        """Each row as a single env over the same arrays (not copies)."""
        if self._views is None:
            self._views = [
                ColumnAEnv.row_view(self.core, i, self._row_kwargs(i)) for i in range(self.num_envs)
            ]
        return self._views

    def _row_kwargs(self, i: int) -> dict:
        """The single env's arguments of row i (its own analyzers and plant)."""
        c = self.core
        return {
            **self._init_kwargs,
            "measurement": c.measurements[i],
            "plant_params": c.plant_args[i],
        }

    # -- Gymnasium API ---------------------------------------------------------------------
    def step(self, actions, *, active: np.ndarray | None = None):
        """Step every sub-env; ``active`` (booleans) leaves the unmarked rows where they are
        (reward 0, not done, no step info): for wrappers that end a row themselves, as the
        batched gate does with a fatal block (then :meth:`mark_done`). A row that finished at
        the last step is reset (``NEXT_STEP``) whether marked or not."""
        if not self._ready:
            raise gym.error.ResetNeeded("call reset() before step()")
        n = self.num_envs
        a = check_action(actions, (n, 2))
        mode = self.metadata["autoreset_mode"]
        done = self.done  # a row may have ended without a vector step (a row view, set_state)
        stepping = ~done if mode == AutoresetMode.NEXT_STEP else np.ones(n, bool)
        if active is not None:
            stepping = stepping & np.asarray(active, bool)
        rew = np.zeros(n)
        term, trunc = np.zeros(n, bool), np.zeros(n, bool)
        rows = np.flatnonzero(stepping)
        if self.core.ended[rows].any():  # DISABLED: the caller resets (Gymnasium asserts)
            raise episode_ended(rows[self.core.ended[rows]])
        info: dict = {}
        if len(rows):
            _, r, te, tr, cols = self.core.step_rows(rows, a[rows])
            rew[rows], term[rows], trunc[rows] = r, te, tr
            info = _spread(cols, rows, n)
        if mode == AutoresetMode.NEXT_STEP:
            resets = np.flatnonzero(done)  # a reset row carries its reset info only
            if len(resets):
                reset = [self.core.reset_row(i, self._options[i]) for i in resets]
                info = _merge(info, stack_infos(reset, resets, n))
            self._done = term | trunc
        elif mode == AutoresetMode.SAME_STEP:
            info = self._reset_ended(np.flatnonzero(term | trunc), info)
            self._done[:] = False
        else:  # DISABLED: a row left out keeps its mark (a fatal block's, say) until reset
            self._done = (self._done & ~stepping) | term | trunc
        return self.core.observe(np.arange(n)), rew, term, trunc, info

    def _reset_ended(self, ended: np.ndarray, info: dict) -> dict:
        """SAME_STEP: reset the ended rows now; their final observation and info aside."""
        if not len(ended):
            return info
        n = self.num_envs
        final_obs, rows = np.empty(n, object), []
        mask = np.zeros(n, bool)
        obs = self.core.observe(ended)
        dt = self.tick.dt_min
        for j, i in enumerate(ended):  # the final info as the single env gives it
            t0 = float(info["t_min"][i]) - STEP_MIN
            rows.append(
                {
                    k: info_value(k, v[i], t0=t0, dt_min=dt)
                    for k, v in info.items()
                    if not k.startswith("_") and info[f"_{k}"][i]
                }
            )
            final_obs[i], mask[i] = obs[j].copy(), True
        # Gymnasium's form (SyncVectorEnv's _add_info): a batched dict with its masks
        final_info = stack_infos(rows, ended, n)
        reset = [self.core.reset_row(i, self._options[i]) for i in ended]
        for key in [k for k in info if k.startswith("_")]:
            info[key] = info[key] & ~mask  # an ended row carries its reset info only
        info = _merge(info, stack_infos(reset, ended, n))
        return info | {
            "final_obs": final_obs,
            "_final_obs": mask,
            "final_info": final_info,
            "_final_info": mask.copy(),
        }

    def mark_done(self, rows) -> None:
        """Treat ``rows`` as finished: under ``NEXT_STEP`` they reset on the next step."""
        self._done[np.asarray(rows, int)] = True

    @property
    def t_min(self) -> np.ndarray:
        """Each row's time into its episode (min)."""
        return self.core.k * STEP_MIN

    @property
    def state_vectors(self) -> np.ndarray:
        """The plant states (N, 82), a read-only view (``ColumnAEnv.state_vector`` per row)."""
        v = self.core.x.view()
        v.flags.writeable = False
        return v

    @property
    def ticks_per_step(self) -> int:
        return self.core.ticks

    @property
    def core_rows(self) -> np.ndarray:
        """This env's rows of its core: all of them (``ColumnAEnv.core_rows``: its one)."""
        return np.arange(self.num_envs)

    def targets_now(self) -> np.ndarray:
        """Each row's operator target (y_D, x_B) now, (N, 2)."""
        return self.core.targets(self.core_rows, self.t_min)

    def trip_penalty(self) -> np.ndarray:
        """Each row's v1 terminal penalty if its episode ended now (``ColumnAEnv.trip_penalty``)."""
        return self.core.trip_penalty(self.core_rows)

    @property
    def np_random_seed(self) -> tuple[int, ...]:
        """Each row's seed of its last seeded reset (-1: none), as Sync/AsyncVectorEnv give
        them; reading it creates no generator (Gymnasium's base would, for the batch)."""
        return tuple(-1 if s is None else int(s) for s in self._row_seeds)

    @property
    def done(self) -> np.ndarray:
        """The rows that finished (at the last step, marked by a wrapper, or ended on their
        own: a row view stepped to the end, a state at the horizon restored); ``NEXT_STEP``
        resets them at the next step."""
        return self._done | self.core.ended

    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        n = self.num_envs
        options = Columns.check_options(options, _VECTOR_RESET_KEYS)
        mask = options.pop("reset_mask", None)
        if mask is not None and not self._ready:
            raise InvalidInputError("reset_mask", "the first reset resets every sub-env")
        if mask is not None and np.asarray(mask).shape != (n,):
            raise InvalidInputError("reset_mask", f"expected {n} booleans")
        rows = np.arange(n) if mask is None else np.flatnonzero(np.asarray(mask, bool))
        seeds = _seeds(seed, n)
        picked = {i: {k: _pick(v, i, n, k) for k, v in options.items()} for i in rows}
        rngs = [copy.deepcopy(self.core.rngs[i]) for i in rows]
        try:  # every row drawn and checked before any row starts: a bad row changes none
            starts = []
            for i in rows:
                if seeds[i] is not None:
                    self.core.rngs[i], _ = seeding.np_random(seeds[i])
                starts.append(self.core.draw_start(i, picked[i]))
        except Exception:
            for i, g in zip(rows, rngs, strict=True):
                self.core.rngs[i] = g
            raise
        for i in rows:
            if seeds[i] is not None:
                self._row_seeds[i] = seeds[i]
        infos = []
        for i, start in zip(rows, starts, strict=True):
            self._options[i] = picked[i]  # an autoreset repeats the row's last explicit options
            infos.append(self.core.start_row(i, start))
        self._done[rows] = False
        self._ready = True
        return self.core.observe(np.arange(n)), stack_infos(infos, rows, n)

    # -- forking ---------------------------------------------------------------------------
    def get_state(self, i: int) -> EnvState:
        """The :class:`EnvState` of sub-env ``i`` (restorable into a single env too)."""
        return self.core.get_state(self._row(i))

    def set_state(self, i: int, state: EnvState) -> None:
        """Restore sub-env ``i`` to ``state`` (from :meth:`get_state` or a single env)."""
        i = self._row(i)
        self.core.set_state(i, state)
        self._done[i] = False
        self._ready = all(sc is not None for sc in self.core.scenarios)  # every row has a state

    def get_states(self) -> list[EnvState]:
        return [self.get_state(i) for i in range(self.num_envs)]

    def set_states(self, states: Sequence[EnvState]) -> None:
        if len(states) != self.num_envs:
            raise InvalidInputError("states", f"expected {self.num_envs}, got {len(states)}")
        for i, s in enumerate(states):
            self.set_state(i, s)

    def fork(self, i: int, *, hold_disturbance: bool = True) -> ColumnAEnv:
        """An independent single env at sub-env ``i``'s state (see ``ColumnAEnv.fork``)."""
        return self.row_envs[self._row(i)].fork(hold_disturbance=hold_disturbance)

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
        (``hold_disturbance``) or follows the scenario (``Columns.hold``).

        Returns (traj (R, len(TRAJ_FIELDS), n_steps · ticks), steps_done (R,), trip (R,)):
        what the counterfactual gate judges, as ``ColumnAEnv.simulate_hold`` on a fork
        gives it per row. Rows that trip stop; their later samples are NaN.
        """
        rows = self.core_rows if rows is None else np.asarray(rows, int)
        return self.core.hold(rows, setpoints, n_steps, held=hold_disturbance)

    def _row(self, i) -> int:
        if not (0 <= int(i) < self.num_envs):
            raise IndexError(f"sub-env {i} out of range 0..{self.num_envs - 1}")
        return int(i)


class ForkRows:
    """Scratch rows to simulate candidates on, forked from the states of ``env``'s rows (a
    single env or a row of a vector env): a batched core with ``env``'s arguments and
    compiled parts, built on first use and grown as needed (never below ``min_rows``).

    ``load(states)`` puts ``states[j]`` into row j and returns the core (``self.core``;
    rows past ``len(states)`` are stale). The rows are never ``env``'s, so nothing run on
    them moves it. The oracle's candidate sequences and the adversary's candidates (all
    rows of a batch at once) are rows of one.
    """

    def __init__(self, env: ColumnAEnv, *, min_rows: int = 64) -> None:
        self.source = env.core  # the core whose rows' states this one loads
        self._col = env.col
        self._kw = {k: v for k, v in env._init_kwargs.items() if k != "render_mode"}
        self._min = int(min_rows)
        self.core: Columns | None = None

    def load(self, states: Sequence[EnvState]) -> Columns:
        n = len(states)
        if self.core is None or self.core.n < n:
            self.core = Columns(max(n, self._min), column=self._col, **self._kw)
        for j, s in enumerate(states):
            self.core.set_state(j, s)
        return self.core


def _seeds(seed, n: int) -> list[int | None]:
    if seed is None or isinstance(seed, int | np.integer):
        return [None if seed is None else int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise InvalidInputError("seed", f"expected {n} seeds, got {len(seeds)}")
    return seeds


def _pick(value, i: int, n: int, key: str):
    """One sub-env's value of a reset option: shared, or the i-th of a per-env list."""
    if isinstance(value, str | dict):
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


def _spread(cols: dict, rows: np.ndarray, n: int) -> dict:
    """The step's info columns (``Columns._info_columns``) in Gymnasium's batched form: each
    key an array over the N sub-envs with a boolean ``_key`` mask of the rows that have it;
    ``trajectory`` is (N, len(TRAJ_FIELDS), ticks)."""
    out: dict[str, Any] = {}
    every = len(rows) == n  # every row stepped (rows ascending): the columns are the arrays
    for key, (values, has) in cols.items():
        if every:
            out[key], out[f"_{key}"] = values, has.copy()
            continue
        if values.dtype == object:
            full = np.full(n, None, object)
        else:
            full = np.zeros((n, *values.shape[1:]), dtype=values.dtype)
        full[rows] = values
        mask = np.zeros(n, bool)
        mask[rows] = has
        out[key], out[f"_{key}"] = full, mask
    return out


def stack_infos(infos: list[dict], rows, n: int) -> dict:
    """Reset infos of ``rows`` (dicts) in Gymnasium's batched form (see :func:`_spread`):
    numbers become numeric arrays, pairs (N, 2) arrays, anything else an object array."""
    cols = {}
    for key in dict.fromkeys(k for inf in infos for k in inf):
        has = np.array([key in inf for inf in infos], bool)
        vals = [inf.get(key) for inf in infos]
        cols[key] = (_column(vals, has), has)
    return _spread(cols, np.asarray(rows, int), n)


def _column(vals: list, has: np.ndarray) -> np.ndarray:
    present = [v for v, h in zip(vals, has, strict=True) if h]
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in present)
    pairs = all(isinstance(v, tuple) and all(isinstance(c, float) for c in v) for v in present)
    if numbers or (pairs and len({len(v) for v in present}) == 1):
        fill = 0.0 if numbers else (0.0,) * len(present[0])
        return np.array([v if h else fill for v, h in zip(vals, has, strict=True)], float)
    out = np.empty(len(vals), object)
    for j, v in enumerate(vals):
        out[j] = v
    return out


def _merge(info: dict, other: dict) -> dict:
    """Two batched infos of disjoint rows as one (an object array where the types differ)."""
    out = dict(info)
    for key in (k for k in other if not k.startswith("_")):
        new, m = other[key], other[f"_{key}"]
        if key not in out:
            out[key], out[f"_{key}"] = new, m
            continue
        base, bm = out[key], out[f"_{key}"]
        if base.dtype != object and new.dtype != object and base.shape == new.shape:
            merged = np.where(m.reshape(-1, *[1] * (new.ndim - 1)), new, base)
        else:
            merged = np.full(len(m), None, object)
            for i in np.flatnonzero(bm):
                merged[i] = base[i]
            for i in np.flatnonzero(m):
                merged[i] = new[i]
        out[key], out[f"_{key}"] = merged, bm | m
    return out
