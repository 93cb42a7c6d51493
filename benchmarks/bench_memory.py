"""Benchmark: peak memory of ``periodic-ocp simulate`` and ``periodic-ocp lmdp`` (bounded memory).

Each command runs in a child process; its peak resident set is ``ru_maxrss`` from ``os.wait4``.

* ``simulate`` on a saved oscillator result with 100000 rollouts at several step counts: it keeps
  only running statistics, so the peak must not grow with the steps (flat) and must stay under
  500 MB. The default run measures a few short step counts, and the full 20000 steps at 1000
  rollouts against 2000 steps; the growth per rollout-step fitted from that pair extrapolates the
  100000-rollout peak.
* ``--full``: the acceptance run itself, ``periodic-ocp simulate --rollouts 100000 --steps 20000``
  on a solved oscillator, measured once (it takes one to two hours on two cores, about 0.2 to 0.4 s
  a step), its resident set also sampled every few seconds from ``/proc`` to show it flat over the
  run; then ``--states`` at 100000 rollouts for a few hundred steps (hundreds of MB of states
  streamed to an .npy file) to show that stored states on disk cost one chunk of memory. These
  entries are merged into ``results/memory.json`` beside the others, which keep their own date.
* ``lmdp --grid 2001`` must refuse up front (exit 2, naming ``grid`` with the needed and available
  bytes) within a few seconds and a small peak.
* The LMDP memory estimate against the measured peak at two small grids, once.

Run from the repository root: ``python -m benchmarks.bench_memory [STEPS ...]`` or
``python -m benchmarks.bench_memory --full``. The children run ``python -m periodic_ocp.cli`` with
this checkout first on ``PYTHONPATH``, so the code measured is the checkout's.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import RESULTS_DIR, machine, write_results

ROOT = Path(__file__).resolve().parent.parent

ROLLOUTS = 100000
STEPS = (10, 80)
LONG_ROLLOUTS, LONG_STEPS = 1000, (2000, 20000)
FULL_STEPS = 20000
LIMIT_MB = 500.0
STATES_STEPS = 400  # --full: 100000 rollouts x 401 records x 2 doubles = 642 MB of states on disk
SAMPLE_S = 5.0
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


def _child_env() -> dict:
    """The environment of a child: this checkout first on PYTHONPATH (not an installed copy)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env


def _sample_rss(pid: int, samples: list, stop: threading.Event) -> None:
    """Append ``(seconds since start, VmRSS MB)`` of process ``pid`` every SAMPLE_S seconds."""
    t0 = time.perf_counter()
    while not stop.wait(SAMPLE_S):
        try:
            with open(f"/proc/{pid}/status") as fh:
                rss = next(int(line.split()[1]) for line in fh if line.startswith("VmRSS:"))
        except (OSError, StopIteration, ValueError):
            return
        samples.append((round(time.perf_counter() - t0, 1), rss / 1024.0))


def run_child(argv: list[str], sample: bool = False) -> dict:
    """Run ``argv``; return its exit status, wall time, peak RSS (MB, ``ru_maxrss`` from wait4)
    and the output's last lines; with ``sample``, also its RSS sampled every SAMPLE_S seconds."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=ROOT, env=_child_env())
    samples, stop = [], threading.Event()
    sampler = threading.Thread(target=_sample_rss, args=(proc.pid, samples, stop), daemon=True)
    if sample:
        sampler.start()
    out = proc.stdout.read()
    stop.set()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    run = {"argv": argv[1:], "exit": proc.returncode, "wall_s": time.perf_counter() - t0,
           "peak_mb": usage.ru_maxrss / 1024.0, "output": out.strip().splitlines()[-3:]}
    if sample:
        sampler.join()
        rss = [mb for _, mb in samples]
        run["rss_samples"] = {"every_s": SAMPLE_S, "count": len(rss),
                              "min_mb": min(rss, default=None), "max_mb": max(rss, default=None),
                              "series": samples[::max(1, len(samples) // 60)]}  # at most ~60 kept
    return run


def simulate_run(cli: list[str], result: Path, rollouts: int, steps: int, extra=(), sample: bool = False) -> dict:
    """One ``periodic-ocp simulate`` child of ``rollouts`` x ``steps`` on ``result``."""
    run = run_child(cli + ["simulate", str(result), "--rollouts", str(rollouts), "--steps", str(steps),
                           *extra], sample=sample)
    return {**run, "rollouts": rollouts, "steps": steps}


def saved_oscillator(folder: Path) -> Path:
    """A converged oscillator result saved under ``folder``."""
    path = folder / "oscillator.npz"
    code = ("from periodic_ocp import load_problem; from periodic_ocp.solver.pipeline import solve; "
            f"r = solve(load_problem('oscillator'), seed=0); assert r.converged; r.save({str(path)!r})")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT, env=_child_env())
    return path


def full(folder: Path) -> dict:
    """The acceptance run (100000 x 20000, once) and the states-on-disk run: the --full entries."""
    cli = [sys.executable, "-m", "periodic_ocp.cli"]
    result = saved_oscillator(folder)
    run = simulate_run(cli, result, ROLLOUTS, FULL_STEPS, sample=True)
    print(f"simulate {ROLLOUTS} rollouts x {FULL_STEPS} steps: peak {run['peak_mb']:.0f} MB, "
          f"{run['wall_s']:.0f} s, exit {run['exit']}", flush=True)
    states = folder / "states.npy"
    disk = simulate_run(cli, result, ROLLOUTS, STATES_STEPS, extra=["--states", str(states)], sample=True)
    on_disk = np.load(states, mmap_mode="r")
    disk.update(states_shape=list(on_disk.shape), states_mb=states.stat().st_size / 2 ** 20,
                states_finite=bool(np.isfinite(on_disk[-1]).all()))
    del on_disk
    print(f"simulate {ROLLOUTS} rollouts x {STATES_STEPS} steps --states: peak {disk['peak_mb']:.0f} MB with "
          f"{disk['states_mb']:.0f} MB of states on disk, {disk['wall_s']:.0f} s, exit {disk['exit']}", flush=True)
    stamp = {"date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "machine": machine()}
    note = ("one run, not a median: the run takes over an hour on two cores; peak_mb is the child's "
            "ru_maxrss (os.wait4), rss_samples its VmRSS every few seconds")
    return {
        "simulate_full": {**stamp, "note": note, "run": run, "peak_mb": run["peak_mb"], "wall_s": run["wall_s"],
                          "limit_mb": LIMIT_MB, "under_limit": run["exit"] == 0 and run["peak_mb"] < LIMIT_MB},
        "simulate_states_on_disk": {**stamp, "note": "one run; the states are streamed to the .npy file "
                                                     "chunk by chunk (32 MiB chunks)",
                                    "run": disk, "peak_mb": disk["peak_mb"], "states_mb": disk["states_mb"]},
    }


def main_full() -> dict:
    """Run :func:`full` and merge its entries into ``results/memory.json``; the entries already
    there keep the date and machine of the file they came from."""
    with tempfile.TemporaryDirectory() as tmp:
        entries = full(Path(tmp))
    path = write_merged(entries)
    print(f"wrote {path}")
    return entries


def write_merged(entries: dict) -> Path:
    """Write ``entries`` into ``results/memory.json``, keeping the file's other entries; an entry
    kept from the file is stamped with the file's date and machine (when it has none of its own),
    since the file's top-level date becomes this write's."""
    path = RESULTS_DIR / "memory.json"
    old = json.loads(path.read_text()) if path.exists() else {}
    results = {}
    for key, value in old.get("results", {}).items():
        if key in entries:
            continue
        if isinstance(value, dict) and "date" not in value and "date" in old:
            value = {**value, "date": old["date"], "machine": old.get("machine")}
        results[key] = value
    results.update(entries)
    return write_results("memory", results)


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
                             check=True, cwd=ROOT, env=_child_env()).stdout.split()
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
    path = write_merged(results)  # the --full entries, if any, stay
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
    if sys.argv[1:] == ["--full"]:
        main_full()
    else:
        main(tuple(int(a) for a in sys.argv[1:]) or STEPS)
