"""Benchmark (issue 21, item 3b): example-robot-data's double pendulum kept turning.

``double_pendulum`` at its defaults (both joints actuated, N = 110, T = 0.55 s, h = 5 ms; both
angles wind; solved by its plan: Ipopt on the exact singular-noise ring). Measured:

1. **Seeded starts**: ``solve(problem, seed=k, plan=plan)`` for k = 0..9 (the problem's guess
   generator with the rng); the cycles found, grouped by
   :func:`periodic_ocp.studies.cycles.distinct_cycles` (the phase-aligned distance of their
   means: winding angles modulo the turn, the best shift of the nodes through the closure, in
   spreads of each component along the cycle, within its default tol), numbered in the order
   the seeds first found them, each with its pattern (the elbow folded, |q2| > pi / 2 on the
   cycle, or straight; the elbow's net turns per period). ``cycle_distances``: the same
   distance between the cycles (in spreads).
2. **Noise**: for each cycle found, the nearest (the default), clock and mixture laws under the
   model's noise, 20 rollouts of ``STEPS`` steps from the cycle's first mean, Euler at the ring's
   step and RK4 at h / 4; fates, rotation rates and cost rates (first period left out). The
   simulator's neighbourhood test (10 marginal spreads for one period) counts a stray rollout as
   diverged.
3. **Basins** (Fig. 4): :func:`periodic_ocp.studies.robustness.perturbation_study`, feedback (nearest and
   clock) against feed-forward, deterministic, Euler and RK4 at h / 4, ``RUNS`` runs at each size.
   Checked beside it by this script's own judge (the last period's winding angles modulo the
   turn against the unperturbed closed loop's orbit).
4. **Acrobot** (``actuated=("joint2",)``): the seeds and the default law, briefly.
5. Figures: ``docs/figures/double_pendulum_{cycle,rollout,stick,robustness_*}.png``.

Writes ``benchmarks/results/double_pendulum.json``. Run from the repository root:
``python -m benchmarks.bench_double_pendulum`` (``--quick``: fewer steps and runs). About 6
minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.harness import measure, write_results
from periodic_ocp import load_plan, load_problem, solve
from periodic_ocp.studies.cycles import aligned_distance, distinct_cycles
from periodic_ocp.studies.robustness import perturbation_study
from periodic_ocp.simulation.simulate import simulate_result
from periodic_ocp.problem.winding import wrap

FIGURES = Path(__file__).resolve().parent.parent / "docs" / "figures"
SEEDS = range(10)
LAWS = ("nearest", "clock", "mixture")
INTEGRATORS = (("euler", 1), ("rk4", 4))
MAGNITUDES = (0.1, 0.3, 1.0, 2.0, 4.0)


def pattern(result) -> dict:
    M = result.means
    q2 = wrap(M[:, 1], np.array([2 * np.pi]))  # in [-pi, pi)
    folded = bool(np.mean(np.abs(q2)) > np.pi / 2)
    return dict(elbow="folded" if folded else "straight", q2_range=[float(M[:, 1].min()), float(M[:, 1].max())],
                v1_range=[float(M[:, 2].min()), float(M[:, 2].max())],
                elbow_turns_per_period=float(result.h * M[:, 3].sum() / (2 * np.pi)),
                first_link_turns_per_period=float(result.h * M[:, 2].sum() / (2 * np.pi)),
                max_motor_torque=np.abs(M[:, 4:]).max(axis=0).tolist())


def seeded_starts(problem, plan, label=""):
    rows, results = [], []
    for k in SEEDS:
        t0 = time.perf_counter()
        r = solve(problem, seed=k, plan=plan)
        results.append(r)
        rows.append(dict(seed=k, status=r.status.value, iterations=r.iterations, cost=r.cost,
                         seconds=time.perf_counter() - t0))
        print(f"{label}seed {k}: {rows[-1]}", flush=True)
    # numbered by the first seed that found each (the first seed's cycle is cycle 0), each
    # represented by that seed's ring, as the tables and figures label them
    groups = sorted(distinct_cycles(results, problem), key=lambda g: g.members[0])
    cycles = []
    for c, group in enumerate(groups):
        for i in group.members:
            rows[i]["cycle"] = c
        cycles.append((results[group.members[0]], SEEDS[group.members[0]]))
        print(f"{label}cycle {c}: {group.to_dict()}", flush=True)
    return rows, cycles


def noise_table(problem, result, steps, rollouts, label):
    rows = []
    for law in LAWS:
        for integrator, substeps in INTEGRATORS:
            t0 = time.perf_counter()
            roll = simulate_result(result, problem, law, steps=steps, rollouts=rollouts, seed=2024,
                                   integrator=integrator, substeps=substeps)
            s = roll.summary()
            rows.append(dict(cycle=label, law=law, integrator=integrator, substeps=substeps,
                             fates=s["fates"], diverged_why=s["diverged_why"], cost_rate=roll.closed_loop_rate,
                             stderr=roll.closed_loop_stderr, control_cost_rate=roll.control_cost_rate,
                             state_cost_rate=roll.state_cost_rate, rotation_rate=s["rotation_rate"],
                             ring_rate=2 * np.pi / result.period, seconds=time.perf_counter() - t0))
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    return rows


def own_judge(study, result, problem):
    """The median and worst scaled distance to the reference over the last period, per key and
    size (the study's own ``final_distance``; a wrong reading of the winding angles, a run one
    turn ahead counted as far, would show here as distances of about 2 pi / spread)."""
    out = {}
    for key, d in study.final_distance.items():
        out[key] = [dict(magnitude=float(m), median=float(np.median(d[i])), worst=float(np.max(d[i])))
                    for i, m in enumerate(study.magnitudes)]
    return out


def basins(problem, result, runs, periods, label, figure):
    out = {}
    for feedback in ("nearest", "clock"):
        t0 = time.perf_counter()
        study = perturbation_study(result, problem, magnitudes=MAGNITUDES, runs=runs, periods=periods,
                                   feedback=feedback, integrators=INTEGRATORS, seed=0)
        out[feedback] = dict(summary=study.summary(), distances=own_judge(study, result, problem),
                             seconds=time.perf_counter() - t0)
        for row in study.table():
            print(f"basin {label} ({feedback}): " + ", ".join(f"{k} {v:.2f}" for k, v in row.items()), flush=True)
        if feedback == "nearest" and figure:
            from periodic_ocp.plotting import plot_robustness
            plot_robustness(study, FIGURES / figure)
    return out


def figures(problem, result, other):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from periodic_ocp.plotting import plot_cycle
    from periodic_ocp.problem.winding import wrap_state

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    plot_cycle(result, ax=axes[0], dims=(0, 1), label="default seed's cycle")
    plot_cycle(result, ax=axes[1], dims=(0, 2))
    if other is not None:
        W = wrap_state(other.means, problem.turns)
        axes[0].plot(W[:, 0], W[:, 1], "b.", ms=2, label="the other cycle")
        axes[1].plot(W[:, 0], W[:, 2], "b.", ms=2)
        axes[0].set_ylim(0, 2 * np.pi)
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(FIGURES / "double_pendulum_cycle.png", dpi=110)
    plt.close(fig)

    roll = simulate_result(result, problem, "nearest", steps=4 * result.N, rollouts=3, seed=7, keep_states=True)
    S = roll.states
    t = np.arange(S.shape[0]) * result.h
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for r in range(S.shape[1]):
        axes[0].plot(t, S[:, r, 0] / (2 * np.pi), lw=1)
        axes[1].plot(t, wrap(S[:, r, 1], np.array([2 * np.pi])), lw=1)
        axes[2].plot(t, S[:, r, 2], lw=1)
    axes[0].set_ylabel("q1 / 2 pi (turns)")
    axes[1].set_ylabel("q2 (wrapped)")
    axes[2].set_ylabel("v1 (rad/s)")
    axes[2].set_xlabel("t (s)")
    axes[0].set_title("double_pendulum: default law (nearest) under the model's noise, 3 rollouts, Euler")
    fig.tight_layout()
    fig.savefig(FIGURES / "double_pendulum_rollout.png", dpi=110)
    plt.close(fig)


def stick(problem, cycles):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pinocchio as pin
    from periodic_ocp.problems.double_pendulum import pinocchio_model

    model = pinocchio_model()
    data = model.createData()
    ids = [model.getFrameId(f) for f in ("joint1", "joint2", "link2")]
    tip = np.array([0.0, 0.0, 0.2])  # the second link's end: 0.1 beyond its centre of mass

    fig, axes = plt.subplots(1, len(cycles), figsize=(4 * len(cycles), 4))
    axes = np.atleast_1d(axes)
    for ax, (label, result) in zip(axes, cycles):
        for k in range(0, result.N, max(1, result.N // 12)):
            q = result.means[k, :2]
            pin.framesForwardKinematics(model, data, q)
            pts = [data.oMf[ids[0]].translation, data.oMf[ids[1]].translation, data.oMf[ids[2]].act(tip)]
            P = np.array(pts)
            ax.plot(P[:, 1], P[:, 2], "-o", ms=3, color=plt.cm.viridis(k / result.N), lw=1.5)
        ax.set_aspect("equal")
        ax.set_xlim(-0.4, 0.4)
        ax.set_ylim(-0.4, 0.4)
        ax.set_title(f"{label}\ncost {result.cost:.4f}", fontsize=9)
        ax.set_xlabel("y (m)")
        ax.set_ylabel("z (m)")
    fig.suptitle("double_pendulum: the links at 12 nodes of each cycle (colour: phase)", fontsize=10)
    fig.tight_layout()
    fig.savefig(FIGURES / "double_pendulum_stick.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    steps, rollouts, runs = (2000, 8, 8) if args.quick else (10000, 20, 20)
    problem, plan = load_problem("double_pendulum"), load_plan("double_pendulum")
    timing = measure(lambda: solve(problem, seed=0, plan=plan), warmup=1, repeat=5)
    result = timing["last"]
    assert result.converged, result.message
    out = {"ring": dict(status=result.status.value, iterations=result.iterations, cost=result.cost,
                        mean_cycle_cost_rate=result.cost / result.period, solve_median_s=timing["median_s"],
                        N=result.N, period=result.period, h=result.h, plan=dict(plan.options),
                        pattern=pattern(result)),
           "settings": dict(steps=steps, rollouts=rollouts, seed=2024, runs=runs, magnitudes=list(MAGNITUDES))}
    print(out["ring"], flush=True)

    rows, cycles = seeded_starts(problem, plan)
    out["seeds"] = rows
    out["cycles"] = [dict(cycle=c, first_seed=k, cost=r.cost, seeds=[row["seed"] for row in rows if row.get("cycle") == c],
                          **pattern(r)) for c, (r, k) in enumerate(cycles)]
    for c in out["cycles"]:
        print("cycle", c, flush=True)
    if len(cycles) > 1:
        out["cycle_distances"] = [[aligned_distance(a.means, b.means, problem)[0] for b, _ in cycles]
                                  for a, _ in cycles]

    out["noise"] = []
    for c, (r, k) in enumerate(cycles):
        out["noise"] += noise_table(problem, r, steps, rollouts, f"cycle {c} (seed {k}, {pattern(r)['elbow']})")

    out["basins"] = {}
    for c, (r, k) in enumerate(cycles):
        label = f"cycle {c} (seed {k}, {pattern(r)['elbow']})"
        out["basins"][label] = basins(problem, r, runs, 5, label, f"double_pendulum_robustness_{pattern(r)['elbow']}.png")

    other = next((r for r, k in cycles if k != 0), None)
    figures(problem, result, other)
    stick(problem, [(f"cycle {c} (seed {k}): {pattern(r)['elbow']}", r) for c, (r, k) in enumerate(cycles)])

    acro, acro_plan = load_problem("double_pendulum", actuated=("joint2",)), load_plan("double_pendulum", actuated=("joint2",))
    arows, acycles = seeded_starts(acro, acro_plan, label="acrobot ")
    out["acrobot"] = dict(seeds=arows, cycles=[dict(cycle=c, first_seed=k, cost=r.cost, **pattern(r))
                                               for c, (r, k) in enumerate(acycles)])
    if acycles:
        r = acycles[0][0]
        roll = simulate_result(r, acro, "nearest", steps=2000, rollouts=20, seed=2024)
        out["acrobot"]["nearest_2000_steps"] = roll.summary()
        print("acrobot nearest:", roll.summary(), flush=True)
    print(f"wrote {write_results('double_pendulum', out)}")
    return out


if __name__ == "__main__":
    main()
