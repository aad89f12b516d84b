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

__all__ = ["PerfResult", "main", "plant_perf", "time_call"]


@dataclass(frozen=True, kw_only=True)
class PerfResult:
    name: str
    ours_s: float
    baseline_s: float | None
    max_abs_diff: float | None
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
            baseline_s=None,
            max_abs_diff=None,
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
    import gymnasium as gym

    import columna_gym  # noqa: F401  (registers the env)
    from columna_gym.operating_points import operating_point

    col = ColumnA()
    op = (1.2, 0.55)
    x0 = operating_point(*op).natural_state
    action = np.array([0.99, 0.01], np.float32)
    t_base = time_call(lambda: _scipy_pi_step(col, x0, F=op[0], zF=op[1]), repeat=5, warmup=1)
    x_base = _scipy_pi_step(col, x0, F=op[0], zF=op[1])
    out = []
    for backend in ("pid", "mpc"):
        env = gym.make(
            "columna/ColumnA-v1",
            backend=backend,
            op=op,
            scenario="hold",
            submetric="target_acquisition",
        ).unwrapped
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
    import gymnasium as gym

    import columna_gym  # noqa: F401
    from gate import CounterfactualGate

    action = np.array([0.99, 0.01], np.float32)
    out = []
    for backend in ("pid", "mpc"):
        plain = gym.make(
            "columna/ColumnA-v1", backend=backend, scenario="F_step_-20pct", mpc="paper_agent"
        ).unwrapped
        plain.reset(seed=0)
        plain.step(action)
        state = plain.get_state()
        gated = CounterfactualGate(plain)

        def plain_step(plain=plain, state=state):
            plain.set_state(state)
            plain.step(action)

        def gated_step(plain=plain, state=state, gated=gated):
            plain.set_state(state)
            gated._last_accepted = (0.99, 0.01)  # as after an admitted first cycle
            gated.step(action)

        t_plain = time_call(plain_step, repeat=repeat * 3)
        t_gated = time_call(gated_step, repeat=repeat)
        out.append(
            PerfResult(
                name=f"gated step, {backend} backend (× a plain step)",
                ours_s=t_gated,
                baseline_s=None,
                max_abs_diff=None,
                note=f"{t_gated / t_plain:.2f} plain steps of {t_plain * 1e3:.3f} ms; target <= 7",
            )
        )
    return out


def llm_latency(*, shared: int = 3, slots: int | None = None) -> list[str]:
    """Supervisory-cycle wall clock of C2_v2 on the embedded model, through the sweep path:
    one cell alone (the nominal group, one worker, one server slot), then ``shared`` LLM
    groups at once on one embedded endpoint (``slots`` server processes, default
    min(shared, cores))."""
    import os
    import tempfile

    from .runner import run_sweep
    from .store import Store

    def cycles(out):
        recs = Store(out).records()
        w = np.array([x for r in recs for x in r["cycle_wall_s"]])
        return len(recs), w

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        run_sweep("nominal", configs=["C2_v2"], out=f"{tmp}/a", workers=1, embedded_slots=1)
        n, w = cycles(f"{tmp}/a")
        lines.append(
            f"embedded model alone, 1 slot: {w.size} cycles in {n} cells, P50 "
            f"{np.percentile(w, 50):.2f} s, P95 {np.percentile(w, 95):.2f} s, max {w.max():.2f} s "
            "(target P95 <= 3 s)"
        )
        configs = ["C2_v2", "C3_v2", "C2_v2_h3", "C3_v2_h3"][:shared]
        k = slots or min(shared, os.cpu_count() or 1)
        run_sweep("nominal", configs=configs, out=f"{tmp}/b", workers=shared, embedded_slots=k)
        n, w = cycles(f"{tmp}/b")
        lines.append(
            f"{shared} cells sharing it, {k} slots: {w.size} cycles in {n} cells, P50 "
            f"{np.percentile(w, 50):.2f} s, P95 {np.percentile(w, 95):.2f} s, max {w.max():.2f} s "
            "(target P95 <= 6 s)"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="columna-bench perf")
    ap.add_argument("--llm", action="store_true", help="also the embedded model's cycle latency")
    ap.add_argument("--llm-slots", type=int, default=None)
    a = ap.parse_args(argv or [])
    print("columna-gym speed (median wall time; ratio = baseline / ours, same process)")
    for r in [*plant_perf(), *env_perf(), *gate_perf()]:
        print(r.line())
    if a.llm:
        for line in llm_latency(slots=a.llm_slots):
            print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
