"""Benchmark (issue 21): the rotating pendulum's closed loop against the grid optimum on the cylinder.

``pendulum_rotation`` at its defaults (N = 100, T = pi, h = pi / 100; the angle winds). The
reference is the grid LMDP on the cylinder (``periodic_ocp.baselines.lmdp``: theta periodic with
no boundary, omega on ``BOUNDS``) at the ring's own step, at two grid sizes to show how far it
has converged, and its policy simulated through the same simulator. Every ring policy (nearest,
nearest-Mahalanobis, mixture, clock) with each gain source (ring, chain, riccati) is rolled out
with the same seeds (common random numbers), ``ROLLOUTS`` rollouts of ``STEPS`` Euler steps from
the cycle's first mean, the first period left out; reported: the average cost rate with its
standard error, the ratio to the finest grid's optimum, the fates, and the mean rotation rate of
the angle (rad per unit time; the cost asks for 2).

Writes ``benchmarks/results/rotation.json``. Run from the repository root:
``python -m benchmarks.bench_rotation`` (``--quick``: fewer steps, the coarse grid only). About 6
minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import time

from benchmarks.harness import measure, write_results
from periodic_ocp import load_problem
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.control.factory import make_policy
from periodic_ocp.simulation.simulate import simulate
from periodic_ocp.solver.pipeline import solve

BOUNDS = (-0.5, 4.5)  # omega: the cycle runs at 1.6 to 2.5; the stationary density is far inside
GRIDS = (201, 301)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    steps, rollouts = (4000, 6) if args.quick else (20000, 20)
    grids = GRIDS[:1] if args.quick else GRIDS
    problem = load_problem("pendulum_rotation")
    timing = measure(lambda: solve(problem, seed=0), warmup=1, repeat=5)
    result = timing["last"]
    assert result.converged, result.message
    out = {"ring": dict(status=result.status.value, iterations=result.iterations, cost=result.cost,
                        mean_cycle_cost_rate=result.mean_cycle_rate, solve_median_s=timing["median_s"],
                        N=result.N, period=result.period, h=result.h),
           "grid": {}, "policies": [], "settings": dict(steps=steps, rollouts=rollouts, seed=2024,
                                                        burn_in=result.N, bounds=BOUNDS)}
    best = None
    for G in grids:
        t0 = time.perf_counter()
        grid = solve_lmdp(problem, grid=G, bounds=BOUNDS, dt=result.h)
        out["grid"][str(G)] = dict(cost_rate=grid.cost_rate, seconds=time.perf_counter() - t0, nnz=grid.nnz)
        print(f"grid {G}: optimum {grid.cost_rate:.5f} ({time.perf_counter() - t0:.1f} s)", flush=True)
        best = grid

    def run(name, pol):
        t0 = time.perf_counter()
        roll = simulate(problem, pol, result.means[0], steps=steps, h=result.h, rollouts=rollouts, seed=2024,
                        burn_in=result.N, name=name)
        return dict(rate=roll.closed_loop_rate, stderr=roll.closed_loop_stderr, vs_grid_optimum=roll.closed_loop_rate / best.cost_rate - 1,
                    fates=roll.summary()["fates"], rotation_rate=roll.rotation_rate["theta"],
                    seconds=time.perf_counter() - t0)

    row = run("grid", lambda X, k: best.policy(X))
    out["policies"].append(dict(policy=f"grid {best.grid} optimal policy (simulated)", gains="-", **row))
    print(out["policies"][-1], flush=True)
    for kind in ("nearest", "nearest-mahalanobis", "mixture", "clock"):
        for gains in ("ring", "chain", "riccati"):
            out["policies"].append(dict(policy=kind, gains=gains, **run(kind, make_policy(result, problem, kind, gains))))
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out["policies"][-1].items()}, flush=True)
    print(f"wrote {write_results('rotation', out)}")
    return out


if __name__ == "__main__":
    main()
