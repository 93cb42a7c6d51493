"""Benchmark (issue 20, acceptance 3): each legged robot's budgets against the goals of 60
iterations, 5 s of solve after compile and a 2 min first run on an empty cache.

For each registered legged problem (``walker``, ``solo8``): one untimed run of its recipe (the
warm-up, which also starts any compile the cache lacks), then a wait for every background compile
of this process to land, so that the timed runs evaluate the optimised libraries, then several
timed runs of the whole recipe from the plan's start. Reported per robot: the recipe's
iterations (the same in every run: the recipe is deterministic), the solve seconds summed over its
stages (the median over the runs; builds of the ring's Functions excluded, as in the recipe's own
stage records), the wall time of the whole recipe, each stage's evaluation (``compiled`` when
every library was the optimised build), and the first run on an empty cache from
``benchmarks/bench_first_run.py``'s results (``first_run.json``, ``first_run_<problem>.json``),
which that script measures in a fresh process with a cache of its own.

Writes ``benchmarks/results/budgets.json``. Run from the repository root, on a quiet machine:
``python -m benchmarks.bench_budgets`` (``--problems walker,solo8``, ``--repeat 3``). About 8
minutes on the 2-core machine with a warm cache.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from benchmarks.harness import RESULTS_DIR, write_results
from periodic_ocp.problem.loading import load
from periodic_ocp.solver.recipe import solve_recipe

GOALS = {"iterations": 60, "solve_s": 5.0, "first_run_s": 120.0}


def _wait_for_compiles() -> float:
    """Block until every background compile this process started has landed; its seconds."""
    from periodic_ocp.compiled import codegen
    t0 = time.perf_counter()
    with codegen._LOCK:
        futures = [future for future, _ in codegen._PENDING.values()]
    for future in futures:
        try:
            future.result()
        except Exception:  # a failed compile leaves the virtual machine in place; the runs say so
            pass
    return time.perf_counter() - t0


def _first_run(name: str):
    path = RESULTS_DIR / ("first_run.json" if name == "walker" else f"first_run_{name}.json")
    if not path.exists():
        return None
    data = json.loads(path.read_text())
    row = data.get("results", {}).get("default")
    if row is None:
        return None
    return {"wall_s": row["wall_s"], "status": row["status"], "first_iteration_s": row["first_iteration_s"],
            "date": data.get("date"), "source": path.name}


def budget(name: str, repeat: int) -> dict:
    """The recipe of problem ``name``: warm-up, compiles landed, ``repeat`` timed runs."""
    problem, plan = load(name)
    result, _ = solve_recipe(problem, plan)
    waited = _wait_for_compiles()
    runs = []
    for i in range(repeat):
        t0 = time.perf_counter()
        result, stages = solve_recipe(problem, plan)
        wall = time.perf_counter() - t0
        runs.append(dict(wall_s=wall, solve_s=sum(st.solve_seconds for st in stages),
                         iterations=sum(st.iterations for st in stages), status=result.status.value,
                         cost=result.cost, stages=[{k: v for k, v in st.to_dict().items() if k != "means"}
                                                   for st in stages]))
        print(f"{name} run {i + 1}/{repeat}: {runs[-1]['status']}, {runs[-1]['iterations']} iterations, "
              f"{runs[-1]['solve_s']:.1f} s of solve, {wall:.1f} s wall", flush=True)
    solve = statistics.median(r["solve_s"] for r in runs)
    iterations = runs[-1]["iterations"]
    first = _first_run(name)
    return dict(iterations=iterations, solve_s_median=solve, wall_s_median=statistics.median(r["wall_s"] for r in runs),
                compile_wait_s=waited, runs=runs, first_run=first, goals=GOALS,
                met={"iterations": iterations <= GOALS["iterations"], "solve_s": solve <= GOALS["solve_s"],
                     "first_run_s": None if first is None else first["wall_s"] <= GOALS["first_run_s"]})


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problems", default="walker,solo8")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat: must be at least 1")
    out = {name: budget(name, args.repeat) for name in (s.strip() for s in args.problems.split(",")) if name}
    print(f"wrote {write_results('budgets', out)}")
    return out


if __name__ == "__main__":
    main()
