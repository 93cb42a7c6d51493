"""The ring likelihood: per-edge CasADi Functions, the periodic closure, the block-cyclic Hessian.

For node states ``X = (x_0, ..., x_{N-1})`` with step ``h = T / N`` the negative log-likelihood is
(method notes, section 1)::

    l(X) = sum_i  h q(x_i) + 1/2 d_i^T Sigma_i^-1 d_i + 1/2 log det Sigma_i
    d_i  = x_i + h a(x_i) - x_{i+1},        x_N = P x_0 + c   (the closure, folded into the graph)
    Sigma_i = h sigma^2 B(x_i) B(x_i)^T

The log-determinant is kept only when B depends on x (otherwise it is a constant and dropped, so
``l`` is the control cost plus the state cost). Singular noise (B tall) is treated either with a
*noise floor*, ``Sigma + eps h I``, or *exactly*: ``d_i`` splits into its part in range B, penalised
by ``|B^+ d_i|^2 / (2 h sigma^2)``, and the rest, ``N_perp^T d_i = 0``, an equality constraint.

Each edge ``(x_i, x_{i+1})`` is one CasADi Function returning its value, gradient and Hessian
(exact by AD, or Gauss-Newton: the state-cost Hessian plus ``J_d^T Sigma^-1 J_d`` without the
second-order dynamics term U); it is ``map``-ped over the N edges and the results are scattered
into the block-cyclic-tridiagonal layout ``diag (N, n, n)``, ``sub (N, n, n)`` with
``sub[i] = H[(i+1) % N, i]`` (``sub[N-1]`` is the corner block that closes the ring).

The problem's runtime parameters ``theta`` (``Problem.runtime_params``) are an input of every edge
Function, like h and eps: the compiled code does not depend on their values, and
:meth:`Ring.rebound` hands the built ring to a problem that differs only in them.
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from typing import Optional

import casadi as ca
import numpy as np

from .errors import InputError
from .fastcall import BufferedFunction
from .problem import Problem, validate_N, validate_period
from .validation import choice, integer, positive_float


@dataclasses.dataclass(frozen=True)
class RingDerivatives:
    """Value, gradient and Hessian blocks of the ring at one X (and constraint data in exact mode).

    value: l(X). grad: (N, n). diag, sub: (N, n, n) block-cyclic Hessian (of the Lagrangian in
    exact mode). In exact mode also constraints (N, r), jac_self (N, r, n) = dc_i/dx_i and
    jac_next (N, r, n) = dc_i/dx_{i+1} (for i = N-1 already taken through the closure to x_0).
    value_abs: the sum of the edge terms' magnitudes (the scale of l's rounding error).
    """

    value: float
    grad: np.ndarray
    diag: np.ndarray
    sub: np.ndarray
    constraints: Optional[np.ndarray] = None
    jac_self: Optional[np.ndarray] = None
    jac_next: Optional[np.ndarray] = None
    value_abs: float = 0.0


THREAD_MIN_SECONDS = 5e-3  # a serial Hessian evaluation above which threads pay (walker: 57 ms)


def _seconds(f: BufferedFunction) -> float:
    """Wall time of one evaluation of ``f`` at zero inputs (a NaN there does not matter)."""
    args = [np.zeros(f.function.size_in(i)) for i in range(f.function.n_in())]
    with np.errstate(all="ignore"):
        try:
            f(*args)  # the first call loads and warms up
            t0 = time.perf_counter()
            f(*args)
            return time.perf_counter() - t0
        except FloatingPointError:
            return 0.0


class Ring:
    """The ring likelihood of one problem at one ring size and period; build once, evaluate often.

    Args:
        problem: the Problem.
        N: ring size (>= 3); period: T > 0; ``h = T / N``.
        hessian: ``"exact"`` or ``"gauss-newton"``.
        singular_noise: ``"floor"`` or ``"exact"``; noise_floor: eps of the floor.
        compile: generate C for the mapped edge Functions and load them compiled (cached on
            disk by a hash of the Functions, see :mod:`periodic_ocp.codegen`).
        threads: threads for the edge Hessians (``map(N, "thread", threads)`` over the compiled
            edge Function). ``0`` (automatic): one per CPU core when compiled and a serial
            evaluation of the Hessians takes more than :data:`THREAD_MIN_SECONDS` (timed once
            at build), else one: starting the threads costs about a millisecond per call.
    """

    _loads_libraries = True  # a _LibraryStarter only starts their compiles

    def __init__(self, problem: Problem, N: int, period: float, *, hessian: str = "exact",
                 singular_noise: str = "floor", noise_floor: float = 1e-6, compile: bool = False,
                 threads: int = 0):
        self.problem = problem
        self.N = validate_N(N)
        self.period = validate_period(period)
        self.hessian = choice("hessian", hessian, ("exact", "gauss-newton"))
        self.singular_noise = choice("singular_noise", singular_noise, ("floor", "exact"))
        self.noise_floor = positive_float("noise_floor", noise_floor)
        self.h = self.period / self.N  # the default step; methods accept another period
        self.n = problem.n
        self.m = problem.m
        self.P = np.asarray(problem.closure_P, dtype=float)
        self.c = np.asarray(problem.closure_c, dtype=float)
        self.theta = problem.theta  # the runtime parameters' values (k,)
        self._closure_is_identity = problem.has_identity_closure
        self.compile = bool(compile)
        self._threads_option = integer("threads", threads, 0)
        self.threads = min(self.N, self._threads_option or 1)  # the automatic choice is made in _fast
        self.compile_info: list[dict] = []
        self._prov = {}  # the compiled libraries' provenance by Hessian, on first use
        self._pattern = None  # the whole-ring Hessian pattern, on first use
        self._build()

    # ---- construction ---------------------------------------------------------------------------
    def _build(self):
        # The step h and the noise floor eps are inputs of every edge Function, so continuation
        # in the period or the floor (and any caller that changes them at fixed N) reuses one build.
        p, n, sigma2 = self.problem, self.n, self.problem.sigma ** 2
        xi, xj, h = ca.SX.sym("x_i", n), ca.SX.sym("x_next", n), ca.SX.sym("h")
        eps = ca.SX.sym("eps")  # the noise floor, an input too: floor continuation reuses the build
        theta = ca.SX.sym("theta", len(self.theta))  # runtime parameters: one build for all values
        ai, Bi = p.parametric("drift")(xi, theta), p.noise(xi)
        d = xi + h * ai - xj
        Jd = ca.jacobian(d, ca.vertcat(xi, xj))  # used by Gauss-Newton
        state_cost = h * p.parametric("cost")(xi, theta)
        const_B = p.noise_is_constant
        self.exact_constraints = has_exact_constraints(p, self.singular_noise)
        self.r = n - self.m if self.exact_constraints else 0
        constraint = None
        if not self.exact_constraints:
            floor = eps if self.singular_noise == "floor" else 0
            if const_B:
                Bn = np.asarray(ca.DM(p.noise(np.zeros(n))))
                # Sigma = h (sigma^2 B B^T + eps I) = h U diag(sigma^2 lam + eps) U^T, with the
                # eigen-decomposition of the constant B B^T done once, numerically
                lam_B, U = np.linalg.eigh(Bn @ Bn.T)
                lam_B = np.where(lam_B > 1e-12 * max(lam_B.max(), 1e-300), lam_B, 0.0)
                W1 = ca.mtimes([ca.DM(U), ca.diag(1 / (sigma2 * ca.DM(lam_B) + floor)), ca.DM(U.T)])
                gn_weight = W1 / h
                logdet = 0
            else:
                S1 = sigma2 * ca.mtimes(Bi, Bi.T) + floor * ca.SX.eye(n)
                gn_weight = ca.inv(S1) / h
                # 1/2 log det Sigma less the X-independent floor part 1/2 (n-m) log(eps h), so
                # that l(floor) -> l(exact) as eps -> 0, normaliser included
                logdet = 0.5 * ca.log(ca.det(h * S1))
                if self.singular_noise == "floor" and self.m < n:
                    logdet -= 0.5 * (n - self.m) * ca.log(eps * h)
            quad = 0.5 * ca.dot(d, ca.mtimes(gn_weight, d))
        else:
            if const_B:
                Bn = np.asarray(ca.DM(p.noise(np.zeros(n))))
                U_, s_, _ = np.linalg.svd(Bn)
                if s_.min() <= 1e-12 * s_.max():
                    raise InputError("noise", "B has dependent columns; exact singular noise needs full column rank")
                Bplus = ca.DM(np.linalg.pinv(Bn))
                Nperp = ca.DM(U_[:, self.m:])
                logdet = 0
            else:
                if p.noise_perp is None:
                    raise InputError("noise_perp", "B depends on x: the exact singular-noise mode needs "
                                                   "Problem.noise_perp (an orthonormal basis of the complement "
                                                   "of range B(x)); or use singular_noise='floor'")
                Bplus = ca.solve(ca.mtimes(Bi.T, Bi), Bi.T)
                Nperp = p.noise_perp(xi)
                # 1/2 log pdet Sigma = 1/2 (m log(h sigma^2) + log det B^T B)
                logdet = 0.5 * (self.m * ca.log(h * sigma2) + ca.log(ca.det(ca.mtimes(Bi.T, Bi))))
            e = ca.mtimes(Bplus, d)
            quad = ca.dot(e, e) / (2 * h * sigma2)
            gn_weight = ca.mtimes(Bplus.T, Bplus) / (h * sigma2)
            constraint = ca.mtimes(Nperp.T, d)
        le = state_cost + quad + logdet
        z = ca.vertcat(xi, xj)
        gradient = ca.gradient(le, z)
        ge = ca.densify(gradient)
        lam = ca.SX.sym("lam", self.r)
        lag = le + (ca.dot(lam, constraint) if self.exact_constraints else 0)
        # hessian_pattern's edge pattern: that of l's Hessian, by sparsity propagation through
        # the gradient (milliseconds; equal to the pattern of ca.hessian, tested)
        self._edge_pattern = ca.jacobian_sparsity(gradient, z)

        def edge_hessian(kind):  # built on demand (once per kind: _derivs_function caches); see _derivs_fast_for
            if kind == "exact":
                return ca.densify(ca.hessian(lag, z)[0])
            Hq = ca.hessian(state_cost, xi)[0]
            return ca.densify(ca.diagcat(Hq, ca.SX.zeros(n, n)) + ca.mtimes([Jd.T, gn_weight, Jd]))
        dz = ca.SX.sym("dz", 2 * n)

        def edge_hessian_times(kind):  # H dz by directional derivatives: a loaded library's check
            if kind == "exact":
                return ca.jtimes(ca.gradient(lag, z), z, dz)
            Hq_dz = ca.jtimes(ca.gradient(state_cost, xi), xi, dz[:n])
            return ca.vertcat(Hq_dz, ca.SX.zeros(n)) + ca.mtimes([Jd.T, gn_weight, ca.mtimes(Jd, dz)])
        names = ["x_i", "x_next", "h", "eps", "theta"]
        self.edge_value = ca.Function("edge_value", [xi, xj, h, eps, theta], [le], names, ["l"])
        ins, in_names = [xi, xj, h, eps, theta], list(names)
        extra, extra_names = [], []
        if self.exact_constraints:
            ins.append(lam)
            in_names.append("lam")
            extra = [ca.densify(constraint), ca.densify(ca.jacobian(constraint, z))]
            extra_names = ["c", "J"]
            self.edge_constraint = ca.Function("edge_constraint", [xi, xj, h, eps, theta], [ca.densify(constraint)],
                                               names, ["c"])
            self._constraint_fast = self._fast(self.edge_constraint)
        # first order only (Ipopt asks for gradients and Jacobians apart from the Hessian)
        self.edge_first = ca.Function("edge_first", [xi, xj, h, eps, theta], [le, ge] + extra, names,
                                      ["l", "g"] + extra_names)
        # the edge derivatives with the Hessian of each kind: the Gauss-Newton ring's exact one
        # (the posterior and its definiteness check always use it) is the exact ring's own
        # Function (same graph, same name), so that its library is the exact ring's too
        self._derivs_function = functools.lru_cache(maxsize=None)(
            lambda kind: ca.Function("edge_derivs", ins, [le, ge, edge_hessian(kind)] + extra, in_names,
                                     ["l", "g", "H"] + extra_names))
        # the symbolic H dz of each kind, (ins, dz) -> H dz, to check a loaded library's H (which
        # tells the two kinds apart, as its first-order outputs cannot) without building H
        self._hessian_times = functools.lru_cache(maxsize=None)(
            lambda kind: ca.Function("edge_hessian_times", ins + [dz], [edge_hessian_times(kind)]))
        self._first_fast = None  # built (and compiled) on first use
        self._value_map = self.edge_value.map(self.N)
        self._value_fast = self._fast(self.edge_value)
        self._derivs_fast = self._derivs_fast_for(self.hessian)
        self._derivs_exact_fast = (self._derivs_fast if self.hessian == "exact"
                                   else self._derivs_fast_for("exact"))
        self._full = {}

    @property
    def edge_derivs(self) -> ca.Function:
        """The edge Function ``(x_i, x_next, h, eps, theta[, lam]) -> (l, g, H[, c, J])`` with
        this ring's iteration Hessian (built symbolically on first use)."""
        return self._derivs_function(self.hessian)

    def _derivs_fast_for(self, kind: str):
        """The mapped edge derivatives with the ``kind`` Hessian. A compiled ring whose library
        a provenance record names loads it without building the Hessian symbolically (the
        costly part of a build: 0.4-0.5 s of CasADi's per walker ring and process), checked
        against the first-order Function and its H against the symbolic Hessian-vector product
        of its kind (directional derivatives: 0.06-0.08 s on the walker, built and checked) instead
        (:func:`periodic_ocp.codegen.load_recorded`)."""
        if self.compile and not self._loads_libraries:  # a _LibraryStarter: no Hessian to build for a cached library
            from .codegen import is_cached_or_compiling
            if is_cached_or_compiling("edge_derivs", self._provenance(kind)):
                return None
        elif self.compile:
            from .codegen import _agrees, _product_agrees, load_recorded
            outputs = (0, 1) + ((3, 4) if self.exact_constraints else ())
            g, info = load_recorded("edge_derivs", self._provenance(kind),
                                    lambda g: (_agrees(self.edge_first, g, outputs=outputs)
                                               and _product_agrees(self._hessian_times(kind), g, 2)))
            if g is not None:
                return self._fast(g, parallel=True, hessian=kind, info=info)
        return self._fast(self._derivs_function(kind), parallel=True, hessian=kind)

    def _provenance(self, hessian: Optional[str] = None) -> str:
        hessian = self.hessian if hessian is None else hessian
        if hessian not in self._prov:
            self._prov[hessian] = ring_provenance(self.problem, hessian, self.singular_noise, self.N)
        return self._prov[hessian]

    def _fast(self, edge: ca.Function, parallel: bool = False, hessian: Optional[str] = None,
              info: Optional[dict] = None) -> BufferedFunction:
        """``edge`` mapped over the N edges, compiled with ``compile``, for buffered calls.

        Serial functions: the map itself is compiled (one C loop). Parallel ones (the Hessians):
        the edge Function is compiled and CasADi maps it, over ``threads`` threads when they pay.
        ``hessian``: the Hessian of the ring whose provenance the library is recorded under
        (default this ring's; the Gauss-Newton ring's exact derivatives are the exact ring's).
        ``info``: ``edge`` is that library already loaded (its compile info).
        (:func:`library_names` names what this compiles: keep the two together.)"""
        from .codegen import compiled
        if not parallel:
            f = edge.map(self.N)
            if self.compile:
                f, info = compiled(f, provenance=self._provenance(hessian))
                self.compile_info.append(info)
            return BufferedFunction(f)
        if self.compile:
            if info is None:
                edge, info = compiled(edge, provenance=self._provenance(hessian))
            self.compile_info.append(info)
        serial = BufferedFunction(edge.map(self.N))
        threads = self._threads_option
        if threads == 0:  # automatic: time the serial map once
            threads = 1
            cores = min(self.N, os.cpu_count() or 1)
            if self.compile and cores > 1 and _seconds(serial) > THREAD_MIN_SECONDS:
                threads = cores
        threads = min(self.N, threads)
        self.threads = max(self.threads, threads)
        return serial if threads == 1 else BufferedFunction(edge.map(self.N, "thread", threads))

    @property
    def compile_seconds(self) -> float:
        """Wall time this build lost to compiling C (0 when every library came from the cache):
        the compiles it ran, and its waits for those running in the background
        (:func:`periodic_ocp.codegen.start_compile`; each library's own compiler time is its
        ``compile_info`` entry's ``compiler_seconds``), with the controlled model's for the
        riccati gains when ``build_ring`` made it."""
        return float(sum(i["compile_seconds"] for i in self.compile_info))

    def _rows(self, period, noise_floor):
        """The (1, N) rows of h and eps and the (k, N) rows of theta that the mapped Functions take."""
        T = self.period if period is None else validate_period(period)
        eps = self.noise_floor if noise_floor is None else positive_float("noise_floor", noise_floor)
        return (np.full((1, self.N), T / self.N), np.full((1, self.N), eps),
                np.repeat(self.theta.reshape(-1, 1), self.N, axis=1))

    # the problem-independent part of a build, shared by rebound rings; the rest is per problem
    _PER_PROBLEM = ("problem", "theta", "compile_info", "_discrete_models", "_full")

    def can_rebind(self, problem: Problem) -> bool:
        """Whether ``problem`` differs from this ring's only in its runtime parameters' values
        (the same parametric Functions, sigma and closure), so :meth:`rebound` may serve it."""
        if problem is self.problem:
            return True
        if not isinstance(problem, Problem):
            return False
        q = self.problem
        if (list(problem.runtime_params) != list(q.runtime_params)
                or not np.array_equal(problem.closure_P, q.closure_P)
                or not np.array_equal(problem.closure_c, q.closure_c)):
            return False
        from .codegen import provenance  # serialises the Functions: about 10 ms for the walker
        return provenance(*problem.compiled_from()) == provenance(*q.compiled_from())

    def rebound(self, problem: Problem) -> "Ring":
        """This ring for ``problem``, which must differ only in its runtime parameters' values
        (:meth:`can_rebind`): the same compiled Functions, evaluated at ``problem.theta``. No
        build and no compile (``compile_info`` is empty). The copy shares this ring's buffers,
        so evaluate one at a time. Raises ``InputError`` otherwise."""
        if problem is self.problem:
            return self
        if not self.can_rebind(problem):
            raise InputError("ring", "was built for a problem that differs from this one in more than its "
                                     "runtime parameters' values; build a ring for it (build_ring)")
        new = object.__new__(Ring)
        new.__dict__.update({k: v for k, v in self.__dict__.items() if k not in self._PER_PROBLEM})
        new.problem, new.theta, new.compile_info, new._full = problem, problem.theta, [], {}
        return new

    # ---- numeric evaluation ---------------------------------------------------------------------
    def next_states(self, X: np.ndarray) -> np.ndarray:
        """The successor of each node, ``x_{i+1}``, with ``x_N = P x_0 + c``: (N, n) -> (N, n)."""
        Xn = np.empty_like(X)
        Xn[:-1] = X[1:]
        Xn[-1] = self.P @ X[0] + self.c
        return Xn

    # Every numeric method takes an optional ``period`` and ``noise_floor``: None means the ring's.
    def value(self, X: np.ndarray, period: Optional[float] = None, noise_floor: Optional[float] = None) -> float:
        """l(X) for node states X (N, n)."""
        return float(np.sum(self._value_fast(X.T, self.next_states(X).T, *self._rows(period, noise_floor))[0]))

    def edge_values(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Per-edge terms of l: (N,)."""
        return self._value_fast(X.T, self.next_states(X).T, *self._rows(period, noise_floor))[0].reshape(-1).copy()

    def constraints(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Exact-mode equality constraints ``N_perp^T d_i``: (N, r); empty (N, 0) in floor mode."""
        if not self.exact_constraints:
            return np.zeros((self.N, 0))
        out = self._constraint_fast(X.T, self.next_states(X).T, *self._rows(period, noise_floor))[0]
        return out.T.reshape(self.N, self.r).copy()

    def residuals(self, X: np.ndarray, period: Optional[float] = None) -> np.ndarray:
        """Dynamic discrepancies ``d_i = x_i + h a(x_i) - x_{i+1}``: (N, n)."""
        h = (self.period if period is None else validate_period(period)) / self.N
        return X + h * self.problem.eval_drift(X) - self.next_states(X)

    def build_first_derivatives(self) -> BufferedFunction:
        """The mapped first-order Function, built (and compiled, with ``compile``) on first call;
        only the Ipopt back end needs it, so a Newton solve never compiles it."""
        if self._first_fast is None:
            self._first_fast = self._fast(self.edge_first)
        return self._first_fast

    def first_derivatives(self, X: np.ndarray, period: Optional[float] = None,
                          noise_floor: Optional[float] = None) -> RingDerivatives:
        """Value, gradient (N, n) and, in exact mode, constraints and their Jacobian blocks at X
        (N, n), without the Hessian: a :class:`RingDerivatives` with ``diag = sub = None``."""
        out = self.build_first_derivatives()(X.T, self.next_states(X).T, *self._rows(period, noise_floor))
        grad = self._gradient(out[1])
        cons = self._constraint_blocks(out[2], out[3]) if self.exact_constraints else (None, None, None)
        return RingDerivatives(float(np.sum(out[0])), grad, None, None, *cons, float(np.abs(out[0]).sum()))

    def _gradient(self, ge_out: np.ndarray) -> np.ndarray:
        """Node gradients (N, n) from the mapped edge gradients (2n, N)."""
        n = self.n
        ge = ge_out.T
        g_self, g_next = ge[:, :n], ge[:, n:].copy()
        if not self._closure_is_identity:
            g_next[-1] = self.P.T @ g_next[-1]  # the last edge's successor is P x_0 + c
        return g_self + np.roll(g_next, 1, axis=0)

    def _constraint_blocks(self, c_out: np.ndarray, J_out: np.ndarray):
        """``(constraints (N, r), jac_self (N, r, n), jac_next (N, r, n))`` from the mapped outputs."""
        N, n, r = self.N, self.n, self.r
        cons = c_out.T.reshape(N, r).copy()
        J = J_out.reshape(r, N, 2 * n).transpose(1, 0, 2).copy()
        jac_self, jac_next = J[:, :, :n], J[:, :, n:].copy()
        if not self._closure_is_identity:
            jac_next[-1] = jac_next[-1] @ self.P
        return cons, jac_self, jac_next

    def derivatives(self, X: np.ndarray, lam: Optional[np.ndarray] = None,
                    period: Optional[float] = None, exact_hessian: bool = False,
                    noise_floor: Optional[float] = None) -> RingDerivatives:
        """Value, gradient (N, n) and block-cyclic Hessian of l at X (N, n).

        The Hessian is the ring's iteration Hessian (exact or Gauss-Newton), or the exact one with
        ``exact_hessian=True``. In exact mode ``lam`` (N, r) are the constraint multipliers and
        the Hessian is that of the Lagrangian ``l + sum_i lam_i^T c_i``; the gradient is that of l.
        """
        N, n = self.N, self.n
        args = [X.T, self.next_states(X).T, *self._rows(period, noise_floor)]
        if self.exact_constraints:
            args.append(np.zeros((self.r, N)) if lam is None else np.asarray(lam).T)
        fast = self._derivs_exact_fast if exact_hessian else self._derivs_fast
        out = fast(*args)  # buffers: copy what is kept
        value = float(np.sum(out[0]))
        value_abs = float(np.abs(out[0]).sum())
        grad = self._gradient(out[1])
        He = out[2].reshape(2 * n, N, 2 * n).transpose(1, 0, 2)  # (N, 2n, 2n)
        H_ss, H_nn, H_ns = He[:, :n, :n], He[:, n:, n:].copy(), He[:, n:, :n].copy()
        if not self._closure_is_identity:
            # the last edge's successor is P x_0 + c: chain rule onto x_0
            P = self.P
            H_nn[-1] = P.T @ H_nn[-1] @ P
            H_ns[-1] = P.T @ H_ns[-1]
        diag = H_ss + np.roll(H_nn, 1, axis=0)
        sub = np.ascontiguousarray(H_ns)
        if not self.exact_constraints:
            return RingDerivatives(value, grad, diag, sub, value_abs=value_abs)
        return RingDerivatives(value, grad, diag, sub, *self._constraint_blocks(out[3], out[4]), value_abs)

    # ---- the whole ring as one CasADi Function (tests, sparsity, Ipopt) -------------------------
    def full(self, period: Optional[float] = None) -> dict:
        """Symbolic whole-ring objects over the stacked node-major vector ``x = vec(X^T)`` (N n,):
        ``{"x": MX, "l": MX, "g": MX constraints (N r,) or empty, "function": Function x -> (l, grad, H)}``.
        """
        T = self.period if period is None else validate_period(period)
        if T not in self._full:
            N, n = self.N, self.n
            x = ca.MX.sym("x", n * N)
            Xs = ca.reshape(x, n, N)  # column i is node i
            # P as a sparse DM: a dense one (its zeros stored) makes the last block of the
            # Hessian structurally dense
            import scipy.sparse as sp
            last = ca.mtimes(ca.DM(sp.csc_matrix(self.P)), Xs[:, 0]) + ca.DM(self.c)
            Xn = ca.horzcat(Xs[:, 1:], last)
            rows = [ca.DM(r) for r in self._rows(T, None)]
            l = ca.sum2(self._value_map(Xs, Xn, *rows))
            g = (ca.vec(self.edge_constraint.map(N)(Xs, Xn, *rows)) if self.exact_constraints
                 else ca.MX(0, 1))
            H, grad = ca.hessian(l, x)
            fn = ca.Function("ring", [x], [l, grad, H], ["x"], ["l", "grad", "H"])
            self._full[T] = {"x": x, "l": l, "g": g, "function": fn}
        return self._full[T]

    def hessian_nnz(self) -> int:
        """Structural nonzeros of the whole ring's Hessian of l (see :meth:`hessian_pattern`)."""
        return int(self.hessian_pattern().nnz)

    def hessian_pattern(self):
        """The structural pattern of the whole ring's Hessian of l: a scipy CSR bool (N n, N n).

        Assembled from one edge's Hessian pattern over ``(x_i, x_{i+1})``, placed on the ring's
        blocks (the last edge's through the closure P): the union is the sparsity CasADi gives
        the whole-ring Hessian of :meth:`full` (tested equal), without building that graph (1.4 s
        on the walker)."""
        if self._pattern is None:
            import scipy.sparse as sp
            n, N = self.n, self.N
            dense = np.array(ca.DM(self._edge_pattern, 1)) != 0  # (2n, 2n)
            a, b = np.nonzero(dense)
            # edge i < N-1: z = (x_i, x_{i+1}) is entries i n .. i n + 2n of the ring's x, so its
            # entry (a, b) lands at (i n + a, i n + b); vectorised (a loop of sparse products
            # over the edges took 0.2 s on the walker, per ring build)
            offsets = (np.arange(N - 1) * n)[:, None]
            rows, cols = [(offsets + a).ravel()], [(offsets + b).ravel()]
            # the last edge's successor is P x_0 + c: T maps its z onto x_{N-1} and x_0 through P
            T = sp.lil_matrix((2 * n, N * n))
            T[:n, (N - 1) * n:] = np.eye(n)
            T[n:, :n] = np.abs(self.P) > 0
            T = T.tocsr()
            last = (T.T @ sp.csr_matrix(dense, dtype=float) @ T).tocoo()  # nonnegative: no cancellation
            rows.append(last.row), cols.append(last.col)
            rows, cols = np.concatenate(rows), np.concatenate(cols)
            total = sp.csr_matrix((np.ones(len(rows), dtype=bool), (rows, cols)), shape=(N * n, N * n))
            total.sum_duplicates()
            self._pattern = total
        return self._pattern

    def hessian_shape(self) -> tuple[int, int]:
        return (self.n * self.N, self.n * self.N)


def has_exact_constraints(problem: Problem, singular_noise: str) -> bool:
    """Whether a ring of ``problem`` in this singular-noise mode has the exact mode's equality
    constraints (B tall: ``N_perp^T d_i = 0``)."""
    return singular_noise == "exact" and problem.m < problem.n


def ring_provenance(problem: Problem, hessian: str, singular_noise: str, N: int) -> str:
    """What a ring's compiled libraries are built from (:func:`periodic_ocp.codegen.provenance`):
    the problem's Functions and sigma, the options that shape :meth:`Ring._build`, the ring size
    of the maps, and this module's source. About 15 ms on the walker."""
    from .codegen import provenance, source_of
    return provenance("ring", source_of(__file__), *problem.compiled_from(), hessian, singular_noise, N)


def library_names(problem: Problem, N: int, hessian: str, singular_noise: str,
                  first_derivatives: bool) -> list[tuple[str, str]]:
    """The libraries a compiled ring builds (:meth:`Ring._fast`'s Functions), with the
    first-order map Ipopt asks for when ``first_derivatives``: ``(name, Hessian)`` pairs, the
    Hessian being that of the ring whose provenance records the library (a Gauss-Newton ring's
    exact derivatives are the exact ring's ``edge_derivs``)."""
    names = [(f"map{N}_edge_value", hessian), ("edge_derivs", hessian)]
    if has_exact_constraints(problem, singular_noise):
        names.append((f"map{N}_edge_constraint", hessian))
    if hessian != "exact":
        names.append(("edge_derivs", "exact"))
    if first_derivatives:
        names.append((f"map{N}_edge_first", hessian))
    return names


class _LibraryStarter(Ring):
    """A ring built symbolically only: each library :meth:`Ring._fast` would load is handed to
    :func:`periodic_ocp.codegen.start_compile` instead; nothing is evaluable."""

    _loads_libraries = False

    def _fast(self, edge: ca.Function, parallel: bool = False, hessian: Optional[str] = None, info=None):
        from .codegen import start_compile
        f = edge if parallel else edge.map(self.N)
        if start_compile(f, provenance=self._provenance(hessian)):
            self.__dict__.setdefault("started", []).append((f.name(), self.hessian if hessian is None else hessian))
        return None


def start_compiles(problem: Problem, N: int, *, hessian: str = "exact", singular_noise: str = "floor",
                   first_derivatives: bool = False) -> list[tuple[str, str]]:
    """Start compiling, in the background, the libraries of a compiled ring of ``problem`` with
    these options that the on-disk cache lacks (:func:`periodic_ocp.codegen.start_compile`); the
    ring's build then waits for them. Returns the ``(name, Hessian)`` pairs started (as
    :func:`library_names`). When everything is cached (or compiling already) it costs a
    provenance digest and a few file checks (no symbolic build); otherwise the ring's symbolic
    build as well (about 1 s on the walker) and the C generation (seconds)."""
    from .codegen import is_cached_or_compiling
    made = {h: ring_provenance(problem, h, singular_noise, N) for h in {hessian, "exact"}}
    names = library_names(problem, N, hessian, singular_noise, first_derivatives)
    if all(is_cached_or_compiling(name, made[h]) for name, h in names):
        return []
    starter = _LibraryStarter(problem, N, problem.period, hessian=hessian, singular_noise=singular_noise,
                              compile=True)
    if first_derivatives:
        starter._fast(starter.edge_first)
    return list(starter.__dict__.get("started", []))
