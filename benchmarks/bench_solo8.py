"""Benchmark (issue 20): Solo-8 trotting in the sagittal plane (``periodic_ocp.problems.solo8``).

1. The recipe of its plan from the kinematic trot guess (compiled C; the first run on an empty
   cache is ``benchmarks/bench_first_run.py --problem solo8``): stage iterations, solve seconds,
   and the gait's bars measured with pinocchio's kinematics (centre-of-mass speed against the
   target, penetration over the leg length, worst loaded slide over the step).
2. The perturbation study of the paper's Fig. 4 (:func:`periodic_ocp.studies.robustness.perturbation_study`):
   20 runs per size, positions and velocities pushed off the cycle by m times their spread, 5
   strides, deterministic closed loop, Euler at the ring's step and RK4 at a quarter step; failed
   when the problem's fall test fires (base below half its standing height, or a foot deeper
   than 5 % of the leg); the clock law and the mixture law against the feed-forward controls.
3. Figures: ``docs/figures/solo8_gait.png`` and ``.gif``, ``solo8_robustness.png`` (clock) and
   ``solo8_robustness_mixture.png``.

Writes ``benchmarks/results/solo8.json``, the gait to ``benchmarks/results/solo8_gait.npz`` (not
in git; ``benchmarks/bench_noise.py solo8`` reads it) and the last Ipopt stage's means to
``notebooks/data/solo8_kkt_means.npz`` (the notebook's start). Run from the repository root:
``python -m benchmarks.bench_solo8``. About 15 minutes on the 2-core machine once compiled.
"""

from __future__ import annotations

import datetime
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.problems import solo8
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.studies.robustness import floquet_multipliers, perturbation_study

ROOT = Path(__file__).resolve().parent.parent
MAGNITUDES = [0.01, 0.03, 0.1, 0.3]
GOALS = {"iterations": 60, "solve_s": 5.0, "first_run_s": 120.0}


def _robustness(result, problem) -> dict:
    mask = np.r_[np.ones(21, bool), np.zeros(8, bool)]  # positions and velocities, not the filters
    out = {}
    for name, feedback in (("robustness", "clock"), ("robustness_mixture", "mixture")):
        t1 = time.perf_counter()
        study = perturbation_study(result, problem, magnitudes=MAGNITUDES, runs=20, periods=5, feedback=feedback,
                                   integrators=(("euler", 1), ("rk4", 4)), failure=problem.fall_test, mask=mask,
                                   distance_mask=mask, tol=0.5, seed=0)
        out[name] = dict(study.summary(), seconds=time.perf_counter() - t1,
                         upright={k: (1.0 - study.fraction(k, "failed")).tolist() for k in study.outcome})
        suffix = "" if feedback == "clock" else f"_{feedback}"
        plot_robustness(study, ROOT / "docs" / "figures" / f"solo8_robustness{suffix}.png")
        for row in study.table():
            print(feedback, {k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}, flush=True)
    out["floquet_stride"] = {pol: np.abs(floquet_multipliers(result, problem, policy=pol))[:4].tolist()
                             for pol in ("clock", "feedforward")}
    return out


def main() -> dict:
    problem, plan = solo8.make_problem(), solo8.solve_plan()
    t0 = time.perf_counter()
    result, stages = solve_recipe(problem, plan, log=lambda line: print(line, flush=True))
    wall = time.perf_counter() - t0
    stages = [st.to_dict() for st in stages]
    X_ipopt = [st["means"] for st in stages if "Ipopt" in st["stage"] and not st["params"]][-1]
    np.savez_compressed(ROOT / "notebooks" / "data" / "solo8_kkt_means.npz", means=X_ipopt,
                        meta=json.dumps(dict(made_by="benchmarks/bench_solo8.py", stage="exact dynamics, Ipopt",
                                             date=datetime.date.today().isoformat())))
    stages = [{k: v for k, v in st.items() if k != "means"} for st in stages]
    iterations = int(sum(st["iterations"] for st in stages))
    solve_s = float(sum(st["solve_s"] for st in stages))
    out = dict(recipe=dict(stages=stages, wall_s=wall, status=result.status.value, cost=result.cost,
                           iterations=iterations, solve_s=solve_s, goals=GOALS))
    legged = solo8.legged_of(problem)
    m = legged.metrics(result.means, problem)
    speed = problem.runtime_params["speed"]
    out["gait"] = m
    out["bars"] = {"speed_error": abs(m["com_speed_mean"] - speed) / speed,
                   "penetration_over_leg": m["max_penetration_over_leg_length"],
                   "worst_loaded_slide_over_step": m["worst_loaded_slide_over_step"],
                   "met": bool(result.converged and abs(m["com_speed_mean"] - speed) <= 0.05 * speed
                               and m["max_penetration_over_leg_length"] < 0.02
                               and m["worst_loaded_slide_over_step"] < 0.05)}
    print({k: v for k, v in out["bars"].items()}, flush=True)
    if not result.converged:
        write_results("solo8", out)
        raise SystemExit(f"the recipe did not converge: {result.message}")
    result.save(ROOT / "benchmarks" / "results" / "solo8_gait.npz")
    legged.draw(result.means, png=ROOT / "docs" / "figures" / "solo8_gait.png",
                gif=ROOT / "docs" / "figures" / "solo8_gait.gif", problem=problem)
    out.update(_robustness(result, problem))
    path = write_results("solo8", out)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
