"""A ring's compiled libraries: their names, provenance, loading and background compiles.

A compiled ring maps its edge Functions through :class:`CompiledEvaluators`: the serial ones (value,
constraints, first derivatives) as one compiled map over the N edges, the edge derivatives as a
compiled edge Function that the ring maps over threads. Every library is recorded under the
ring's provenance (:func:`ring_provenance`), so a later build finds it without serialising the
Functions; the edge derivatives, whose Hessians are the costly part of a symbolic build, load from
their record without building H at all (:func:`periodic_ocp.compiled.codegen.load_recorded`).

A ring in the nodes form (``edge_form="nodes"``, :mod:`periodic_ocp.ring.node_derivatives`) compiles
the problem's node Functions instead, unmapped: their libraries are recorded under
:func:`node_provenance`, the problem's drift and cost alone, so one set serves every ring of
the problem (both singular-noise modes, every N, noise floor and Hessian kind) and each ring
maps them over its nodes. They load from their records with checks by directional derivatives
(:func:`node_check`), without building their Hessians symbolically either.
"""

from __future__ import annotations

import logging
from typing import Callable

import casadi as ca
import numpy as np

from ..compiled.checks import agrees, product_agrees, same
from ..compiled.codegen import compiled, is_cached_or_compiling, load_recorded, start_compile, uncompiled_info
from ..compiled.keys import DEFAULT_FLAGS, provenance, source_of
from ..problem.problem import Problem
from . import edges, node_derivatives, likelihood as ring, mapped_edges
from .edges import EdgeFunctions, has_exact_constraints
from .likelihood import Ring
from .mapped_edges import Evaluators, resolve_edge_form
from .node_derivatives import NodeFunctions
from ..validation import choice, validate_N

log = logging.getLogger("periodic_ocp.codegen")  # the compile notices' logger, shown by the command line


def ring_provenance(problem: Problem, hessian: str, singular_noise: str, N: int) -> str:
    """What a ring's compiled libraries are built from (:func:`periodic_ocp.compiled.keys.provenance`):
    the problem's Functions and sigma, the options that shape the edge Functions, the ring size
    of the maps, and the source of the modules that build and map them. About 15 ms on the walker."""
    return provenance("ring", source_of(edges.__file__), source_of(ring.__file__), source_of(mapped_edges.__file__),
                      *problem.compiled_from(),
                      hessian, singular_noise, N)


def node_provenance(problem: Problem) -> str:
    """What the node Functions' libraries (:class:`~periodic_ocp.ring.node_derivatives.NodeFunctions`)
    are built from: the problem's parametric drift and cost and the source of the module that
    builds them; not the noise, sigma, the singular-noise mode, N, the floor or the Hessian
    kind, which enter only the numpy assembly (the ring maps the unmapped libraries itself)."""
    return provenance("nodes", source_of(node_derivatives.__file__), problem.parametric("drift"),
                      problem.parametric("cost"))


def _largest_first(names) -> list:
    """Node Function names in the order their compiles should start (the longest first, so
    that those running side by side finish together): the curvature parts, then node_first."""
    return sorted(names, key=lambda s: (not s.startswith("node_curvature"), s != "node_first", s))


def node_check(functions: NodeFunctions, name: str, seed: int = 0) -> Callable[[ca.Function], bool]:
    """The check of a loaded library of node Function ``name``, at one seeded random input as
    :func:`periodic_ocp.compiled.checks.agrees` (to its 1e-8), against symbolic Functions
    cheap to build (:meth:`~periodic_ocp.ring.node_derivatives.NodeFunctions.reference`, directional
    derivatives: no Hessian is built): ``node_value`` against itself; ``node_first``'s a, q and
    its Jacobian and gradient times a random v; each part of the curvature and of the cost
    Hessian (:meth:`~periodic_ocp.ring.node_derivatives.NodeFunctions.part`): symmetric, zero
    outside its part, and times a random v supported on its columns equal to the Hessian-vector
    product there. A library of another problem, or another part, fails it."""
    def check(g: ca.Function) -> bool:
        if name == "node_value":
            return agrees(functions.function(name), g)
        n, k = functions.n, functions.k
        part = functions.part(name)
        curvature = part is not None and part[1]
        shapes = [(n, 1), (k, 1)] + ([(n, 1)] if curvature else [])
        if g.n_in() != len(shapes) or any(g.size_in(i) != s for i, s in enumerate(shapes)):
            return False
        rng = np.random.default_rng(seed)
        x, theta, mu = rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 0.5, k), rng.uniform(0.05, 0.5, n)
        v = rng.normal(size=n)
        ref = functions.reference(name)
        args = [x, theta] + ([mu] if curvature else [])
        try:
            out = g(*args)
        except RuntimeError:
            return False
        out = [np.asarray(ca.DM(o)) for o in (out if g.n_out() > 1 else [out])]
        if name == "node_first":
            if len(out) != 4 or out[1].shape != (n, n):
                return False
            want = [np.asarray(ca.DM(o)).reshape(-1) for o in ref(x, theta, v)]
            got = [out[0].reshape(-1), out[1] @ v, out[2].reshape(-1), np.atleast_1d(out[3].reshape(-1) @ v)]
            return all(same(w, o) for w, o in zip(want, got))
        if part is None or len(out) != 1 or out[0].shape != (n, n):
            return False
        (j0, j1), _ = part
        got, rows = out[0], np.arange(n)
        inside = np.minimum.outer(rows, rows)
        inside = (inside >= j0) & (inside < j1)  # the entries whose lower-triangle column is ours
        if np.any(got[~inside] != 0) or not np.array_equal(got, got.T):
            return False
        vp = np.where((rows >= j0) & (rows < j1), v, 0.0)
        want = np.asarray(ca.DM(ref(*args, vp))).reshape(-1)
        return same(np.where(rows >= j0, want, 0.0), got @ vp)
    return check


def library_names(problem: Problem, N: int, hessian: str, singular_noise: str,
                  first_derivatives: bool, edge_form: str = "symbolic") -> list[tuple[str, str]]:
    """The libraries a compiled ring builds (what :class:`CompiledEvaluators` compiles), with the
    first-order map Ipopt asks for when ``first_derivatives``: ``(name, Hessian)`` pairs, the
    Hessian being that of the ring whose provenance records the library (a Gauss-Newton ring's
    exact derivatives are the exact ring's ``edge_derivs``). In the nodes form
    (:func:`~periodic_ocp.ring.mapped_edges.resolve_edge_form`) ``(name, "nodes")`` pairs of the node
    Functions, recorded under :func:`node_provenance` (``node_first`` is the first-order one)."""
    if resolve_edge_form(problem, edge_form) == "nodes":
        return [(name, "nodes") for name in NodeFunctions(problem).names(hessian)]
    names = [(f"map{N}_edge_value", hessian), ("edge_derivs", hessian)]
    if has_exact_constraints(problem, singular_noise):
        names.append((f"map{N}_edge_constraint", hessian))
    if hessian != "exact":
        names.append(("edge_derivs", "exact"))
    if first_derivatives:
        names.append((f"map{N}_edge_first", hessian))
    return names


class CompiledEvaluators(Evaluators):
    """The compiled strategy of :class:`periodic_ocp.ring.mapped_edges.MappedEdges`: each edge Function as C,
    generated once and cached on disk by :mod:`periodic_ocp.compiled.codegen`, recorded under
    :func:`ring_provenance`. ``info`` is :func:`periodic_ocp.compiled.codegen.compiled`'s."""

    compiled = True
    quick_first = False  # start_compile's: the background strategy builds large libraries quickly first

    def __init__(self):
        self._provenance: dict = {}  # by (functions, N, hessian): a digest costs about 15 ms on the walker
        self._node_provenance: dict = {}  # by node functions

    def provenance(self, functions: EdgeFunctions, N: int, hessian: str) -> str:
        """:func:`ring_provenance` of the ring these Functions belong to, with the ``hessian`` kind."""
        key = (functions, N, hessian)
        if key not in self._provenance:
            self._provenance[key] = ring_provenance(functions.problem, hessian, functions.singular_noise, N)
        return self._provenance[key]

    def library(self, f: ca.Function, made: str) -> tuple:
        """``(f as its compiled library, info)``, built from ``made``: compiled now (or waited
        for) unless cached (:func:`library_or_uncompiled`). The one step the background strategy
        does differently."""
        return library_or_uncompiled(f, made)

    def mapped(self, functions: EdgeFunctions, edge: ca.Function, N: int, hessian: str) -> tuple:
        """``(the compiled map of edge over N edges, info)``."""
        return self.library(edge.map(N), self.provenance(functions, N, hessian))

    def derivatives(self, functions: EdgeFunctions, N: int, kind: str) -> tuple:
        """``(the compiled edge derivatives with the kind Hessian, info)``. A library that a
        provenance record names is loaded without building the Hessian symbolically (0.4-0.5 s of
        CasADi's per walker ring and process), checked against the first-order Function and its
        H against the symbolic Hessian-vector product of its kind (directional derivatives:
        0.06-0.08 s on the walker, built and checked) instead."""
        made = self.provenance(functions, N, kind)
        outputs = (0, 1) + ((3, 4) if functions.exact_constraints else ())
        g, info = load_recorded("edge_derivs", made,
                                lambda g: (agrees(functions.edge_first, g, outputs=outputs)
                                           and product_agrees(functions.hessian_times(kind), g, 2)))
        if g is not None:
            return g, info
        return self.library(functions.derivatives(kind), made)

    def node_provenance(self, functions: NodeFunctions) -> str:
        """:func:`node_provenance` of the problem of these node Functions."""
        if functions not in self._node_provenance:
            self._node_provenance[functions] = node_provenance(functions.problem)
        return self._node_provenance[functions]

    def prepare_nodes(self, functions: NodeFunctions, names: tuple) -> None:
        """Start the compiles of the node libraries in ``names`` that the cache lacks, side by side
        (:func:`periodic_ocp.compiled.codegen.start_compile`; the split curvature's parts on two
        cores), the longest first; :meth:`nodes` then waits for each. Builds symbolically only
        the Functions it starts compiling."""
        made = self.node_provenance(functions)
        for name in _largest_first(names):
            if not is_cached_or_compiling(name, made):
                start_compile(functions.function(name), provenance=made, quick_first=self.quick_first)

    def nodes(self, functions: NodeFunctions, which: str) -> tuple:
        """``(the compiled node Function which, unmapped, info)``: a library its record names is
        loaded after :func:`node_check` (no symbolic Hessian built), else it is compiled (or
        waited for) from the symbolic Function."""
        made = self.node_provenance(functions)
        g, info = load_recorded(which, made, node_check(functions, which))
        if g is not None:
            return g, info
        return self.library(functions.function(which), made)


def library_or_uncompiled(f: ca.Function, made: str, flags=DEFAULT_FLAGS) -> tuple:
    """``compiled(f, flags, provenance=made)``, or ``(f, uncompiled info)`` with a warning when the compile
    fails: a full disk under the cache, a compiler that fails, a library that will not open. The
    answer is the same either way, only slower, as ``compile="background"`` does with a failed
    compile; an interrupt still ends the run."""
    try:
        return compiled(f, flags=flags, provenance=made)
    except (RuntimeError, OSError) as exc:
        log.warning("%s runs uncompiled: compiling it failed (%s)", f.name(), " ".join(str(exc).split())[:300])
        return f, uncompiled_info()


def compiled_ring(problem: Problem, N: int, period: float, *, hessian: str = "exact",
                  singular_noise: str = "floor", noise_floor: float = 1e-6, threads: int = 0,
                  edge_form: str = "symbolic") -> Ring:
    """A :class:`~periodic_ocp.ring.likelihood.Ring` whose edge Functions run compiled
    (:class:`CompiledEvaluators`); the arguments are the Ring's."""
    return Ring(problem, N, period, hessian=hessian, singular_noise=singular_noise, noise_floor=noise_floor,
                threads=threads, evaluators=CompiledEvaluators(), edge_form=edge_form)


def start_node_compiles(problem: Problem, hessian: str = "exact", quick_first: bool = False) -> list[tuple[str, str]]:
    """Start compiling, in the background, the node libraries a ring of ``problem`` in the nodes
    form with this Hessian kind loads and the cache lacks, the longest first (the curvature's
    parts side by side). Returns the ``(name, "nodes")`` pairs started. Everything cached: a
    provenance digest and a few file checks, no symbolic build. ``quick_first``: as
    :func:`~periodic_ocp.compiled.codegen.start_compile`'s."""
    made = node_provenance(problem)
    names = [name for name, _ in library_names(problem, 0, hessian, "floor", False, edge_form="nodes")]
    missing = [name for name in _largest_first(names) if not is_cached_or_compiling(name, made)]
    if not missing:
        return []
    functions = NodeFunctions(problem)
    return [(name, "nodes") for name in missing
            if start_compile(functions.function(name), provenance=made, quick_first=quick_first)]


def start_ring_compiles(problem: Problem, N: int, *, hessian: str = "exact", singular_noise: str = "floor",
                        first_derivatives: bool = False, edge_form: str = "symbolic",
                        quick_first: bool = False) -> list[tuple[str, str]]:
    """Start compiling, in the background, the libraries of a compiled ring of ``problem`` with
    these options that the on-disk cache lacks (:func:`periodic_ocp.compiled.codegen.start_compile`);
    the ring's build then waits for them. Returns the ``(name, Hessian)`` pairs started (as
    :func:`library_names`). When everything is cached (or compiling already) it costs a
    provenance digest and a few file checks (no symbolic build); otherwise the edge Functions'
    symbolic build as well (about 1 s on the walker) and the C generation (seconds). In the
    nodes form (``edge_form``, :func:`~periodic_ocp.ring.mapped_edges.resolve_edge_form`) the node libraries
    (:func:`start_node_compiles`), the same for every N and singular-noise mode. ``quick_first``:
    as :func:`~periodic_ocp.compiled.codegen.start_compile`'s."""
    if resolve_edge_form(problem, edge_form) == "nodes":
        return start_node_compiles(problem, choice("hessian", hessian, ("exact", "gauss-newton")), quick_first)
    made = {h: ring_provenance(problem, h, singular_noise, N) for h in {hessian, "exact"}}
    names = library_names(problem, N, hessian, singular_noise, first_derivatives)
    if all(is_cached_or_compiling(name, made[h]) for name, h in names):
        return []
    N = validate_N(N)
    hessian = choice("hessian", hessian, ("exact", "gauss-newton"))
    functions = EdgeFunctions(problem, choice("singular_noise", singular_noise, ("floor", "exact")))
    started = []

    def start(f: ca.Function, kind: str):
        if start_compile(f, provenance=made[kind], quick_first=quick_first):
            started.append((f.name(), kind))
    if functions.exact_constraints:
        start(functions.edge_constraint.map(N), hessian)
    start(functions.edge_value.map(N), hessian)
    for kind in dict.fromkeys((hessian, "exact")):  # no Hessian to build for a cached library
        if not is_cached_or_compiling("edge_derivs", made[kind]):
            start(functions.derivatives(kind), kind)
    if first_derivatives:
        start(functions.edge_first.map(N), hessian)
    return started
