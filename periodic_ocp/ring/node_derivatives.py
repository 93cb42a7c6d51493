"""Per-node derivatives of the problem's own Functions, and the ring's edge blocks assembled from
them in numpy: the ``edge_form="nodes"`` path of :class:`periodic_ocp.ring.mapped_edges.MappedEdges`.

Why (issue 19): the symbolic edge Functions (:mod:`periodic_ocp.ring.edges`) differentiate the whole
edge term, so their exact Hessian carries the weighted Hessian of the drift inside one graph per
singular-noise mode and Hessian kind (recorded per ring size): on the walker ``edge_derivs`` is
575717 CasADi instructions (15 MB of C, 190 s of gcc -O1), compiled for each ring (the Ipopt
ring's exact mode and the Newton ring's floor compile the same dynamics twice). When the noise B is
constant (:func:`supports`) every edge quantity is exact algebra in a few per-node derivatives
of the drift a and the state cost q, which depend on nothing but the problem's Functions::

    d_i   = x_i + h a_i - x_{i+1},        A_i = I + h J_a(x_i),        W  (n, n) constant
    l_i   = h q_i + 1/2 d_i^T W d_i
    g_self = h grad q_i + A_i^T W d_i,     g_next = -W d_i
    H_ss  = h hess q_i + A_i^T W A_i + h d2(mu_i^T a)(x_i),     mu_i = W d_i (+ N_perp lam_i)
    H_ns  = -W A_i,                        H_nn  = W
    exact mode:  c_i = N_perp^T d_i,  dc_i/dx_i = N_perp^T A_i,  dc_i/dx_{i+1} = -N_perp^T

with ``W = (sigma^2 B B^T + eps I)^-1 / h`` (the noise floor; ``eps = 0`` in the exact mode with
B square) or ``W = B^+T B^+ / (h sigma^2)`` (the exact singular-noise mode), the same numbers
:func:`periodic_ocp.ring.edges._floor_terms` and :func:`periodic_ocp.ring.edges._exact_terms` build (the
constant log-determinant dropped as there). The Gauss-Newton kind drops the ``h d2(mu^T a)``
term. The curvature is computed as the Hessian of the node's Lagrangian ``d2(q + mu_i^T a)``,
the Gauss-Newton kind's cost Hessian alone. So one set of node Functions (:class:`NodeFunctions`)
serves every ring of a problem: both singular-noise modes, every N, noise floor, period and
Hessian kind, and their compiled libraries are keyed by the problem's Functions alone
(:func:`periodic_ocp.ring.libraries.node_provenance`).

The functions below take the node Functions' outputs mapped over the N nodes, as CasADi's
column-major buffers (:class:`periodic_ocp.compiled.fastcall.BufferedFunction`) give them, and return the
per-edge blocks (:class:`EdgeBlocks`) that :class:`periodic_ocp.ring.likelihood.Ring` takes through the
closure ``x_N = P x_0 + c`` into its gradient and block-cyclic Hessian, exactly as it does the
symbolic edge Functions' outputs.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import casadi as ca
import numpy as np

from ..errors import InputError
from ..problem.problem import Problem
from .edges import has_exact_constraints

# the drift's instructions from which the curvature is split into parts (libraries that compile
# side by side on two cores); below it one Function. gcc's time grows faster than the size of the
# C: on the walker the whole curvature (410624 instructions, 9.5 MB of C) took 117 s of gcc -O1
# and 2.6 GB, its two parts (202682 and 224865 instructions, 4% more in all) 39 s and 40 s and
# 1.2-1.4 GB each: less even one after the other, half of that side by side on two free cores
# (the symbolic exact edge_derivs: 575717 instructions, 190 s, 4.0 GB; all measured on the same
# machine, one compile at a time)
SPLIT_MIN_INSTRUCTIONS = 1000
# A node Hessian's estimated instructions per part that call for one more part
# (PART_INSTRUCTIONS), and the estimate: instructions per column of the lower triangle and per
# instruction of the Function differentiated (HESSIAN_PER_COLUMN; measured 2.5-2.6 on Solo-8's
# drift and cost, 2.5 on the walker's). Why parts: gcc -O1's time grows much faster than the C
# (register allocation over one function of all the instructions). Solo-8's first curvature part
# of two (739770 instructions, 17.1 MB of C) took 419 s of CPU and 5.1 GB, the second (265244,
# 6.1 MB) 41 s, on the project's 2-core machine under another engineer's compiles (13.8 min on
# the clock for the first); a part of at most 250000 instructions is under 6 MB of C.
PART_INSTRUCTIONS = 250_000
HESSIAN_PER_COLUMN = 2.6


def supports(problem: Problem) -> bool:
    """Whether the ring of ``problem`` can be assembled from node derivatives: B constant (else
    its log-determinant and ``Sigma(x)^-1`` depend on x, and the ring keeps the symbolic edge
    Functions)."""
    return problem.noise_is_constant


@dataclasses.dataclass(frozen=True)
class EdgeBlocks:
    """The per-edge terms of the ring at one X, before the closure (edge i joins ``x_i`` to its
    successor ``x_{i+1}``, for ``i = N-1`` the successor ``P x_0 + c`` itself).

    terms (N,): ``l_i``. g_self, g_next (N, n): ``dl_i/dx_i``, ``dl_i/dx_{i+1}``. H_ss, H_nn,
    H_ns (N, n, n): the edge Hessian's blocks ``d2 l_i/dx_i2``, ``d2 l_i/dx_{i+1}2`` and
    ``d2 l_i/(dx_{i+1} dx_i)`` (rows ``x_{i+1}``), of the Lagrangian in the exact mode; None
    without a Hessian. constraints (N, r), jac_self, jac_next (N, r, n): the exact mode's
    ``c_i`` and ``dc_i/dx_i``, ``dc_i/dx_{i+1}``; None without constraints. Arrays may be views
    of evaluation buffers: use them before the next evaluation.
    """

    terms: np.ndarray
    g_self: np.ndarray
    g_next: np.ndarray
    H_ss: Optional[np.ndarray] = None
    H_nn: Optional[np.ndarray] = None
    H_ns: Optional[np.ndarray] = None
    constraints: Optional[np.ndarray] = None
    jac_self: Optional[np.ndarray] = None
    jac_next: Optional[np.ndarray] = None


def hessian_parts(n: int, instructions: int, minimum: int = 1) -> int:
    """How many Functions compute the lower triangle of an (n, n) node Hessian of a Function of
    ``instructions`` CasADi instructions: at least ``minimum``, enough that none is estimated over
    :data:`PART_INSTRUCTIONS`, at most n (one column each). From the Function's size alone, so
    that a ring whose libraries are cached builds no Hessian to name them."""
    estimate = HESSIAN_PER_COLUMN * n * instructions
    return int(max(1, min(n, max(minimum, math.ceil(estimate / PART_INSTRUCTIONS)))))


def part_names(stem: str, parts: int) -> tuple:
    """``(stem,)`` for one part, else ``(stem_0, stem_1, ...)``."""
    return (stem,) if parts == 1 else tuple(f"{stem}_{p}" for p in range(parts))


def curvature_columns(n: int, parts: int) -> list[tuple[int, int]]:
    """The column ranges ``[j0, j1)`` of the lower triangle of an (n, n) symmetric matrix that
    ``parts`` Functions compute, with about equal numbers of entries each."""
    if parts == 1 or n < 2:
        return [(0, n)]
    total, bounds, count = n * (n + 1) // 2, [0], 0
    for j in range(n):
        count += n - j
        if len(bounds) < parts and count >= total * len(bounds) / parts:
            bounds.append(j + 1)
    bounds = sorted(set(bounds[:parts] + [n]))
    return list(zip(bounds[:-1], bounds[1:]))


def _symmetric_columns(grad: ca.SX, x: ca.SX, j0: int, j1: int) -> ca.SX:
    """The part of the symmetric Hessian ``d grad / dx`` whose lower-triangle entries lie in
    columns ``[j0, j1)``, mirrored into the upper triangle: an (n, n) dense SX, zero elsewhere,
    so the parts over a partition of the columns sum to the Hessian. The lower triangle by the
    Jacobian of the gradient over those columns alone: on the walker's drift 406390 instructions
    for all of it against 517202 for ``ca.hessian`` (which computes the full square)."""
    n = x.numel()
    # the columns' Jacobian between structural zeros, its lower triangle, that mirrored (patterns
    # disjoint: the sums add no instructions)
    H = ca.horzcat(ca.SX(n, j0), ca.jacobian(grad, x[j0:j1]), ca.SX(n, n - j1))
    lower = ca.tril(H)
    return ca.densify(lower + ca.tril(lower, False).T)


class NodeFunctions:
    """The per-node CasADi Functions of one problem (SX, built on first use), each of
    ``(x (n,), theta (k,))`` with theta the runtime parameters, like the edge Functions':

    - ``node_value -> (a (n,), q)``: the drift and the state cost;
    - ``node_first -> (a, J_a (n, n) dense, q, grad q (n,))``;
    - ``node_curvature(x, theta, mu (n,)) -> d2(q + mu^T a)/dx2 (n, n)``, the Hessian of the
      node's Lagrangian (what the ring's ``H_ss`` takes), or, split (:attr:`curvature_names` has
      several names), ``node_curvature_p``, its part p of the columns (:attr:`columns`,
      :func:`curvature_columns`): the entries whose lower-triangle column lies in the part,
      mirrored, zero elsewhere (the parts sum to the whole);
    - ``node_cost_hessian -> hess q (n, n)`` (the Gauss-Newton kind's only second derivative),
      or split the same way (:attr:`cost_hessian_names`, on :attr:`cost_columns`).

    None depends on the singular-noise mode, N, the noise floor, the period or the Hessian kind.
    ``parts``: how many Functions compute the curvature (None: one when the drift has fewer than
    :data:`SPLIT_MIN_INSTRUCTIONS` instructions, else :func:`hessian_parts` of the larger of the
    drift and the cost, at least two). The cost Hessian has :func:`hessian_parts` of the cost.

    The drift and the cost are differentiated as one graph, and the curvature as the one
    Lagrangian: a problem's two Functions often share most of their graph (a legged robot's
    friction work in the cost needs the contact impulses of the drift), and called separately
    each would carry its own copy into every derivative. On Solo-8 the value was 12993
    instructions as two copies, 6095 as one, and the curvature's hess q and d2(mu^T a) as two
    outputs 940888, d2(q + mu^T a) 483137.
    """

    def __init__(self, problem: Problem, parts: Optional[int] = None):
        self.problem = problem
        self.n = n = problem.n
        self.k = len(problem.theta)
        self.drift, self.cost = problem.parametric("drift"), problem.parametric("cost")
        drift_size, cost_size = self.drift.n_instructions(), self.cost.n_instructions()
        if parts is None:
            parts = (hessian_parts(n, max(drift_size, cost_size), minimum=2)
                     if drift_size >= SPLIT_MIN_INSTRUCTIONS and n >= 2 else 1)
        if isinstance(parts, bool) or not isinstance(parts, int) or parts < 1:
            raise InputError("parts", f"must be an integer >= 1, got {parts!r}")
        self.columns = curvature_columns(n, parts)
        self.curvature_names = part_names("node_curvature", len(self.columns))
        self.cost_columns = curvature_columns(n, hessian_parts(n, cost_size))
        self.cost_hessian_names = part_names("node_cost_hessian", len(self.cost_columns))
        self._built: dict[str, ca.Function] = {}
        self._sym = None

    def names(self, hessian: str) -> tuple:
        """The node Functions a ring with this Hessian kind evaluates (a Gauss-Newton ring's
        exact Hessian, for the posterior, needs the curvature too)."""
        extra = self.cost_hessian_names if hessian == "gauss-newton" else ()
        return ("node_value", "node_first") + self.curvature_names + extra

    def _symbols(self) -> dict:
        if self._sym is None:
            n = self.n
            x, theta, mu = ca.SX.sym("x", n), ca.SX.sym("theta", self.k), ca.SX.sym("mu", n)
            both = ca.cse(ca.vertcat(self.drift(x, theta), self.cost(x, theta)))  # one graph (see the class)
            self._sym = dict(x=x, theta=theta, mu=mu, a=both[:n], q=both[n])
        return self._sym

    def function(self, name: str) -> ca.Function:
        """The node Function ``name`` (one of :meth:`names`), built symbolically on first call."""
        if name not in self._built:
            self._built[name] = self._build(name)
        return self._built[name]

    def built(self, name: str) -> bool:
        """Whether ``name`` has been built symbolically (a compiled library loaded from its
        record needs no symbolic build)."""
        return name in self._built

    def part(self, name: str) -> Optional[tuple]:
        """``(columns [j0, j1), curvature)`` of a Hessian Function ``name``: a curvature part
        (curvature True) or a cost Hessian part; None for another name."""
        if name in self.curvature_names:
            return self.columns[self.curvature_names.index(name)], True
        if name in self.cost_hessian_names:
            return self.cost_columns[self.cost_hessian_names.index(name)], False
        return None

    def _build(self, name: str) -> ca.Function:
        s = self._symbols()
        x, theta, mu, a, q = s["x"], s["theta"], s["mu"], s["a"], s["q"]
        if name == "node_value":
            return ca.Function(name, [x, theta], [ca.densify(a), ca.densify(q)], ["x", "theta"], ["a", "q"])
        if name == "node_first":
            return ca.Function(name, [x, theta], [ca.densify(a), ca.densify(ca.jacobian(a, x)), ca.densify(q),
                                                  ca.densify(ca.gradient(q, x))],
                               ["x", "theta"], ["a", "J_a", "q", "g_q"])
        part = self.part(name)
        if part is None:
            raise InputError("name", f"no node Function {name!r}; they are {self.names('gauss-newton')}")
        (j0, j1), curvature = part
        if not curvature:
            return ca.Function(name, [x, theta], [_symmetric_columns(ca.gradient(q, x), x, j0, j1)],
                               ["x", "theta"], ["H_q"])
        H_L = _symmetric_columns(ca.gradient(q + ca.dot(mu, a), x), x, j0, j1)
        return ca.Function(name, [x, theta, mu], [H_L], ["x", "theta", "mu"], ["H_L"])

    def reference(self, name: str) -> ca.Function:
        """A cheap symbolic Function to check a library of ``name`` against, by directional
        derivatives (no Hessian built): ``node_first``: ``(x, theta, v) -> (a, J_a v, q, grad q.v)``;
        a curvature part: ``(x, theta, mu, v) -> d2(q + mu^T a) v``; a cost Hessian part:
        ``(x, theta, v) -> hess q v``; ``node_value``: itself."""
        s = self._symbols()
        x, theta, mu, a, q = s["x"], s["theta"], s["mu"], s["a"], s["q"]
        v = ca.SX.sym("v", self.n)
        if name == "node_value":
            return self.function(name)
        if name == "node_first":
            return ca.Function("node_first_times", [x, theta, v],
                               [ca.densify(a), ca.densify(ca.jtimes(a, x, v)), ca.densify(q),
                                ca.densify(ca.jtimes(q, x, v))])
        part = self.part(name)
        if part is not None and not part[1]:
            return ca.Function("node_cost_hessian_times", [x, theta, v],
                               [ca.densify(ca.jtimes(ca.gradient(q, x), x, v))])
        return ca.Function("node_curvature_times", [x, theta, mu, v],
                           [ca.densify(ca.jtimes(ca.gradient(q + ca.dot(mu, a), x), x, v))])


class ConstantNoise:
    """The constant weight W and, in the exact singular-noise mode with B tall, the basis N_perp
    of a problem with constant B: the numbers :func:`periodic_ocp.ring.edges._floor_terms` and
    :func:`periodic_ocp.ring.edges._exact_terms` put into the symbolic edge Functions, computed the
    same way (one eigen-decomposition or SVD of B, at build).

    ``weight(h, eps) -> W (n, n)``; ``Nperp`` (n, r) or None; ``r``; ``exact_constraints``.
    """

    def __init__(self, problem: Problem, singular_noise: str):
        if not supports(problem):
            raise InputError("edge_form", "the nodes form needs a constant noise B (its log-determinant "
                                          "and Sigma(x)^-1 would depend on x); use edge_form='symbolic'")
        n, self.sigma2 = problem.n, problem.sigma ** 2
        self.exact_constraints = has_exact_constraints(problem, singular_noise)
        self.r = n - problem.m if self.exact_constraints else 0
        self.floor = singular_noise == "floor"
        Bn = np.asarray(ca.DM(problem.noise(np.zeros(n))))
        self.Nperp = None
        if self.exact_constraints:
            U_, s_, _ = np.linalg.svd(Bn)
            if s_.min() <= 1e-12 * s_.max():
                raise InputError("noise", "B has dependent columns; exact singular noise needs full column rank")
            Bplus = np.linalg.pinv(Bn)
            self.Nperp = np.ascontiguousarray(U_[:, problem.m:])
            self._W1 = Bplus.T @ Bplus / self.sigma2  # W = W1 / h
        else:
            lam_B, U = np.linalg.eigh(Bn @ Bn.T)
            self._lam = np.where(lam_B > 1e-12 * max(lam_B.max(), 1e-300), lam_B, 0.0)
            self._U = U
        self._last = (None, None)

    def weight(self, h: float, eps: float) -> np.ndarray:
        """W (n, n) at step h and noise floor eps (eps unused without a floor)."""
        key = (h, eps if self.floor else None)
        if self._last[0] != key:
            if self.exact_constraints:
                W = self._W1 / h
            else:
                w = 1.0 / (self.sigma2 * self._lam + (eps if self.floor else 0.0))
                W = (self._U * w) @ self._U.T / h
            self._last = (key, W)
        return self._last[1]


# ---- the node outputs, unpacked ---------------------------------------------------------------------
def node_matrices(out: np.ndarray, N: int, n: int) -> np.ndarray:
    """(N, n, n) from a mapped (n, n) output, the buffer's (n, N n) column-major view."""
    return np.asarray(out).reshape(n, N, n).transpose(1, 0, 2)


def node_vectors(out: np.ndarray) -> np.ndarray:
    """(N, n) from a mapped (n,) output, the buffer's (n, N) view (a view, transposed)."""
    return np.asarray(out).T


def residuals(a: np.ndarray, X: np.ndarray, Xn: np.ndarray, h: float) -> np.ndarray:
    """``d_i = x_i + h a_i - x_{i+1}`` (N, n) from a (N, n), X (N, n) and the successors Xn (N, n)."""
    return X + h * a - Xn


def edge_terms(value_out, X: np.ndarray, Xn: np.ndarray, h: float, W: np.ndarray) -> tuple:
    """``(l_i (N,), d (N, n), W d (N, n))`` from ``node_value``'s mapped outputs ``(a (n, N), q
    (1, N))``."""
    a, q = node_vectors(value_out[0]), np.asarray(value_out[1]).reshape(-1)
    d = residuals(a, X, Xn, h)
    Wd = d @ W.T
    return h * q + 0.5 * np.einsum("ij,ij->i", d, Wd), d, Wd


def edge_constraints(d: np.ndarray, noise: ConstantNoise) -> np.ndarray:
    """``c_i = N_perp^T d_i`` (N, r) (exact mode)."""
    return d @ noise.Nperp


@dataclasses.dataclass(frozen=True)
class FirstOrder:
    """An evaluation of the first-order edge terms from ``node_first``, kept for the Hessian:
    blocks (:class:`EdgeBlocks` without H), A (N, n, n) ``I + h J_a(x_i)``, Wd (N, n)."""

    blocks: EdgeBlocks
    A: np.ndarray
    Wd: np.ndarray


def first_order(first_out, X: np.ndarray, Xn: np.ndarray, h: float, W: np.ndarray,
                noise: ConstantNoise) -> FirstOrder:
    """The edge values, gradients and (exact mode) constraints and their Jacobians from
    ``node_first``'s mapped outputs ``(a (n, N), J_a (n, N n), q (1, N), grad q (n, N))``."""
    N, n = X.shape
    a, q, gq = node_vectors(first_out[0]), np.asarray(first_out[2]).reshape(-1), node_vectors(first_out[3])
    A = h * node_matrices(first_out[1], N, n)
    A[:, np.arange(n), np.arange(n)] += 1.0
    d = residuals(a, X, Xn, h)
    Wd = d @ W.T
    terms = h * q + 0.5 * np.einsum("ij,ij->i", d, Wd)
    g_self = h * gq + np.einsum("ikj,ik->ij", A, Wd)  # A_i^T W d_i
    cons = jac_self = jac_next = None
    if noise.exact_constraints:
        Np = noise.Nperp
        cons = d @ Np
        jac_self = np.matmul(Np.T, A)  # (N, r, n)
        jac_next = np.broadcast_to(-Np.T, (N, noise.r, n)).copy()
    blocks = EdgeBlocks(terms, g_self, -Wd, constraints=cons, jac_self=jac_self, jac_next=jac_next)
    return FirstOrder(blocks, A, Wd)


def multipliers(first: FirstOrder, noise: ConstantNoise, lam: Optional[np.ndarray]) -> np.ndarray:
    """``mu_i = W d_i (+ N_perp lam_i)`` (N, n): the weight of d_i's curvature, ``lam`` (N, r) the
    exact mode's constraint multipliers (None: zero)."""
    if noise.exact_constraints and lam is not None:
        return first.Wd + np.asarray(lam) @ noise.Nperp.T
    return first.Wd


def hessian_blocks(first: FirstOrder, h: float, W: np.ndarray, H: np.ndarray) -> EdgeBlocks:
    """``first``'s blocks with the edge Hessian: ``H`` (N, n, n) the nodes' ``d2(q + mu_i^T a)``
    (the curvature) or, for the Gauss-Newton kind, ``hess q`` alone (the cost Hessian)."""
    A = first.A
    WA = np.matmul(W, A)
    H_ss = np.matmul(A.transpose(0, 2, 1), WA)
    H_ss += h * H
    H_nn = np.broadcast_to(W, A.shape).copy()
    return dataclasses.replace(first.blocks, H_ss=H_ss, H_nn=H_nn, H_ns=-WA)


def parts_sum(outs: list, N: int, n: int) -> np.ndarray:
    """(N, n, n): the mapped outputs ``(part,)`` of a Hessian's parts, summed."""
    total = node_matrices(outs[0][0], N, n).copy()
    for out in outs[1:]:
        total += node_matrices(out[0], N, n)
    return total
