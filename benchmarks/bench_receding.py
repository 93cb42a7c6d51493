"""Benchmark (issue 20): the receding-horizon policy against the clock law, under a legged gait's
own noise.

:class:`periodic_ocp.control.receding.RecedingHorizonPolicy` (the paper's suggestion for a wider basin:
a finite horizon ending in the ring's cost-to-go) plans ``H`` steps of the ring's discrete model
from each rollout's state at every step, warm-started on the cycle's nodes (``--start cycle``, the
default) or on the clock law's closed loop (``--start clock``), ``iterations`` FDDP iterations with the exact backward pass (or Crocoddyl's Gauss-Newton one), and applies the
first control. The clock law beside it has the same noise (the same seed): rollouts of 20
periods from the cycle's first node, the model's noise times each ``--scales`` entry, Euler at
the ring's step or RK4 at a quarter step. ``docs/solo8.md`` has the table (both robots).

Writes ``benchmarks/results/receding_<problem>[_rk4][_clock_start].json`` (one entry per scale;
``--out NAME`` for another name: ``receding_walker_10pct_H40.json`` is ``--scales 0.1 --horizons 40
--iterations 3 10 --rollouts 5 --out receding_walker_10pct_H40``). Run from the
repository root: ``python -m benchmarks.bench_receding {solo8,walker} [--rollouts 10]
[--scales 0.03 0.1] [--horizons 20] [--iterations 3] [--hessian exact] [--integrator euler]``.
A surviving walker rollout takes 1-2 minutes with the exact pass (20-30 ms a plan), a Solo-8
one about 4 minutes (about 250 ms a plan); at 10 % of the noise most runs fall within a few
periods.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import RESULTS_DIR, write_results
from periodic_ocp.problem.loading import load
from periodic_ocp.control.factory import make_policy
from periodic_ocp.control.receding import RecedingHorizonPolicy
from periodic_ocp.results.result import RingResult
from periodic_ocp.simulation.simulate import simulate

PERIODS = 20


def run(name: str, rollouts: int, scale: float, horizons, iterations, seed: int, integrator: str,
        substeps: int, hessian: str = "exact", start: str = "cycle") -> dict:
    problem, _ = load(name)
    result = RingResult.load(RESULTS_DIR / f"{name}_gait.npz")
    out = {}
    policies = [("clock law", make_policy(result, problem, "clock", "default"))]
    policies += [(f"receding horizon H = {H}, {it} iterations, {hessian}, {start} start", RecedingHorizonPolicy(result, problem, H, it, hessian, start=start))
                 for H in horizons for it in iterations]
    for label, policy in policies:
        t0 = time.perf_counter()
        roll = simulate(problem, policy, result.means[0], steps=PERIODS * result.N, h=result.h,
                        rollouts=rollouts, seed=seed, noise_scale=scale, integrator=integrator,
                        substeps=substeps, period=result.N * result.h)
        fates = [str(f) for f in roll.fate]
        lost = roll.fate_stride[np.isfinite(roll.fate_stride)]
        out[label] = dict(ok=fates.count("ok"), fallen=fates.count("fallen"), diverged=fates.count("diverged"),
                          periods_lost=[float(v) for v in lost], wall_s=time.perf_counter() - t0)
        if isinstance(policy, RecedingHorizonPolicy):
            out[label].update(solves=policy.solves, failed_plans=policy.failed,
                              ms_per_solve=1e3 * policy.seconds / max(policy.solves, 1))
        print(f"{name}, {scale:g} of the noise, {integrator}: {label}: {out[label]}", flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem", choices=("solo8", "walker"))
    ap.add_argument("--rollouts", type=int, default=10)
    ap.add_argument("--scales", type=float, nargs="+", default=[0.03, 0.1])
    ap.add_argument("--horizons", type=int, nargs="+", default=[20])
    ap.add_argument("--iterations", type=int, nargs="+", default=[3])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--start", choices=("cycle", "clock"), default="cycle", help="the plans' warm start")
    ap.add_argument("--out", default=None, metavar="NAME",
                    help="the results file's name in benchmarks/results (default receding_PROBLEM[_rk4][_clock_start])")
    ap.add_argument("--integrator", choices=("euler", "rk4"), default="euler")
    ap.add_argument("--hessian", choices=("gauss-newton", "exact"), default="exact",
                    help="FDDP's backward pass (exact: the dynamics' second-order term with the last pass's costates)")
    args = ap.parse_args(argv)
    substeps = 1 if args.integrator == "euler" else 4
    out = dict(settings=vars(args), periods=PERIODS, tables={})
    for scale in args.scales:
        out["tables"][f"{scale:g}"] = run(args.problem, args.rollouts, scale, args.horizons, args.iterations,
                                         args.seed, args.integrator, substeps, args.hessian, args.start)
    tag = ("" if args.integrator == "euler" else f"_{args.integrator}") + ("" if args.start == "cycle" else "_clock_start")
    print(f"wrote {write_results(args.out or f'receding_{args.problem}{tag}', out)}")
    return out


if __name__ == "__main__":
    main()
