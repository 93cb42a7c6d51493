"""Periodic direct transcription with Ipopt: the deterministic periodic problem, open loop.

The collocation literature the paper cites optimises the cycle's states and controls directly::

    min_{X, U}  sum_i l(x_i, u_i)
    s.t.        x_{i+1} = f(x_i, u_i),  i = 0..N-2,      P x_0 + c = f(x_{N-1}, u_{N-1})

with the ring's controlled Euler model (:mod:`.discrete`), so its optimum is the ring's mean in
the exact singular-noise mode. It gives a cycle and open-loop controls, no feedback law. With
``fixed_start`` the start is given and the closure reads ``x_0 = f(x_{N-1}, u_{N-1})``: the
attached-ends problem with the closure as a constraint, solved by Ipopt (a cross-check of the
multiplier DDP in :mod:`.ddp`).
"""

from __future__ import annotations

import time
from typing import Optional

import casadi as ca
import numpy as np

from .run import TrajectoryRun
from ..interrupts import watch_interrupts
from ..results.status import Status
from ..ring.euler_model import DiscreteModel
from ..solver.ipopt import IPOPT_STATUS, IterationClock
from ..validation import finite_vector, integer, validate_guess


def solve_transcription(model: DiscreteModel, N: int, X0, U0=None, *, closure_P=None, closure_c=None,
                        fixed_start=None, max_iter: int = 3000, tol: float = 1e-10,
                        method: str = "transcription", ipopt: Optional[dict] = None) -> TrajectoryRun:
    """Solve the periodic (or, with ``fixed_start``, attached-ends) problem with Ipopt.

    X0: (N, n) initial guess of the node states; U0: (N, m), zeros by default. closure_P,
    closure_c: the problem's closure (identity and zero by default). Returns a
    :class:`TrajectoryRun` with X (N + 1, n) (the last row is the closure's image of the first,
    or the fixed start), U (N, m) and no gains.
    """
    n, m = model.n, model.m
    N = integer("N", N, 2)
    X0 = validate_guess(X0, N, n, "X0")
    U0 = np.zeros((N, m)) if U0 is None else validate_guess(U0, N, m, "U0")
    P = np.eye(n) if closure_P is None else np.asarray(closure_P, dtype=float)
    c = np.zeros(n) if closure_c is None else np.asarray(closure_c, dtype=float).reshape(-1)
    t_build = time.perf_counter()
    Xs = ca.MX.sym("X", n, N)
    Us = ca.MX.sym("U", m, N)
    nxt = model.step.map(N)(Xs, Us)
    cost = ca.sum2(model.stage_cost.map(N)(Xs, Us))
    if fixed_start is None:
        start = ca.mtimes(ca.DM(P), Xs[:, 0]) + ca.DM(c)
        w = ca.vertcat(ca.vec(Xs), ca.vec(Us))
        w0 = np.concatenate([X0.T.reshape(-1, order="F"), U0.T.reshape(-1, order="F")])
        g = ca.vec(ca.horzcat(Xs[:, 1:], start) - nxt)
    else:
        x0 = finite_vector("fixed_start", fixed_start, n)
        free = ca.MX.sym("X", n, N - 1)
        Xfull = ca.horzcat(ca.DM(x0), free)
        nxt = model.step.map(N)(Xfull, Us)
        cost = ca.sum2(model.stage_cost.map(N)(Xfull, Us))
        w = ca.vertcat(ca.vec(free), ca.vec(Us))
        w0 = np.concatenate([X0[1:].T.reshape(-1, order="F"), U0.T.reshape(-1, order="F")])
        g = ca.vec(ca.horzcat(free, ca.DM(x0)) - nxt)
    clock = IterationClock(w.shape[0], g.shape[0], 0)
    opts = {"hessian_approximation": "exact", "max_iter": int(max_iter), "tol": float(tol),
            "print_level": 0, "sb": "yes"}
    opts.update(ipopt or {})
    solver = ca.nlpsol("transcription", "ipopt", {"x": w, "f": cost, "g": g},
                       {"ipopt": opts, "print_time": False, "iteration_callback": clock})
    build = time.perf_counter() - t_build
    t0 = time.perf_counter()
    clock.t0 = t0
    with watch_interrupts() as clock.watch:
        sol = solver(x0=w0, lbg=0, ubg=0)
    clock.watch.raise_if_interrupted()  # CasADi ended the solve on it and returned as if failed
    elapsed = time.perf_counter() - t0
    stats = solver.stats()
    wopt = np.asarray(sol["x"]).reshape(-1)
    nfree = N if fixed_start is None else N - 1
    Xf = wopt[: nfree * n].reshape(nfree, n)
    U = wopt[nfree * n:].reshape(N, m)
    if fixed_start is None:
        X = np.vstack([Xf, P @ Xf[0] + c])
    else:
        X = np.vstack([x0, Xf, x0])
    ret = stats.get("return_status", "unknown")
    status = IPOPT_STATUS.get(ret, Status.SOLVER_FAILED)
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
        status = Status.NUMERICAL_ERROR
    its = stats.get("iterations", {})
    inf_pr = its.get("inf_pr", [])
    history = tuple(dict(iter=k, cost=f, time=t, infeasibility=float(inf_pr[k]) if k < len(inf_pr) else float("nan"))
                    for k, (t, f) in enumerate(clock.records))
    return TrajectoryRun(method=method, status=status, message=f"Ipopt: {ret}", X=X, U=U,
                         control_gains=None, iterations=int(stats.get("iter_count", len(history))),
                         cost=float(sol["f"]), history=history, solve_seconds=elapsed,
                         build_seconds=build, h=model.h,
                         settings=dict(N=int(N), max_iter=int(max_iter), tol=float(tol),
                                       fixed_start=None if fixed_start is None else x0.tolist(),
                                       solver="ipopt (casadi.nlpsol, exact Hessian)"))
