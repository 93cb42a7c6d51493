"""Benchmark (issue 21, acceptance 4): the free period against a scan of fixed periods.

For each problem (the oscillator on [4, 20] at N = 150; the rotating pendulum on [2.5, 6] at
N = 100): :func:`periodic_ocp.studies.period_search.free_period` (at most 15 ring solves), then a scan of
``SCAN`` fixed periods spread geometrically over the same bounds, each solved as a user would by
hand (``solve(problem, N, T)`` from the problem's generator, seed 0) and rated by the same
criterion with the same noise (the nearest law's closed-loop cost rate, RK4 at h / 4, 8 rollouts
of 20 periods, seed 2024; inf when the ring did not converge, collapsed, goes round its cycle
more than once, or lost a rollout). Reported: the period found and its rate, every evaluation of
the search, the scan's rates and mean-cycle rates, and the found rate against the scan's best.
The figure ``docs/figures/free_period_<problem>.png`` (``periodic_ocp.plotting.plot_period_search``)
shows the criterion against T for both.

Writes ``benchmarks/results/free_period.json``. Run from the repository root:
``python -m benchmarks.bench_free_period``. About 5 minutes on the 2-core machine.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp import load_problem
from periodic_ocp.studies.period_search import coverings, free_period
from periodic_ocp.plotting import plot_period_search
from periodic_ocp.simulation.simulate import simulate_result
from periodic_ocp.solver.pipeline import solve

ROOT = Path(__file__).resolve().parent.parent
CASES = {"oscillator": dict(bounds=(4.0, 20.0), N=150), "pendulum_rotation": dict(bounds=(2.5, 6.0), N=100)}
SCAN = 10
ROLLOUTS, PERIODS, SEED = 8, 20, 2024  # free_period's defaults: the same criterion


def rate(problem, result) -> float:
    if not result.converged or coverings(result.means) > 1:  # a collapsed ring is not converged
        return math.inf
    roll = simulate_result(result, problem, "nearest", steps=PERIODS * result.N, rollouts=ROLLOUTS, seed=SEED,
                           burn_in=result.N, integrator="rk4", substeps=4)
    return roll.closed_loop_rate if roll.summary()["fates"]["ok"] == ROLLOUTS else math.inf


def case(name: str, bounds, N: int) -> dict:
    problem = load_problem(name)
    t0 = time.perf_counter()
    search = free_period(problem, bounds, N=N, log=lambda line: print(f"{name}: {line}", flush=True))
    seconds = time.perf_counter() - t0
    scan = []
    for T in np.geomspace(*bounds, SCAN):
        r = solve(problem, N, float(T), seed=0)
        scan.append(dict(period=float(T), status=r.status.value, mean_cycle_rate=float(r.mean_cycle_rate), criterion=rate(problem, r)))
        print(f"{name}: scan T = {T:.4g}: {scan[-1]['status']}, criterion {scan[-1]['criterion']:.5g}", flush=True)
    best_scan = min(s["criterion"] for s in scan)
    found = search.to_dict()
    found_rate = min(e.criterion for e in search.evaluations)
    plot_period_search(search, ROOT / "docs" / "figures" / f"free_period_{name}.png",
                       scan=[(s["period"], s["criterion"], s["mean_cycle_rate"]) for s in scan])
    return dict(search=found, search_seconds=seconds, solves=len(search.evaluations), found_rate=found_rate,
                scan=scan, best_scan_rate=best_scan,
                found_against_best_scan=(found_rate / best_scan - 1) if math.isfinite(best_scan) else None)


def main() -> dict:
    out = {name: case(name, **kw) for name, kw in CASES.items()}
    print(f"wrote {write_results('free_period', out)}")
    return out


if __name__ == "__main__":
    main()
