"""Evaluate now, compile meanwhile: the ``compile="background"`` strategy of a ring.

A first solve of a large problem used to wait minutes on the C compiler before its first
iteration (the walker: about 7 of its 9 minutes on two cores, ``benchmarks/bench_first_run.py``).
With :class:`BackgroundEvaluators` a ring whose libraries are cached loads them as the compiled
strategy does; one whose libraries are missing starts their compiles and evaluates its edge
Functions in CasADi's virtual machine meanwhile. Each large library (at least
:data:`~periodic_ocp.compiled.keys.QUICK_MIN_MB` of C) is built twice from the same C: a quick
build at ``-O0`` first, all of them queued ahead of the optimised builds (``-O1``, niced), so
that a first solve of the walker leaves the virtual machine in seconds instead of minutes (its
curvature halves: about 15 s at ``-O0`` against 50-90 s at ``-O1``). Each build that lands and
passes its check replaces what evaluated before it between two iterations
(:meth:`periodic_ocp.ring.mapped_edges.MappedEdges.refresh`, called at the start of every Hessian evaluation):
the virtual machine, then the quick build, then the optimised one. So a solve switches as soon
as it can and the next stage or solve starts compiled; both builds compute bit for bit what the
virtual machine does, so the iterates do not depend on which one ran. A compile that fails
leaves the ring evaluating as before, with a warning: the answer never depends on which
evaluation computed it (they agree to rounding, checked when a library is loaded).

A ring in the nodes form (``edge_form="nodes"``) does the same with its node Functions
(:meth:`BackgroundEvaluators.nodes`): each stands in, unmapped and mapped by the core, until its
library lands, and :meth:`~periodic_ocp.ring.mapped_edges.MappedEdges.refresh` maps the library in its place.

Small problems are not compiled at all (:func:`pays_to_compile`): the oscillator's edge Hessians
take about 0.1 ms in the virtual machine, less than a library's load and check, so compiling
would only cost it.
"""

from __future__ import annotations

import logging
from typing import Optional

import casadi as ca

from ..compiled.codegen import compile_state, compiled, start_compile
from ..compiled.keys import DEFAULT_FLAGS, QUICK_FLAGS
from ..problem.problem import Problem
from .edges import EdgeFunctions
from .libraries import CompiledEvaluators
from .node_derivatives import NodeFunctions

log = logging.getLogger("periodic_ocp.codegen")

# The problem's own Functions (drift, noise, cost) below this many CasADi instructions in all run
# in the virtual machine even with compile="background". The ring's exact edge Hessians cost
# about 90 times the drift (the walker: 575717 instructions for a drift of 6381) and the virtual
# machine about 13 ns an instruction, against about 1 ns compiled: at 1000 instructions and
# N = 80 the Hessians take about 0.1 s an iteration in the virtual machine, where a compile of
# a few seconds starts to pay within one solve; the oscillator's 32 never would.
BACKGROUND_MIN_INSTRUCTIONS = 1000


def problem_instructions(problem: Problem) -> int:
    """The CasADi instructions of the problem's own Functions, the size its ring's grow from."""
    return int(sum(f.n_instructions() for f in problem.compiled_from() if isinstance(f, ca.Function)))


def pays_to_compile(problem: Problem) -> bool:
    """Whether ``compile="background"`` compiles this problem's Functions at all
    (:data:`BACKGROUND_MIN_INSTRUCTIONS`)."""
    return problem_instructions(problem) >= BACKGROUND_MIN_INSTRUCTIONS


class PendingLibrary:
    """A library compiling in the background for a Function evaluated meanwhile in the virtual
    machine or by a quick build: :meth:`poll` says whether a better build has landed, without
    waiting. ``tiers``: the builds still to come, each a flags tuple, the best last (by default
    the optimised build alone); :attr:`done` once the best has been handed over or none can come."""

    FAILED = "failed"

    def __init__(self, f: ca.Function, provenance: str, tiers: tuple = (DEFAULT_FLAGS,)):
        self.function, self.provenance = f, provenance
        self.name = f.name()
        self.tiers = list(tiers)
        self.done = False

    def poll(self):
        """``(library Function, load info)`` of the best build that has landed since the last
        call (and passed its check), :data:`FAILED` when none can come any more (every compile
        failed or was stopped: the caller keeps what it has), None while they run."""
        states = [compile_state(self.name, self.provenance, flags) for flags in self.tiers]
        for k in reversed(range(len(self.tiers))):
            if states[k] not in ("landed", "cached"):
                continue
            flags = self.tiers[k]
            self.tiers = self.tiers[k + 1:]
            self.done = not self.tiers
            got = _collect(self.function, self.provenance, flags)
            return self.FAILED if got is None else got  # on a failure the evaluation in place carries on
        if all(state == "missing" for state in states):  # stopped (cancel_compiles) or never started
            self.done = True
            return self.FAILED
        return None


def _vm_info(name: str, pending: Optional[PendingLibrary]) -> dict:
    """The load info of a Function that runs in the virtual machine now (as
    :func:`periodic_ocp.compiled.codegen.compiled`'s, nothing waited), with its pending compile."""
    info = {"key": None, "path": None, "cached": False, "compile_seconds": 0.0, "compiler_seconds": 0.0,
            "key_from": None, "background": True, "uncompiled": True, "name": name}
    if pending is not None:
        info["pending"] = pending
    return info


class BackgroundEvaluators(CompiledEvaluators):
    """The background strategy of :class:`periodic_ocp.ring.mapped_edges.MappedEdges`: cached libraries load as
    with :class:`~periodic_ocp.ring.libraries.CompiledEvaluators`; missing ones start
    compiling and the virtual-machine Function stands in, with a :class:`PendingLibrary` in its
    info (``info["pending"]``) that the core polls. Problems that do not pay
    (:func:`pays_to_compile`) get plain virtual-machine Functions and no compile."""

    def __init__(self, problem: Problem):
        super().__init__()
        self.quick_first = True
        self.pays = pays_to_compile(problem)
        # a ring that will run compiled hands Ipopt its derivative oracles from the start, and
        # threads its compiled Hessians; one that never compiles is the virtual machine's ring
        self.compiled = self.pays

    def library(self, f: ca.Function, made: str) -> tuple:
        """``(f's library, info)`` if it is cached (or has just landed), else ``(f itself, info)``
        with its compile started and ``info["pending"]`` watching it."""
        return _library_or_stand_in(f, made)

    def mapped(self, functions: EdgeFunctions, edge: ca.Function, N: int, hessian: str) -> tuple:
        """``(the map of edge over N edges: compiled if cached, else the virtual machine's, info)``."""
        if not self.pays:
            return edge.map(N), None
        return super().mapped(functions, edge, N, hessian)

    def derivatives(self, functions: EdgeFunctions, N: int, kind: str) -> tuple:
        """``(the edge derivatives with the kind Hessian: compiled if cached, else the virtual
        machine's, info)``, unmapped."""
        if not self.pays:
            return functions.derivatives(kind), None
        return super().derivatives(functions, N, kind)

    def prepare_nodes(self, functions: NodeFunctions, names: tuple) -> None:
        """Start the node libraries' missing compiles side by side (as the compiled strategy),
        for a problem that pays."""
        if self.pays:
            super().prepare_nodes(functions, names)

    def nodes(self, functions: NodeFunctions, which: str) -> tuple:
        """``(the node Function which, unmapped: compiled if cached, else the virtual machine's,
        info)``; a library its record names loads after
        :func:`~periodic_ocp.ring.libraries.node_check`, without a symbolic build."""
        if not self.pays:
            return functions.function(which), None
        return super().nodes(functions, which)


def _library_or_stand_in(f: ca.Function, made: str) -> tuple:
    """``f``'s optimised library if it is cached (or has just landed); else its quick build if
    that is, watching the optimised one; else ``f`` itself, watching both: ``(function, info)``.
    Starts whatever compiles are missing (:func:`~periodic_ocp.compiled.codegen.start_compile`,
    quick first). A build whose compile failed is passed over with a warning."""
    name = f.name()
    if "missing" in (compile_state(name, made), compile_state(name, made, QUICK_FLAGS)):
        start_compile(f, provenance=made, quick_first=True)
    state, quick = compile_state(name, made), compile_state(name, made, QUICK_FLAGS)
    if state in ("cached", "landed"):
        got = _collect(f, made, DEFAULT_FLAGS)
        if got is not None:
            return got
        state = "failed"
    watch = PendingLibrary(f, made) if state == "compiling" else None
    if quick in ("cached", "landed"):
        got = _collect(f, made, QUICK_FLAGS)
        if got is not None:
            g, info = got
            if watch is not None:
                info["pending"] = watch
            return g, info
    if quick == "compiling":
        watch = PendingLibrary(f, made, (QUICK_FLAGS, DEFAULT_FLAGS) if watch is not None else (QUICK_FLAGS,))
    return f, _vm_info(name, watch)


def _collect(f: ca.Function, made: str, flags) -> Optional[tuple]:
    """``compiled(f)`` of a build that is cached or has landed, or None (with a warning) when its
    compile failed: the caller evaluates ``f`` otherwise, correct either way."""
    try:
        return compiled(f, flags=flags, provenance=made)
    except RuntimeError as exc:
        log.warning("compiling %s (%s) failed (%s); its ring evaluates it otherwise", f.name(), " ".join(flags),
                    " ".join(str(exc).split())[:300])
        return None
