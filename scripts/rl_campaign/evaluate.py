"""The campaign's policies on the held-out headline16 grid, bare and behind the gate
(paper settings and ``hold_applied``), next to the spec, in batches on the vector env.

    PYTHONPATH=scripts/rl_campaign python scripts/rl_campaign/evaluate.py Unconstrained,LagC03 OUT

The policies are deterministic (SB3 ``predict(deterministic=True)``), so they may share the
vector env as the shipped RL configs do. (The batches run in the sweep's worker processes,
which import this file: hence ``main``.)
"""

import sys
import time

from benchmarks import Config, register_config
from benchmarks.report import write_report
from benchmarks.runner import run_sweep


def main() -> None:
    names = sys.argv[1].split(",")
    out = sys.argv[2]
    cfgs = ["C1_agent_backend", "C1_agent_backend+gate", "C1_agent_backend+gate:hold_applied"]
    for n in names:
        base = register_config(
            Config(
                name=f"pol:{n}",
                backend="mpc",
                supervisor=f"import:campaign_sups:{n}",
                protocol="agent",
                mpc="paper_agent",
                same_backend_reference="C1_agent_backend",
                batchable=True,  # deterministic: it may share the vector env
            )
        )
        cfgs += [base.name, f"{base.name}+gate", f"{base.name}+gate:hold_applied"]
    t = time.perf_counter()
    run_sweep("headline16", configs=cfgs, seeds=1, out=out)
    print("done", round(time.perf_counter() - t), "s", flush=True)
    s = write_report(out)
    for c in cfgs:
        h = s["headline"].get(c, {})
        lv = s.get("levers", {}).get(c)
        fatal = (
            {sm: lv[sm]["run_fatal_cells"] for sm in lv if sm not in ("twin", "accounting")}
            if lv
            else None
        )
        blocks = lv["accounting"]["blocks"] if lv else None
        print(
            c,
            {
                sm: (round(v["p95"], 4) if v.get("p95") is not None else None, v.get("ops_finite"))
                for sm, v in h.items()
            },
            "fatal",
            fatal,
            "blocks",
            blocks,
        )


if __name__ == "__main__":
    main()
