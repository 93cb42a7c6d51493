"""Benchmark: scaling in the state dimension n, on k coupled oscillators (n = 2k, issue 19).

The family is ``problems/coupled_oscillators.py`` (springs of 0.2 between neighbouring
positions, free ends, noise on each velocity, N = 150, T = 7.5), started from a noisy copy of the
single oscillator's cycle (:func:`~periodic_ocp.problems.coupled_oscillators.near_cycle_guess`,
noise 0.3, seed 0). For n = 2, 4, 8, 16, 32:

* ``iterations``: for the exact Hessian and for Gauss-Newton, the iterations, status and cost
  per copy of the default (``continuation="auto"``), of ``continuation="none"`` and of the old
  default ``"period"``; the ratio auto / none (issue 19 asks for at most 1.2). The exact rows run
  with ``max_iter = 1000`` so that the plain solve converges at every n (it needs 454 at n = 32,
  above the default 200); the default ``max_iter`` is run too at the largest n. The Gauss-Newton
  rows run at the default ``max_iter = 200`` (Gauss-Newton needs hundreds to thousands of
  iterations here: the U term matters, as the paper says); their ``"period"`` count is the
  fallback part of the ``"auto"`` run when it fell back (the same stages from the same start).
* ``per_iteration``: the median over timed runs (one warm-up, ``repeat`` timed) of the mean
  solve's wall time divided by its iterations, a solve of at most 20 plain iterations from the
  same start, functions built (CasADi's virtual machine, ``compile=False``); beside it, the
  median time of one derivative evaluation (value, gradient, Hessian blocks) and of one banded
  factorization and solve, the two largest parts of an iteration (the rest: the band's assembly,
  the ridge, the line search's values, a second factorization when the inertia correction
  shifts). The fastest run's per-iteration time is kept too: on a shared machine it is the
  steadier estimate.
* ``exponent``: the log-log least-squares slope of the per-iteration time against n, over all n
  and over n >= 8, for each Hessian (the paper: linear in n with Gauss-Newton, quadratic with the
  exact Hessian).

Run from the repository root: ``python -m benchmarks.bench_scaling`` (``--quick``: n = 2 to 8).
Writes ``benchmarks/results/scaling.json``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import measure, write_results
from periodic_ocp import load_problem
from periodic_ocp.linalg.threads import single_blas_thread
from periodic_ocp.linalg.banded import cyclic_banded
from periodic_ocp.options import Options
from periodic_ocp.problems.coupled_oscillators import near_cycle_guess
from periodic_ocp.solver.pipeline import build_ring, solve, solve_mean

PAPER = {"source": "Tassa, Erez & Todorov, section 4 (complexity)",
         "claim": "cost per iteration linear in n with Gauss-Newton (the linear dynamics model), "
                  "quadratic with the exact Hessian (the quadratic dynamics model)"}
COPIES = (1, 2, 4, 8, 16)
QUICK_COPIES = (1, 2, 4)
NOISE, SEED = 0.3, 0
HESSIANS = {"exact": 1000, "gauss-newton": 200}  # max_iter of the iteration rows


def loglog_slope(ns, ts) -> float:
    """Least-squares slope of log t against log n."""
    return float(np.polyfit(np.log(np.asarray(ns, float)), np.log(np.asarray(ts, float)), 1)[0])


def _row(r, k: int) -> dict:
    stages = sorted({int(h["stage"]) for h in r.history})
    per_stage = [sum(1 for h in r.history if int(h["stage"]) == s) for s in stages]
    return dict(iterations=r.iterations, status=r.status.value, cost_per_copy=r.cost / k,
                solve_s=r.solve_seconds, continuation_periods=list(r.continuation_periods),
                iterations_per_stage=per_stage)


def _per_iteration(problem, ring, X0, hessian: str, repeat: int) -> dict:
    opts = Options(hessian=hessian, continuation="none", max_iter=20, compile=False)
    mean = measure(lambda: solve_mean(problem, X0=X0, options=opts, ring=ring), warmup=1, repeat=repeat)
    its = mean["last"].iterations
    with single_blas_thread():
        deriv = measure(lambda: ring.derivatives(X0), warmup=1, repeat=repeat)
        d = deriv["last"]
        band = cyclic_banded(ring.N, ring.n)
        ab = band.assemble(d.diag, d.sub)
        shift = 10 * max(1.0, float(np.abs(ab[0]).max()))  # definite for any H: timing only

        def factor_solve():
            shifted = ab.copy()
            shifted[0] += shift
            return band.solve(band.cholesky(shifted), d.grad)
        lin = measure(factor_solve, warmup=1, repeat=repeat)
    return dict(iterations_timed=its, per_iteration_s=mean["median_s"] / its, min_per_iteration_s=mean["min_s"] / its,
                runs_s=[t / its for t in mean["runs_s"]], derivatives_s=deriv["median_s"],
                factor_solve_s=lin["median_s"])


def main(quick: bool = False) -> dict:
    copies = QUICK_COPIES if quick else COPIES
    repeat = 3 if quick else 5
    out = {"N": 150, "period": 7.5, "coupling": 0.2, "ends": "free", "start": f"near_cycle_guess(noise={NOISE}, "
           f"seed={SEED})", "quick": quick, "max_iter": dict(HESSIANS), "rows": []}
    for k in copies:
        n = 2 * k
        problem = load_problem("coupled_oscillators", k=k)
        X0 = near_cycle_guess(problem, noise=NOISE, seed=SEED)
        row = {"n": n, "k": k}
        for hessian, max_iter in HESSIANS.items():
            t0 = time.perf_counter()
            ring = build_ring(problem, options=dict(hessian=hessian, compile=False))
            build_s = time.perf_counter() - t0
            opts = dict(hessian=hessian, max_iter=max_iter, compile=False)
            runs = {"auto": _row(solve(problem, X0=X0, ring=ring, **opts), k),
                    "none": _row(solve(problem, X0=X0, ring=ring, continuation="none", **opts), k)}
            if hessian == "exact":
                runs["period"] = _row(solve(problem, X0=X0, ring=ring, continuation="period", **opts), k)
                if k == copies[-1]:
                    runs["auto_default_max_iter"] = _row(solve(problem, X0=X0, ring=ring, hessian=hessian,
                                                               compile=False), k)
                    runs["none_default_max_iter"] = _row(solve(problem, X0=X0, ring=ring, hessian=hessian,
                                                               compile=False, continuation="none"), k)
            elif len(runs["auto"]["iterations_per_stage"]) > 1:
                per_stage = runs["auto"]["iterations_per_stage"]
                runs["period_from_auto_fallback"] = dict(iterations=sum(per_stage[1:]),
                                                         iterations_per_stage=per_stage[1:])
            runs["auto_over_none"] = runs["auto"]["iterations"] / runs["none"]["iterations"]
            timing = _per_iteration(problem, ring, X0, hessian, repeat)
            row[hessian] = dict(build_s=build_s, **runs, **timing)
            print(f"n={n:3d} {hessian:13s} auto {runs['auto']['iterations']:4d} ({runs['auto']['status']}) "
                  f"none {runs['none']['iterations']:4d} ({runs['none']['status']}) "
                  + (f"period {runs['period']['iterations']:4d} " if "period" in runs else "")
                  + f"ratio {runs['auto_over_none']:.2f}  {1e3 * timing['per_iteration_s']:7.2f} ms/it "
                  f"(derivatives {1e3 * timing['derivatives_s']:.2f} ms, factor+solve "
                  f"{1e3 * timing['factor_solve_s']:.2f} ms)", flush=True)
        out["rows"].append(row)
    ns = [r["n"] for r in out["rows"]]
    exps = {}
    for hessian in HESSIANS:
        for part in ("per_iteration_s", "min_per_iteration_s", "derivatives_s", "factor_solve_s"):
            ts = [r[hessian][part] for r in out["rows"]]
            big = [(n, t) for n, t in zip(ns, ts) if n >= 8]
            exps.setdefault(hessian, {})[part] = dict(
                all_n=loglog_slope(ns, ts), n_ge_8=loglog_slope(*zip(*big)) if len(big) >= 2 else None)
    out["exponent"] = exps
    out["acceptance"] = {f"auto_over_none_max_{h.replace('-', '_')}": max(r[h]["auto_over_none"] for r in out["rows"])
                         for h in HESSIANS}
    path = write_results("scaling" if not quick else "scaling_quick", out, paper=PAPER)
    print(f"wrote {path}")
    for hessian in HESSIANS:
        e = exps[hessian]["per_iteration_s"]
        tail = "-" if e["n_ge_8"] is None else f"{e['n_ge_8']:.2f}"
        print(f"{hessian:13s} per-iteration exponent {e['all_n']:.2f} (n >= 8: {tail})")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
