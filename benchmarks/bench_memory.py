"""Benchmark: peak memory of ``periodic-ocp simulate`` and ``periodic-ocp lmdp`` (bounded memory).

Each command runs in a child process; its peak resident set is ``ru_maxrss`` from ``os.wait4``.

* ``simulate`` on a saved oscillator result with 100000 rollouts at several step counts: it keeps
  only running statistics, so the peak must not grow with the steps (flat) and must stay under
  500 MB. A full 20000-step run takes hours on two cores (about 0.4 s a step at 100000 rollouts),
  so the steps are a few short counts; the full 20000 steps run at 1000 rollouts against 2000
  steps, and the growth per rollout-step fitted from that pair extrapolates the 100000-rollout peak.
* ``lmdp --grid 2001`` must refuse up front (exit 2, naming ``grid`` with the needed and available
  bytes) within a few seconds and a small peak.
* The LMDP memory estimate against the measured peak at two small grids, once.

Run from the repository root: ``python -m benchmarks.bench_memory [STEPS ...]``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.harness import write_results

ROLLOUTS = 100000
STEPS = (10, 80)
LONG_ROLLOUTS, LONG_STEPS = 1000, (2000, 20000)
FULL_STEPS = 20000
LIMIT_MB = 500.0
LMDP_CHECK = """
import resource, sys
from periodic_ocp import load_problem
from periodic_ocp.baselines.lmdp import lmdp_memory_need, solve_lmdp
p = load_problem("oscillator")
G = int(sys.argv[1])
need = lmdp_memory_need(p, G, (-4.0, 4.0), 0.05, 4.0)["bytes"]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
res = solve_lmdp(p, grid=G)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(need, peak - base, res.nnz)
"""


def run_child(argv: list[str]) -> dict:
    """Run ``argv``; return its exit status, wall time, peak RSS (MB) and the output's last lines."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {"argv": argv[1:], "exit": proc.returncode, "wall_s": time.perf_counter() - t0,
            "peak_mb": usage.ru_maxrss / 1024.0, "output": out.strip().splitlines()[-3:]}


def simulate_run(cli: list[str], result: Path, rollouts: int, steps: int) -> dict:
    """One ``periodic-ocp simulate`` child of ``rollouts`` x ``steps`` on ``result``."""
    run = run_child(cli + ["simulate", str(result), "--rollouts", str(rollouts), "--steps", str(steps)])
    return {**run, "rollouts": rollouts, "steps": steps}


def saved_oscillator(folder: Path) -> Path:
    """A converged oscillator result saved under ``folder``."""
    path = folder / "oscillator.npz"
    code = ("from periodic_ocp import load_problem; from periodic_ocp.solver import solve; "
            f"r = solve(load_problem('oscillator'), seed=0); assert r.converged; r.save({str(path)!r})")
    subprocess.run([sys.executable, "-c", code], check=True)
    return path


def main(steps=STEPS) -> dict:
    cli = [sys.executable, "-m", "periodic_ocp.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        result = saved_oscillator(Path(tmp))
        sims = [simulate_run(cli, result, ROLLOUTS, s) for s in steps]
        longs = [simulate_run(cli, result, LONG_ROLLOUTS, s) for s in LONG_STEPS]
    slope = (sims[-1]["peak_mb"] - sims[0]["peak_mb"]) / (steps[-1] - steps[0])
    per_rollout_step = (longs[-1]["peak_mb"] - longs[0]["peak_mb"]) / (LONG_STEPS[-1] - LONG_STEPS[0]) / LONG_ROLLOUTS
    lmdp = run_child(cli + ["lmdp", "oscillator", "--grid", "2001"])
    estimate = []
    for G in (101, 201):
        out = subprocess.run([sys.executable, "-c", LMDP_CHECK, str(G)], capture_output=True, text=True,
                             check=True).stdout.split()
        need, used, nnz = float(out[0]), float(out[1]), int(out[2])
        estimate.append({"grid": G, "estimate_mb": need / 2 ** 20, "measured_mb": used / 2 ** 20,
                         "ratio": need / used, "nnz": nnz})
    peak = max(r["peak_mb"] for r in sims)
    extrapolated = peak + max(per_rollout_step, 0.0) * ROLLOUTS * (FULL_STEPS - steps[-1])
    results = {
        "simulate": {"rollouts": ROLLOUTS, "runs": sims, "peak_mb": peak,
                     "growth_mb_per_step": slope, "long_runs": longs,
                     "long_growth_mb_per_rollout_step": per_rollout_step,
                     "extrapolated_peak_mb_at_20000_steps": extrapolated,
                     "limit_mb": LIMIT_MB, "under_limit": max(peak, extrapolated) < LIMIT_MB},
        "lmdp_grid_2001": {**lmdp, "refused_up_front": lmdp["exit"] == 2 and "grid" in " ".join(lmdp["output"])},
        "lmdp_estimate_vs_measured": estimate,
    }
    path = write_results("memory", results)
    for r in sims:
        print(f"simulate {ROLLOUTS} rollouts x {r['steps']} steps: peak {r['peak_mb']:.0f} MB, "
              f"{r['wall_s']:.1f} s, exit {r['exit']}")
    for r in longs:
        print(f"simulate {LONG_ROLLOUTS} rollouts x {r['steps']} steps: peak {r['peak_mb']:.0f} MB, "
              f"{r['wall_s']:.1f} s, exit {r['exit']}")
    print(f"growth {slope:.4f} MB/step at {ROLLOUTS} rollouts; {per_rollout_step:.2e} MB per rollout-step "
          f"over {LONG_STEPS}; extrapolated peak at {ROLLOUTS} x {FULL_STEPS}: {extrapolated:.0f} MB "
          f"(limit {LIMIT_MB:.0f} MB)")
    print(f"lmdp --grid 2001: exit {lmdp['exit']}, peak {lmdp['peak_mb']:.0f} MB, {lmdp['wall_s']:.1f} s: "
          f"{lmdp['output'][-1] if lmdp['output'] else ''}")
    for e in estimate:
        print(f"lmdp grid {e['grid']}: estimate {e['estimate_mb']:.0f} MB, measured {e['measured_mb']:.0f} MB")
    print(f"wrote {path}")
    return results


if __name__ == "__main__":
    main(tuple(int(a) for a in sys.argv[1:]) or STEPS)
