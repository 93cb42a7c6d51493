"""The ring against long-horizon DDP on a rotation (issue 21, acceptance 3): ``pendulum_rotation``.

Crocoddyl's FDDP over K periods (exact backward pass), its angle kept unwrapped, compared with the
ring by :func:`periodic_ocp.studies.compare.compare` (distances modulo the turn): the middle period's
cycle distance, cost rate, own period and turns, and its gains against the ring's riccati, chain
and bridge gains.

Two findings shape the runs (``docs/rotation.md`` has the tables):

- **Cold DDP does not turn.** From zero controls (compare's default) DDP converges on a swing
  about the bottom; every run here is warm-started from the ring's cycle and controls
  continued through the closure (``warm_start=True``), and the cold run at K = 5 is kept to show
  it.
- **The period, and the free ends.** The horizon's free ends each prefer a phase (the last
  period coasts), and the phase to make up is spread over the whole horizon, so the middle
  period's rate is off by about 1/K: K = 5, 25, 50, 100. Warm-started, DDP keeps the ring's
  number of turns, and its middle period tends to the ring's period as K grows, not to the
  period of the best deterministic cycle (at h = 0.035 that is about 102 steps against the
  ring's 100). The comparison is made at the ring's default period (3.5) and, as a check that
  nothing hangs on it, at the period whose mean cycle's rate ``l / T`` is least
  (:func:`periodic_ocp.studies.period_search.free_period`, ``criterion="mean-cycle"``, bounds
  [2.5, 6], 15 solves).

- **The gains' horizon.** The riccati gains are an exact DDP backward pass over
  ``chain_periods`` periods (default 5) from a free end; along the neutral phase they depend on
  that horizon as DDP's middle gains do on K, so the longest horizon's gains are also compared
  with riccati gains over 11, 25 and 51 periods.

Writes ``benchmarks/results/compare_rotation.json`` and the report of the longest horizon at the
deterministic period under ``docs/compare/pendulum_rotation/``. Run from the repository root:
``python -m benchmarks.bench_compare_rotation`` (about 10 minutes on the project's 2-core machine).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from benchmarks.harness import write_results
from periodic_ocp.studies.compare import compare
from periodic_ocp.studies.compare_report import write_report
from periodic_ocp.problem.loading import load_problem
from periodic_ocp.studies.period_search import free_period
from periodic_ocp.solver.pipeline import solve

ROOT = Path(__file__).resolve().parents[1]
BOUNDS = (2.5, 6.0)
HORIZONS = (5, 25, 50, 100)
CHAIN_PERIODS = (5, 11, 25, 51)
PAPER = {"source": "Tassa, Erez & Todorov, section 2",
         "long_horizon": "a finite-horizon method over several periods, transients cut: 'a decent "
                         "approximation ... an inefficient use of computational resources'"}
GAINS = ("gains_vs_riccati", "gains_vs_chain", "gains_vs_ring")


def _row(cmp, label: str) -> dict:
    run, meas = cmp.runs[label], cmp.measures[label]
    return dict(status=run.status.value, iterations=run.iterations, seconds=run.solve_seconds,
                cost_rate=meas["cost_rate"], cost_rate_vs_ring=meas["cost_rate"] / cmp.ring.mean_cycle_rate - 1.0,
                cycle_distance=meas["cycle_distance"], own_period=meas.get("own_period"),
                middle_period_turns=meas["middle_period_turns"],
                **{g: meas[g] for g in GAINS})


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--horizons", type=int, nargs="+", default=list(HORIZONS))
    args = ap.parse_args(argv)
    problem = load_problem("pendulum_rotation")
    t0 = time.perf_counter()
    search = free_period(problem, BOUNDS, criterion="mean-cycle")
    print(f"deterministic period (least mean-cycle rate in {BOUNDS}): {search.period:.5g}, "
          f"{len(search.evaluations)} solves, {time.perf_counter() - t0:.1f} s", flush=True)
    out = dict(deterministic_period=dict(period=search.period, mean_cycle_rate=search.result.mean_cycle_rate,
                                         search=search.to_dict()),
               by_period={})
    for T in (problem.period, search.period):
        ring = solve(problem, period=T, seed=0)
        assert ring.converged, ring.message
        entry = dict(period=T, ring=dict(cost_rate=ring.mean_cycle_rate, iterations=ring.iterations), horizons={})
        cold = compare(problem, ["ddp"], periods=5, ring=ring, warm_start=False)
        entry["cold_start_K5"] = {k: _row(cold, k) for k in cold.runs}
        print(f"T = {T:.5g}, K = 5, cold: " + ", ".join(
            f"{k} turns {v['middle_period_turns']['theta']:.2f}, cost rate {v['cost_rate']:.4g}"
            for k, v in entry["cold_start_K5"].items()), flush=True)
        for K in args.horizons:
            cmp = compare(problem, ["ddp"], periods=K, ring=ring, warm_start=True)
            entry["horizons"][str(K)] = {k: _row(cmp, k) for k in cmp.runs}
            print(f"T = {T:.5g}, K = {K}: " + ", ".join(
                f"{k} distance {v['cycle_distance']:.2%}, rate {v['cost_rate_vs_ring']:+.2%}, own period "
                f"{v['own_period']:.4g}, gains vs riccati {v['gains_vs_riccati']['relative_frobenius']:.1%}, "
                f"{v['seconds']:.1f} s" for k, v in entry["horizons"][str(K)].items()), flush=True)
            if T == search.period and K == max(args.horizons):
                files = write_report(cmp, ROOT / "docs" / "compare" / "pendulum_rotation")
                out["report"] = str(Path(files["report"]).relative_to(ROOT))
        out["by_period"][f"{T:.6g}"] = entry
    # the riccati gains are a backward pass over chain_periods periods from a free end (5 by
    # default); along the neutral phase they depend on that horizon as DDP's do on K
    K = max(args.horizons)
    out["riccati_horizon"] = dict(K=K, period=problem.period, start="on-cycle", by_chain_periods={})
    for cp in CHAIN_PERIODS:
        ring = solve(problem, seed=0, chain_periods=cp)
        cmp = compare(problem, ["ddp"], periods=K, ring=ring, warm_start=True, ddp_starts=("on-cycle",))
        g = cmp.measures["ddp-on-cycle"]["gains_vs_riccati"]
        out["riccati_horizon"]["by_chain_periods"][str(cp)] = g
        print(f"chain_periods {cp}: DDP K = {K} gains against riccati {g['relative_frobenius']:.1%} (along "
              f"{g['along_cycle']:.1%}, across {g['across_cycle']:.1%})", flush=True)
    path = write_results("compare_rotation", out, paper=PAPER)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
