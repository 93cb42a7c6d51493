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
table for the docs; ``--reach`` computes instead what one step's noise does to the contact points'
heights whatever the law (:func:`irreducible_spread`, ``noise_reach_<problem>.json``). About 15 minutes for the walker's
whole table on the 2-core machine (most of it RK4 and the mixture law's weights).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import RESULTS_DIR, write_results
from periodic_ocp.errors import ProblemNotFoundError
from periodic_ocp.results.provenance import check_problem_fingerprint
from periodic_ocp.problem.loading import load
from periodic_ocp.control.factory import make_policy
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.results.result import RingResult
from periodic_ocp.simulation.simulate import simulate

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


def survival_table(args, problem, result, gains: str, scales, factor: float = 1.0, label: str = "") -> dict:
    """Every (integrator, law, scale) cell of ``args``' table, the simulated noise ``factor`` times
    each scale, keyed ``"<integrator> <law> <scale>"``."""
    table = {}
    for integ in args.integrators.split(","):
        method, substeps = INTEGRATORS[integ]
        for law in args.laws.split(","):
            for scale in scales:
                cell = survival(problem, result, law, gains, method, substeps, scale * factor, args.rollouts,
                                args.seed)
                table[f"{integ} {law} {scale:g}"] = cell
                print(f"{label}{integ:5s} {law:8s} noise {scale:5.0%}: ok {cell['ok']:2d}, fallen {cell['fallen']:2d}, "
                      f"diverged {cell['diverged']:2d} ({cell['wall_s']:.0f} s)", flush=True)
    return table


def stiffened(args, problem, scales) -> dict:
    """The survival table of the problem whose state cost is ``args.stiffen`` (lambda) times its
    own, against the same noise: a stiffer law (its gains grow with the state cost over the control
    cost), another gait. Built without touching the problem's cost: the ring's negative
    log-likelihood of (lambda q, sigma) is lambda times that of (q, sqrt(lambda) sigma), so the two
    have the same mean and the same gains (ratios of covariances; the riccati pass's cost is scaled
    as a whole), and the rollouts of the problem at sigma' = sqrt(lambda) sigma under ``s /
    sqrt(lambda)`` of its noise are those of the stiffened problem under ``s`` of the model's
    noise, the same noise. The table's scales are the latter. The gait is solved by the problem's
    recipe (not saved) and its metrics recorded."""
    import importlib

    lam = float(args.stiffen)
    if not (np.isfinite(lam) and lam > 0):
        raise SystemExit(f"--stiffen: must be a finite number > 0, got {args.stiffen}")
    sigma = float(problem.sigma) * np.sqrt(lam)
    problem, plan = load(args.problem, sigma=sigma)
    t0 = time.perf_counter()
    result, reports = solve_recipe(problem, plan, log=lambda line: print(line, flush=True))
    seconds = time.perf_counter() - t0
    if not result.converged:
        raise SystemExit(f"the recipe did not converge for --stiffen {lam:g}: {result.status.value}")
    legged = importlib.import_module(f"periodic_ocp.problems.{args.problem}").legged_of(problem)
    m = legged.metrics(result.means, problem)
    keep = ("com_speed_mean", "height_ratio", "max_penetration_over_leg_length", "worst_loaded_slide_over_step")
    gains = dict(plan.options).get("gains", "default")
    table = survival_table(args, problem, result, gains, scales, 1 / np.sqrt(lam), f"stiffened {lam:g}: ")
    out = {"problem": args.problem, "stiffen": lam, "sigma_solved": sigma, "recipe_iterations": [r.iterations for r in reports],
        "recipe_seconds": seconds, "gait_cost_at_sigma_solved": float(result.cost),
        "gait": {k: float(m[k]) for k in keep if k in m}, "gains": gains, "rollouts": args.rollouts,
        "periods": PERIODS, "steps": PERIODS * result.N, "seed": args.seed, "h": result.h, "table": table,
        "scales_are": "fractions of the default model's noise (sigma " f"{problem.sigma / np.sqrt(lam):g})"}
    print(f"wrote {write_results(f'noise_{args.problem}_stiffen{lam:g}', out)}")
    return out


def irreducible_spread(name: str, problem, result, scales) -> dict:
    """What no causal law can take back: the contact points' height spread from one step's noise.

    Under the ring's Euler step the noise of step k enters x_{k+1} (the activations); a control
    from step k + 1 on changes the activations of k + 2 first, the velocities of k + 3 after, so
    the joint positions at k + 3 carry ``Fx_{k+2} Fx_{k+1} B w_k`` whatever the law (``Fx`` the
    ring model's Jacobians along the cycle, through the closure past the seam). Per node k the
    spread of each contact point's height at k + 3 from that alone (pinocchio's kinematics, by
    central differences in the state), times each scale: the median and largest over the cycle,
    over all points and over the points in swing (more than 5 mm up), beside the swing's highest
    point, and ``swing_reached``: the share of the swing's (node, point) pairs whose spread exceeds
    the point's own height there (a one-standard-deviation step of noise alone puts it on the
    ground, whatever the law does next)."""
    import importlib

    from periodic_ocp.ring.euler_model import discrete_model
    from periodic_ocp.legged.metrics import kinematics

    legged = importlib.import_module(f"periodic_ocp.problems.{name}").legged_of(problem)
    X, U, h, N, n = result.means, result.controls, result.h, result.N, result.n
    P = np.asarray(result.closure_P, dtype=float)
    P_inv = np.linalg.inv(P)
    d = discrete_model(problem, h).step_derivatives.map(N)(X.T, U.T)
    Fx = np.asarray(d[2]).reshape(n, N, n).transpose(1, 0, 2)
    B = np.asarray(problem.eval_noise(X[0])).reshape(n, -1)

    def node(j):  # the cycle's state and Jacobian j nodes on, in the copy the closure maps it to
        return (X[j], Fx[j]) if j < N else (P @ X[j - N], P @ Fx[j - N] @ P_inv)

    eps, E = 1e-6, np.eye(n)
    spread, height = np.empty((N, len(legged.robot.contact_frames))), np.empty((N, len(legged.robot.contact_frames)))
    for k in range(N):
        (_, A1), (_, A2), (x3, _) = node(k + 1), node(k + 2), node(k + 3)
        z = kinematics(legged, np.vstack([x3 + eps * E, x3 - eps * E, x3[None]]))["z"]  # (2n + 1, points)
        J = ((z[:n] - z[n:2 * n]) / (2 * eps)).T
        M = J @ A2 @ A1 @ B
        spread[k] = np.sqrt(np.einsum("ij,ij->i", M, M) * h) * problem.sigma
        height[k] = z[-1]
    swing = height > 0.005
    out = {"swing_height_max_m": float(height.max()), "by_scale": {}}
    for scale in scales:
        s = spread * scale
        out["by_scale"][f"{scale:g}"] = dict(median_m=float(np.median(s)), max_m=float(s.max()),
                                             swing_median_m=float(np.median(s[swing])) if swing.any() else None,
                                             swing_max_m=float(s[swing].max()) if swing.any() else None,
                                             swing_reached=float(np.mean(s[swing] > height[swing])) if swing.any()
                                             else None)
    return out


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
    ap.add_argument("--stiffen", type=float, default=1.0, metavar="LAMBDA",
                    help="the state cost times LAMBDA against the same noise (stiffened): the recipe is run "
                         "for that problem and its table written to noise_PROBLEM_stiffen<LAMBDA>.json")
    ap.add_argument("--reach", action="store_true",
                    help="instead of the rollouts: the contact points' height spread that one step's noise "
                         "leaves whatever the law (irreducible_spread), written to noise_reach_PROBLEM.json")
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
    scales = [float(s) for s in args.scales.split(",")]
    if args.stiffen != 1.0:
        return stiffened(args, problem, scales)
    result, path = gait(args.problem, problem, plan)
    if args.reach:
        reach = irreducible_spread(args.problem, problem, result, scales)
        for scale, row in reach["by_scale"].items():
            print(f"noise {float(scale):5.0%}: one step's irreducible contact-height spread: median "
                  f"{1e3 * row['median_m']:.2f} mm, largest {1e3 * row['max_m']:.2f} mm; in swing median "
                  f"{1e3 * row['swing_median_m']:.2f} mm, largest {1e3 * row['swing_max_m']:.2f} mm "
                  f"(the swing's highest point {1e3 * reach['swing_height_max_m']:.1f} mm); above its own "
                  f"height at {row['swing_reached']:.0%} of the swing's points")
        print(f"wrote {write_results(f'noise_reach_{args.problem}', dict(problem=args.problem, gait=path, **reach))}")
        return reach
    gains = dict(plan.options).get("gains", "default")
    table = survival_table(args, problem, result, gains, scales)
    met = all(table.get(f"{i} clock 0.1", {}).get("ok", 0) >= 0.95 * args.rollouts for i in ("euler", "rk4"))
    out = {"problem": args.problem, "gait": path, "gait_cost": float(result.cost), "gains": gains,
           "rollouts": args.rollouts, "periods": PERIODS, "steps": PERIODS * result.N, "seed": args.seed,
           "h": result.h, "table": table, "bar": BAR, "bar_met_by_the_clock_law": met}
    written = write_results(f"noise_{args.problem}", out)
    print(f"wrote {written}")
    return out


if __name__ == "__main__":
    main()
