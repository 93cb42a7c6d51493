"""Benchmark: closed-loop average cost rates of the ring's policies against the grid optimum.

The oscillator at N = 150, T = 7.5 (h = 0.05). The grid optimum is the 201 x 201 LMDP's
``-log(lambda) / h`` at the same step (and its policy simulated, as a check of the simulator).
Every policy is rolled out with the same seeds (common random numbers, so differences between
policies are measured more precisely than each rate), ``ROLLOUTS`` rollouts of ``STEPS`` Euler
steps from the cycle's first mean, the first period left out. Rates are
``q + |u|^2 / (2 sigma^2)`` averaged over time and rollouts, with the standard error across
rollouts. Gains: the ring's own conditional ("ring", a bridge), the unrolled chain's
("chain", stationary, state space) and the backward pass around the cycle ("riccati",
stationary, control space); policies: nearest mean (Euclidean, Mahalanobis), the Gaussian-mixture
conditional, and the time-indexed clock law.

Run from the repository root: ``python -m benchmarks.bench_policy`` (``--quick``: fewer steps).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp import load_problem
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.control.factory import make_policy
from periodic_ocp.simulation.simulate import simulate
from periodic_ocp.solver.pipeline import solve

PAPER = {"source": "Tassa, Erez & Todorov, section 5.1 / Fig. 2(d)-(f)",
         "note": "the paper shows the policies but reports no closed-loop cost rate"}


def main(quick: bool = False) -> dict:
    steps, rollouts = (4000, 6) if quick else (20000, 20)
    problem = load_problem("oscillator")
    result = solve(problem, seed=0)
    assert result.converged, result.message
    grid = solve_lmdp(problem, grid=201, bounds=(-4, 4), dt=result.h)
    burn = result.N

    def run(name, pol):
        t0 = time.perf_counter()
        roll = simulate(problem, pol, result.means[0], steps=steps, h=result.h, rollouts=rollouts,
                        seed=2024, burn_in=burn, name=name)
        return roll, time.perf_counter() - t0

    rows, per = [], {}
    grid_roll, secs = run("grid", lambda X, k: grid.policy(X))
    rows.append(dict(policy="grid optimal policy (simulated)", gains="-", rate=grid_roll.closed_loop_rate,
                     stderr=grid_roll.closed_loop_stderr, diverged=int(grid_roll.diverged.sum()), seconds=secs))
    for kind in ("nearest", "nearest-mahalanobis", "mixture", "clock"):
        for gains in ("ring", "chain", "riccati"):
            roll, secs = run(kind, make_policy(result, problem, kind, gains))
            paired = roll.per_rollout - grid_roll.per_rollout
            per[(kind, gains)] = roll.per_rollout
            rows.append(dict(policy=kind, gains=gains, rate=roll.closed_loop_rate, stderr=roll.closed_loop_stderr,
                             diverged=int(roll.diverged.sum()), seconds=secs,
                             vs_grid_optimum=roll.closed_loop_rate / grid.cost_rate - 1,
                             paired_difference_vs_grid_policy=float(paired.mean()),
                             paired_stderr=float(paired.std(ddof=1) / np.sqrt(len(paired)))))
    def paired(a, b):
        d = per[a] - per[b]
        return dict(a=list(a), b=list(b), mean_difference=float(d.mean()),
                    stderr=float(d.std(ddof=1) / np.sqrt(len(d))))

    comparisons = [paired(("mixture", g), ("nearest", g)) for g in ("ring", "chain", "riccati")]
    comparisons += [paired((k, "chain"), (k, "ring")) for k in ("nearest", "nearest-mahalanobis", "mixture")]
    comparisons += [paired((k, "riccati"), (k, "chain")) for k in ("nearest", "nearest-mahalanobis", "mixture")]
    out = dict(N=result.N, period=result.period, h=result.h, steps=steps, rollouts=rollouts,
               burn_in=burn, seed=2024, grid=201, grid_optimum=grid.cost_rate,
               mean_cycle_rate=result.mean_cycle_rate, rows=rows, paired_comparisons=comparisons, quick=quick)
    path = write_results("policy" if not quick else "policy_quick", out, paper=PAPER)
    print(f"wrote {path}; grid optimum {grid.cost_rate:.4f}")
    for r in rows:
        extra = f" {100 * r['vs_grid_optimum']:+6.2f}% vs optimum" if "vs_grid_optimum" in r else ""
        print(f"  {r['policy']:32s} {r['gains']:6s} {r['rate']:10.4f} +- {r['stderr']:.4f}{extra}")
    for c in comparisons:
        print(f"  paired {c['a']} - {c['b']}: {c['mean_difference']:+.4f} +- {c['stderr']:.4f}")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    main(ap.parse_args().quick)
