"""The comparison runs (issue 4): the ring against long-horizon DDP (Crocoddyl), attached-ends DDP
and periodic direct transcription (Ipopt), all in one process.

Oscillator: one warm-up comparison, then ``--repeat`` (default 5) full comparisons; every
method's wall time is the median over them, so the ring-against-DDP ratio comes from the same
runs. Also Crocoddyl's own Gauss-Newton backward pass against the exact one, and the gains'
dependence on the horizon (K = 3, 5, 9). Walker (``--walker``): the ring from its saved KKT
point (the recipe's last stage, compiled C), exact DDP (compiled C) warm-started from the ring's
cycle and controls over K = 7 steps; one run, no repeats (minutes). K = 7, not 5: the horizon's
free end pulls the walker off the cycle (it dives for the height reward in the last step), a
transient that decays by about 2.3 times per step back from the end (measured: 0.60, 0.054, 0.023,
0.010, 0.0047 from the last step), so the middle of 5 steps sits at 2.3 % and the middle of 7 at
1.0 %. Crocoddyl's Gauss-Newton
backward pass does not converge on the walker in 300 iterations (tried), so it is not run here.

Writes ``benchmarks/results/compare.json`` and the reports under ``docs/compare/<problem>/``.
Run from the repository root: ``python -m benchmarks.bench_compare [--walker | --walker-only]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import write_results
from periodic_ocp.studies.compare import compare
from periodic_ocp.studies.compare_report import write_report
from periodic_ocp.problem.loading import load_problem

ROOT = Path(__file__).resolve().parents[1]
WALKER_PERIODS = 7
# 1.2 times off the cycle (the oscillator's setting) is, in the walker's 23 dimensions, a start
# from which one step of DDP makes a different motion altogether (cycle distances 1 to 3): the
# walker's attachment is measured from 1.02 times off
WALKER_ATTACH_SCALE = 1.02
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
                            **{g: gn.measures[k][g] for g in ("gains_vs_riccati", "gains_vs_chain", "gains_vs_ring")})
                    for k, r in gn.runs.items()}
    horizons = {}
    for K in (3, 5, 9):
        h = compare(problem, ["ddp"], periods=K, seed=0, ring=last.ring)
        horizons[K] = {k: dict(iterations=r.iterations, seconds=r.solve_seconds,
                               cycle_distance=h.measures[k]["cycle_distance"], own_period=h.measures[k]["own_period"],
                               **{g: h.measures[k][g] for g in ("gains_vs_riccati", "gains_vs_chain", "gains_vs_ring")})
                       for k, r in h.runs.items()}
    out = dict(summary=last.summary(), timing=timing, repeat=repeat, gauss_newton_ddp=gauss_newton,
               horizons=horizons, report={k: str(Path(v).relative_to(ROOT)) if isinstance(v, str) else
                                          [str(Path(f).relative_to(ROOT)) for f in v] for k, v in files.items()})
    print(f"oscillator: ring {1e3 * ring_med:.1f} ms; " + ", ".join(
        f"{k} {v['median_s']:.3g} s ({v['ring_faster_by']:.1f}x)" for k, v in timing.items() if k != "ring"))
    return out


def walker(max_iter: int) -> dict:
    from periodic_ocp.solver.pipeline import solve
    from periodic_ocp.problems import walker as wk
    problem, plan = wk.make_problem(guess="gait"), wk.solve_plan(guess="gait")
    start = np.load(ROOT / "notebooks" / "data" / "walker_kkt_means.npz")["means"]
    ring = solve(problem, X0=start, plan=plan, continuation="none", noise_floor=1e-6, max_iter=200, compile=True)
    assert ring.converged, ring.message
    t0 = time.perf_counter()
    cmp = compare(problem, ["ddp", "attached"], plan=plan, periods=WALKER_PERIODS, ring=ring, warm_start=True,
                  ddp_hessian="exact", ddp_max_iter=max_iter, attach_scale=WALKER_ATTACH_SCALE, compile=True,
                  progress=print)
    seconds = time.perf_counter() - t0
    files = write_report(cmp, ROOT / "docs" / "compare" / "walker")
    return dict(summary=cmp.summary(), seconds=seconds, ring_from="saved KKT point, last recipe stage",
                report=str(Path(files["report"]).relative_to(ROOT)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--walker", action="store_true", help="also the walker (minutes)")
    ap.add_argument("--walker-only", action="store_true", help="rerun the walker, keep the oscillator's results")
    ap.add_argument("--walker-iterations", type=int, default=300)
    args = ap.parse_args(argv)
    if args.walker_only:
        import json
        out = json.loads((ROOT / "benchmarks" / "results" / "compare.json").read_text())["results"]
        out["walker"] = walker(args.walker_iterations)
        print(f"wrote {write_results('compare', out, paper=PAPER)}")
        return out
    out = dict(oscillator=oscillator(args.repeat))
    prev = _previous_walker()
    if prev is not None:
        out["walker"] = prev
    path = write_results("compare", out, paper=PAPER)  # the oscillator's figures are kept if the walker fails
    print(f"wrote {path}")
    if args.walker:
        out["walker"] = walker(args.walker_iterations)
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
