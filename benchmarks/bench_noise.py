"""Benchmark (issue 20): a legged gait's closed loop under its own noise, the survival table.

For a registered legged problem (``walker``, ``solo8``) and its converged gait: ``R`` rollouts of
20 periods each from the cycle's first node, the model's noise times ``noise_scale`` in 1, 3, 10,
30 and 100 %, for the clock, nearest-mean and mixture laws with the plan's default gains, under
Euler at the ring's step (the ring's own model) and RK4 at a quarter step (four substeps per
control step, the control held). A rollout survives when it is still ``"ok"`` at the end: the
problem's fall test never fired (trunk low, or a contact point deeper than the penetration
bound) and it never blew up numerically. Reports per cell the counts of ok / fallen / diverged
and the median period at which the lost ones were lost. Seeds are fixed (``--seed``), so a rerun
is the same table.

The gait: ``benchmarks/results/<problem>_gait.npz`` when it exists and was solved for the
problem's current parameters (``benchmarks/bench_walker.py`` writes the walker's), else the
problem's recipe is run first (and the gait saved there).

Writes ``benchmarks/results/noise_<problem>.json``. Run from the repository root:
``python -m benchmarks.bench_noise walker`` (``--rollouts 20``, ``--scales 0.01,0.03,...``,
``--laws clock,nearest,mixture``, ``--integrators euler,rk4``); ``--markdown`` prints the saved
table for the docs. About 15 minutes for the walker's
whole table on the 2-core machine (most of it RK4 and the mixture law's weights).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import RESULTS_DIR, write_results
from periodic_ocp.errors import ProblemNotFoundError
from periodic_ocp.loading import check_problem_fingerprint, load
from periodic_ocp.policy import make_policy
from periodic_ocp.recipe import solve_recipe
from periodic_ocp.result import RingResult
from periodic_ocp.simulate import simulate

SCALES = (0.01, 0.03, 0.1, 0.3, 1.0)
LAWS = ("clock", "nearest", "mixture")
INTEGRATORS = {"euler": ("euler", 1), "rk4": ("rk4", 4)}
PERIODS = 20
BAR = "at least 19 of 20 rollouts walking for 20 strides at 10 % of the model's noise (issue 20)"


def gait(name: str, problem, plan):
    """The saved gait if it belongs to the problem's parameters, else the recipe's (saved)."""
    path = RESULTS_DIR / f"{name}_gait.npz"
    if path.exists():
        result = RingResult.load(path)
        try:
            check_problem_fingerprint(result, problem)  # the drift, noise and cost it was solved with
            if result.converged:
                return result, str(path.relative_to(RESULTS_DIR.parent.parent))
        except ProblemNotFoundError as err:
            print(f"{path.name} is stale: {err}", flush=True)
    print(f"solving {name} with its recipe (no saved gait for these parameters) ...", flush=True)
    result, _ = solve_recipe(problem, plan, log=lambda line: print(line, flush=True))
    result.save(path)
    return result, str(path.relative_to(RESULTS_DIR.parent.parent))


def survival(problem, result, law: str, gains: str, integrator: str, substeps: int, scale: float,
             rollouts: int, seed: int) -> dict:
    """One cell of the table: fates of ``rollouts`` noisy runs of ``PERIODS`` periods."""
    policy = make_policy(result, problem, law, gains)
    t0 = time.perf_counter()
    runs = simulate(problem, policy, result.means[0], steps=PERIODS * result.N, h=result.h, rollouts=rollouts,
                    seed=seed, noise_scale=scale, integrator=integrator, substeps=substeps,
                    keep_states=False, period=result.N * result.h)
    fates = [str(f) for f in runs.fate]
    lost = runs.fate_stride[np.isfinite(runs.fate_stride)]
    return {"ok": fates.count("ok"), "fallen": fates.count("fallen"), "diverged": fates.count("diverged"),
            "survival": fates.count("ok") / rollouts,
            "median_period_lost": float(np.median(lost)) if lost.size else None,
            "wall_s": time.perf_counter() - t0}


def markdown_table(data: dict) -> str:
    """The survival table of a ``noise_<problem>.json`` as markdown: a row per noise scale, a
    column per integrator and law, each cell the rollouts still ok (the median period in which
    the lost ones were lost in brackets)."""
    table = data["table"]
    columns = [(i, law) for i in INTEGRATORS for law in LAWS if any(k.startswith(f"{i} {law} ") for k in table)]
    scales = sorted({float(k.split()[2]) for k in table})
    lines = ["| noise | " + " | ".join(f"{law}, {'Euler' if i == 'euler' else 'RK4 / 4'}" for i, law in columns) + " |",
             "|---" * (len(columns) + 1) + "|"]
    for scale in scales:
        cells = []
        for i, law in columns:
            cell = table.get(f"{i} {law} {scale:g}")
            if cell is None:
                cells.append("-")
                continue
            lost = cell["median_period_lost"]
            cells.append(f"{cell['ok']}" + (f" ({lost:.1f})" if lost is not None else ""))
        lines.append(f"| {scale:.0%} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem", nargs="?", default="walker")
    ap.add_argument("--markdown", action="store_true",
                    help="print the saved table of noise_PROBLEM.json as markdown and exit (no runs)")
    ap.add_argument("--rollouts", type=int, default=20)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--scales", default=",".join(str(s) for s in SCALES))
    ap.add_argument("--laws", default=",".join(LAWS))
    ap.add_argument("--integrators", default=",".join(INTEGRATORS))
    args = ap.parse_args(argv)
    if args.markdown:
        import json
        saved = RESULTS_DIR / f"noise_{args.problem}.json"
        if not saved.exists():
            ap.error(f"--markdown: {saved} does not exist; run without --markdown first")
        data = json.loads(saved.read_text())
        print(f"{data['date']}, {data['machine']['cpu']}, {data['machine']['cores']} cores")
        print(markdown_table(data["results"]))
        return data
    problem, plan = load(args.problem)
    result, path = gait(args.problem, problem, plan)
    gains = dict(plan.options).get("gains", "default")
    scales = [float(s) for s in args.scales.split(",")]
    table = {}
    for integ in args.integrators.split(","):
        method, substeps = INTEGRATORS[integ]
        for law in args.laws.split(","):
            for scale in scales:
                cell = survival(problem, result, law, gains, method, substeps, scale, args.rollouts, args.seed)
                table[f"{integ} {law} {scale:g}"] = cell
                print(f"{integ:5s} {law:8s} noise {scale:5.0%}: ok {cell['ok']:2d}, fallen {cell['fallen']:2d}, "
                      f"diverged {cell['diverged']:2d} ({cell['wall_s']:.0f} s)", flush=True)
    met = all(table.get(f"{i} clock 0.1", {}).get("ok", 0) >= 0.95 * args.rollouts for i in ("euler", "rk4"))
    out = {"problem": args.problem, "gait": path, "gait_cost": float(result.cost), "gains": gains,
           "rollouts": args.rollouts, "periods": PERIODS, "steps": PERIODS * result.N, "seed": args.seed,
           "h": result.h, "table": table, "bar": BAR, "bar_met_by_the_clock_law": met}
    written = write_results(f"noise_{args.problem}", out)
    print(f"wrote {written}")
    return out


if __name__ == "__main__":
    main()
