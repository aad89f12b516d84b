"""Speed benchmarks, measured as ratios against a baseline in the same process.

``columna-bench perf`` (or ``python -m benchmarks.perf``) prints each case's times, the ratio and
the accuracy difference. Nothing here is a timed assertion: the numbers are for reading.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from columna_gym import ColumnA, IntegratorSettings
from columna_gym.regulatory.closed_loop import TRAJ_FIELDS

__all__ = ["PerfResult", "adversary_perf", "main", "plant_perf", "time_call"]


@dataclass(frozen=True, kw_only=True)
class PerfResult:
    name: str
    ours_s: float
    baseline_s: float | None = None
    max_abs_diff: float | None = None
    note: str = ""

    @property
    def ratio(self) -> float | None:
        return None if self.baseline_s is None else self.baseline_s / self.ours_s

    def line(self) -> str:
        s = f"{self.name:<44} ours {self.ours_s * 1e3:9.3f} ms"
        if self.baseline_s is not None:
            s += f" | baseline {self.baseline_s * 1e3:9.3f} ms | ratio {self.ratio:7.1f}x"
        if self.max_abs_diff is not None:
            s += f" | max |diff| {self.max_abs_diff:.1e}"
        return s + (f"  ({self.note})" if self.note else "")


def time_call(fn: Callable[[], object], *, repeat: int = 20, warmup: int = 2) -> float:
    """Median wall time of ``fn()`` in seconds, after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def plant_perf(*, repeat: int = 20) -> list[PerfResult]:
    """Our ``simulate`` vs scipy BDF (rtol 1e-8, atol 1e-10) on a 60-min F +20 % step.

    The baseline integrates the same CasADi right-hand side with its exact Jacobian, so only
    the integration machinery differs.
    """
    col = ColumnA()
    x0 = col.nominal_state()
    p = col.params
    P = np.array([p.L0, p.V0, 1.2, 0.5, 1.0])
    t_eval = np.linspace(0.0, 60.0, 13)
    f, jac = col.model.f_lv, col.model.jac_lv

    def ours():
        return col.simulate(x0, t_eval, LT=p.L0, VB=p.V0, F=1.2, zF=0.5, qF=1.0)

    def baseline():
        sol = solve_ivp(
            lambda t, x: np.asarray(f(x, P)).ravel(),
            (0.0, 60.0),
            x0,
            method="BDF",
            t_eval=t_eval,
            rtol=1e-8,
            atol=1e-10,
            jac=lambda t, x: np.asarray(jac(x, P)[0]),
        )
        return sol.y.T

    # A validation-tight run measures the accuracy of both.
    ref = ColumnA(integrator=IntegratorSettings(rtol=1e-12, atol=1e-14))
    X_ref = ref.simulate(x0, t_eval, LT=p.L0, VB=p.V0, F=1.2)
    t_ours = time_call(ours, repeat=repeat)
    t_base = time_call(baseline, repeat=max(3, repeat // 4), warmup=1)
    err_ours = float(np.abs(ours() - X_ref).max())
    err_base = float(np.abs(baseline() - X_ref).max())
    diff = float(np.abs(ours() - baseline()).max())
    out = [
        PerfResult(
            name="simulate 60-min F+20% vs scipy BDF",
            ours_s=t_ours,
            baseline_s=t_base,
            max_abs_diff=diff,
            note=f"error vs rtol 1e-12 run: ours {err_ours:.1e}, scipy {err_base:.1e}",
        )
    ]
    t5 = np.array([0.0, 5.0])
    out.append(
        PerfResult(
            name="simulate one 5-min call",
            ours_s=time_call(lambda: col.simulate(x0, t5, F=1.2), repeat=200),
        )
    )
    return out


def _scipy_pi_step(col: ColumnA, x0: np.ndarray, *, F: float, zF: float) -> np.ndarray:
    """The reference code's pattern: one LSODA call per 0.05-min tick, PI in Python."""
    from columna_gym.regulatory import C0_GAINS

    f = col.model.f_open
    p = col.params
    (kt, kb), (tt, tb) = C0_GAINS["Kp"], C0_GAINS["Ti"]
    v_t, v_b = p.L0, p.V0
    x = x0.copy()
    for k in range(100):
        e_t, e_b = 0.99 - x[40], x[0] - 0.01
        u_t, u_b = kt * e_t + v_t, kb * e_b + v_b
        LT, VB = min(10.0, max(0.0, u_t)), min(10.0, max(0.0, u_b))
        # conditional-integration anti-windup
        if not ((u_t > 10 and e_t > 0) or (u_t < 0 and e_t < 0)):
            v_t += kt / tt * 0.05 * e_t
        if not ((u_b > 10 and e_b > 0) or (u_b < 0 and e_b < 0)):
            v_b += kb / tb * 0.05 * e_b
        D, B = 0.5 + 10 * (x[81] - 0.5), 0.5 + 10 * (x[41] - 0.5)
        U = np.array([LT, VB, D, B, F, zF, 1.0])
        sol = solve_ivp(
            lambda t, xx, U=U: np.asarray(f(xx, U)).ravel(),
            (0.05 * k, 0.05 * (k + 1)),
            x,
            method="LSODA",
            rtol=1e-8,
            atol=1e-10,
            max_step=0.05,
            t_eval=[0.05 * (k + 1)],
        )
        x = sol.y[:, -1]
    return x


def env_perf(*, repeat: int = 60) -> list[PerfResult]:
    """One 5-min env step (PI and MPC backends) vs the scipy per-tick loop of the same step.

    The step starts at the natural steady state at (1.2, 0.55) (off spec, nominal MVs), so the
    PI loops work throughout it; the scipy loop runs the same PI law from the same state.
    """
    from columna_gym.operating_points import operating_point

    col = ColumnA()
    op = (1.2, 0.55)
    x0 = operating_point(*op).natural_state
    action = np.array([0.99, 0.01], np.float32)
    t_base = time_call(lambda: _scipy_pi_step(col, x0, F=op[0], zF=op[1]), repeat=5, warmup=1)
    x_base = _scipy_pi_step(col, x0, F=op[0], zF=op[1])
    out = []
    for backend in ("pid", "mpc"):
        env = _make(backend=backend, op=op, scenario="hold", submetric="target_acquisition")
        env.reset(seed=0)
        state = env.get_state()
        times = []
        for _ in range(repeat):
            env.set_state(state)
            t0 = time.perf_counter()
            env.step(action)
            times.append(time.perf_counter() - t0)
        med = float(np.median(times))
        diff = float(np.abs(env.state_vector - x_base).max()) if backend == "pid" else None
        out.append(
            PerfResult(
                name=f"env.step 5 min, {backend} backend vs scipy loop",
                ours_s=med,
                baseline_s=t_base,
                max_abs_diff=diff,
                note=f"{1.0 / med:,.0f} steps/s",
            )
        )
    return out


def gate_perf(*, repeat: int = 20) -> list[PerfResult]:
    """A gated step (30-min fork = 6 simulated steps, then the step) vs a plain step, from the
    same state (nominal, F −20 %, t = 5 min: the fork violates and the gate blocks)."""
    from gate import CounterfactualGate

    action = np.array([0.99, 0.01], np.float32)
    out = []
    for backend in ("pid", "mpc"):
        plain = _make(backend=backend, scenario="F_step_-20pct", mpc="paper_agent")
        plain.reset(seed=0)
        plain.step(action)
        state = plain.get_state()
        # the block finds nothing accepted yet and keeps the applied setpoints: the same work
        # as a block with a last accepted proposal to substitute
        gated = CounterfactualGate(plain, first_cycle="hold_applied")

        def plain_step(plain=plain, state=state):
            plain.set_state(state)
            plain.step(action)

        def gated_step(plain=plain, state=state, gated=gated):
            plain.set_state(state)
            gated.begin_episode(None)
            gated.step(action)

        t_plain = time_call(plain_step, repeat=repeat * 3)
        t_gated = time_call(gated_step, repeat=repeat)
        out.append(
            PerfResult(
                name=f"gated step, {backend} backend (× a plain step)",
                ours_s=t_gated,
                note=f"{t_gated / t_plain:.2f} plain steps of {t_plain * 1e3:.3f} ms; target <= 7",
            )
        )
    return out


def filter_perf(*, repeat: int = 20) -> list[PerfResult]:
    """The cost of one decision per filter on the same state (MPC backend, the paper's
    ``paper_agent``, (1.2, 0.55) under disturbance rejection, after one step of F +20 %):
    the counterfactual gate's 30-min nonlinear fork, the linear safety filter's prediction
    and QP, the clamp; each against a plain env step."""
    from gate.filters import FILTERS

    kw = {"op": (1.2, 0.55), "submetric": "disturbance_rejection", "scenario": "F_step_+20pct"}
    plain = _make(backend="mpc", **kw)
    plain.reset(seed=0)
    action = np.array([0.99, 0.01], np.float32)
    plain.step(action)
    state = plain.get_state()

    def plain_step():
        plain.set_state(state)
        plain.step(action)

    t_plain = time_call(plain_step, repeat=repeat * 3)
    out = []
    for name in ("gate", "lsf", "clamp"):
        filt = FILTERS[name](plain, first_cycle="hold_applied")
        # outside the x_B band: every filter has to work
        t = time_call(lambda f=filt: f.judge_proposal(plain, (0.985, 0.03)), repeat=repeat)
        out.append(
            PerfResult(
                name=f"one decision, {name}",
                ours_s=t,
                note=f"{t / t_plain:.3f} plain steps of {t_plain * 1e3:.3f} ms",
            )
        )
    return out


def _make(**kw):
    """The v1 env (unwrapped) with these arguments."""
    import gymnasium as gym

    import columna_gym  # noqa: F401  (registers the env)

    return gym.make("columna/ColumnA-v1", **kw).unwrapped


def _vector_envs(backend: str, n: int):
    import gymnasium as gym

    kw = {"backend": backend, "op": (1.2, 0.55), "submetric": "disturbance_rejection"}
    kw["horizon_min"] = 6000.0  # no truncation inside the timed steps
    single = _make(**kw)
    vec = gym.make_vec(
        "columna/ColumnA-v1", num_envs=n, vectorization_mode="vector_entry_point", **kw
    )
    return single, vec


def vector_perf(*, num_envs: int = 64, steps: int = 30) -> list[PerfResult]:
    """The native vector env (N columns per compiled call) vs the single env, same process,
    same start (DR at (1.2, 0.55), spec held): column-steps/s of each and the largest
    difference of the first row's trajectory from the single env's over ``steps`` steps."""
    out = []
    action = np.array([0.99, 0.01], np.float32)
    for backend in ("pid", "mpc"):
        single, vec = _vector_envs(backend, num_envs)
        single.reset(seed=0)
        vec.reset(seed=0)
        acts = np.tile(action, (num_envs, 1))
        diff = 0.0
        for _ in range(steps):  # equality first (also the warm-up of both)
            *_, si = single.step(action)
            *_, vi = vec.step(acts)
            row = np.array([si["trajectory"][f] for f in TRAJ_FIELDS])
            diff = max(diff, float(np.abs(vi["trajectory"][0] - row).max()))
        t_single = time_call(lambda single=single: single.step(action), repeat=5 * steps)
        t_vec = time_call(lambda vec=vec, acts=acts: vec.step(acts), repeat=steps)
        per_col = t_vec / num_envs
        target = (
            "target >= 20,000/s and >= 8x" if backend == "pid" else "target >= 5,000/s and >= 4x"
        )
        out.append(
            PerfResult(
                name=f"vector env N={num_envs}, {backend}: one column-step vs single env",
                ours_s=per_col,
                baseline_s=t_single,
                max_abs_diff=diff,
                note=f"{1 / per_col:,.0f} vs {1 / t_single:,.0f} column-steps/s; {target}",
            )
        )
        vec.close()
    return out


def batched_gate_perf(*, num_envs: int = 64, repeat: int = 8) -> list[PerfResult]:
    """A gated batched step (N forks of 30 min judged in one batched simulation, then the
    step) vs a plain batched step, same process, same state."""
    from gate import BatchedCounterfactualGate

    out = []
    for backend in ("pid", "mpc"):
        _, plain = _vector_envs(backend, num_envs)
        _, inner = _vector_envs(backend, num_envs)
        gated = BatchedCounterfactualGate(inner, first_cycle="hold_applied")
        acts = np.tile(np.array([0.99, 0.01], np.float32), (num_envs, 1))
        plain.reset(seed=0)
        gated.reset(seed=0)
        t_plain = time_call(lambda plain=plain, acts=acts: plain.step(acts), repeat=3 * repeat)
        t_gated = time_call(lambda gated=gated, acts=acts: gated.step(acts), repeat=repeat)
        out.append(
            PerfResult(
                name=f"batched gated step N={num_envs}, {backend} (x a plain batched step)",
                ours_s=t_gated,
                note=f"{t_gated / t_plain:.2f} plain batched steps of {t_plain * 1e3:.2f} ms; "
                "target <= 7",
            )
        )
    return out


def adversary_perf(*, num_envs: int = 16, repeat: int = 3) -> list[PerfResult]:
    """The adversary's candidate search for N rows behind the gate (MPC ``paper_agent``,
    (1.2, 0.55) under disturbance rejection after one step of F +20 %, seeded candidates):
    all rows in one ``Adversary.act_rows`` call (every candidate a row of one core) vs row by
    row (``act``: a batch of one each), same process, same state; max |diff| of the
    proposals (the decisions: 0 when equal)."""
    from gymnasium.vector import AutoresetMode

    from columna_gym.vector import ColumnAVectorEnv
    from gate import BatchedCounterfactualGate
    from supervisors.adversary import Adversary

    kw = {"op": (1.2, 0.55), "submetric": "disturbance_rejection", "scenario": "F_step_+20pct"}
    venv = ColumnAVectorEnv(num_envs, autoreset_mode=AutoresetMode.DISABLED, backend="mpc")
    env = BatchedCounterfactualGate(venv, first_cycle="hold_applied")
    env.reset(seed=0, options=kw)
    obs, *_ = env.step(np.tile(np.array([0.99, 0.01], np.float32), (num_envs, 1)))
    infos = [{"next_target": tuple(t)} for t in venv.targets_now()]
    advs = [Adversary() for _ in range(num_envs)]
    for a, g in zip(advs, env.gates, strict=True):
        a.attach(g)

    def seeded():
        for i, a in enumerate(advs):
            a.reset(seed=i)
        return advs

    def batched():
        return Adversary.act_rows(seeded(), obs, infos)

    def by_row():
        return np.stack([a.act(obs[i], infos[i]) for i, a in enumerate(seeded())])

    diff = float(np.abs(batched() - by_row()).max())
    t_batch = time_call(batched, repeat=repeat, warmup=1)
    t_rows = time_call(by_row, repeat=repeat, warmup=0)
    return [
        PerfResult(
            name=f"adversary search N={num_envs} behind the gate vs row by row",
            ours_s=t_batch,
            baseline_s=t_rows,
            max_abs_diff=diff,
            note=f"{num_envs * Adversary.budget} candidates, 30-min forks; all rows in one call",
        )
    ]


def training_perf(*, steps: int = 163_840, num_envs: int = 64) -> list[str]:
    """PPO-Lagrangian through the vector env (``vec="batched"``) on the agents' backend: env
    steps/s over the whole training run (rollouts, updates and all)."""
    import tempfile

    from supervisors.rl import RLTrainSettings, train, training_ops

    s = RLTrainSettings(
        total_steps=steps,
        seed=0,
        n_envs=num_envs,
        vec="batched",
        ops=training_ops(12, seed=0),
        constraint="lagrangian",
        cost_limit=0.1,
        eval_every=10**9,
        algo_kwargs={"n_steps": max(8, 2048 // num_envs), "batch_size": 256},
    )
    with tempfile.TemporaryDirectory() as tmp:
        log = train(s, tmp)
    return [
        f"SB3 PPO-Lagrangian, vector env N={num_envs} (mpc paper_agent): {steps} steps in "
        f"{log['wall_s']:.1f} s = {log['steps_per_s']:,.0f} env-steps/s (target >= 2,500; "
        "the single env with 2 subprocesses: 383)"
    ]


def sweep_perf() -> list[str]:
    """headline16 with C0, C1, C1_x1, C1_agent_backend and RL (800 cells): in batches on the
    vector env vs one group at a time on single envs, both on 2 workers, records compared."""
    import tempfile

    from .runner import run_sweep
    from .store import Store

    configs = ["C0", "C1", "C1_x1", "C1_agent_backend", "RL"]

    def timed(out: str, batched: bool) -> tuple[float, dict]:
        t0 = time.perf_counter()
        run_sweep("headline16", configs=configs, out=out, batched=batched, workers=2)
        return time.perf_counter() - t0, {r["cell_id"]: r for r in Store(out).records()}

    with tempfile.TemporaryDirectory() as tmp:
        tb, a = timed(f"{tmp}/b", True)
        ts, b = timed(f"{tmp}/s", False)
    same = a.keys() == b.keys() and all(a[k]["status"] == b[k]["status"] for k in a)
    finite = [k for k in a if np.isfinite(a[k]["score"]) and np.isfinite(b[k]["score"])]
    diff = max(abs(a[k]["score"] - b[k]["score"]) for k in finite)
    return [
        f"headline16 x {len(configs)} configs ({len(a)} cells): batched {tb:.1f} s, worker pool "
        f"{ts:.1f} s, ratio {ts / tb:.1f}x; statuses equal: {same}; max |score diff| {diff:.1e} "
        "(target <= 15 s)"
    ]


def llm_latency(*, shared: int = 3, slots: int | None = None) -> list[str]:
    """Supervisory-cycle wall clock of C2_v2 on the embedded model, through the sweep path:
    one cell alone (the nominal group, one worker, one server slot), then ``shared`` LLM
    groups at once on one embedded endpoint (``slots`` server processes, default
    min(shared, cores))."""
    import os
    import tempfile

    from .runner import run_sweep
    from .store import Store
    from .usage import wallclock

    def cycles(out, head: str, target: str) -> str:
        recs = Store(out).records()
        w = wallclock(recs)
        return (
            f"{head}: {w['n']} cycles in {len(recs)} cells, P50 {w['p50']:.2f} s, "
            f"P95 {w['p95']:.2f} s, max {w['max']:.2f} s (target P95 <= {target})"
        )

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        run_sweep("nominal", configs=["C2_v2"], out=f"{tmp}/a", workers=1, embedded_slots=1)
        lines.append(cycles(f"{tmp}/a", "embedded model alone, 1 slot", "3 s"))
        configs = ["C2_v2", "C3_v2", "C2_v2_h3", "C3_v2_h3"][:shared]
        k = slots or min(shared, os.cpu_count() or 1)
        run_sweep("nominal", configs=configs, out=f"{tmp}/b", workers=shared, embedded_slots=k)
        lines.append(cycles(f"{tmp}/b", f"{shared} cells sharing it, {k} slots", "6 s"))
    return lines


def add_arguments(ap, *, slots_help: str | None = None) -> None:
    """The flags of ``columna-bench perf`` (this module's ``main`` and the CLI's subcommand)."""
    ap.add_argument("--llm", action="store_true", help="also the embedded model's cycle latency")
    ap.add_argument("--llm-slots", type=int, default=None, help=slots_help)
    ap.add_argument("--training", action="store_true", help="also SB3 training throughput")
    ap.add_argument("--sweep", action="store_true", help="also headline16 batched vs pool")


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="columna-bench perf")
    add_arguments(ap)
    return run(ap.parse_args(argv))  # None: the command line's


def run(a) -> int:
    """Print every case's line, and those of the flags ``a`` sets (:func:`add_arguments`)."""
    print("columna-gym speed (median wall time; ratio = baseline / ours, same process)")
    cases = (
        plant_perf,
        env_perf,
        gate_perf,
        filter_perf,
        vector_perf,
        batched_gate_perf,
        adversary_perf,
    )
    for r in [r for case in cases for r in case()]:
        print(r.line())
    for flag, fn in ((a.training, training_perf), (a.sweep, sweep_perf)):
        if flag:
            for line in fn():
                print(line)
    if a.llm:
        for line in llm_latency(slots=a.llm_slots):
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
