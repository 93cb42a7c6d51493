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

With a constant B the ring may instead take the *nodes form* (``edge_form="nodes"``,
:mod:`periodic_ocp.ring.node_derivatives`): per-node derivatives of the drift and the state cost
(``a``, ``J_a``, ``q``, its gradient and Hessian, ``d2(mu^T a)``) mapped over the N nodes, and each
edge's value, gradient, Hessian and constraints assembled from them in numpy with the constant
weight ``W = Sigma^-1``. Those node Functions do not depend on the singular-noise mode, N, the
noise floor or the Hessian kind, so one compiled set serves every ring of a problem (the
symbolic edge Hessians are compiled once per ring and are the bulk of a first run's compiles).

Three objects: :class:`~periodic_ocp.ring.edges.EdgeFunctions` (the symbolic edge Functions of a
problem), :class:`MappedEdges` (those Functions, or the node Functions, mapped over the N edges,
ready to evaluate; an :class:`Evaluators` strategy decides how each is mapped: in CasADi's
virtual machine here, compiled in :mod:`periodic_ocp.compiled`) and :class:`Ring` (a core bound
to one problem's runtime-parameter values, period and noise floor, and the one place the closure
enters the per-edge blocks of either form). The runtime parameters ``theta``
(``Problem.runtime_params``) are an input of every edge Function, like h and eps: a core does not
depend on their values, so rings of problems that differ only in them share one.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..compiled.fastcall import BufferedFunction
from ..errors import InputError
from ..problem import closure
from ..problem.problem import Problem
from .mapped_edges import Evaluators, MappedEdges, resolve_edge_form
from .node_derivatives import EdgeBlocks
from ..validation import choice, positive_float, validate_N, validate_period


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


class Ring:
    """The ring likelihood of one problem at one ring size and period; build once, evaluate often.

    Args:
        problem: the Problem.
        N: ring size (>= 3); period: T > 0; ``h = T / N``.
        hessian: ``"exact"`` or ``"gauss-newton"``.
        singular_noise: ``"floor"`` or ``"exact"``; noise_floor: eps of the floor.
        threads: threads for the edge Hessians (:class:`MappedEdges`; ``0``: automatic).
        evaluators: how the edge Functions are mapped (:class:`Evaluators`, the default, in
            CasADi's virtual machine; :mod:`periodic_ocp.compiled` supplies compiled ones).
        core: a built :class:`MappedEdges` to evaluate with instead of building one (rebinding a
            ring to a problem that differs only in its runtime parameters' values); it must be
            built for this N, Hessian and singular-noise mode (and edge form, if one is given),
            and its threads and evaluators are used. ``compile_info`` is then empty: this ring
            loaded nothing.
        edge_form: how the edges are evaluated (:class:`MappedEdges`): ``"symbolic"``, ``"nodes"``
            (a constant noise B only) or ``"auto"``; None (the default): ``"symbolic"`` for a
            core built here, the given core's own form otherwise. ``edge_form`` holds the
            resolved form.
    """

    def __init__(self, problem: Problem, N: int, period: float, *, hessian: str = "exact",
                 singular_noise: str = "floor", noise_floor: float = 1e-6, threads: int = 0,
                 evaluators: Optional[Evaluators] = None, core: Optional[MappedEdges] = None,
                 edge_form: Optional[str] = None):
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
            core = MappedEdges(problem, self.N, hessian=self.hessian, singular_noise=self.singular_noise,
                            threads=threads, evaluators=evaluators,
                            edge_form="symbolic" if edge_form is None else edge_form)
            self.compile_info: list[dict] = list(core.compile_info)
        elif (core.N, core.hessian, core.singular_noise) != (self.N, self.hessian, self.singular_noise):
            raise InputError("core", f"was built for N = {core.N}, hessian {core.hessian!r} and singular_noise "
                                     f"{core.singular_noise!r}, not for this ring's")
        elif edge_form is not None and resolve_edge_form(problem, edge_form) != core.edge_form:
            raise InputError("core", f"evaluates its edges in the {core.edge_form!r} form, not in the "
                                     f"{resolve_edge_form(problem, edge_form)!r} form asked for")
        else:
            self.compile_info = []
        self.core = core
        self.edge_form = core.edge_form
        self.exact_constraints = core.functions.exact_constraints
        self.r = core.functions.r
        self._full = {}

    # ---- the edge Functions ---------------------------------------------------------------------
    @property
    def edge_value(self) -> ca.Function:
        """``(x_i, x_next, h, eps, theta) -> l`` (:class:`~periodic_ocp.ring.edges.EdgeFunctions`)."""
        return self.core.functions.edge_value

    @property
    def edge_first(self) -> ca.Function:
        """``(x_i, x_next, h, eps, theta) -> (l, g[, c, J])`` (:class:`~periodic_ocp.ring.edges.EdgeFunctions`)."""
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
        """Threads the edge Hessians are evaluated on (:class:`MappedEdges`)."""
        return self.core.threads

    @property
    def compile(self) -> bool:
        """Whether the edge Functions run as compiled C."""
        return self.core.evaluators.compiled

    def evaluation(self) -> str:
        """How the edge Functions run now (:meth:`MappedEdges.evaluation`)."""
        return self.core.evaluation()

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
    def _step(self, period: Optional[float], noise_floor: Optional[float]) -> tuple:
        """``(h, eps)``: the step of ``period`` and the noise floor (None: the ring's)."""
        T = self.period if period is None else validate_period(period)
        eps = self.noise_floor if noise_floor is None else positive_float("noise_floor", noise_floor)
        return T / self.N, eps

    def _edge_terms(self, X: np.ndarray, period: Optional[float], noise_floor: Optional[float]) -> np.ndarray:
        return self.core.edge_terms(X, self.next_states(X), *self._step(period, noise_floor), self.theta)

    def value(self, X: np.ndarray, period: Optional[float] = None, noise_floor: Optional[float] = None) -> float:
        """l(X) for node states X (N, n)."""
        return float(np.sum(self._edge_terms(X, period, noise_floor)))

    def edge_values(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Per-edge terms of l: (N,)."""
        return self._edge_terms(X, period, noise_floor).copy()

    def constraints(self, X: np.ndarray, period: Optional[float] = None,
                    noise_floor: Optional[float] = None) -> np.ndarray:
        """Exact-mode equality constraints ``N_perp^T d_i``: (N, r); empty (N, 0) in floor mode."""
        if not self.exact_constraints:
            return np.zeros((self.N, 0))
        return self.core.edge_constraints(X, self.next_states(X), *self._step(period, noise_floor),
                                          self.theta).copy()

    def residuals(self, X: np.ndarray, period: Optional[float] = None) -> np.ndarray:
        """Dynamic discrepancies ``d_i = x_i + h a(x_i) - x_{i+1}``: (N, n)."""
        h = (self.period if period is None else validate_period(period)) / self.N
        return X + h * self.problem.eval_drift(X) - self.next_states(X)

    def build_first_derivatives(self) -> BufferedFunction:
        """The mapped first-order Function, built (and compiled, with ``compile``) on first call;
        only the Ipopt back end needs it, so a Newton solve never compiles it (in the nodes form
        it is ``node_first``, built with the core)."""
        fast, info = self.core.first_derivatives()
        if info is not None:
            self.compile_info.append(info)
        return fast

    def first_derivatives(self, X: np.ndarray, period: Optional[float] = None,
                          noise_floor: Optional[float] = None) -> RingDerivatives:
        """Value, gradient (N, n) and, in exact mode, constraints and their Jacobian blocks at X
        (N, n), without the Hessian: a :class:`RingDerivatives` with ``diag = sub = None``."""
        self.build_first_derivatives()
        return self._assemble(self.core.edge_first(X, self.next_states(X), *self._step(period, noise_floor),
                                                   self.theta))

    def _gradient(self, g_self: np.ndarray, g_next: np.ndarray) -> np.ndarray:
        """Node gradients (N, n) from the edge gradients (N, n) over each edge's own node and its
        successor."""
        g_next = g_next.copy()
        if not self._closure_is_identity:
            g_next[-1] = self.P.T @ g_next[-1]  # the last edge's successor is P x_0 + c
        return g_self + np.roll(g_next, 1, axis=0)

    def _constraint_blocks(self, cons: np.ndarray, jac_self: np.ndarray, jac_next: np.ndarray) -> tuple:
        """``(constraints (N, r), jac_self (N, r, n), jac_next (N, r, n))``, copies, the last
        edge's ``jac_next`` taken through the closure onto x_0."""
        jac_next = jac_next.copy()
        if not self._closure_is_identity:
            jac_next[-1] = jac_next[-1] @ self.P
        return cons.copy(), jac_self.copy(), jac_next

    def _assemble(self, blocks: EdgeBlocks) -> RingDerivatives:
        """The ring's value, gradient, block-cyclic Hessian (when ``blocks`` has one) and
        constraint blocks from the per-edge blocks of either edge form: the one place the
        closure ``x_N = P x_0 + c`` enters them."""
        value = float(np.sum(blocks.terms))
        value_abs = float(np.abs(blocks.terms).sum())
        grad = self._gradient(blocks.g_self, blocks.g_next)
        diag = sub = None
        if blocks.H_ss is not None:
            H_nn, H_ns = blocks.H_nn.copy(), blocks.H_ns.copy()
            if not self._closure_is_identity:
                # the last edge's successor is P x_0 + c: chain rule onto x_0
                P = self.P
                H_nn[-1] = P.T @ H_nn[-1] @ P
                H_ns[-1] = P.T @ H_ns[-1]
            diag = blocks.H_ss + np.roll(H_nn, 1, axis=0)
            sub = np.ascontiguousarray(H_ns)
        if not self.exact_constraints:
            return RingDerivatives(value, grad, diag, sub, value_abs=value_abs)
        cons = self._constraint_blocks(blocks.constraints, blocks.jac_self, blocks.jac_next)
        return RingDerivatives(value, grad, diag, sub, *cons, value_abs)

    def derivatives(self, X: np.ndarray, lam: Optional[np.ndarray] = None,
                    period: Optional[float] = None, exact_hessian: bool = False,
                    noise_floor: Optional[float] = None) -> RingDerivatives:
        """Value, gradient (N, n) and block-cyclic Hessian of l at X (N, n).

        The Hessian is the ring's iteration Hessian (exact or Gauss-Newton), or the exact one with
        ``exact_hessian=True``. In exact mode ``lam`` (N, r) are the constraint multipliers and
        the Hessian is that of the Lagrangian ``l + sum_i lam_i^T c_i``; the gradient is that of l.
        """
        if self.exact_constraints:
            lam = np.zeros((self.N, self.r)) if lam is None else np.asarray(lam)
        else:
            lam = None
        blocks = self.core.edge_derivatives(X, self.next_states(X), *self._step(period, noise_floor), self.theta,
                                            lam, exact_hessian=exact_hessian)
        return self._assemble(blocks)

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
        (:meth:`MappedEdges.hessian_pattern`)."""
        return self.core.hessian_pattern()

    def hessian_shape(self) -> tuple[int, int]:
        """``(N n, N n)``."""
        return (self.n * self.N, self.n * self.N)


