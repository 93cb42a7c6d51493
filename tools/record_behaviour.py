"""Record what the solver does on the shipped problems, to show that a refactoring changed nothing.

Records, as JSON: the oscillator's 15 seeded solves (seeds 0-14 at the problem's N = 150,
T = 7.5, with its plan: status, iterations and cost of each), and the walker's and Solo-8's
recipes (each stage's label, status, iterations and cost; the final status and cost). Only the
public API is used, so the same script runs on any version of the code::

    python3 tools/record_behaviour.py --out after.json                  # this checkout
    PYTHONPATH=/path/to/old/checkout python3 tools/record_behaviour.py --out before.json
    python3 tools/record_behaviour.py --compare before.json after.json  # exit 1 on a difference

``--compare`` checks the statuses and iterations exactly, the oscillator's costs to 1e-12 and the
recipes' costs to 1e-9 (relative), and prints every difference.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

SEEDS = range(15)
OSCILLATOR_RTOL, RECIPE_RTOL = 1e-12, 1e-9


def record(problems: list[str]) -> dict:
    """The record of each problem named: ``oscillator`` (seeded solves) or one with a recipe."""
    import periodic_ocp
    from periodic_ocp import load_plan, load_problem, solve, solve_recipe

    out = {"periodic_ocp": str(Path(periodic_ocp.__file__).parent)}
    for name in problems:
        problem, plan = load_problem(name), load_plan(name)
        if name == "oscillator":
            rows = []
            for seed in SEEDS:
                r = solve(problem, seed=seed, plan=plan)
                rows.append({"seed": seed, "status": r.status.value, "iterations": int(r.iterations),
                             "cost": float(r.cost)})
                print(f"oscillator seed {seed}: {r.status.value}, {r.iterations} iterations, cost {r.cost:.15g}",
                      file=sys.stderr, flush=True)
            out[name] = rows
            continue
        result, reports = solve_recipe(problem, plan)
        out[name] = {"stages": [{"stage": s.label, "status": s.status.value, "iterations": int(s.iterations),
                                 "cost": float(s.cost)} for s in reports],
                     "status": result.status.value, "cost": float(result.cost)}
        print(f"{name}: {result.status.value}, stages {[s.iterations for s in reports]}, cost {result.cost:.12g}",
              file=sys.stderr, flush=True)
    return out


def _close(a: float, b: float, rtol: float) -> bool:
    return a == b or (math.isfinite(a) and math.isfinite(b) and abs(a - b) <= rtol * max(abs(a), abs(b), 1.0))


def _compare_rows(name: str, before: list, after: list, key: str, rtol: float) -> list[str]:
    diffs = [f"{name}: {len(before)} rows -> {len(after)}"] if len(before) != len(after) else []
    for rb, ra in zip(before, after):
        for field in ("status", "iterations") + ((key,) if key != "seed" else ()):
            if rb[field] != ra[field]:
                diffs.append(f"{name} {key} {rb[key]}: {field} {rb[field]} -> {ra[field]}")
        if not _close(rb["cost"], ra["cost"], rtol):
            diffs.append(f"{name} {key} {rb[key]}: cost {rb['cost']!r} -> {ra['cost']!r}")
    return diffs


def compare(before: dict, after: dict) -> list[str]:
    """Every difference between two records, as lines (empty: the same behaviour)."""
    diffs = []
    for name in sorted(set(before) & set(after) - {"periodic_ocp"}):
        b, a = before[name], after[name]
        if name == "oscillator":
            diffs += _compare_rows(name, b, a, "seed", OSCILLATOR_RTOL)
            continue
        diffs += _compare_rows(name, b["stages"], a["stages"], "stage", RECIPE_RTOL)
        if b["status"] != a["status"] or not _close(b["cost"], a["cost"], RECIPE_RTOL):
            diffs.append(f"{name}: final {b['status']} {b['cost']!r} -> {a['status']} {a['cost']!r}")
    return diffs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="where to write the record (JSON)")
    parser.add_argument("--problems", default="oscillator,walker,solo8",
                        help="comma-separated: oscillator and any registered problem with a recipe "
                             "(default: oscillator,walker,solo8)")
    parser.add_argument("--compare", nargs=2, type=Path, metavar=("BEFORE", "AFTER"),
                        help="compare two records instead of recording; exit 1 on any difference")
    args = parser.parse_args(argv)
    if args.compare:
        diffs = compare(*(json.loads(p.read_text()) for p in args.compare))
        print("\n".join(diffs) if diffs else "the same behaviour: statuses and iterations equal, costs within tolerance")
        return 1 if diffs else 0
    if args.out is None:
        parser.error("--out is required when recording")
    data = record([p.strip() for p in args.problems.split(",") if p.strip()])
    args.out.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
