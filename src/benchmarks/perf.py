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


def main(argv: list[str] | None = None) -> int:
    print("columna-gym speed (median wall time; ratio = baseline / ours, same process)")
    for r in plant_perf():
        print(r.line())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
