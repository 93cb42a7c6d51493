"""The rings built in this process, their rebinding to other runtime-parameter values, and the
per-ring controlled models of the riccati gains.

A compiled ring costs seconds to build even when every library is cached (the symbolic edge
Functions, the library loads and their checks: about 1 s on the walker). A ring for the same
problem again, or for the problem at other values of its runtime parameters (a sweep in the
walker's speed), is the kept ring's core bound to the new problem (:func:`rebind`): no symbolic
build and no library loads. Rings from the cache share their evaluation buffers: solve with them
one at a time, not from several threads at once (separate processes are fine; for threads, build
each ring with ``Ring(...)`` directly).
"""

from __future__ import annotations

import collections
import weakref

import numpy as np

from ..compiled.codegen import log
from ..compiled.keys import provenance, source_of
from ..errors import InputError
from ..options import Options
from ..problem.problem import Problem
from . import edges, node_derivatives, likelihood as ring_model, mapped_edges
from .background import BackgroundEvaluators, pays_to_compile
from .compiled_models import compiled_model, model_cached, start_model_compiles
from .edges import has_exact_constraints
from .euler_model import DiscreteModel, discrete_model
from .libraries import CompiledEvaluators, start_ring_compiles
from .likelihood import Ring
from .mapped_edges import resolve_edge_form

# compiled rings built in this process, by what they are built from (ring_key); a problem that
# differs only in its runtime parameters' values gets one of them rebound
_RINGS: "collections.OrderedDict[tuple, Ring]" = collections.OrderedDict()
RING_CACHE_SIZE = 8

# the controlled models of each ring's riccati gains, by step (gains_model)
_MODELS: "weakref.WeakKeyDictionary[Ring, dict[float, DiscreteModel]]" = weakref.WeakKeyDictionary()


def edge_form_for(problem: Problem, options: Options) -> str:
    """The edge form a ring of ``problem`` takes under ``options.edge_form``: ``"auto"`` is the
    nodes form for a problem large enough to compile with a constant B, else the symbolic one
    (:class:`~periodic_ocp.options.Options`)."""
    if options.edge_form != "auto":
        return resolve_edge_form(problem, options.edge_form)
    return "nodes" if node_derivatives.supports(problem) and pays_to_compile(problem) else "symbolic"


def ring_key(problem: Problem, N: int, period: float, options: Options) -> tuple:
    """What a compiled ring is built from, runtime parameters' values excluded: the parametric
    Functions, sigma, closure, ring size, period and the options that shape the build."""
    return (provenance("ring", source_of(edges.__file__), source_of(ring_model.__file__), source_of(mapped_edges.__file__),
                       *problem.compiled_from(),
                       problem.closure_P, problem.closure_c, list(problem.runtime_params)),
            N, float(period), options.hessian, options.singular_noise, options.noise_floor, options.threads,
            edge_form_for(problem, options))


def can_rebind(ring: Ring, problem: Problem) -> bool:
    """Whether ``problem`` differs from ``ring.problem`` only in its runtime parameters' values
    (the same parametric Functions, sigma and closure), so :func:`rebind` may serve it."""
    if problem is ring.problem:
        return True
    if not isinstance(problem, Problem):
        return False
    q = ring.problem
    if (list(problem.runtime_params) != list(q.runtime_params)
            or not np.array_equal(problem.closure_P, q.closure_P)
            or not np.array_equal(problem.closure_c, q.closure_c)):
        return False
    # serialises the Functions: about 10 ms for the walker
    return provenance(*problem.compiled_from()) == provenance(*q.compiled_from())


def rebind(ring: Ring, problem: Problem) -> Ring:
    """``ring`` for ``problem``, which must differ only in its runtime parameters' values
    (:func:`can_rebind`): a Ring on the same core, evaluated at ``problem.theta``. No build and
    no compile (its ``compile_info`` is empty). The two share the core's buffers, so evaluate
    one at a time. Returns ``ring`` itself for its own problem; raises ``InputError`` otherwise."""
    if problem is ring.problem:
        return ring
    if not can_rebind(ring, problem):
        raise InputError("ring", "was built for a problem that differs from this one in more than its "
                                 "runtime parameters' values; build a ring for it (build_ring)")
    return Ring(problem, ring.N, ring.period, hessian=ring.hessian, singular_noise=ring.singular_noise,
                noise_floor=ring.noise_floor, core=ring.core)


def start_compiles(problem: Problem, N: int, period: float, options: Options) -> list[str]:
    """Start compiling in the background what :func:`ring_for` and :func:`gains_model` will load
    for this problem and these options and the cache lacks: the ring's libraries (with the
    first-order map for Ipopt), and the gains' controlled model when the ring has no exact
    constraints; in the background mode a quick build of each large library first. Returns the
    names started (nothing when all are cached: a few milliseconds)."""
    mode = compile_mode(problem, options)
    if mode == "off":
        return []
    quick = mode == "background"  # a quick build of each large library first (codegen.start_compile)
    started = [name for name, _ in start_ring_compiles(problem, N, hessian=options.hessian,
                                                       singular_noise=options.singular_noise,
                                                       first_derivatives=options.backend == "ipopt",
                                                       edge_form=edge_form_for(problem, options), quick_first=quick)]
    if not has_exact_constraints(problem, options.singular_noise):
        started += start_model_compiles(problem, period / N, quick_first=quick)
    return started


def compile_mode(problem: Problem, options: Options) -> str:
    """How ``options.compile`` applies to ``problem``: ``"off"``, ``"on"`` or ``"background"``;
    background is off for a problem too small to pay (:func:`periodic_ocp.ring.background.pays_to_compile`)."""
    if options.compile == "background" and not pays_to_compile(problem):
        return "off"
    return options.compile


def ring_for(problem: Problem, N: int, period: float, options: Options) -> Ring:
    """The ring of ``problem`` at ring size N and ``period`` with these (complete) options.

    A compiled ring (``options.compile`` on, or background for a problem large enough) is kept
    in this process (the last :data:`RING_CACHE_SIZE`): asking again for the same problem, or
    for the problem at other values of its runtime parameters, rebinds the kept ring
    (:func:`rebind`). Otherwise the compiles of its libraries and of its gains' model start side
    by side (:func:`start_compiles`) and the ring is built: compiled (``"on"``: waiting for its
    libraries), or in the background (evaluated in CasADi's virtual machine until each library
    lands, :mod:`periodic_ocp.ring.background`)."""
    mode = compile_mode(problem, options)
    key = ring_key(problem, N, period, options) if mode != "off" else None
    if key is not None and key in _RINGS:  # the key holds everything can_rebind checks
        _RINGS.move_to_end(key)
        return rebind(_RINGS[key], problem)
    if mode != "off":
        start_compiles(problem, N, period, options)
    evaluators = {"on": CompiledEvaluators, "background": lambda: BackgroundEvaluators(problem)}.get(mode)
    ring = Ring(problem, N, period, hessian=options.hessian, singular_noise=options.singular_noise,
                noise_floor=options.noise_floor, threads=options.threads,
                evaluators=evaluators() if evaluators is not None else None,
                edge_form=edge_form_for(problem, options))
    if key is not None:
        _RINGS[key] = ring
        while len(_RINGS) > RING_CACHE_SIZE:
            _RINGS.popitem(last=False)
    return ring


def gains_model(ring: Ring, h: float, options: Options) -> DiscreteModel:
    """The controlled Euler model of ``ring.problem`` at step h for the riccati gains, built once
    per ring and step: compiled when ``options.compile`` is on, or in the background with its
    libraries cached; else in CasADi's virtual machine (its compiles, started with the ring's,
    land for the next solve). Its compiles count in :func:`compile_seconds`."""
    models = _MODELS.setdefault(ring, {})
    if h not in models:
        mode = compile_mode(ring.problem, options)
        model = None
        if mode == "on":
            model = compiled_model(ring.problem, h)
        elif mode == "background" and model_cached(ring.problem, h):
            try:  # a library that landed may have failed to compile: the virtual machine then
                model = compiled_model(ring.problem, h)
            except RuntimeError as exc:
                log.warning("the gains' model runs in CasADi's virtual machine: %s", " ".join(str(exc).split())[:300])
        models[h] = model if model is not None else discrete_model(ring.problem, h)
    return models[h]


def compile_seconds(ring: Ring) -> float:
    """Wall time the ring's build lost to compiling C (0 when every library came from the
    cache): its own libraries' (:attr:`~periodic_ocp.ring.likelihood.Ring.compile_seconds`) and those of
    the controlled models :func:`gains_model` made for it."""
    infos = list(ring.compile_info) + [i for model in _MODELS.get(ring, {}).values() for i in model.compile_info]
    return float(sum(i["compile_seconds"] for i in infos))
