"""Benchmark (issue 3, work in progress): the walker's gait by the current recipe.

Recipe: the kinematic walking guess (``guess="gait"``), compiled ring Functions, stage A at
noise floor 1 (``max_iter`` A iterations), then floor continuation from 0.3 down to 1e-6
(``max_iter`` B iterations per stage). Writes the solve statistics and the gait metrics of
:func:`problems.walker.gait_metrics` to ``benchmarks/results/walker.json``. Slow: about 12 minutes
and a one-time compile of about 95 s on the 2-core machine (measured 2026-12-14 with the
equivalent ad hoc script; neither stage converged to tolerance).

Run from the repository root: ``python -m benchmarks.bench_walker [--iters-a 2000] [--iters-b 1500]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp.ring import Ring
from periodic_ocp.solver import build_ring, solve
from problems.walker import gait_metrics, make_problem

PAPER = {"source": "Tassa, Erez & Todorov, section 5.2", "hessian": "1840 x 1840, 105840 nonzeros",
         "iterations": "about 300 at 0.2 s each"}


def main(iters_a: int = 2000, iters_b: int = 1500) -> dict:
    problem = make_problem(guess="gait")
    t0 = time.perf_counter()
    opts_a = dict(compile=True, continuation="none", noise_floor=1.0, max_iter=iters_a)
    ring_a = build_ring(problem, options=opts_a)
    build_a = time.perf_counter() - t0
    a = solve(problem, ring=ring_a, **opts_a)
    opts_b = dict(compile=True, continuation="floor", floor_start=0.3, max_iter=iters_b)
    t1 = time.perf_counter()
    ring_b = build_ring(problem, options=opts_b)
    build_b = time.perf_counter() - t1
    b = solve(problem, ring=ring_b, X0=a.means, **opts_b)
    residual = np.abs(Ring(problem, problem.N, problem.period).residuals(b.means)[:, :17]).max()
    out = dict(
        stage_a=dict(status=a.status.value, iterations=a.iterations, cost=a.cost, solve_s=a.solve_seconds,
                     build_s=build_a, compile_s=ring_a.compile_seconds),
        stage_b=dict(status=b.status.value, message=b.message, iterations=b.iterations, cost=b.cost,
                     solve_s=b.solve_seconds, build_s=build_b, compile_s=ring_b.compile_seconds,
                     floors=list(b.continuation_floors)),
        hessian=dict(shape=list(b.hessian_shape), nnz=b.hessian_nnz),
        max_noiseless_residual=float(residual),
        gait=gait_metrics(b.means, problem.period),
    )
    path = write_results("walker", out, paper=PAPER)
    print(f"wrote {path}: stage B {b.status.value} after {b.iterations} iterations, gait {out['gait']}")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters-a", type=int, default=2000)
    ap.add_argument("--iters-b", type=int, default=1500)
    args = ap.parse_args()
    main(args.iters_a, args.iters_b)
