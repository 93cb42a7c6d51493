"""The Ipopt back end: the ring's negative log-likelihood through ``casadi.nlpsol`` with exact Hessians.

The NLP is built once per ring (the step h is an NLP parameter, so continuation stages reuse it):
variables ``x = vec(X^T)`` (node-major, N n), objective l, and in the exact singular-noise mode the
equality constraints ``N_perp^T d_i = 0``. Ipopt's per-iteration statistics become the history.
"""

from __future__ import annotations

import time
import weakref
from typing import Callable, Optional

import casadi as ca
import numpy as np

from .options import Options
from .result_types import MeanSolution, Status
from .ring import Ring

_CACHE: "weakref.WeakKeyDictionary[Ring, dict]" = weakref.WeakKeyDictionary()

IPOPT_STATUS = {  # anything else, Solved_To_Acceptable_Level included, is SOLVER_FAILED
    "Solve_Succeeded": Status.CONVERGED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Restoration_Failed": Status.LINE_SEARCH_FAILED,
    "Search_Direction_Becomes_Too_Small": Status.LINE_SEARCH_FAILED,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
}


class IterationClock(ca.Callback):
    """An Ipopt ``iteration_callback`` that records the wall time and objective of each iteration."""

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np = nx, ng, np_
        self.t0 = time.perf_counter()
        self.records: list = []
        self.construct("iteration_clock", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        size = {"f": 1, "x": self.nx, "lam_x": self.nx, "g": self.ng, "lam_g": self.ng,
                "p": self.np, "lam_p": self.np}[name]
        return ca.Sparsity.dense(size, 1) if size else ca.Sparsity(0, 0)

    def eval(self, arg):
        self.records.append((time.perf_counter() - self.t0, float(arg[ca.nlpsol_out().index("f")])))
        return [0]


def _nlp(ring: Ring, options: Options) -> dict:
    key = tuple(sorted(options.ipopt.items())) + (options.max_iter, options.gtol)
    cache = _CACHE.setdefault(ring, {})
    if key not in cache:
        N, n = ring.N, ring.n
        x = ca.MX.sym("x", n * N)
        par = ca.MX.sym("p", 2)  # h and the noise floor
        Xs = ca.reshape(x, n, N)
        Xn = ca.horzcat(Xs[:, 1:], ca.mtimes(ca.DM(ring.P), Xs[:, 0]) + ca.DM(ring.c))
        hrow, erow = ca.repmat(par[0], 1, N), ca.repmat(par[1], 1, N)
        f = ca.sum2(ring.edge_value.map(N)(Xs, Xn, hrow, erow))
        nlp = {"x": x, "p": par, "f": f}
        if ring.exact_constraints:
            nlp["g"] = ca.vec(ring.edge_constraint.map(N)(Xs, Xn, hrow, erow))
        ipopt_opts = {"hessian_approximation": "exact", "max_iter": options.max_iter,
                      "tol": options.gtol, "print_level": 0, "sb": "yes"}
        ipopt_opts.update(options.ipopt)
        ng = ring.N * ring.r if ring.exact_constraints else 0
        clock = IterationClock(n * N, ng, 2)
        solver = ca.nlpsol("ring_ipopt", "ipopt", nlp, {"ipopt": ipopt_opts, "print_time": False,
                                                        "iteration_callback": clock})
        cache[key] = {"solver": solver, "ng": ring.N * ring.r, "clock": clock}
    return cache[key]


def ipopt_solve(ring: Ring, X0: np.ndarray, options: Options,
                callback: Optional[Callable[[dict], None]] = None,
                period: Optional[float] = None, noise_floor: Optional[float] = None) -> MeanSolution:
    """Solve for the ring's mean with Ipopt from X0 (N, n). Returns a :class:`MeanSolution`.

    Each history entry's ``time`` is the wall time at that iteration, recorded by an Ipopt
    iteration callback. ``callback`` is called after the solve once per Ipopt iteration with its
    history entry
    (Ipopt reports iterations at the end; its own log appears live with ``ipopt={"print_level": 5}``).
    """
    T = ring.period if period is None else period
    entry = _nlp(ring, options)
    solver, ng = entry["solver"], entry["ng"]
    clock = entry["clock"]
    clock.records = []
    t0 = clock.t0 = time.perf_counter()
    eps = ring.noise_floor if noise_floor is None else noise_floor
    args = {"x0": X0.reshape(-1), "p": [T / ring.N, eps]}
    if ng:
        args.update(lbg=np.zeros(ng), ubg=np.zeros(ng))
    try:
        sol = solver(**args)
    except RuntimeError as exc:  # CasADi raises when evaluation fails hard
        return MeanSolution(Status.NUMERICAL_ERROR, X0.copy(), None, 0, (), f"Ipopt: {exc}")
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    X = np.asarray(sol["x"]).reshape(ring.N, ring.n)
    lam = np.asarray(sol["lam_g"]).reshape(ring.N, ring.r) if ng else None
    its = stats.get("iterations", {})
    k = len(its.get("obj", []))
    history = []
    for i in range(k):
        history.append(dict(iter=i, cost=float(its["obj"][i]), grad_inf=float(its["inf_du"][i]),
                            step_inf=float("nan"), alpha=float(its["alpha_pr"][i]),
                            reg=float(its["regularization_size"][i]), cons_inf=float(its["inf_pr"][i]),
                            time=clock.records[i][0] if i < len(clock.records) else elapsed))
        if callback is not None:
            callback(dict(history[-1], X=None))
    ret = stats.get("return_status", "unknown")
    # anything else, "Solved_To_Acceptable_Level" included, is not convergence to our tolerance
    status = IPOPT_STATUS.get(ret, Status.SOLVER_FAILED)
    if not np.all(np.isfinite(X)):
        return MeanSolution(Status.NUMERICAL_ERROR, X0.copy(), None, int(stats.get("iter_count", k)),
                            tuple(history), f"Ipopt returned non-finite states ({ret})")
    return MeanSolution(status, X, lam, int(stats.get("iter_count", max(k - 1, 0))), tuple(history),
                        f"Ipopt: {ret}")
