"""Robots from example-robot-data that the project ships no problem module for, each a spec file
of ``examples/legged/`` written from the template, solved with the builder's default gait start
and plan (issue 31, acceptance 1)::

    python -m benchmarks.bench_legged_robots                      # anymal, hyq, solo12, bolt
    python -m benchmarks.bench_legged_robots --robots bolt --repeat 3

Per robot: the first run (``periodic-ocp solve examples/legged/ROBOT.py``) in a fresh process
on an empty compile cache (no warm-up: a warm-up would fill the cache it measures), then
``--repeat`` runs on the cache it filled (the first run is their warm-up; median wall time), the
recipe's iterations, and the gait's checks, measured with Pinocchio's kinematics
(:func:`periodic_ocp.legged.metrics.gait_metrics`) over one whole stride (two rings unfolded
through the mirror closure), so that a stance that runs across the closure counts whole:

- ``speed_error``: |mean centre-of-mass speed / target - 1| (bar 5 %);
- ``penetration``: the deepest contact point under the ground over the leg length (bar 2 %);
- ``loaded_slide``: the worst contact point's slide while loaded over the stride, over the step
  (the body's travel in one ring; bar 5 %);
- ``lowest_base``: the fall frame's lowest height over its standing height (bar 0.5);
- ``peak_force``: the largest normal force on one contact point in body weights (bar 3).

Writes ``benchmarks/results/legged_robots.json`` and ``legged_robots.csv``.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import RESULTS_DIR, measure, write_results

ROBOTS = ("anymal", "hyq", "solo12", "bolt")
SPECS = Path(__file__).resolve().parents[1] / "examples" / "legged"
BARS = {"speed_error": 0.05, "penetration": 0.02, "loaded_slide": 0.05, "lowest_base": 0.5, "peak_force": 3.0}


def solve_once(spec: Path, cache: str, out: str) -> dict:
    """``periodic-ocp solve SPEC --out OUT`` in a fresh process on the compile cache ``cache``."""
    env = dict(os.environ, PERIODIC_OCP_CACHE=cache)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "periodic_ocp.cli", "solve", str(spec), "--out", out],
                          env=env, capture_output=True, text=True)
    return dict(returncode=proc.returncode, wall_s=time.perf_counter() - t0, stdout=proc.stdout,
                stderr_tail=proc.stderr[-3000:])


def gait_checks(spec: Path, result_path: str) -> dict:
    """The checks above for the result file of ``spec``, and the recipe's iterations."""
    import importlib.util
    from periodic_ocp.legged.drawing import unfold
    from periodic_ocp.legged.metrics import gait_metrics, kinematics
    from periodic_ocp.results.result import RingResult

    module_spec = importlib.util.spec_from_file_location(spec.stem, spec)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    result = RingResult.load(result_path)
    problem = module.make_problem()
    legged = problem.metrics.legged
    rings = 2 if legged.spec.mirror else 1
    X = unfold(legged, result.means, rings)
    stride = gait_metrics(legged, X, problem=problem, period=rings * result.period)
    ring = gait_metrics(legged, result.means, problem=problem, period=result.period)
    target = float(problem.theta[0])
    lowest = float(kinematics(legged, X)["height"].min() - legged.spec.ground.height) / \
        (legged.standing_height - legged.spec.ground.height)
    checks = dict(speed_error=abs(stride["com_speed_mean"] / target - 1.0),
                  penetration=stride["max_penetration_over_leg_length"],
                  loaded_slide=stride["worst_loaded_slide_over_step"] * rings,
                  lowest_base=lowest, peak_force=stride["peak_normal_force_over_weight"])
    passed = {k: bool(v >= BARS[k]) if k == "lowest_base" else bool(v <= BARS[k]) for k, v in checks.items()}
    return dict(status=result.status.value, iterations=sum(s["iterations"] for s in result.recipe), cost=result.cost, target_speed=target,
                checks=checks, passed=passed, all_passed=all(passed.values()),
                speed=stride["com_speed_mean"], duty=ring["loaded_fraction"], clearance=ring["max_lift"],
                max_angle_step=stride["max_angle_step"], max_range_excess=stride["max_range_excess"])


def bench_robot(robot: str, repeat: int) -> dict:
    spec = SPECS / f"{robot}.py"
    with tempfile.TemporaryDirectory(prefix=f"periodic_ocp_{robot}_") as tmp:
        cache, out = os.path.join(tmp, "cache"), os.path.join(tmp, "gait.npz")
        first = solve_once(spec, cache, out)
        row = dict(robot=robot, spec=str(spec.relative_to(SPECS.parents[1])),
                   spec_lines=len(spec.read_text().splitlines()), first_run_s=first["wall_s"],
                   returncode=first["returncode"])
        if first["returncode"] != 0:
            return dict(row, status="failed", stderr_tail=first["stderr_tail"])
        warm = measure(lambda: solve_once(spec, cache, out), warmup=0, repeat=repeat)
        row.update(warm_run_s=warm["median_s"], warm_runs_s=warm["runs_s"], **gait_checks(spec, out))
    return row


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", default=",".join(ROBOTS), help=f"comma-separated (default {','.join(ROBOTS)})")
    ap.add_argument("--repeat", type=int, default=1, help="runs on the filled cache (default 1)")
    args = ap.parse_args(argv)
    robots = [r.strip() for r in args.robots.split(",") if r.strip()]
    unknown = [r for r in robots if not (SPECS / f"{r}.py").is_file()]
    if unknown or args.repeat < 1:
        ap.error(f"--robots: no spec file for {unknown} in {SPECS}" if unknown else "--repeat: must be >= 1")
    rows = {}
    for robot in robots:
        print(f"{robot}: first run on an empty cache (started {time.strftime('%H:%M:%S', time.gmtime())} UTC)",
              flush=True)
        rows[robot] = bench_robot(robot, args.repeat)
        row = rows[robot]
        print(f"{robot}: {row.get('status')}, first run {row['first_run_s']:.0f} s, warm "
              f"{row.get('warm_run_s', float('nan')):.0f} s, {row.get('iterations')} iterations, checks "
              f"{ {k: round(v, 4) for k, v in row.get('checks', {}).items()} } all passed: {row.get('all_passed')}",
              flush=True)
    path = write_results("legged_robots", dict(bars=BARS, robots=rows))
    with open(RESULTS_DIR / "legged_robots.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["robot", "status", "iterations", "first_run_s", "warm_run_s", *BARS, "all_passed"])
        for robot, row in rows.items():
            checks = row.get("checks", {})
            writer.writerow([robot, row.get("status"), row.get("iterations"), round(row["first_run_s"], 1),
                             round(row.get("warm_run_s", np.nan), 1), *(round(checks.get(k, np.nan), 5) for k in BARS),
                             row.get("all_passed")])
    print(f"wrote {path}")
    return rows


if __name__ == "__main__":
    main()
