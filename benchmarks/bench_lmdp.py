"""Benchmark: the grid LMDP baseline on the paper's oscillator (section 5.1, Fig. 2a-d).

201 x 201 grid on [-4, 4]^2 (40401 states), Euler step dt = 0.05, x2 Gaussian truncated at 4 sd.
Times the whole :func:`periodic_ocp.baselines.lmdp.solve_lmdp` (1 warm-up, 3 timed runs) and reports
the median total, and the medians of its two parts: building P (problem evaluation and sparse
assembly) and the eigen part (one sparse LU of G - s I, shift-invert ARPACK for the right and left
Perron vectors, the control). The paper: 86 s with MATLAB's eigs, 1.2e6 nonzeros, 40401 states, on
"a standard PC" of 2008. Our matrix has more nonzeros (~45 per row: 2 x1 neighbours times the
x2 cells within 4 sd = 0.45 = 11 cells either side); the paper does not say how it truncated.

Run from the repository root: ``python -m benchmarks.bench_lmdp``.
"""

from __future__ import annotations

import statistics

from benchmarks.harness import measure, write_results
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.problem.loading import load_problem

GRID, BOUNDS, DT, TRUNCATE = 201, (-4.0, 4.0), 0.05, 4.0
TARGET_S = 15.0
PAPER = {
    "source": "Tassa, Erez & Todorov, section 5.1",
    "solve_seconds": 86.0,
    "solver": "MATLAB eigs",
    "nnz": 1.2e6,
    "states": 40401,
    "grid": "201 x 201",
}


def main() -> dict:
    problem = load_problem("oscillator")
    runs = []

    def run():
        res = solve_lmdp(problem, grid=GRID, bounds=BOUNDS, dt=DT, truncate=TRUNCATE)
        runs.append(res)
        return res

    stats = measure(run, warmup=1, repeat=3)
    timed = runs[1:]  # drop the warm-up
    res = stats["last"]
    results = {
        "problem": "oscillator",
        "grid": GRID,
        "states": GRID * GRID,
        "bounds": list(BOUNDS),
        "dt": DT,
        "truncate": TRUNCATE,
        "total_seconds": stats,
        "median_total_s": stats["median_s"],
        "median_build_s": statistics.median(r.build_seconds for r in timed),
        "median_eig_s": statistics.median(r.eig_seconds for r in timed),
        "build_runs_s": [r.build_seconds for r in timed],
        "eig_runs_s": [r.eig_seconds for r in timed],
        "nnz": res.nnz,
        "cost_rate": res.cost_rate,
        "eigenvalue": res.eigenvalue,
        "target_s": TARGET_S,
        "meets_target": stats["median_s"] <= TARGET_S,
        "speedup_vs_paper": PAPER["solve_seconds"] / stats["median_s"],
    }
    path = write_results("lmdp", results, paper=PAPER)
    print(f"LMDP oscillator {GRID}x{GRID} dt={DT}: median {stats['median_s']:.2f} s "
          f"(build {results['median_build_s']:.2f} s, eig {results['median_eig_s']:.2f} s), "
          f"nnz {res.nnz:,}, cost rate {res.cost_rate:.6f}, lambda {res.eigenvalue:.10f}; "
          f"paper: {PAPER['solve_seconds']:.0f} s, {PAPER['nnz']:.1e} nnz; target <= {TARGET_S:.0f} s")
    print(f"wrote {path}")
    return results


if __name__ == "__main__":
    main()
