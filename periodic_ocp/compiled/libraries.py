"""A ring's compiled libraries: their names, provenance, loading and background compiles.

A compiled ring maps its edge Functions through :class:`CompiledEvaluators`: the serial ones (value,
constraints, first derivatives) as one compiled map over the N edges, the edge derivatives as a
compiled edge Function that the ring maps over threads. Every library is recorded under the
ring's provenance (:func:`ring_provenance`), so a later build finds it without serialising the
Functions; the edge derivatives, whose Hessians are the costly part of a symbolic build, load from
their record without building H at all (:func:`periodic_ocp.compiled.codegen.load_recorded`).
"""

from __future__ import annotations

import casadi as ca

from .. import edges, ring
from ..edges import EdgeFunctions, has_exact_constraints
from ..problem import Problem
from ..ring import Evaluators, Ring
from ..validation import choice, validate_N
from .checks import agrees, product_agrees
from .codegen import compiled, is_cached_or_compiling, load_recorded, provenance, source_of, start_compile


def ring_provenance(problem: Problem, hessian: str, singular_noise: str, N: int) -> str:
    """What a ring's compiled libraries are built from (:func:`periodic_ocp.compiled.codegen.provenance`):
    the problem's Functions and sigma, the options that shape the edge Functions, the ring size
    of the maps, and the source of the modules that build and map them. About 15 ms on the walker."""
    return provenance("ring", source_of(edges.__file__), source_of(ring.__file__), *problem.compiled_from(),
                      hessian, singular_noise, N)


def library_names(problem: Problem, N: int, hessian: str, singular_noise: str,
                  first_derivatives: bool) -> list[tuple[str, str]]:
    """The libraries a compiled ring builds (what :class:`CompiledEvaluators` compiles), with the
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


class CompiledEvaluators(Evaluators):
    """The compiled strategy of :class:`periodic_ocp.ring.RingCore`: each edge Function as C,
    generated once and cached on disk by :mod:`periodic_ocp.compiled.codegen`, recorded under
    :func:`ring_provenance`. ``info`` is :func:`periodic_ocp.compiled.codegen.compiled`'s."""

    compiled = True

    def __init__(self):
        self._provenance: dict = {}  # by (functions, N, hessian): a digest costs about 15 ms on the walker

    def provenance(self, functions: EdgeFunctions, N: int, hessian: str) -> str:
        """:func:`ring_provenance` of the ring these Functions belong to, with the ``hessian`` kind."""
        key = (functions, N, hessian)
        if key not in self._provenance:
            self._provenance[key] = ring_provenance(functions.problem, hessian, functions.singular_noise, N)
        return self._provenance[key]

    def mapped(self, functions: EdgeFunctions, edge: ca.Function, N: int, hessian: str) -> tuple:
        """``(the compiled map of edge over N edges, info)``."""
        return compiled(edge.map(N), provenance=self.provenance(functions, N, hessian))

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
        return compiled(functions.derivatives(kind), provenance=made)


def compiled_ring(problem: Problem, N: int, period: float, *, hessian: str = "exact",
                  singular_noise: str = "floor", noise_floor: float = 1e-6, threads: int = 0) -> Ring:
    """A :class:`~periodic_ocp.ring.Ring` whose edge Functions run compiled
    (:class:`CompiledEvaluators`); the arguments are the Ring's."""
    return Ring(problem, N, period, hessian=hessian, singular_noise=singular_noise, noise_floor=noise_floor,
                threads=threads, evaluators=CompiledEvaluators())


def start_ring_compiles(problem: Problem, N: int, *, hessian: str = "exact", singular_noise: str = "floor",
                        first_derivatives: bool = False) -> list[tuple[str, str]]:
    """Start compiling, in the background, the libraries of a compiled ring of ``problem`` with
    these options that the on-disk cache lacks (:func:`periodic_ocp.compiled.codegen.start_compile`);
    the ring's build then waits for them. Returns the ``(name, Hessian)`` pairs started (as
    :func:`library_names`). When everything is cached (or compiling already) it costs a
    provenance digest and a few file checks (no symbolic build); otherwise the edge Functions'
    symbolic build as well (about 1 s on the walker) and the C generation (seconds)."""
    made = {h: ring_provenance(problem, h, singular_noise, N) for h in {hessian, "exact"}}
    names = library_names(problem, N, hessian, singular_noise, first_derivatives)
    if all(is_cached_or_compiling(name, made[h]) for name, h in names):
        return []
    N = validate_N(N)
    hessian = choice("hessian", hessian, ("exact", "gauss-newton"))
    functions = EdgeFunctions(problem, choice("singular_noise", singular_noise, ("floor", "exact")))
    started = []

    def start(f: ca.Function, kind: str):
        if start_compile(f, provenance=made[kind]):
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
