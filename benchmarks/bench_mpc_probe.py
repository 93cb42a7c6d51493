"""Experiment (issue 20): does a receding horizon with the ring's cost-to-go as its final cost hold a
legged gait under noise where the ring's own clock law does not?

The paper's suggestion for widening the basin: model-predictive control whose horizon ends in
the ring's value. Here, at every control step of a noisy rollout, Crocoddyl's FDDP plans ``H``
steps of the ring's discrete model (the controlled Euler step and its stage cost) from the
current state, warm-started from the ring's cycle and feed-forward controls on the clock's
nodes, with the final cost the riccati pass's quadratic cost-to-go at the node the horizon ends
on (:func:`periodic_ocp.gains.riccati_pass`, unfolded over the closure's copies); ``iterations``
FDDP iterations (Crocoddyl's Gauss-Newton backward pass, or with ``--hessian exact`` the exact
one from the second iteration on, with the first's costates), and the plan's first control is
applied. ``docs/solo8.md`` has the table (both robots). The
clock fixes the phase, as the clock law's does; the comparison is that law with the same noise.

A probe, not a controller of the toolbox: one rollout at a time, in Python, with the compiled
discrete model (about 1 ms a node for Solo-8), so each step costs ``H`` ms or more. Writes
``benchmarks/results/mpc_probe_<problem>_<percent>pct.json``. Run from the repository root:
``python -m benchmarks.bench_mpc_probe {solo8,walker} [--rollouts 5] [--scale 0.1] [--horizons 5 20 40]
[--iterations 1 3] [--hessian exact]`` (about 2 minutes at 10 %, where every run falls within a
few periods; a surviving walker rollout takes 3-4 minutes with the exact pass).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from benchmarks.harness import RESULTS_DIR, write_results
from periodic_ocp.baselines.ddp import solve_horizon
from periodic_ocp.compiled import compiled_model
from periodic_ocp.controls import control_from_target
from periodic_ocp.gains import riccati_pass
from periodic_ocp.loading import load
from periodic_ocp.policy import FeedbackLaw, make_policy
from periodic_ocp.result import RingResult
from periodic_ocp.simulate import simulate

PERIODS = 20


def unfolded_values(result, problem, law, model):
    """The riccati pass's cost-to-go (V (N', n, n), g (N', n)) on the law's unfolded nodes: node
    r + kN is copy k of node r, ``V = A^T V_r A``, ``g = A^T g_r`` with ``A = P^-k``."""
    P = np.asarray(result.closure_P)
    _, _, V, g = riccati_pass(problem, result.means, result.controls, P, result.h,
                              int(result.options.get("chain_periods", 5)), model=model)
    N, copies = result.N, law.N // result.N
    Vs, gs = [], []
    for k in range(copies):
        A = np.linalg.matrix_power(np.linalg.inv(P), k)
        Vs.append(np.einsum("ji,njk,kl->nil", A, V, A))
        gs.append(g @ A)
    return np.concatenate(Vs), np.concatenate(gs)


class RecedingHorizon:
    """The probe's policy for a batch of rollouts (one FDDP solve per rollout per step)."""

    name = "receding-horizon"

    def __init__(self, result, problem, horizon: int, iterations: int, hessian: str = "gauss-newton"):
        self.law = FeedbackLaw.from_result(result, problem, "default")
        self.model = compiled_model(problem, result.h)
        self.V, self.g = unfolded_values(result, problem, self.law, self.model)
        self.U = control_from_target(problem, self.law.means, self.law.next_means, self.law.h)
        self.H, self.iterations, self.hessian = horizon, iterations, hessian
        self.solves, self.seconds = 0, 0.0

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        law, H = self.law, self.H
        out = np.empty((X.shape[0], self.U.shape[1]))
        nodes = (k + np.arange(H + 1)) % law.N
        end = nodes[-1]
        t0 = time.perf_counter()
        for r, x in enumerate(X):
            if not np.all(np.isfinite(x)):
                out[r] = 0.0
                continue
            plan = solve_horizon(self.model, x, H, terminal_target=law.means[end], terminal_gradient=self.g[end],
                                 terminal_hessian=self.V[end], us_init=self.U[nodes[:-1]], xs_init=law.means[nodes],
                                 max_iter=self.iterations, hessian=self.hessian, method="receding horizon")
            out[r] = plan.U[0]
            self.solves += 1
        self.seconds += time.perf_counter() - t0
        return out


def run(name: str, rollouts: int, scale: float, horizons, iterations, seed: int, integrator: str,
        substeps: int, hessian: str = "gauss-newton") -> dict:
    problem, _ = load(name)
    result = RingResult.load(RESULTS_DIR / f"{name}_gait.npz")
    out = {}
    policies = [("clock law", make_policy(result, problem, "clock", "default"))]
    policies += [(f"receding horizon H = {H}, {it} iterations, {hessian}", RecedingHorizon(result, problem, H, it, hessian))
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
        if isinstance(policy, RecedingHorizon):
            out[label].update(solves=policy.solves, ms_per_solve=1e3 * policy.seconds / max(policy.solves, 1))
        print(f"{name}, {scale:g} of the noise, {integrator}: {label}: {out[label]}", flush=True)
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem", choices=("solo8", "walker"))
    ap.add_argument("--rollouts", type=int, default=5)
    ap.add_argument("--scale", type=float, default=0.1)
    ap.add_argument("--horizons", type=int, nargs="+", default=[5, 20, 40])
    ap.add_argument("--iterations", type=int, nargs="+", default=[1, 3])
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--integrator", choices=("euler", "rk4"), default="euler")
    ap.add_argument("--hessian", choices=("gauss-newton", "exact"), default="gauss-newton",
                    help="FDDP's backward pass (exact: from the second iteration, with the first's costates)")
    args = ap.parse_args(argv)
    substeps = 1 if args.integrator == "euler" else 4
    out = dict(settings=vars(args), periods=PERIODS,
               table=run(args.problem, args.rollouts, args.scale, args.horizons, args.iterations, args.seed,
                         args.integrator, substeps, args.hessian))
    tag = "" if args.hessian == "gauss-newton" else "_exact"
    print(f"wrote {write_results(f'mpc_probe_{args.problem}_{round(100 * args.scale)}pct{tag}', out)}")
    return out


if __name__ == "__main__":
    main()
