"""The Ipopt back end: the ring's negative log-likelihood through ``casadi.nlpsol`` with exact Hessians.

The NLP is built once per ring (the step h is an NLP parameter, so continuation stages reuse it):
variables ``x = vec(X^T)`` (node-major, N n), objective l, and in the exact singular-noise mode the
equality constraints ``N_perp^T d_i = 0``. Ipopt's per-iteration statistics become the history.
Ipopt's derivatives are the ring's own mapped edge Functions (compiled and threaded when the ring
is), not CasADi's differentiation of the whole-ring graph: see :class:`_RingOracle`. Its Hessian is
the ring's iteration Hessian: exact, or with ``hessian="gauss-newton"`` the Gauss-Newton one (the
second-order dynamics term dropped, and in the exact singular-noise mode the constraints'
curvature with it), so the two can be compared under Ipopt too.
"""

from __future__ import annotations

import logging
import time
import weakref
from typing import Callable, Optional

import casadi as ca
import numpy as np

from ..errors import InputError
from ..interrupts import InterruptWatch, watch_interrupts
from ..options import Options
from ..results.status import Status
from ..ring.likelihood import Ring
from .outcome import MeanSolution

_CACHE: "weakref.WeakKeyDictionary[Ring, dict]" = weakref.WeakKeyDictionary()
log = logging.getLogger("periodic_ocp")  # the Newton loop's logger: -v shows both tables

IPOPT_STATUS = {  # anything else, Solved_To_Acceptable_Level included, is SOLVER_FAILED
    "Solve_Succeeded": Status.CONVERGED,
    "Maximum_Iterations_Exceeded": Status.MAX_ITERATIONS,
    "Invalid_Number_Detected": Status.NUMERICAL_ERROR,
    "Restoration_Failed": Status.LINE_SEARCH_FAILED,
    "Search_Direction_Becomes_Too_Small": Status.LINE_SEARCH_FAILED,
    "Error_In_Step_Computation": Status.NUMERICAL_ERROR,
}


class IterationClock(ca.Callback):
    """An Ipopt ``iteration_callback`` that records the wall time and objective of each iteration,
    and stops the solve once ``watch`` (an :class:`~periodic_ocp.interrupts.InterruptWatch`) has
    seen an interrupt."""

    def __init__(self, nx: int, ng: int, np_: int):
        ca.Callback.__init__(self)
        self.nx, self.ng, self.np = nx, ng, np_
        self.t0 = time.perf_counter()
        self.records: list = []
        self.watch = InterruptWatch()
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
        # as the Newton loop's table under -v: progress on long stages (and the first iteration's time)
        log.info("ipopt %4d  %.9e  %.2f s", len(self.records) - 1, self.records[-1][1], self.records[-1][0])
        return [1 if self.watch.interrupted else 0]  # non-zero: Ipopt stops (User_Requested_Stop)


class _Pattern:
    """A sparse matrix whose nonzeros are picked from a flat array of dense blocks.

    ``rows``, ``cols`` and ``source`` give each entry's position and its index into the flat
    block array; they are sorted once into CasADi's column-major order, so that an evaluation
    is one fancy index.
    """

    def __init__(self, shape, rows, cols, source):
        order = np.lexsort((rows, cols))
        rows, cols = np.asarray(rows)[order], np.asarray(cols)[order]
        self.source = np.asarray(source)[order]
        colind = np.searchsorted(cols, np.arange(shape[1] + 1))
        self.sparsity = ca.Sparsity(shape[0], shape[1], colind.tolist(), rows.tolist())


def _hessian_pattern(N: int, n: int) -> _Pattern:
    """The upper triangle of the block-cyclic Hessian over ``x = vec(X^T)``, picked from
    ``concat(diag.ravel(), sub.ravel())`` with ``sub[i] = H[(i+1) % N, i]`` (N >= 3)."""
    a, b = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a, b = a.ravel(), b.ravel()  # block entry (a, b) sits at a n + b of its block
    rows, cols, src = [], [], []
    up = a <= b
    for i in range(N):
        rows.append(i * n + a[up]), cols.append(i * n + b[up]), src.append(i * n * n + (a * n + b)[up])
    off = N * n * n
    for i in range(N - 1):  # block (i, i+1) of the upper triangle is sub[i]^T
        rows.append(i * n + a), cols.append((i + 1) * n + b), src.append(off + i * n * n + b * n + a)
    i = N - 1  # the corner block (0, N-1) is sub[N-1] itself
    rows.append(a), cols.append(i * n + b), src.append(off + i * n * n + a * n + b)
    return _Pattern((N * n, N * n), np.concatenate(rows), np.concatenate(cols), np.concatenate(src))


def _jacobian_pattern(N: int, n: int, r: int) -> _Pattern:
    """The constraint Jacobian (N r, N n), picked from ``concat(jac_self.ravel(), jac_next.ravel())``."""
    k, a = np.meshgrid(np.arange(r), np.arange(n), indexing="ij")
    k, a = k.ravel(), a.ravel()
    rows, cols, src = [], [], []
    for i in range(N):
        j = (i + 1) % N
        rows += [i * r + k, i * r + k]
        cols += [i * n + a, j * n + a]
        src += [i * r * n + k * n + a, N * r * n + i * r * n + k * n + a]
    return _Pattern((N * r, N * n), np.concatenate(rows), np.concatenate(cols), np.concatenate(src))


def _point(ring: Ring, x, p) -> tuple:
    """Ipopt's ``x`` (N n,) and ``p`` (h, eps) as the ring's ``(X (N, n), period, noise_floor)``."""
    p = np.asarray(p).ravel()
    return np.asarray(x).reshape(ring.N, ring.n), float(p[0]) * ring.N, float(p[1])


class _FirstOrder:
    """The ring's first derivatives at the last point asked for. Ipopt asks for grad_f and
    jac_g at each new iterate in turn; the two oracles share one evaluation."""

    def __init__(self, ring: Ring):
        self.ring, self.key, self.value = ring, None, None

    def __call__(self, x, p):
        x, p = np.asarray(x).ravel(), np.asarray(p).ravel()
        key = (x.tobytes(), p.tobytes())
        if key != self.key:
            X, period, noise_floor = _point(self.ring, x, p)
            self.value = self.ring.first_derivatives(X, period=period, noise_floor=noise_floor)
            self.key = key
        return self.value


class _RingOracle(ca.Callback):
    """Ipopt's derivative Functions (``grad_f``, ``jac_g``, ``hess_lag``), evaluated by the ring.

    Without them CasADi differentiates the whole-ring expression graph in its virtual machine
    every iteration (measured on the walker: 0.32 s for the Lagrangian Hessian and 0.16 s for
    the constraint Jacobian, per iteration). The ring already has each edge's exact gradient,
    Lagrangian Hessian and constraint Jacobian in one mapped Function, compiled when the ring
    is. The Hessian of ``lam_f l + lam_g^T g`` is ``lam_f H(lam_g / lam_f)``, the edge Hessian
    being linear in the multipliers, or ``H(lam_g) - H(0)`` when Ipopt sets ``lam_f = 0``.
    """

    _OUT = {"grad_f": ("f", "grad_f_x"), "jac_g": ("g", "jac_g_x"), "hess_lag": ("triu_hess_gamma_x_x",)}

    def __init__(self, ring: Ring, kind: str, first: "_FirstOrder"):
        ca.Callback.__init__(self)
        self.ring, self.kind, self.first = ring, kind, first
        N, n, r = ring.N, ring.n, ring.r
        self.nx, self.ng = N * n, N * r
        if kind == "hess_lag":
            self.pattern = _hessian_pattern(N, n)
        elif kind == "jac_g":
            self.pattern = _jacobian_pattern(N, n, r)
        self.construct(f"ring_{kind}", {})

    def get_n_in(self):
        return 4 if self.kind == "hess_lag" else 2

    def get_n_out(self):
        return len(self._OUT[self.kind])

    def get_name_in(self, i):
        return ("x", "p", "lam_f", "lam_g")[i]

    def get_name_out(self, i):
        return self._OUT[self.kind][i]

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense((self.nx, 2, 1, self.ng)[i], 1)

    def get_sparsity_out(self, i):
        if self.kind == "grad_f":
            return ca.Sparsity.dense((1, self.nx)[i], 1)
        if self.kind == "jac_g" and i == 0:
            return ca.Sparsity.dense(self.ng, 1)
        return self.pattern.sparsity

    def _derivs(self, x, p, lam=None):
        X, period, noise_floor = _point(self.ring, x, p)
        lam = None if lam is None else np.asarray(lam).reshape(self.ring.N, self.ring.r)
        return self.ring.derivatives(X, lam, period=period, exact_hessian=self.ring.hessian == "exact",
                                     noise_floor=noise_floor)

    def _nonzeros(self, x, p, lam_f=None, lam_g=None) -> list:
        """The outputs' nonzeros (column-major, as CasADi stores them), as numpy arrays."""
        if self.kind == "grad_f":
            d = self.first(x, p)
            return [np.array([d.value]), d.grad.reshape(-1)]
        if self.kind == "jac_g":
            d = self.first(x, p)
            flat = np.concatenate([d.jac_self.ravel(), d.jac_next.ravel()])
            return [d.constraints.reshape(-1), flat[self.pattern.source]]
        sigma = float(np.asarray(lam_f).reshape(-1)[0])
        lam = np.asarray(lam_g).ravel()
        if sigma != 0.0:
            d = self._derivs(x, p, lam / sigma)
            flat = sigma * np.concatenate([d.diag.ravel(), d.sub.ravel()])
        else:
            d1, d0 = self._derivs(x, p, lam), self._derivs(x, p)
            flat = np.concatenate([(d1.diag - d0.diag).ravel(), (d1.sub - d0.sub).ravel()])
        return [flat[self.pattern.source]]

    # every call comes here (there is no eval): the nonzeros go straight into CasADi's buffers,
    # where a DM of the walker's 40,000 Hessian nonzeros took 10 ms to build per call, about
    # 10 % of an Ipopt stage's time
    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        # a missing input (None) is zero, as in CasADi's own calls
        ins = [np.frombuffer(a, dtype=np.float64) if a is not None else np.zeros(self.get_sparsity_in(i).nnz())
               for i, a in enumerate(arg)]
        for buf, v in zip(res, self._nonzeros(*ins)):
            if buf is not None:  # an output CasADi does not ask for has no buffer
                np.frombuffer(buf, dtype=np.float64)[:] = v
        return 0


def prepare(ring: Ring, options: Options) -> None:
    """Build the ring's Ipopt NLP for these options now (at ring build time), not in the first solve."""
    _nlp(ring, options)


def _nlp(ring: Ring, options: Options, use_oracles: Optional[bool] = None) -> dict:
    """The cached nlpsol for this ring and these options. ``use_oracles`` (default: the ring is
    compiled, or in the nodes form, or its Hessian is Gauss-Newton) hands Ipopt the ring's
    derivative Functions; otherwise CasADi differentiates the whole-ring graph itself, which is
    faster for an uncompiled ring in the symbolic form, where both run in CasADi's virtual
    machine and the oracles add a Python round trip per call. A ring in the nodes form uses them
    compiled or not: its node libraries compute bit for bit what the virtual machine does, so
    with the same oracles Ipopt takes the same path either way, where CasADi's own Hessian,
    rounded differently, sent the walker's recipe elsewhere (308 iterations to another gait,
    against 239; docs, the recipe's path). A Gauss-Newton ring always uses them: CasADi's own
    Hessian is exact."""
    if use_oracles is None:
        use_oracles = ring.compile or ring.hessian != "exact" or ring.edge_form == "nodes"
    elif not use_oracles and ring.hessian != "exact":
        raise InputError("use_oracles", "a Gauss-Newton ring needs the ring's oracles (CasADi's own Hessian is exact)")
    use_oracles = bool(use_oracles)
    key = tuple(sorted(options.ipopt.items())) + (options.max_iter, options.gtol, use_oracles)
    cache = _CACHE.setdefault(ring, {})
    if key not in cache:
        N, n = ring.N, ring.n
        x = ca.MX.sym("x", n * N)
        par = ca.MX.sym("p", 2)  # h and the noise floor
        Xs = ca.reshape(x, n, N)
        Xn = ca.horzcat(Xs[:, 1:], ca.mtimes(ca.DM(ring.P), Xs[:, 0]) + ca.DM(ring.c))
        hrow, erow = ca.repmat(par[0], 1, N), ca.repmat(par[1], 1, N)
        trow = ca.DM(ring.rows(None, None)[2])  # this ring's runtime parameters (its cache is its own)
        f = ca.sum2(ring.edge_value.map(N)(Xs, Xn, hrow, erow, trow))
        nlp = {"x": x, "p": par, "f": f}
        oracles = {}
        if use_oracles:
            ring.build_first_derivatives()  # its compile belongs to the build, not to the first iteration
            first = _FirstOrder(ring)
            oracles = {kind: _RingOracle(ring, kind, first) for kind in ("grad_f", "hess_lag")}
        if ring.exact_constraints:
            nlp["g"] = ca.vec(ring.edge_constraint.map(N)(Xs, Xn, hrow, erow, trow))
            if use_oracles:
                oracles["jac_g"] = _RingOracle(ring, "jac_g", first)
        ipopt_opts = {"hessian_approximation": "exact", "max_iter": options.max_iter,
                      "tol": options.gtol, "print_level": 0, "sb": "yes"}
        ipopt_opts.update(options.ipopt)
        ng = N * ring.r  # r = 0 without the exact mode's constraints
        clock = IterationClock(n * N, ng, 2)
        solver = ca.nlpsol("ring_ipopt", "ipopt", nlp, {"ipopt": ipopt_opts, "print_time": False,
                                                        "iteration_callback": clock, **oracles})
        # the Callbacks must outlive the solver that calls them
        cache[key] = {"solver": solver, "ng": ng, "clock": clock, "oracles": oracles}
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
        with watch_interrupts() as clock.watch:
            sol = solver(**args)
    except RuntimeError as exc:  # CasADi raises when evaluation fails hard
        clock.watch.raise_if_interrupted()
        return MeanSolution(Status.NUMERICAL_ERROR, X0.copy(), None, 0, (), f"Ipopt: {exc}")
    clock.watch.raise_if_interrupted()  # CasADi ended the solve on it and returned as if failed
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
