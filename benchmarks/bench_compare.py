"""The comparison runs (issue 4): the ring against long-horizon DDP (Crocoddyl), attached-ends DDP
and periodic direct transcription (Ipopt), all in one process.

Oscillator: one warm-up comparison, then ``--repeat`` (default 5) full comparisons; every
method's wall time is the median over them, so the ring-against-DDP ratio comes from the same
runs. Also Crocoddyl's own Gauss-Newton backward pass against the exact one, and the gains'
dependence on the horizon (K = 3, 5, 9). Walker (``--walker``): the ring from its saved KKT
point (the recipe's last stage, compiled C), DDP warm-started from the ring's controls over
K = 3 steps; one run, no repeats (minutes).

Writes ``benchmarks/results/compare.json`` and the reports under ``docs/compare/<problem>/``.
Run from the repository root: ``python -m benchmarks.bench_compare [--walker]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp.compare import compare
from periodic_ocp.compare_report import write_report
from periodic_ocp.problem import load_problem

ROOT = Path(__file__).resolve().parents[1]
PAPER = {"source": "Tassa, Erez & Todorov, section 2",
         "long_horizon": "a finite-horizon method over several periods, transients cut: 'a decent "
                         "approximation ... an inefficient use of computational resources'",
         "attached": "'a noticeable asymmetry around the attachment point, either in the state trajectory "
                     "(final cost) or in the controls (multipliers)'"}


def _times(cmps, key):
    if key == "ring":
        return [c.ring_measures["seconds"] for c in cmps]
    return [c.runs[key].solve_seconds for c in cmps]


def oscillator(repeat: int) -> dict:
    problem = load_problem("oscillator")
    compare(problem, periods=5, seed=0)  # warm-up: every Function built and called once
    cmps = [compare(problem, periods=5, seed=0) for _ in range(repeat)]
    last = cmps[-1]
    files = write_report(last, ROOT / "docs" / "compare" / "oscillator")
    ring_med = statistics.median(_times(cmps, "ring"))
    timing = {"ring": dict(median_s=ring_med, runs_s=_times(cmps, "ring"), iterations=last.ring.iterations)}
    for k in last.runs:
        ts = _times(cmps, k)
        timing[k] = dict(median_s=statistics.median(ts), runs_s=ts, iterations=last.runs[k].iterations,
                         ring_faster_by=statistics.median(ts) / ring_med)
    gn = compare(problem, ["ddp"], periods=5, seed=0, ddp_hessian="gauss-newton", ring=last.ring)
    gauss_newton = {k: dict(iterations=r.iterations, seconds=r.solve_seconds, status=r.status.value,
                            regularization=r.settings["regularization"],
                            cycle_distance=gn.measures[k]["cycle_distance"],
                            gains_vs_chain=gn.measures[k]["gains_vs_chain"],
                            gains_vs_ring=gn.measures[k]["gains_vs_ring"]) for k, r in gn.runs.items()}
    horizons = {}
    for K in (3, 5, 9):
        h = compare(problem, ["ddp"], periods=K, seed=0, ring=last.ring)
        horizons[K] = {k: dict(iterations=r.iterations, seconds=r.solve_seconds,
                               cycle_distance=h.measures[k]["cycle_distance"], own_period=h.measures[k]["own_period"],
                               gains_vs_chain=h.measures[k]["gains_vs_chain"],
                               gains_vs_ring=h.measures[k]["gains_vs_ring"]) for k, r in h.runs.items()}
    out = dict(summary=last.summary(), timing=timing, repeat=repeat, gauss_newton_ddp=gauss_newton,
               horizons=horizons, report={k: str(Path(v).relative_to(ROOT)) if isinstance(v, str) else
                                          [str(Path(f).relative_to(ROOT)) for f in v] for k, v in files.items()})
    print(f"oscillator: ring {1e3 * ring_med:.1f} ms; " + ", ".join(
        f"{k} {v['median_s']:.3g} s ({v['ring_faster_by']:.1f}x)" for k, v in timing.items() if k != "ring"))
    return out


def walker(max_iter: int) -> dict:
    from periodic_ocp.solver import solve
    from problems import walker as wk
    problem = wk.make_problem(guess="gait")
    start = np.load(ROOT / "notebooks" / "data" / "walker_kkt_means.npz")["means"]
    ring = solve(problem, X0=start, continuation="none", noise_floor=1e-6, max_iter=200, compile=True)
    assert ring.converged, ring.message
    t0 = time.perf_counter()
    cmp = compare(problem, ["ddp", "attached"], periods=3, ring=ring, warm_start=True, ddp_hessian="gauss-newton",
                  ddp_max_iter=max_iter, final_cost_weights=(100.0,), compile=True, progress=print)
    seconds = time.perf_counter() - t0
    files = write_report(cmp, ROOT / "docs" / "compare" / "walker")
    return dict(summary=cmp.summary(), seconds=seconds, ring_from="saved KKT point, last recipe stage",
                report=str(Path(files["report"]).relative_to(ROOT)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--walker", action="store_true", help="also the walker (minutes)")
    ap.add_argument("--walker-iterations", type=int, default=300)
    args = ap.parse_args(argv)
    out = dict(oscillator=oscillator(args.repeat))
    if args.walker:
        out["walker"] = walker(args.walker_iterations)
    else:
        prev = _previous_walker()
        if prev is not None:
            out["walker"] = prev
    path = write_results("compare", out, paper=PAPER)
    print(f"wrote {path}")
    return out


def _previous_walker():
    """Keep the last walker run when only the oscillator is rerun."""
    import json
    p = ROOT / "benchmarks" / "results" / "compare.json"
    if p.exists():
        return json.loads(p.read_text()).get("results", {}).get("walker")
    return None


if __name__ == "__main__":
    main()
