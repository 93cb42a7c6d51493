"""The ring's evaluation core: its edge Functions mapped over the N edges, and how they are made evaluable.

:class:`MappedEdges` holds everything a ring (:class:`periodic_ocp.ring.likelihood.Ring`) evaluates that does
not depend on the runtime parameters' values, the period or the noise floor: the edge Functions
of the problem (the symbolic ones of :mod:`periodic_ocp.ring.edges`, or the node Functions of
:mod:`periodic_ocp.ring.node_derivatives` assembled in numpy, ``edge_form``), mapped over the N edges
by an :class:`Evaluators` strategy (CasADi's virtual machine here; compiled, or compiled in the
background, in :mod:`periodic_ocp.compiled`). With background compiles it swaps each library in
as it lands (:meth:`MappedEdges.refresh`).
"""

from __future__ import annotations

import os
import time
from typing import Optional

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ..compiled.fastcall import BufferedFunction
from ..errors import InputError
from ..problem.problem import Problem
from . import node_derivatives
from .edges import EdgeFunctions
from .node_derivatives import EdgeBlocks, NodeFunctions
from ..validation import choice, integer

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
    machine. :class:`periodic_ocp.ring.libraries.CompiledEvaluators` compiles them instead.

    ``hessian`` names the Hessian kind of the ring whose libraries hold a Function (a compiled
    strategy records them under it); ``info`` is a compiled library's load record, None here.
    The node Functions of the ``edge_form="nodes"`` path (:class:`~periodic_ocp.ring.node_derivatives.NodeFunctions`)
    come unmapped from :meth:`nodes`: they do not depend on N (nor on the mode, the floor or the
    Hessian kind), so one library serves every ring of a problem, and the core maps it.
    """

    compiled = False  # whether the Functions run as compiled C (the threads pay only then)

    def mapped(self, functions: EdgeFunctions, edge: ca.Function, N: int, hessian: str) -> tuple:
        """``(edge mapped serially over N edges, info)``."""
        return edge.map(N), None

    def derivatives(self, functions: EdgeFunctions, N: int, kind: str) -> tuple:
        """``(the edge derivatives Function with the kind Hessian, info)``, unmapped: the core
        maps it, over threads when they pay."""
        return functions.derivatives(kind), None

    def prepare_nodes(self, functions: NodeFunctions, names: tuple) -> None:
        """Called once before a core asks :meth:`nodes` for each of ``names``: a compiled
        strategy starts the compiles its cache lacks side by side here. Nothing to do here."""

    def nodes(self, functions: NodeFunctions, which: str) -> tuple:
        """``(the node Function which (a name of NodeFunctions.names), unmapped, info)``: the core
        maps it over the N nodes, over threads when they pay."""
        return functions.function(which), None


EDGE_FORMS = ("auto", "symbolic", "nodes")


def resolve_edge_form(problem: Problem, edge_form: str) -> str:
    """``"symbolic"`` or ``"nodes"``: how a ring of ``problem`` evaluates its edges. ``"auto"``
    takes the nodes form where it applies (:func:`periodic_ocp.ring.node_derivatives.supports`: a
    constant noise B); ``"nodes"`` for a problem it does not apply to is an ``InputError``."""
    edge_form = choice("edge_form", edge_form, EDGE_FORMS)
    if edge_form == "auto":
        return "nodes" if node_derivatives.supports(problem) else "symbolic"
    if edge_form == "nodes" and not node_derivatives.supports(problem):
        raise InputError("edge_form", "'nodes' needs a constant noise B (problem.noise_is_constant); this "
                                      "problem's B depends on x: use 'symbolic' or 'auto'")
    return edge_form


class MappedEdges:
    """A ring's edge Functions mapped over its N edges: everything a ring evaluates that does not
    depend on the runtime parameters' values, the period or the noise floor (all inputs). Rings
    of problems that differ only in those values may share one core (the compiled layer's
    rebinding); evaluating shares its buffers, so evaluate one ring at a time.

    edge_form: ``"symbolic"`` (the default): the symbolic edge Functions of
    :class:`~periodic_ocp.ring.edges.EdgeFunctions` (value, gradient, Hessian of each edge by AD),
    mapped over the edges; ``"nodes"``: per-node derivatives of the drift and the state cost
    (:class:`~periodic_ocp.ring.node_derivatives.NodeFunctions`), mapped over the nodes, and each
    edge's value, gradient, Hessian and constraints assembled from them in numpy (a constant
    noise B only); ``"auto"``: nodes where they apply (:func:`resolve_edge_form`). Both give the
    same numbers to rounding; the nodes' libraries are shared by every ring of the problem.
    ``edge_form`` holds the resolved form.

    threads: threads for the edge Hessians (``map(N, "thread", threads)``; in the nodes form the
    node Jacobians and curvatures). ``0`` (automatic): one per CPU core when the evaluators are
    compiled and a serial evaluation takes more than :data:`THREAD_MIN_SECONDS` (timed once,
    here), else one: starting the threads costs about a millisecond per call. ``compile_info``:
    the evaluators' info of each library this build loaded. N, hessian and singular_noise as
    :class:`Ring` validates them.

    The evaluation methods (:meth:`edge_terms`, :meth:`edge_constraints`, :meth:`edge_first`,
    :meth:`edge_derivatives`) take the node states X (N, n), their successors Xn (N, n), the
    step h, the noise floor eps and theta (k,), and return the per-edge terms before the
    closure: :class:`Ring` takes them through it.
    """

    def __init__(self, problem: Problem, N: int, *, hessian: str, singular_noise: str, threads: int = 0,
                 evaluators: Optional[Evaluators] = None, edge_form: str = "symbolic"):
        self.N, self.hessian, self.singular_noise = N, hessian, singular_noise
        self.edge_form = resolve_edge_form(problem, edge_form)
        self.evaluators = Evaluators() if evaluators is None else evaluators
        self.threads_option = integer("threads", threads, 0)
        self.threads = min(N, self.threads_option or 1)  # the automatic choice is made in _threaded
        self.functions = fns = EdgeFunctions(problem, singular_noise)
        self.n, self.P = problem.n, np.asarray(problem.closure_P, dtype=float)
        self.r = fns.r
        self.compile_info: list[dict] = []
        # background compiles (compile="background"): the slots evaluated in the virtual machine
        # until their library lands (refresh), and the libraries that replaced them
        self._pending: list[tuple] = []
        self._slot_compiled: dict[str, bool] = {}
        self._slot_quick: dict[str, bool] = {}  # compiled by the quick build (-O0), the optimised one to come
        self.switches: list[dict] = []
        self.evaluations = 0  # Hessian evaluations so far (refresh's clock: one per iteration)
        self.value_map = fns.edge_value.map(N)
        self.constraint_fast = self.value_fast = self.derivs_fast = self.derivs_exact_fast = None
        self._first = None  # built (and compiled) on first use
        self._pattern = None  # the whole-ring Hessian pattern, on first use
        # the nodes form: the node Functions, the constant noise's weights, the mapped node
        # Functions by name (each a slot of its own for refresh)
        self.nodes: Optional[NodeFunctions] = None
        self.noise: Optional[node_derivatives.ConstantNoise] = None
        self.node_fast: dict[str, BufferedFunction] = {}
        if self.edge_form == "nodes":
            self.noise = node_derivatives.ConstantNoise(problem, singular_noise)
            self.nodes = NodeFunctions(problem)
            names = self.nodes.names(hessian)
            self.evaluators.prepare_nodes(self.nodes, names)
            for name in names:
                f, info = self.evaluators.nodes(self.nodes, name)
                self.node_fast[name] = self._record(
                    (self._node_map(name, f, compiled=not (info or {}).get("uncompiled", False)), info), name)
            return
        self.constraint_fast = (self._record(self._serial(fns.edge_constraint), "constraint_fast")
                                if fns.exact_constraints else None)
        self.value_fast = self._record(self._serial(fns.edge_value), "value_fast")
        self.derivs_fast = self._record(self._parallel(hessian), "derivs_fast")
        self.derivs_exact_fast = (self.derivs_fast if hessian == "exact"
                                  else self._record(self._parallel("exact"), "derivs_exact_fast"))

    def _record(self, made: tuple, slot: str) -> BufferedFunction:
        """The function of ``(function, info)``, its info kept in ``compile_info``; a library still
        compiling (``info["pending"]``) is watched for :meth:`refresh` to put in ``slot``."""
        f, info = made
        self._slot_compiled[slot] = info is not None and not info.get("uncompiled", False)
        self._slot_quick[slot] = bool(info is not None and info.get("quick"))
        if info is not None:
            info = dict(info)
            pending = info.pop("pending", None)
            if pending is not None:
                self._pending.append((slot, pending))
            self.compile_info.append(info)
        return f

    def _serial(self, edge: ca.Function) -> tuple:
        """``(BufferedFunction of edge mapped over the N edges, info)``: serial Functions map in
        one loop (one C loop, compiled)."""
        f, info = self.evaluators.mapped(self.functions, edge, self.N, self.hessian)
        return BufferedFunction(f), info

    def _parallel(self, kind: str) -> tuple:
        """``(BufferedFunction of the edge derivatives with the kind Hessian, info)``, the edge
        Function mapped over ``threads`` threads when they pay."""
        edge, info = self.evaluators.derivatives(self.functions, self.N, kind)
        return self._threaded(edge, compiled=not (info or {}).get("uncompiled", False)), info

    def _node_map(self, name: str, f: ca.Function, compiled: bool) -> BufferedFunction:
        """The node Function ``f`` (named ``name``) mapped over the N nodes: the values serially,
        the derivatives over threads when they pay (:meth:`_threaded`)."""
        if name == "node_value":
            return BufferedFunction(f.map(self.N))
        return self._threaded(f, compiled)

    def _threaded(self, edge: ca.Function, compiled: bool) -> BufferedFunction:
        """``edge`` mapped over the N edges, on ``threads`` threads when they pay: the automatic
        choice (``threads=0``) times the serial map once and threads a compiled one above
        :data:`THREAD_MIN_SECONDS`."""
        serial = BufferedFunction(edge.map(self.N))
        threads = self.threads_option
        if threads == 0:  # automatic: time the serial map once
            threads = 1
            cores = min(self.N, os.cpu_count() or 1)
            if self.evaluators.compiled and compiled and cores > 1 and _seconds(serial) > THREAD_MIN_SECONDS:
                threads = cores
        threads = min(self.N, threads)
        self.threads = max(self.threads, threads)
        return serial if threads == 1 else BufferedFunction(edge.map(self.N, "thread", threads))

    @property
    def compiling(self) -> list[str]:
        """The libraries still compiling for this core's virtual-machine stand-ins."""
        return [pending.name for _, pending in self._pending]

    def refresh(self) -> list[str]:
        """Put every library that has landed since the last call in place of its virtual-machine
        stand-in (a slot shared by two names, the exact ring's two Hessians, in both; a node
        Function's library mapped over the nodes as at build); returns their names. Costs a
        dictionary lookup per pending library while they compile."""
        landed = []
        for slot, pending in list(self._pending):
            got = pending.poll()
            if got is None:
                continue
            if pending.done:  # else a better build (the optimised after the quick one) is still to come
                self._pending.remove((slot, pending))
            if got is pending.FAILED:
                continue
            library, info = got
            if slot in self.node_fast:
                self.node_fast[slot] = self._node_map(slot, library, compiled=True)
            else:
                old = getattr(self, slot)
                if slot in ("derivs_fast", "derivs_exact_fast"):
                    new = self._threaded(library, compiled=True)
                else:
                    new = BufferedFunction(library)
                for name in ("constraint_fast", "value_fast", "derivs_fast", "derivs_exact_fast", "_first"):
                    if getattr(self, name) is old:
                        setattr(self, name, new)
            self.compile_info.append(dict(info))
            self._slot_compiled[slot] = True
            self._slot_quick[slot] = bool(info.get("quick"))
            self.switches.append({"name": pending.name, "evaluation": self.evaluations})
            landed.append(pending.name)
        return landed

    def evaluation(self) -> str:
        """How the edge Functions run now: ``"compiled"``, ``"virtual machine"`` or ``"partly
        compiled"``, with ``", K quick build(s)"`` while K of them run a quick build (``-O0``) and
        ``", compiling NAME, ..."`` while background compiles run."""
        kinds = set(self._slot_compiled.values())
        text = "compiled" if kinds == {True} else "virtual machine" if kinds <= {False} else "partly compiled"
        quick = sum(self._slot_quick.values())
        if quick:
            text += f", {quick} quick build{'s' if quick > 1 else ''}"
        return text + "".join(f", compiling {name}" for name in self.compiling)

    def first_derivatives(self) -> tuple:
        """``(the mapped first-order Function, info)``, built on first call; ``info`` is None when it
        was built already or is not compiled. In the nodes form: ``node_first``, built with the
        core (its Hessians need it), so info is None."""
        if self.edge_form == "nodes":
            return self.node_fast["node_first"], None
        if self._first is not None:
            return self._first, None
        f, info = self._serial(self.functions.edge_first)
        self._first = self._record((f, info), "_first")
        return self._first, (self.compile_info[-1] if info is not None else None)

    # ---- evaluation: the per-edge terms, before the closure -------------------------------------
    def _rows(self, h: float, eps: float, theta: np.ndarray) -> tuple:
        """The (1, N) rows of h and eps and the (k, N) rows of theta of the mapped edge Functions."""
        N = self.N
        return np.full((1, N), h), np.full((1, N), eps), np.repeat(np.reshape(theta, (-1, 1)), N, axis=1)

    def _theta_rows(self, theta: np.ndarray) -> np.ndarray:
        return np.repeat(np.reshape(theta, (-1, 1)), self.N, axis=1)

    def _node_values(self, X, Xn, h, eps, theta) -> tuple:
        """``(l_i (N,), d (N, n))`` of the nodes form."""
        W = self.noise.weight(h, eps)
        terms, d, _ = node_derivatives.edge_terms(self.node_fast["node_value"](X.T, self._theta_rows(theta)),
                                                  X, Xn, h, W)
        return terms, d

    def edge_terms(self, X: np.ndarray, Xn: np.ndarray, h: float, eps: float, theta: np.ndarray) -> np.ndarray:
        """The edge terms l_i (N,) (may be an evaluation buffer: copy what you keep)."""
        if self.edge_form == "nodes":
            return self._node_values(X, Xn, h, eps, theta)[0]
        return self.value_fast(X.T, Xn.T, *self._rows(h, eps, theta))[0].reshape(-1)

    def edge_constraints(self, X: np.ndarray, Xn: np.ndarray, h: float, eps: float,
                         theta: np.ndarray) -> np.ndarray:
        """The exact mode's constraints ``N_perp^T d_i`` (N, r) (may be a buffer: copy it)."""
        if self.edge_form == "nodes":
            return node_derivatives.edge_constraints(self._node_values(X, Xn, h, eps, theta)[1], self.noise)
        out = self.constraint_fast(X.T, Xn.T, *self._rows(h, eps, theta))[0]
        return out.T.reshape(self.N, self.r)

    def _symbolic_blocks(self, out, hessian: bool) -> EdgeBlocks:
        """The per-edge blocks from the mapped symbolic edge Function's outputs ``(l (1, N), g
        (2n, N)[, H (2n, 2n N)][, c (r, N), J (r, 2n N)])``."""
        N, n, r = self.N, self.n, self.r
        ge = out[1].T
        H = {}
        if hessian:
            He = out[2].reshape(2 * n, N, 2 * n).transpose(1, 0, 2)  # (N, 2n, 2n)
            H = dict(H_ss=He[:, :n, :n], H_nn=He[:, n:, n:], H_ns=He[:, n:, :n])
        cons = {}
        if self.r:
            c_out, J_out = out[3 if hessian else 2], out[4 if hessian else 3]
            J = J_out.reshape(r, N, 2 * n).transpose(1, 0, 2)
            cons = dict(constraints=c_out.T.reshape(N, r), jac_self=J[:, :, :n], jac_next=J[:, :, n:])
        return EdgeBlocks(out[0].reshape(-1), ge[:, :n], ge[:, n:], **H, **cons)

    def edge_first(self, X: np.ndarray, Xn: np.ndarray, h: float, eps: float, theta: np.ndarray) -> EdgeBlocks:
        """Values, gradients and (exact mode) constraint data of the edges, without Hessians
        (the first-order Function built on first call)."""
        fast, _ = self.first_derivatives()
        if self.edge_form == "nodes":
            W = self.noise.weight(h, eps)
            return node_derivatives.first_order(fast(X.T, self._theta_rows(theta)), X, Xn, h, W, self.noise).blocks
        return self._symbolic_blocks(fast(X.T, Xn.T, *self._rows(h, eps, theta)), hessian=False)

    def edge_derivatives(self, X: np.ndarray, Xn: np.ndarray, h: float, eps: float, theta: np.ndarray,
                         lam: Optional[np.ndarray], exact_hessian: bool = False) -> EdgeBlocks:
        """Values, gradients, Hessians (the core's kind, or the exact one with ``exact_hessian``;
        of the Lagrangian with multipliers ``lam`` (N, r) in the exact mode, None: zero) and
        constraint data of the edges. Counts one evaluation, and first puts in place the
        libraries that have landed (:meth:`refresh`)."""
        if self._pending:  # between two iterations: a library that has landed takes over here
            self.refresh()
        self.evaluations += 1
        if self.edge_form == "symbolic":
            args = [X.T, Xn.T, *self._rows(h, eps, theta)]
            if self.r:
                args.append(np.zeros((self.r, self.N)) if lam is None else np.asarray(lam).T)
            fast = self.derivs_exact_fast if exact_hessian else self.derivs_fast
            return self._symbolic_blocks(fast(*args), hessian=True)  # buffers: the Ring copies
        N, n = self.N, self.n
        W = self.noise.weight(h, eps)
        th = self._theta_rows(theta)
        first = node_derivatives.first_order(self.node_fast["node_first"](X.T, th), X, Xn, h, W, self.noise)
        if exact_hessian or self.hessian == "exact":
            mu = node_derivatives.multipliers(first, self.noise, lam).T
            outs = [self.node_fast[name](X.T, th, mu) for name in self.nodes.curvature_names]
        else:  # Gauss-Newton: no second derivative of the drift
            outs = [self.node_fast[name](X.T, th) for name in self.nodes.cost_hessian_names]
        return node_derivatives.hessian_blocks(first, h, W, node_derivatives.parts_sum(outs, N, n))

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
