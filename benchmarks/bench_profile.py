"""Benchmark (issue 34, item 1): where a legged robot's recipe spends its time, stage by stage.

One warm-up run of the recipe (compiles and ring builds land), then one profiled run from the
problem's guess, the same recipe with two things added to each Ipopt stage's options: Ipopt's
own log to a file (``file_print_level 5``, ``print_timing_statistics yes``) and nothing else, so
that the path is the recipe's own (``max_soc`` and the rest untouched). Reported per stage:

- iterations, wall seconds, seconds an iteration;
- from Ipopt's log: line-search trials (its ``ls`` column, summed), iterations in restoration
  (an ``r`` after the iteration number), iterations with a regularisation of the Hessian
  (``lg(rg)`` not ``-``) and its largest value, and Ipopt's timing table: the function
  evaluations (the ring's compiled libraries, through CasADi's callbacks), the linear algebra
  (``PDSystemSolverTotal``: factorisations and solves of the KKT system) and the rest of Ipopt
  (its overall time less those two: bookkeeping, residuals, line search);
- for the run as a whole, cProfile's split of the wall time: inside the compiled node libraries,
  inside Ipopt less its callbacks (its linear algebra and bookkeeping), and Python (the rest:
  assembly of the derivatives, the Newton loop, glue).

Writes ``benchmarks/results/profile_<problem>.json``. Run from the repository root on a quiet
machine: ``python -m benchmarks.bench_profile [walker|solo8]`` (default walker).
"""

from __future__ import annotations

import cProfile
import dataclasses
import pstats
import re
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import write_results
from periodic_ocp.problem.loading import load
from periodic_ocp.solver.recipe import solve_recipe

TIMING = re.compile(r"^\s*([A-Za-z][A-Za-z .]*?)\s*\.{2,}:\s*([0-9.eE+-]+)\s*\(sys:\s*([0-9.eE+-]+)\s*wall:\s*([0-9.eE+-]+)\)")
ITERATION = re.compile(r"^\s*(\d+)(r?)\s+[-+0-9.eE]+\s+[-+0-9.eE]+\s+[-+0-9.eE]+\s+[-+0-9.eE]+\s+[-+0-9.eE]+\s+"
                       r"(\S+)\s+[-+0-9.eE]+[a-zA-Z]?\s+[-+0-9.eE]+[a-zA-Z]?\s+(\d+)")


def logged_plan(plan, folder: Path):
    """The plan with each Ipopt stage logging to ``folder/stage<k>.log`` (its options otherwise
    the recipe's own)."""
    stages = []
    for k, stage in enumerate(plan.recipe):
        options = dict(stage.options)
        if options.get("backend") == "ipopt":
            options["ipopt"] = dict(options.get("ipopt", {}), output_file=str(folder / f"stage{k}.log"),
                                    file_print_level=5, print_timing_statistics="yes")
        stages.append(dataclasses.replace(stage, options=options))
    return dataclasses.replace(plan, recipe=tuple(stages))


def ipopt_log(path: Path) -> dict:
    """Line-search trials, restoration and regularised iterations, and the timing table of an
    Ipopt log file."""
    if not path.exists():
        return {}
    ls, restoration, regularised, largest, timing = 0, 0, 0, 0.0, {}
    for line in path.read_text(errors="replace").splitlines():
        m = ITERATION.match(line)
        if m:
            restoration += m.group(2) == "r"
            if m.group(3) != "-":
                regularised += 1
                largest = max(largest, 10 ** float(m.group(3)))
            ls += int(m.group(4))
            continue
        t = TIMING.match(line)
        if t:
            timing[t.group(1).strip()] = float(t.group(4))
    overall = timing.get("OverallAlgorithm", float("nan"))
    evaluations = sum(v for k, v in timing.items() if k.startswith("Function Evaluations"))
    linear = timing.get("PDSystemSolverTotal", float("nan"))
    return dict(line_search_trials=ls, restoration_iterations=restoration, regularised_iterations=regularised,
                largest_regularisation=largest, ipopt_overall_s=overall, ipopt_evaluations_s=evaluations,
                ipopt_linear_algebra_s=linear, ipopt_rest_s=overall - evaluations - linear, timing=timing)


def profile_split(stats: pstats.Stats, wall: float) -> dict:
    """cProfile's own time (tottime) of the run split three ways: the compiled node libraries
    (the buffered calls of :mod:`periodic_ocp.compiled.fastcall`), Ipopt itself (the time inside
    CasADi's solver call less the Python callbacks it makes: its sparse linear algebra and
    bookkeeping), and the rest (Python: assembly, the Newton loop, glue)."""
    evaluation = sum(v[2] for (f, _, n), v in stats.stats.items() if f.endswith("compiled/fastcall.py"))
    ipopt = sum(v[2] for (f, _, n), v in stats.stats.items() if "casadi._casadi.Function_call" in n)
    return dict(wall_s=wall, node_libraries_s=evaluation, ipopt_own_s=ipopt, python_s=wall - evaluation - ipopt)


def main(argv=None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    name = argv[0] if argv else "walker"
    problem, plan = load(name)
    solve_recipe(problem, plan)  # warm-up: compiles, ring builds, caches
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        profiled = logged_plan(plan, folder)
        profiler = cProfile.Profile()
        t0 = time.perf_counter()
        profiler.enable()
        result, reports = solve_recipe(problem, profiled)
        profiler.disable()
        wall = time.perf_counter() - t0
        stages = []
        for k, report in enumerate(reports):
            row = dict(stage=report.label, backend=report.backend, status=report.status.value,
                       iterations=report.iterations, solve_s=report.solve_seconds,
                       ms_per_iteration=1e3 * report.solve_seconds / max(report.iterations, 1))
            row.update(ipopt_log(folder / f"stage{k}.log"))
            stages.append(row)
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items() if k != "timing"},
                  flush=True)
    split = profile_split(pstats.Stats(profiler), wall)
    total_it = sum(s["iterations"] for s in stages)
    out = dict(problem=name, cost=result.cost, status=result.status.value, iterations=total_it,
               solve_s=sum(s["solve_s"] for s in stages), ms_per_iteration=1e3 * sum(s["solve_s"] for s in stages)
               / max(total_it, 1), profile=split, stages=stages)
    print({k: v for k, v in out.items() if k != "stages"}, flush=True)
    print(f"wrote {write_results(f'profile_{name}', out)}")
    return out


if __name__ == "__main__":
    main()
