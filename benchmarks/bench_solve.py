"""Benchmark: the ring on the paper's oscillator (section 5.1): solve time, random starts,
convergence order, back ends, exact Hessian against Gauss-Newton, the noise floor's limit.

* ``solve``: median wall time of :func:`periodic_ocp.solver.pipeline.solve` from a random start (means
  uniform on [-4, 4]^2) at N = 150, T = 7.5, with the CasADi functions already built (one ring
  reused): the mean solve (``solve_seconds``, continuation stages included) and, separately, the
  posterior and gains and the one-time build. The paper: 0.3 s average to full convergence.
* ``random_starts``: seeds 0-14, every status, cost and iteration count; the cost spread.
* ``convergence``: the error sequence ``max |X_k - X*|`` of the final stage (quadratic at the end).
* ``hessians``: exact Hessian against Gauss-Newton (the paper's linear dynamics model), iterations
  and time over the same 15 starts; Ipopt beside the Newton loop; the exact singular-noise mode.
* ``noise_floor``: cost and the cycle's size as eps -> 0 against the exact mode.

Run from the repository root: ``python -m benchmarks.bench_solve`` (``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.harness import measure, write_results
from periodic_ocp import load_problem
from periodic_ocp.solver.pipeline import build_ring, solve

PAPER = {"source": "Tassa, Erez & Todorov, section 5.1", "solve_seconds_average": 0.3,
         "hessian": "300 x 300, 1800 nonzeros", "random_starts": "15 of 15 reached the cycle"}


def _solve_stats(problem, ring, seeds, repeat, **opts):
    """Median over `repeat` timed passes through all seeds (after one warm-up pass)."""
    per_seed = {s: [] for s in seeds}
    results = {}
    for rep in range(repeat + 1):
        for s in seeds:
            t0 = time.perf_counter()
            r = solve(problem, seed=s, ring=ring, **opts)
            wall = time.perf_counter() - t0
            if rep > 0:
                per_seed[s].append((r.solve_seconds, r.posterior_seconds, wall))
            results[s] = r
    solve_med = statistics.median(v[0] for s in seeds for v in per_seed[s])
    post_med = statistics.median(v[1] for s in seeds for v in per_seed[s])
    wall_med = statistics.median(v[2] for s in seeds for v in per_seed[s])
    return results, dict(median_solve_s=solve_med, median_posterior_s=post_med, median_total_s=wall_med,
                         runs=len(seeds) * repeat)


def main(quick: bool = False) -> dict:
    problem = load_problem("oscillator")
    seeds = list(range(5 if quick else 15))
    repeat = 1 if quick else 5
    out = {"N": 150, "period": 7.5, "h": 0.05, "quick": quick}

    build = measure(lambda: build_ring(problem), warmup=1, repeat=5)
    ring = build["last"]
    out["build_s"] = {k: build[k] for k in ("median_s", "min_s", "max_s")}
    out["hessian"] = {"shape": list(ring.hessian_shape()), "nnz": ring.hessian_nnz()}

    res, stats = _solve_stats(problem, ring, seeds, repeat)
    out["solve"] = stats
    costs = np.array([res[s].cost for s in seeds])
    out["random_starts"] = {
        "seeds": seeds,
        "status": [res[s].status.value for s in seeds],
        "converged": int(sum(res[s].converged for s in seeds)),
        "iterations": [res[s].iterations for s in seeds],
        "cost": costs.tolist(),
        "relative_cost_spread": float((costs.max() - costs.min()) / costs.min()),
        "min_amplitude_x2": float(min(np.abs(res[s].means[:, 1]).max() for s in seeds)),
        "collapsed_fixed_point_cost": float(7.5 * problem.eval_cost(np.zeros((1, 2)))[0]),
        "continuation_periods": list(res[0].continuation_periods),
    }
    # without continuation (why it is the default)
    plain = [solve(problem, seed=s, ring=ring, continuation="none", max_iter=300) for s in seeds]
    out["random_starts"]["without_continuation_reach_cycle"] = int(
        sum(p.converged and abs(p.cost - costs.min()) < 1e-6 * costs.min() for p in plain))

    iterates = []
    final = solve(problem, seed=3, ring=ring, callback=lambda i: iterates.append((i["stage"], i["X"])))
    last = max(s for s, _ in iterates)
    err = [float(np.abs(X - final.means).max()) for s, X in iterates if s == last]
    out["convergence"] = {"seed": 3, "final_stage_error_sequence": err,
                          "final_stage_grad_inf": final.history_array("grad_inf")[
                              final.history_array("stage") == last].tolist()}

    rows = {}
    for label, opts in [("newton_exact", {}), ("newton_gauss_newton", {"hessian": "gauss-newton", "max_iter": 1000}),
                        ("ipopt_exact", {"backend": "ipopt"}),
                        ("newton_exact_singular_noise", {"singular_noise": "exact"}),
                        ("ipopt_exact_singular_noise", {"backend": "ipopt", "singular_noise": "exact"})]:
        r_ring = build_ring(problem, options=opts)
        rr, st = _solve_stats(problem, r_ring, seeds, 1 if quick else 2, **opts)
        rows[label] = dict(st, converged=int(sum(rr[s].converged for s in seeds)),
                           median_iterations=float(statistics.median(rr[s].iterations for s in seeds)),
                           iterations=[rr[s].iterations for s in seeds],
                           cost=float(np.median([rr[s].cost for s in seeds])))
    out["hessians"] = rows

    exact = solve(problem, seed=0, singular_noise="exact")
    floors = []
    for eps in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        r = solve(problem, seed=0, noise_floor=eps)
        floors.append(dict(eps=eps, status=r.status.value, cost=r.cost,
                           relative_cost_gap=abs(r.cost - exact.cost) / exact.cost,
                           amplitude=np.abs(r.means).max(axis=0).tolist()))
    out["noise_floor"] = {"exact_cost": exact.cost, "exact_amplitude": np.abs(exact.means).max(axis=0).tolist(),
                          "rows": floors}
    path = write_results("solve" if not quick else "solve_quick", out, paper=PAPER)
    print(f"wrote {path}")
    print(f"solve median {stats['median_solve_s'] * 1e3:.1f} ms (posterior {stats['median_posterior_s'] * 1e3:.1f} ms, "
          f"build {out['build_s']['median_s'] * 1e3:.1f} ms); {out['random_starts']['converged']}/{len(seeds)} converged, "
          f"spread {out['random_starts']['relative_cost_spread']:.2e}")
    for k, v in rows.items():
        print(f"  {k:30s} {v['converged']}/{len(seeds)}  its {v['median_iterations']:6.1f}  solve {v['median_solve_s'] * 1e3:7.1f} ms")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
