"""Perturbation study (the paper's Fig. 4 protocol) on the oscillator: feedback against
feed-forward, Euler at the ring's step and RK4 at a quarter step.

Starts on the converged cycle pushed off by m times the cycle's spread per component (m from
0.25 to 8), 30 runs per size, 5 periods, deterministic closed loop; a run has recovered when its
scaled distance to the reference orbit (the unperturbed closed loop's own, the cycle itself under
Euler; :mod:`periodic_ocp.studies.robustness`) stays below 0.25 over the last period, failed when a state
exceeds 20 in magnitude. The fractions on the cycle itself are reported beside. The paper runs this protocol on the walker; ``benchmarks/bench_walker.py`` does, and this
is the oscillator's. Writes ``benchmarks/results/robustness.json``
and ``docs/figures/oscillator_robustness.png``.

Run from the repository root: ``python -m benchmarks.bench_robustness``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.problem.loading import load_problem
from periodic_ocp.studies.robustness import perturbation_study
from periodic_ocp.solver.pipeline import solve

MAGNITUDES = [0.25, 0.5, 1.0, 2.0, 4.0, 8.0]
PAPER = {"source": "Tassa, Erez & Todorov, section 5.2 and Fig. 4 (the walker)",
         "protocol": "random perturbations of increasing size, feedback against feed-forward"}


def main() -> dict:
    problem = load_problem("oscillator")
    result = solve(problem, seed=0)
    assert result.converged, result.message
    t0 = time.perf_counter()
    study = perturbation_study(result, problem, magnitudes=MAGNITUDES, runs=30, periods=5,
                               integrators=(("euler", 1), ("rk4", 4)),
                               failure=lambda X: np.abs(X).max(axis=1) > 20.0, seed=0)
    seconds = time.perf_counter() - t0
    fig = Path(__file__).resolve().parents[1] / "docs" / "figures" / "oscillator_robustness.png"
    plot_robustness(study, fig)
    out = dict(problem="oscillator", study=study.summary(), seconds=seconds,
               median_final_distance={k: np.median(v, axis=1).tolist() for k, v in study.final_distance.items()},
               median_cycle_distance={k: np.median(v, axis=1).tolist() for k, v in study.cycle_distance.items()},
               figure=str(fig.relative_to(fig.parents[2])))
    path = write_results("robustness", out, paper=PAPER)
    for row in study.table():
        print({k: round(v, 3) for k, v in row.items()})
    print(f"wrote {path} and {fig} ({seconds:.1f} s)")
    return out


if __name__ == "__main__":
    main()
