"""The compiled controlled Euler models (:class:`periodic_ocp.discrete.DiscreteModel`).

DDP and the riccati gains call a model's value, derivatives and curvature once per node and
iteration; for large models (the walker) they run compiled. The three libraries are built with
the runtime parameters theta as an input and bound to a problem's values, so a problem at other
values reuses them; within one process they are also kept in memory (:data:`LOADED_MODELS`),
which skips their symbolic build (on the walker a kept model takes 0.012 s, against 0.36 s when
the derivatives are built symbolically each time).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .. import discrete
from ..discrete import DiscreteModel, checked_step, model_functions
from ..problem import Problem
from .checks import agrees, curvature_agrees
from .codegen import compiled, is_cached, is_cached_or_compiling, load_recorded, provenance, source_of, start_compile

# compiled (value, derivatives, curvature) of a model, by what they are built from
# (model_provenance: the parametric Functions, so every value of the runtime parameters shares them)
LOADED_MODELS: dict = {}

MODEL_LIBRARIES = ("step_value", "step_derivatives", "step_curvature")  # what compiled_model compiles


def model_provenance(problem: Problem, h: float) -> str:
    """What a model's libraries are built from (:func:`periodic_ocp.compiled.codegen.provenance`):
    the problem's Functions and sigma, the step and the source of :mod:`periodic_ocp.discrete`."""
    return provenance("discrete", source_of(discrete.__file__), *problem.compiled_from(), float(h))


def compiled_model(problem: Problem, h: float) -> DiscreteModel:
    """:func:`periodic_ocp.discrete.discrete_model` with the per-node Functions DDP calls (value,
    derivatives, curvature) as C, loaded from the on-disk cache of
    :mod:`periodic_ocp.compiled.codegen` (compiled once per problem and step). ``compile_info``
    holds the load info of the libraries this call loaded (empty when kept in memory).

    Raises ``InputError`` as :func:`~periodic_ocp.discrete.discrete_model` does."""
    h = checked_step(problem, h)
    info = ()
    built_from = model_provenance(problem, h)
    if built_from not in LOADED_MODELS:
        loaded = _load_recorded(problem, h, built_from)
        if loaded is None:
            loaded = [compiled(f, provenance=built_from) for f in model_functions(problem, h, parametric=True)[2:]]
        LOADED_MODELS[built_from] = tuple(f for f, _ in loaded)
        info = tuple(i for _, i in loaded)
    step, stage, _ = model_functions(problem, h, parametric=False, derivatives=False)
    value, deriv, curv = (bind(f, problem.theta) for f in LOADED_MODELS[built_from])
    return DiscreteModel(problem, h, step, stage, value, deriv, curv, info)


def _load_recorded(problem: Problem, h: float, built_from: str) -> "list | None":
    """The three libraries from their provenance records, without building their derivatives
    symbolically (0.8-1.1 s of CasADi's on the walker, in every process that loads them):
    ``[(function, info)] * 3``, or None when a record is missing or a check fails (the caller
    then builds and loads them as usual). The checks, at one seeded random input: the value and
    derivatives libraries' step and cost against the symbolic ones (cheap to build); the
    curvature ``d2(lam^T f)`` along a direction against central differences of the checked
    derivatives' ``lam^T Fx`` and ``lam^T Fu``: a library of another problem or step fails them."""
    value = model_functions(problem, h, parametric=True, derivatives=False)[2]
    libs = []
    for name in MODEL_LIBRARIES[:2]:
        libs.append(load_recorded(name, built_from, lambda g: agrees(value, g, outputs=(0, 1))))
        if libs[-1][0] is None:
            return None
    libs.append(load_recorded("step_curvature", built_from,
                              lambda g: curvature_agrees(libs[1][0], g, problem.n, problem.m, problem.theta)))
    return None if libs[-1][0] is None else libs


def model_cached(problem: Problem, h: float) -> bool:
    """Whether ``compiled_model(problem, h)`` would find its libraries without compiling (kept in
    this process, or all three in the cache): what ``compile="background"`` loads rather than
    evaluating the model in the virtual machine."""
    built_from = model_provenance(problem, checked_step(problem, h))
    return built_from in LOADED_MODELS or all(is_cached(name, built_from) for name in MODEL_LIBRARIES)


def start_model_compiles(problem: Problem, h: float) -> list[str]:
    """Start compiling, in the background, the libraries of ``compiled_model(problem, h)`` that
    the on-disk cache lacks (:func:`periodic_ocp.compiled.codegen.start_compile`); that call then
    waits for them. Returns the names started; costs a provenance digest and a few file checks
    when all are cached, compiling already or loaded in this process."""
    built_from = model_provenance(problem, h)
    if built_from in LOADED_MODELS or all(is_cached_or_compiling(name, built_from) for name in MODEL_LIBRARIES):
        return []
    return [f.name() for f in model_functions(problem, float(h), parametric=True)[2:]
            if start_compile(f, provenance=built_from)]


def bind(f: ca.Function, theta: np.ndarray) -> ca.Function:
    """``f`` (its last input theta (k,)) as a Function of its other inputs, at ``theta``."""
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
    outs = f(*ins, ca.DM(theta.reshape(-1, 1)))
    outs = [outs] if f.n_out() == 1 else list(outs)
    return ca.Function(f.name(), ins, outs, [f.name_in(i) for i in range(f.n_in() - 1)],
                       [f.name_out(i) for i in range(f.n_out())])
