"""Benchmark (issue 19, item 3): does the walker recipe take the same path on every machine?

The recipe (``solve_recipe(walker, load_plan("walker"))`` from the kinematic guess) runs once in
a fresh process per variation of what may differ between machines:

- ``baseline``: the defaults (compiled libraries from the cache, threads automatic);
- ``threads=1`` and ``threads=2``: the edge Hessians on one thread or two;
- ``openblas=1``: ``OPENBLAS_NUM_THREADS=1`` (numpy's and scipy's BLAS and LAPACK on one thread);
- ``vm``: every Function in CasADi's virtual machine (``compile="off"``), no compiled code at all;
- ``symbolic``: the edges differentiated whole (``edge_form="symbolic"``) instead of assembled
  from node derivatives (the default for the walker): the same Hessians up to rounding;
- ``perturbed``: the initial guess times ``1 + 1e-12 u``, u standard normal (seed 0).

One run each and no warm-up: the variation is the measurement (a path either changes or it does
not), and the virtual-machine run takes minutes. Each row has the per-stage iterations, the total,
the final cost and status, and the solve seconds. The libraries must be in the cache (run
``periodic-ocp solve walker`` once first), or the first variation compiles them. Writes
``benchmarks/results/paths.json``::

    python -m benchmarks.bench_paths                 # every variation, about 10 minutes
    python -m benchmarks.bench_paths --only baseline,perturbed
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from benchmarks.harness import RESULTS_DIR, measure, write_results

VARIATIONS = {
    "baseline": ({}, {}, 0.0),
    "threads=1": ({"threads": 1}, {}, 0.0),
    "threads=2": ({"threads": 2}, {}, 0.0),
    "openblas=1": ({}, {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}, 0.0),
    "vm": ({"compile": "off"}, {}, 0.0),
    "symbolic": ({"edge_form": "symbolic"}, {}, 0.0),
    "perturbed": ({}, {}, 1e-12),
}

_CHILD = r"""
import json, sys
import numpy as np
from periodic_ocp.problem.loading import load
from periodic_ocp.solver.recipe import solve_recipe
every, scale = json.loads(sys.argv[1]), float(sys.argv[2])
problem, plan = load("walker")
X0 = problem.make_initial_guess(problem.N, problem.period, None)
if scale:
    X0 = X0 * (1 + scale * np.random.default_rng(0).standard_normal(X0.shape))
result, reports = solve_recipe(problem, plan, X0=X0, every_stage=every)
print(json.dumps({"stages": [r.iterations for r in reports], "total": sum(r.iterations for r in reports),
                  "solve_s": sum(r.solve_seconds for r in reports), "cost": result.cost,
                  "status": result.status.value, "evaluation": [r.evaluation for r in reports]}))
"""


def run_variation(name: str) -> dict:
    """One recipe in a fresh process under variation ``name``."""
    every, env, scale = VARIATIONS[name]
    cmd = [sys.executable, "-c", _CHILD, json.dumps(every), repr(scale)]
    timing = measure(lambda: subprocess.run(cmd, env=dict(os.environ, **env), capture_output=True, text=True),
                     warmup=0, repeat=1)
    proc = timing["last"]
    if proc.returncode != 0:
        return {"variation": name, "failed": proc.stderr[-2000:]}
    row = json.loads(proc.stdout.strip().splitlines()[-1])
    return dict(variation=name, wall_s=timing["median_s"], **row)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default=",".join(VARIATIONS), help="comma-separated variations")
    args = parser.parse_args(argv)
    rows = []
    for name in args.only.split(","):
        rows.append(run_variation(name))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "evaluation"}), flush=True)
    previous = RESULTS_DIR / "paths.json"
    if previous.exists():  # the rows of variations not rerun stay
        done = {r["variation"] for r in rows}
        rows += [r for r in json.loads(previous.read_text()).get("results", {}).get("rows", [])
                 if r["variation"] not in done]
    totals = [r["total"] for r in rows if "total" in r]
    summary = {"rows": rows}
    if totals:
        summary.update(total_min=min(totals), total_max=max(totals),
                       spread_over_min=(max(totals) - min(totals)) / min(totals))
    write_results("paths", summary, paper={})
    return 0


if __name__ == "__main__":
    sys.exit(main())
