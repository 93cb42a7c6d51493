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

Three objects: :class:`~periodic_ocp.edges.EdgeFunctions` (the symbolic edge Functions of a
problem), :class:`RingCore` (those Functions mapped over the N edges, ready to evaluate; an
:class:`Evaluators` strategy decides how each is mapped: in CasADi's virtual machine here,
compiled in :mod:`periodic_ocp.compiled`) and :class:`Ring` (a core bound to one problem's
runtime-parameter values, period and noise floor). The runtime parameters ``theta``
(``Problem.runtime_params``) are an input of every edge Function, like h and eps: a core does not
depend on their values, so rings of problems that differ only in them share one.
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Optional

import casadi as ca
import numpy as np
import scipy.sparse as sp

from . import closure
from .edges import EdgeFunctions
from .errors import InputError
from .fastcall import BufferedFunction
from .problem import Problem
from .validation import choice, integer, positive_float, validate_N, validate_period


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


class Evaluators:
    """How a ring's edge Functions become evaluable: mapped over the N edges in CasADi's virtual
    machine. :class:`periodic_ocp.compiled.libraries.CompiledEvaluators` compiles them instead.

    ``hessian`` names the Hessian kind of the ring whose libraries hold a Function (a compiled
    strategy records them under it); ``info`` is a compiled library's load record, None here.
    """

    compiled = False  # whether the Functions run as compiled C (the threads pay only then)

    def mapped(self, functions: EdgeFunctions, edge: ca.Function, N: int, hessian: str) -> tuple:
        """``(edge mapped serially over N edges, info)``."""
        return edge.map(N), None

    def derivatives(self, functions: EdgeFunctions, N: int, kind: str) -> tuple:
        """``(the edge derivatives Function with the kind Hessian, info)``, unmapped: the core
        maps it, over threads when they pay."""
        return functions.derivatives(kind), None


class RingCore:
    """A ring's edge Functions mapped over its N edges: everything a ring evaluates that does not
    depend on the runtime parameters' values, the period or the noise floor (all inputs). Rings
    of problems that differ only in those values may share one core (the compiled layer's
    rebinding); evaluating shares its buffers, so evaluate one ring at a time.

    threads: threads for the edge Hessians (``map(N, "thread", threads)``). ``0`` (automatic):
    one per CPU core when the evaluators are compiled and a serial evaluation of the Hessians
    takes more than :data:`THREAD_MIN_SECONDS` (timed once, here), else one: starting the threads
    costs about a millisecond per call. ``compile_info``: the evaluators' info of each library
    this build loaded. N, hessian and singular_noise as :class:`Ring` validates them.
    """

    def __init__(self, problem: Problem, N: int, *, hessian: str, singular_noise: str, threads: int = 0,
                 evaluators: Optional[Evaluators] = None):
        self.N, self.hessian, self.singular_noise = N, hessian, singular_noise
        self.evaluators = Evaluators() if evaluators is None else evaluators
        self.threads_option = integer("threads", threads, 0)
        self.threads = min(N, self.threads_option or 1)  # the automatic choice is made in _parallel
        self.functions = fns = EdgeFunctions(problem, singular_noise)
        self.n, self.P = problem.n, np.asarray(problem.closure_P, dtype=float)
        self.compile_info: list[dict] = []
        self.constraint_fast = self._record(self._serial(fns.edge_constraint)) if fns.exact_constraints else None
        self.value_map = fns.edge_value.map(N)
        self.value_fast = self._record(self._serial(fns.edge_value))
        self.derivs_fast = self._record(self._parallel(hessian))
        self.derivs_exact_fast = self.derivs_fast if hessian == "exact" else self._record(self._parallel("exact"))
        self._first = None  # built (and compiled) on first use
        self._pattern = None  # the whole-ring Hessian pattern, on first use

    def _record(self, made: tuple) -> BufferedFunction:
        """The function of ``(function, info)``, its info kept in ``compile_info``."""
        if made[1] is not None:
            self.compile_info.append(made[1])
        return made[0]

    def _serial(self, edge: ca.Function) -> tuple:
        """``(BufferedFunction of edge mapped over the N edges, info)``: serial Functions map in
        one loop (one C loop, compiled)."""
        f, info = self.evaluators.mapped(self.functions, edge, self.N, self.hessian)
        return BufferedFunction(f), info

    def _parallel(self, kind: str) -> tuple:
        """``(BufferedFunction of the edge derivatives with the kind Hessian, info)``, the edge
        Function mapped over ``threads`` threads when they pay."""
        edge, info = self.evaluators.derivatives(self.functions, self.N, kind)
        serial = BufferedFunction(edge.map(self.N))
        threads = self.threads_option
        if threads == 0:  # automatic: time the serial map once
            threads = 1
            cores = min(self.N, os.cpu_count() or 1)
            if self.evaluators.compiled and cores > 1 and _seconds(serial) > THREAD_MIN_SECONDS:
                threads = cores
        threads = min(self.N, threads)
        self.threads = max(self.threads, threads)
        return (serial if threads == 1 else BufferedFunction(edge.map(self.N, "thread", threads))), info

    def first_derivatives(self) -> tuple:
        """``(the mapped first-order Function, info)``, built on first call; ``info`` is None when it
        was built already or is not compiled."""
        if self._first is not None:
            return self._first, None
        self._first, info = self._serial(self.functions.edge_first)
        return self._first, info

    def hessian_pattern(self) -> sp.csr_matrix:
        """The structural pattern of the whole ring's Hessian of l: a scipy CSR bool (N n, N n).

        Assembled from one edge's Hessian pattern over ``(x_i, x_{i+1})``, placed on the ring's
        blocks (the last edge's through the closure P): the union is the sparsity CasADi gives
        the whole-ring Hessian of :meth:`Ring.full` (tested equal), without building that graph
        (1.4 s on the walker)."""
        if self._pattern is None:
            n, N = self.n, self.N
            dense = np.array(ca.DM(self.functions.edge_pattern, 1)) != 0  # (2n, 2n)
            a, b = np.nonzero(dense)
            # edge i < N-1: z = (x_i, x_{i+1}) is entries i n .. i n + 2n of the ring's x, so its
            # entry (a, b) lands at (i n + a, i n + b); vectorised (a loop of sparse products
            # over the edges takes 0.2 s on the walker, per ring build)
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


class Ring:
    """The ring likelihood of one problem at one ring size and period; build once, evaluate often.

    Args:
        problem: the Problem.
        N: ring size (>= 3); period: T > 0; ``h = T / N``.
        hessian: ``"exact"`` or ``"gauss-newton"``.
        singular_noise: ``"floor"`` or ``"exact"``; noise_floor: eps of the floor.
        threads: threads for the edge Hessians (:class:`RingCore`; ``0``: automatic).
        evaluators: how the edge Functions are mapped (:class:`Evaluators`, the default, in
            CasADi's virtual machine; :mod:`periodic_ocp.compiled` supplies compiled ones).
        core: a built :class:`RingCore` to evaluate with instead of building one (rebinding a
            ring to a problem that differs only in its runtime parameters' values); it must be
            built for this N, Hessian and singular-noise mode, and its threads and evaluators
            are used. ``compile_info`` is then empty: this ring loaded nothing.
    """

    def __init__(self, problem: Problem, N: int, period: float, *, hessian: str = "exact",
                 singular_noise: str = "floor", noise_floor: float = 1e-6, threads: int = 0,
                 evaluators: Optional[Evaluators] = None, core: Optional[RingCore] = None):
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
        if core is None:
            core = RingCore(problem, self.N, hessian=self.hessian, singular_noise=self.singular_noise,
                            threads=threads, evaluators=evaluators)
            self.compile_info: list[dict] = list(core.compile_info)
        elif (core.N, core.hessian, core.singular_noise) != (self.N, self.hessian, self.singular_noise):
            raise InputError("core", f"was built for N = {core.N}, hessian {core.hessian!r} and singular_noise "
                                     f"{core.singular_noise!r}, not for this ring's")
        else:
            self.compile_info = []
        self.core = core
        self.exact_constraints = core.functions.exact_constraints
        self.r = core.functions.r
        self._full = {}

    # ---- the edge Functions ---------------------------------------------------------------------
    @property
    def edge_value(self) -> ca.Function:
        """``(x_i, x_next, h, eps, theta) -> l`` (:class:`~periodic_ocp.edges.EdgeFunctions`)."""
        return self.core.functions.edge_value

    @property
    def edge_first(self) -> ca.Function:
        """``(x_i, x_next, h, eps, theta) -> (l, g[, c, J])`` (:class:`~periodic_ocp.edges.EdgeFunctions`)."""
        return self.core.functions.edge_first

    @property
    def edge_constraint(self) -> Optional[ca.Function]:
        """``(x_i, x_next, h, eps, theta) -> c (r,)`` in exact mode, else None."""
        return self.core.functions.edge_constraint

    @property
    def edge_derivs(self) -> ca.Function:
        """The edge Function ``(x_i, x_next, h, eps, theta[, lam]) -> (l, g, H[, c, J])`` with
        this ring's iteration Hessian (built symbolically on first use)."""
        return self.core.functions.derivatives(self.hessian)

    @property
    def threads(self) -> int:
        """Threads the edge Hessians are evaluated on (:class:`RingCore`)."""
        return self.core.threads

    @property
    def compile(self) -> bool:
        """Whether the edge Functions run as compiled C."""
        return self.core.evaluators.compiled

    @property
    def compile_seconds(self) -> float:
        """Wall time this ring's libraries cost its build (0 when every library came from the
        cache): the compiles it ran and its waits for those running in the background (each
        library's own compiler time is its ``compile_info`` entry's ``compiler_seconds``)."""
        return float(sum(i["compile_seconds"] for i in self.compile_info))

    def rows(self, period: Optional[float] = None, noise_floor: Optional[float] = None) -> tuple:
        """The (1, N) rows of h and eps and the (k, N) rows of theta that the mapped Functions take
        (None: the ring's period and noise floor)."""
        T = self.period if period is None else validate_period(period)
        eps = self.noise_floor if noise_floor is None else positive_float("noise_floor", noise_floor)
        return (np.full((1, self.N), T / self.N), np.full((1, self.N), eps),
                np.repeat(self.theta.reshape(-1, 1), self.N, axis=1))

    # ---- numeric evaluation ---------------------------------------------------------------------
    def next_states(self, X: np.ndarray) -> np.ndarray:
        """The successor of each node, ``x_{i+1}``, with ``x_N = P x_0 + c``: (N, n) -> (N, n)."""
        return closure.successors(X, self.P, self.c)

    # Every numeric method takes an optional ``period`` and ``noise_floor``: None means the ring's.
    def value(self, X: np.ndarray, period: Optional[float] = None, noise_floor: Optional[float] = None) -> float:
        """l(X) for node states X (N, n)."""
        return float(np.sum(self.core.value_fast(X.T, self.next_states(X).T, *self.rows(period, noise_floor))[0]))

    def edge_values(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Per-edge terms of l: (N,)."""
        return self.core.value_fast(X.T, self.next_states(X).T, *self.rows(period, noise_floor))[0].reshape(-1).copy()

    def constraints(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Exact-mode equality constraints ``N_perp^T d_i``: (N, r); empty (N, 0) in floor mode."""
        if not self.exact_constraints:
            return np.zeros((self.N, 0))
        out = self.core.constraint_fast(X.T, self.next_states(X).T, *self.rows(period, noise_floor))[0]
        return out.T.reshape(self.N, self.r).copy()

    def residuals(self, X: np.ndarray, period: Optional[float] = None) -> np.ndarray:
        """Dynamic discrepancies ``d_i = x_i + h a(x_i) - x_{i+1}``: (N, n)."""
        h = (self.period if period is None else validate_period(period)) / self.N
        return X + h * self.problem.eval_drift(X) - self.next_states(X)

    def build_first_derivatives(self) -> BufferedFunction:
        """The mapped first-order Function, built (and compiled, with ``compile``) on first call;
        only the Ipopt back end needs it, so a Newton solve never compiles it."""
        fast, info = self.core.first_derivatives()
        if info is not None:
            self.compile_info.append(info)
        return fast

    def first_derivatives(self, X: np.ndarray, period: Optional[float] = None,
                          noise_floor: Optional[float] = None) -> RingDerivatives:
        """Value, gradient (N, n) and, in exact mode, constraints and their Jacobian blocks at X
        (N, n), without the Hessian: a :class:`RingDerivatives` with ``diag = sub = None``."""
        out = self.build_first_derivatives()(X.T, self.next_states(X).T, *self.rows(period, noise_floor))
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
        args = [X.T, self.next_states(X).T, *self.rows(period, noise_floor)]
        if self.exact_constraints:
            args.append(np.zeros((self.r, N)) if lam is None else np.asarray(lam).T)
        fast = self.core.derivs_exact_fast if exact_hessian else self.core.derivs_fast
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
            last = ca.mtimes(ca.DM(sp.csc_matrix(self.P)), Xs[:, 0]) + ca.DM(self.c)
            Xn = ca.horzcat(Xs[:, 1:], last)
            rows = [ca.DM(r) for r in self.rows(T, None)]
            l = ca.sum2(self.core.value_map(Xs, Xn, *rows))
            g = (ca.vec(self.edge_constraint.map(N)(Xs, Xn, *rows)) if self.exact_constraints
                 else ca.MX(0, 1))
            H, grad = ca.hessian(l, x)
            fn = ca.Function("ring", [x], [l, grad, H], ["x"], ["l", "grad", "H"])
            self._full[T] = {"x": x, "l": l, "g": g, "function": fn}
        return self._full[T]

    def hessian_nnz(self) -> int:
        """Structural nonzeros of the whole ring's Hessian of l (see :meth:`hessian_pattern`)."""
        return int(self.hessian_pattern().nnz)

    def hessian_pattern(self) -> sp.csr_matrix:
        """The structural pattern of the whole ring's Hessian of l: a scipy CSR bool (N n, N n)
        (:meth:`RingCore.hessian_pattern`)."""
        return self.core.hessian_pattern()

    def hessian_shape(self) -> tuple[int, int]:
        """``(N n, N n)``."""
        return (self.n * self.N, self.n * self.N)


