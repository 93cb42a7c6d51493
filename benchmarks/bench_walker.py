"""Benchmark (issue 3): the walker's gait, its posterior, exact against Gauss-Newton, and the
Fig. 4 perturbation study.

1. Solve: the walker plan's recipe (:func:`periodic_ocp.problems.walker.gait_recipe`, run by
   :func:`periodic_ocp.solver.recipe.solve_recipe`) from the kinematic walking guess (``guess="gait"``):
   Ipopt on the exact singular-noise problem along the contact-smoothing homotopy s = 12, 6, 3,
   1.73, 1, 0.55, 0.3, then a floor-mode Newton at eps = 1e-6 (stage times, iterations, compile time
   reported apart). Then the same recipe from five perturbed gait guesses
   (:func:`periodic_ocp.problems.walker.perturbed_guess`, seeds 1-5), from the standing and neutral guesses,
   and from those two perturbed (seeds 1-6: with both legs alike, only rounding errors take
   the unperturbed ones out of the symmetric subspace): the multi-start bar (same gait, cost
   within 1e-4 relative, and the phase-free state distance), the per-solve budget, and each
   walking gait's largest Floquet multiplier under the clock law, with how it lands (flight phase,
   fastest descent, peak ground force; ``--starts-only`` reruns this). Then warm
   re-solves at neighbouring speeds from the gait (the speed is a runtime parameter: no compile,
   the rings rebound), in this process and, at one speed never solved, in a fresh one.
2. The last stage timed by the harness (1 warm-up, 5 runs, median): the floor-mode Newton from
   the Ipopt stage's means, with the exact Hessian and with Gauss-Newton (same start, same
   tolerance, iterations and time side by side), and both on a fixed budget of 600 iterations
   from the kinematic guess at eps = 1 (cost reached). Then the whole recipe from the guess with
   Gauss-Newton Hessians in its Ipopt stages (``hessian="gauss-newton"``: the second-order
   dynamics term and the constraints' curvature dropped), against the exact recipe of section 1:
   where the walker actually converges from afar, the paper's comparison. ``--hessians-only``
   reruns just that.
3. Perturbation study (the paper's Fig. 4): 20 runs per size, positions and velocities pushed off
   the cycle by m times their spread over the cycle, 5 strides (10 rings), deterministic closed
   loop, Euler at the ring's step and RK4 at a quarter step; fallen: trunk tip below half its
   standing height; recovered: within 0.5 spreads of the reference orbit over the last stride
   (the unperturbed closed loop's own orbit: the cycle itself under Euler, a neighbouring orbit
   under RK4; :mod:`periodic_ocp.studies.robustness`), with the distance to the ring's cycle reported
   beside. Two feedback laws of the posterior, with the walker's default gains (``riccati``, its
   plan's options): the clock law (node ``start + k``, time-indexed) and the time-invariant
   mixture law. Beside it the largest Floquet multipliers over a stride of the Euler closed loop
   (:func:`periodic_ocp.studies.robustness.floquet_multipliers`). ``--robustness-only`` reruns just this
   section on the saved gait, ``--warm-only`` the warm re-solves.
4. Figures: ``docs/figures/walker_gait.png`` (frames), ``walker_gait.gif``, ``walker_robustness.png``
   (clock law), ``walker_robustness_mixture.png``.

Writes ``benchmarks/results/walker.json``, the converged result to
``benchmarks/results/walker_gait.npz`` (not in git), and the Ipopt stage's means to
``notebooks/data/walker_kkt_means.npz`` (the walker notebook's start). About 19 minutes on the 2-core machine
(3.5 of them the Gauss-Newton recipe), plus the one-time compiles (cached on disk; side by side:
``benchmarks/bench_first_run.py``): the Ipopt stages' ring, whose contact smoothings share one
library, the floor-mode ring and the gains' model (517 s in all on two cores), and the
Gauss-Newton rings' own Hessians (3.2 MB of C against the exact Hessians' 14.5 MB; their exact
derivatives, for the posterior, are the exact rings' libraries).

Run from the repository root: ``python -m benchmarks.bench_walker``.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import measure, write_results
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.ring.likelihood import Ring
from periodic_ocp.studies.robustness import floquet_multipliers, perturbation_study
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.solver.pipeline import build_ring, solve
from periodic_ocp.problem.plan import RecipeStage
from periodic_ocp.problems.walker import draw_gait, fallen, gait_metrics, make_problem, solve_plan

PAPER = {"source": "Tassa, Erez & Todorov, section 5.2", "hessian": "1840 x 1840, 105840 nonzeros",
         "iterations": "about 300 at 0.2 s each"}
ROOT = Path(__file__).resolve().parents[1]
MAGNITUDES = [0.01, 0.03, 0.1, 0.3]
START_SEEDS = (1, 2, 3, 4, 5)
SYMMETRY_SEEDS = (1, 2, 3, 4, 5, 6)
RESOLVE_SPEEDS = (1.9, 2.1)


def main(reuse: bool = False) -> dict:
    problem, plan = make_problem(guess="gait"), solve_plan(guess="gait")
    kkt_file = ROOT / "notebooks" / "data" / "walker_kkt_means.npz"
    gait_file = ROOT / "benchmarks" / "results" / "walker_gait.npz"
    if reuse:  # the recipe's outputs from the last full run (its JSON keeps the recipe section)
        from periodic_ocp.results.result import RingResult
        result, X_ipopt = RingResult.load(gait_file), np.load(kkt_file)["means"]
        out = dict(recipe=json.loads((ROOT / "benchmarks" / "results" / "walker.json").read_text())["results"]["recipe"])
    else:
        t0 = time.perf_counter()
        result, stages = solve_recipe(problem, plan, log=print)
        recipe_s = time.perf_counter() - t0
        stages = [st.to_dict() for st in stages]
        # the KKT point of the last Ipopt stage, the one on the problem itself (no params)
        X_ipopt = [st["means"] for st in stages if "Ipopt" in st["stage"] and not st["params"]][-1]
        np.savez_compressed(kkt_file, means=X_ipopt,
                            meta=json.dumps(dict(made_by="benchmarks/bench_walker.py", stage="exact dynamics, Ipopt",
                                                 date=datetime.date.today().isoformat())))
        stages = [{k: v for k, v in st.items() if k != "means"} for st in stages]
        out = dict(recipe=dict(stages=stages, wall_s=recipe_s, status=result.status.value, cost=result.cost,
                               iterations=_total(stages, "iterations")))
    if not result.converged:
        out["gait"] = gait_metrics(result.means, problem.period)
        path = write_results("walker", out, paper=PAPER)
        print(f"wrote {path}: the recipe did not converge ({result.message})")
        return out
    if not reuse:
        result.save(gait_file)
    residual = np.abs(Ring(problem, problem.N, problem.period).residuals(result.means)[:, :17]).max()
    out.update(hessian=dict(shape=list(result.hessian_shape), nnz=result.hessian_nnz),
               max_noiseless_residual=float(residual), gait=gait_metrics(result.means, problem.period, problem=problem),
               posterior_s=result.posterior_seconds)

    # 1b. the same recipe from other starts: the perturbed kinematic guesses, standing, neutral
    out["starts"] = _starts(problem, plan, result)

    # 1c. warm re-solves: a neighbouring speed from this gait, as a sweep in speed would
    out["warm_resolves"] = _warm_resolves(result)

    # 2. the last stage timed; exact against Gauss-Newton
    last_opts = dict(plan.recipe[-1].options)
    comparison = {}
    for hessian in ("exact", "gauss-newton"):
        opts = dict(last_opts, hessian=hessian, max_iter=2000)
        ring = build_ring(problem, options=opts, plan=plan)
        timing = measure(lambda: solve(problem, X0=X_ipopt, ring=ring, plan=plan, **opts), warmup=1, repeat=5)
        r = timing["last"]
        comparison[hessian] = dict(status=r.status.value, iterations=r.iterations, cost=r.cost,
                                   median_s=timing["median_s"], solve_s=r.solve_seconds,
                                   posterior_s=r.posterior_seconds)
        budget = solve(problem, ring=build_ring(problem, options=dict(opts, noise_floor=1.0), plan=plan),
                       plan=plan, **dict(opts, noise_floor=1.0, max_iter=600))
        comparison[hessian]["budget_600_from_guess"] = dict(status=budget.status.value, cost=budget.cost,
                                                            solve_s=budget.solve_seconds)
    out["last_stage"] = comparison
    out["recipe_hessians"] = _recipe_hessians(problem, plan, out["recipe"])

    # 3. perturbation study
    out.update(_robustness(result, problem))
    draw_gait(result.means, problem.period, png=ROOT / "docs" / "figures" / "walker_gait.png",
              gif=ROOT / "docs" / "figures" / "walker_gait.gif", problem=problem)
    path = write_results("walker", out, paper=PAPER)
    print(f"wrote {path}")
    print({k: v for k, v in comparison.items()})
    return out


def _robustness(result, problem) -> dict:
    """Section 3 for both feedback laws: ``robustness`` (the clock law, the figure
    ``walker_robustness.png``) and ``robustness_mixture`` (the time-invariant mixture law,
    ``walker_robustness_mixture.png``); the same draws, so the two are paired."""
    mask = np.r_[np.ones(17, bool), np.zeros(6, bool)]
    out = {}
    for name, feedback in (("robustness", "clock"), ("robustness_mixture", "mixture")):
        t1 = time.perf_counter()
        study = perturbation_study(result, problem, magnitudes=MAGNITUDES, runs=20, periods=5, feedback=feedback,
                                   integrators=(("euler", 1), ("rk4", 4)), failure=fallen, mask=mask,
                                   distance_mask=mask, tol=0.5, seed=0)
        out[name] = dict(study.summary(), seconds=time.perf_counter() - t1,
                         date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                         upright={k: (1.0 - study.fraction(k, "failed")).tolist() for k in study.outcome},
                         median_final_distance={k: np.median(v, axis=1).tolist()
                                                for k, v in study.final_distance.items()},
                         last_stride_speed=_last_stride_speeds(study, problem))
        suffix = "" if feedback == "clock" else f"_{feedback}"
        plot_robustness(study, ROOT / "docs" / "figures" / f"walker_robustness{suffix}.png")
        print(feedback, {k: study.reference[k]["kind"] for k in study.reference})
        for row in study.table():
            print(feedback, {k: round(v, 3) for k, v in row.items()})
    # the local picture: multipliers over a stride of the Euler closed loop, around the cycle
    out["floquet_stride"] = {f"{pol}/{g}": np.abs(floquet_multipliers(result, problem, policy=pol, gains=g))[:4].tolist()
                             for pol, g in (("clock", "riccati"), ("clock", "chain"), ("feedforward", "riccati"))}
    print("Floquet multipliers over a stride:", out["floquet_stride"])
    return out


def _last_run():
    """The last full run's sections of ``walker.json`` and its saved gait (a RingResult)."""
    from periodic_ocp.results.result import RingResult
    path = ROOT / "benchmarks" / "results" / "walker.json"
    gait = ROOT / "benchmarks" / "results" / "walker_gait.npz"
    if not gait.exists():  # not in git: written by a full run
        raise SystemExit(f"{gait} is missing: run `python -m benchmarks.bench_walker` once first")
    return json.loads(path.read_text())["results"], RingResult.load(gait)


def robustness_only() -> dict:
    """Rerun section 3 on the saved gait and replace only those sections of ``walker.json``."""
    out, result = _last_run()
    out.update(_robustness(result, make_problem(guess="gait")))
    print(f"wrote {write_results('walker', out, paper=PAPER)} (robustness sections only)")
    return out


def _recipe_hessians(problem, plan, exact_run: dict) -> dict:
    """The recipe from the kinematic guess with Gauss-Newton Hessians in its Ipopt stages (the
    last, floor-mode Newton stage as it is), beside the exact recipe's run (``exact_run``: the
    ``recipe`` section): per-stage status and iterations, solve time, the gait reached."""
    recipe = tuple(RecipeStage(f"{st.label} (Gauss-Newton)", dict(st.options, hessian="gauss-newton"), st.params)
                   if st.options.get("backend") == "ipopt" else st for st in plan.recipe)
    t0 = time.perf_counter()
    r, stages = solve_recipe(problem, dataclasses.replace(plan, recipe=recipe), log=print)
    wall = time.perf_counter() - t0
    stages = [st.to_dict() for st in stages]
    m = gait_metrics(r.means, problem.period)
    gn = dict(status=r.status.value, cost=r.cost, stage_status=[st["status"] for st in stages],
              stage_iterations=[st["iterations"] for st in stages], iterations=_total(stages, "iterations"),
              solve_s=_total(stages, "solve_s"), wall_s=wall, com_speed_mean=m["com_speed_mean"],
              tip_height_ratio=m["tip_height_ratio"])
    print("Gauss-Newton recipe:", gn)
    exact = dict(status=exact_run["status"], cost=exact_run["cost"],
                 stage_status=[st["status"] for st in exact_run["stages"]],
                 stage_iterations=[st["iterations"] for st in exact_run["stages"]],
                 iterations=exact_run["iterations"], solve_s=_total(exact_run["stages"], "solve_s"),
                 wall_s=exact_run["wall_s"])
    return {"gauss_newton": gn, "exact": exact,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def hessians_only() -> dict:
    """Rerun the Gauss-Newton recipe against the last full run's exact one and replace only that
    section of ``walker.json``."""
    out, _ = _last_run()
    out["recipe_hessians"] = _recipe_hessians(make_problem(guess="gait"), solve_plan(guess="gait"), out["recipe"])
    print(f"wrote {write_results('walker', out, paper=PAPER)} (recipe Hessians only)")
    return out


def warm_only() -> dict:
    """Rerun section 1c (the warm re-solves) from the saved gait and replace only that section
    of ``walker.json``."""
    out, result = _last_run()
    out["warm_resolves"] = _warm_resolves(result)
    out["warm_resolves_date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    print(f"wrote {write_results('walker', out, paper=PAPER)} (warm re-solves only)")
    return out


def _total(stages: list, key: str):
    """A recipe's total of one per-stage number (iterations: int; seconds: float)."""
    total = sum(st[key] for st in stages)
    return int(total) if key == "iterations" else float(total)


def _starts(problem, plan, reference) -> list:
    """The whole recipe from START_SEEDS' perturbed gait guesses, from the standing and neutral
    guesses, and from those two with SYMMETRY_SEEDS' perturbations: status, cost and its relative
    distance from the gait guess's, the phase-free state distance from its gait
    (:func:`periodic_ocp.problems.walker.gait_distance`), how far the result is from left-right symmetric at
    each node (0: the legs in phase), iterations, solve time, and how the gait lands (its
    flight phase, fastest descent and peak total ground force: what its Floquet multiplier
    follows, docs/walker.md, Robustness). The exact standing and neutral
    guesses have both legs alike, a subspace no Newton or Ipopt step leaves in exact arithmetic
    (``tests/test_walker.py``): only rounding errors break the symmetry, hence the perturbed ones."""
    from periodic_ocp.problems.walker import gait_distance, mirror_matrix, perturbed_guess
    G = problem.make_initial_guess(problem.N, problem.period, None)
    P = mirror_matrix()
    starts = [(f"gait guess + noise (seed {s})", perturbed_guess(G, s)) for s in START_SEEDS]
    for g in ("standing", "neutral"):
        base = make_problem(guess=g).make_initial_guess(problem.N, problem.period, None)
        starts.append((g, base))
        starts += [(f"{g} + noise (seed {s})", perturbed_guess(base, s)) for s in SYMMETRY_SEEDS]
    rows = []
    for name, X0 in starts:
        t0 = time.perf_counter()
        r, stages = solve_recipe(problem, plan, X0=X0, log=print)
        wall = time.perf_counter() - t0
        stages = [st.to_dict() for st in stages]
        m = gait_metrics(r.means, problem.period, problem=problem)
        rows.append(dict(start=name, status=r.status.value, cost=r.cost,
                         relative_to_gait_guess=abs(r.cost - reference.cost) / abs(reference.cost),
                         state_distance=gait_distance(reference.means, r.means)[0],
                         leg_asymmetry=float(np.abs(r.means @ P.T - r.means).max()),
                         stage_status=[st["status"] for st in stages],
                         iterations=_total(stages, "iterations"), solve_s=_total(stages, "solve_s"), wall_s=wall,
                         com_speed_mean=m["com_speed_mean"], tip_height_ratio=m["tip_height_ratio"],
                         max_angle_step=m["max_angle_step"], max_range_excess=m["max_range_excess"],
                         airborne_fraction=m["airborne_fraction"], com_vertical_speed_min=m["com_vertical_speed_min"],
                         peak_total_normal_force_over_weight=m["peak_total_normal_force_over_weight"],
                         floquet_clock_riccati=_largest_multiplier(r, problem, m)))
        print(rows[-1])
    return rows


def _largest_multiplier(result, problem, metrics) -> "float | None":
    """The largest Floquet multiplier over a stride of the Euler closed loop (clock law, riccati
    gains) of a start's gait: how strongly the law pulls back onto it, the best single predictor
    of the basin we have found (docs/walker.md, Robustness). None for a result that is not a converged
    walking gait (its trunk tip below 90 % of standing height, or far above it)."""
    if not result.converged or not 0.9 <= metrics["tip_height_ratio"] <= 1.1:
        return None
    return float(np.abs(floquet_multipliers(result, problem, policy="clock", gains="riccati")).max())


def starts_only() -> dict:
    """Rerun section 1b (the starts) against the saved gait and replace only that section of
    ``walker.json``."""
    out, result = _last_run()
    out["starts"] = _starts(make_problem(guess="gait"), solve_plan(guess="gait"), result)
    out["starts_date"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    print(f"wrote {write_results('walker', out, paper=PAPER)} (starts only)")
    return out


def _warm_resolves(reference) -> list:
    """The problem at RESOLVE_SPEEDS solved from the reference gait with
    ``gait_recipe(homotopy=False)`` (Ipopt on the problem, then Newton): iterations, solve time,
    wall time with the ring builds, and the gait it reaches. The speed is a runtime parameter of
    the walker (``Problem.runtime_params``): every speed runs on the libraries compiled for the
    gait, and in this process on its rings, rebound (``build_ring``'s in-process cache). One
    more row, ``fresh_process``, re-solves at FRESH_SPEED (never solved before) in a new Python
    process from the saved gait: imports, problem build, ring builds from the disk cache, compile
    time (0 when the libraries are shared), as a user starting a notebook would see it."""
    from periodic_ocp.problems.walker import gait_recipe
    rows = []
    for speed in RESOLVE_SPEEDS:
        p = make_problem(speed=speed)
        plan = dataclasses.replace(solve_plan(speed=speed), recipe=gait_recipe(p.params["contact_s"], homotopy=False))
        solve_recipe(p, plan, X0=reference.means)  # warm-up
        t0 = time.perf_counter()
        r, stages = solve_recipe(p, plan, X0=reference.means, log=print)
        wall = time.perf_counter() - t0
        stages = [st.to_dict() for st in stages]
        m = gait_metrics(r.means, p.period, problem=p)
        rows.append(dict(speed=speed, status=r.status.value, cost=r.cost,
                         iterations=_total(stages, "iterations"),
                         stage_iterations=[st["iterations"] for st in stages],
                         solve_s=_total(stages, "solve_s"), build_s=_total(stages, "build_s"),
                         compile_s=_total(stages, "compile_s"), wall_s=wall,
                         com_speed_mean=m["com_speed_mean"], tip_height_ratio=m["tip_height_ratio"],
                         max_penetration_over_leg_length=m["max_penetration_over_leg_length"]))
        print(rows[-1])
    rows.append(_fresh_process_resolve())
    print(rows[-1])
    return rows


FRESH_SPEED = 2.05
_FRESH_SCRIPT = """
import dataclasses, json, sys, time
t0 = time.perf_counter()
from periodic_ocp.results.result import RingResult
from periodic_ocp.problems.walker import gait_recipe, make_problem, solve_plan
from periodic_ocp.solver.recipe import solve_recipe
gait = RingResult.load(sys.argv[1])
p = make_problem(speed=float(sys.argv[2]))
plan = dataclasses.replace(solve_plan(speed=float(sys.argv[2])), recipe=gait_recipe(p.params["contact_s"], homotopy=False))
t1 = time.perf_counter()
r, stages = solve_recipe(p, plan, X0=gait.means)
stages = [st.to_dict() for st in stages]
t2 = time.perf_counter()
print(json.dumps(dict(speed=float(sys.argv[2]), status=r.status.value, cost=r.cost,
                      stage_iterations=[st["iterations"] for st in stages],
                      iterations=sum(st["iterations"] for st in stages),
                      solve_s=sum(st["solve_s"] for st in stages), build_s=sum(st["build_s"] for st in stages),
                      compile_s=sum(st["compile_s"] for st in stages), wall_s=t2 - t1,
                      imports_and_problem_s=t1 - t0)))
"""


def _fresh_process_resolve() -> dict:
    """A warm re-solve at FRESH_SPEED in a new process (see :func:`_warm_resolves`)."""
    import subprocess
    import sys
    gait_file = ROOT / "benchmarks" / "results" / "walker_gait.npz"
    proc = subprocess.run([sys.executable, "-c", _FRESH_SCRIPT, str(gait_file), str(FRESH_SPEED)],
                          capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        return dict(speed=FRESH_SPEED, fresh_process=True, status="failed", error=proc.stderr[-2000:])
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]), fresh_process=True)


def _last_stride_speeds(study, problem) -> dict:
    """Median forward speed over the last recorded stride of the runs that did not fall, per key
    and magnitude (None where all fell): whether the survivors still walk."""
    vx = problem.state_names.index("vx")
    out = {}
    for k in study.outcome:
        alive = study.outcome[k] != "failed"
        speeds = study.last_period_mean[k][..., vx]
        out[k] = [float(np.median(speeds[m][alive[m]])) if alive[m].any() else None
                  for m in range(len(study.magnitudes))]
    return out


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser()
    ap.add_argument("--reuse", action="store_true", help="reuse the last full run's gait (skip the recipe)")
    ap.add_argument("--robustness-only", action="store_true",
                    help="rerun only the perturbation study on the saved gait (section 3 of walker.json)")
    ap.add_argument("--warm-only", action="store_true",
                    help="rerun only the warm re-solves on the saved gait (section 1c of walker.json)")
    ap.add_argument("--starts-only", action="store_true",
                    help="rerun only the recipe from the other starts (section 1b of walker.json)")
    ap.add_argument("--hessians-only", action="store_true",
                    help="rerun only the Gauss-Newton recipe against the saved exact one (walker.json's recipe_hessians)")
    args = ap.parse_args()
    if args.robustness_only:
        robustness_only()
    elif args.hessians_only:
        hessians_only()
    elif args.starts_only:
        starts_only()
    elif args.warm_only:
        warm_only()
    else:
        main(args.reuse)
