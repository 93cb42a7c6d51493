"""The compiled controlled Euler models (:class:`periodic_ocp.ring.euler_model.DiscreteModel`).

DDP and the riccati gains call a model's value, derivatives and curvature once per node and
iteration; for large models (the walker) they run compiled.

A problem with a constant noise B (:func:`periodic_ocp.ring.node_derivatives.supports`) needs no
libraries of its own (:func:`node_model`): with ``f(x, u) = x + h a(x) + h B u`` every
derivative of the Euler step is algebra in the per-node derivatives its ring's nodes form
compiles anyway: ``Fx = I + h J_a``, ``Fu = h B``, ``Lxx = h hess q``, ``d2(lam^T f)/dx2 = h
d2(lam^T a)/dx2`` and the control terms constant. On the walker this drops the model's own
``step_curvature`` (13.6 MB of C, 160-210 s of gcc -O1) and ``step_derivatives`` (2.6 MB, 34 s)
from a first run, and one set of node libraries serves every step h. Otherwise the three step
libraries (:data:`MODEL_LIBRARIES`) are built with the runtime parameters theta as an input and
bound to a problem's values, so a problem at other values reuses them; within one process they
are also kept in memory (:data:`LOADED_MODELS`), which skips their symbolic build (on the walker
a kept model took 0.012 s, against 0.36 s when the derivatives were built symbolically each time).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..compiled.checks import agrees, curvature_agrees
from ..compiled.codegen import (compile_state, is_cached, is_cached_or_compiling, load_recorded,
                                start_compile)
from ..compiled.keys import DEFAULT_FLAGS, QUICK_FLAGS, provenance, source_of
from ..problem.problem import Problem
from . import euler_model as discrete, node_derivatives
from .euler_model import DiscreteModel, checked_step, model_functions
from .libraries import CompiledEvaluators, library_or_uncompiled, node_check, node_provenance
from .node_derivatives import NodeFunctions

# compiled (value, derivatives, curvature) of a model, by what they are built from
# (model_provenance: the parametric Functions, so every value of the runtime parameters shares them)
LOADED_MODELS: dict = {}

MODEL_LIBRARIES = ("step_value", "step_derivatives", "step_curvature")  # what compiled_model compiles


def model_provenance(problem: Problem, h: float) -> str:
    """What a model's libraries are built from (:func:`periodic_ocp.compiled.keys.provenance`):
    the problem's Functions and sigma, the step and the source of :mod:`periodic_ocp.ring.euler_model`."""
    return provenance("discrete", source_of(discrete.__file__), *problem.compiled_from(), float(h))


def compiled_model(problem: Problem, h: float) -> DiscreteModel:
    """:func:`periodic_ocp.ring.euler_model.discrete_model` with the per-node Functions DDP calls (value,
    derivatives, curvature) as C, loaded from the on-disk cache of
    :mod:`periodic_ocp.compiled.codegen` (compiled once per problem and step). ``compile_info``
    holds the load info of the libraries this call loaded (empty when kept in memory).

    A problem with a constant B gets :func:`node_model` instead. Raises ``InputError`` as
    :func:`~periodic_ocp.ring.euler_model.discrete_model` does."""
    h = checked_step(problem, h)
    if node_derivatives.supports(problem):
        return node_model(problem, h)
    info = ()
    built_from = model_provenance(problem, h)
    if built_from not in LOADED_MODELS:
        loaded = _load_recorded(problem, h, built_from)
        if loaded is None:
            loaded = [library_or_uncompiled(f, built_from) for f in model_functions(problem, h, parametric=True)[2:]]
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
    this process, or all in the cache): what ``compile="background"`` loads rather than
    evaluating the model in the virtual machine."""
    if node_derivatives.supports(problem):  # a quick build will do: the gains take one evaluation
        made = node_provenance(problem)
        return made in LOADED_NODES or all(
            any(compile_state(name, made, flags) in ("cached", "landed") for flags in (DEFAULT_FLAGS, QUICK_FLAGS))
            for name in node_model_names(NodeFunctions(problem)))
    built_from = model_provenance(problem, checked_step(problem, h))
    return built_from in LOADED_MODELS or all(is_cached(name, built_from) for name in MODEL_LIBRARIES)


def start_model_compiles(problem: Problem, h: float, quick_first: bool = False) -> list[str]:
    """Start compiling, in the background, the libraries of ``compiled_model(problem, h)`` that
    the on-disk cache lacks (:func:`periodic_ocp.compiled.codegen.start_compile`); that call then
    waits for them. Returns the names started; costs a provenance digest and a few file checks
    when all are cached, compiling already or loaded in this process. A problem with a constant
    B: the node libraries of :func:`node_model`. ``quick_first``: as ``start_compile``'s."""
    if node_derivatives.supports(problem):
        made = node_provenance(problem)
        if made in LOADED_NODES:
            return []
        functions = NodeFunctions(problem)
        return [name for name in node_model_names(functions)
                if not is_cached_or_compiling(name, made)
                and start_compile(functions.function(name), provenance=made, quick_first=quick_first)]
    built_from = model_provenance(problem, h)
    if built_from in LOADED_MODELS or all(is_cached_or_compiling(name, built_from) for name in MODEL_LIBRARIES):
        return []
    return [f.name() for f in model_functions(problem, float(h), parametric=True)[2:]
            if start_compile(f, provenance=built_from, quick_first=quick_first)]


def bind(f: ca.Function, theta: np.ndarray) -> ca.Function:
    """``f`` (its last input theta (k,)) as a Function of its other inputs, at ``theta``."""
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
    outs = f(*ins, ca.DM(theta.reshape(-1, 1)))
    outs = [outs] if f.n_out() == 1 else list(outs)
    return ca.Function(f.name(), ins, outs, [f.name_in(i) for i in range(f.n_in() - 1)],
                       [f.name_out(i) for i in range(f.n_out())])


# the node libraries of node_model, by node_provenance: loaded and checked once per process
LOADED_NODES: dict = {}


def node_model_names(functions: NodeFunctions) -> tuple:
    """The node Functions :func:`node_model` calls: the ring's (value, first derivatives, the
    curvature's parts) and the cost Hessian."""
    return ("node_value", "node_first") + functions.curvature_names + functions.cost_hessian_names


def node_model(problem: Problem, h: float) -> DiscreteModel:
    """The compiled controlled Euler model of a problem with a constant B, from its node
    libraries (compiled now, or waited for, unless cached): per node ::

        x' = x + h a + h B u,                   l = h q + h |u|^2 / (2 sigma^2)
        Fx = I + h J_a,   Fu = h B,             Lx = h grad q,   Lu = h u / sigma^2
        Lxx = h hess q,   Luu = h / sigma^2 I,  Lxu = 0
        curvature: xx = h d2(lam^T a)/dx2,      uu = 0,          xu = 0

    as MX Functions calling the libraries at the problem's runtime parameters (one call per
    library and node). Each library is the optimised build, or the quick one while the optimised
    one compiles (``compile="background"``), or compiled now. ``compile_info`` holds the load
    info of the libraries this call loaded (empty when they were loaded in this process before;
    quick builds are not kept)."""
    h = checked_step(problem, h)
    functions = NodeFunctions(problem)
    made = node_provenance(problem)
    info = ()
    libs = LOADED_NODES.get(made)
    if libs is None:
        evaluators = CompiledEvaluators()
        loaded = {name: _node_library(evaluators, functions, made, name) for name in node_model_names(functions)}
        libs = {name: f for name, (f, _) in loaded.items()}
        info = tuple(i for _, i in loaded.values())
        if not any(i.get("quick") for i in info):
            LOADED_NODES[made] = libs
    n, m, sigma2 = problem.n, problem.m, problem.sigma ** 2
    x, u, lam = ca.MX.sym("x", n), ca.MX.sym("u", m), ca.MX.sym("lam", n)
    theta = ca.DM(problem.theta.reshape(-1, 1))
    B = ca.DM(problem.noise(np.zeros(n)))
    a, q = libs["node_value"](x, theta)
    xn = x + h * a + h * ca.mtimes(B, u)
    ell = h * q + h * ca.sumsqr(u) / (2 * sigma2)
    value = ca.Function("step_value", [x, u], [xn, ell], ["x", "u"], ["xnext", "l"])
    a1, J_a, q1, g_q = libs["node_first"](x, theta)
    H_q = _parts_sum(libs, functions.cost_hessian_names, x, theta)
    # every output dense, as the symbolic model's (DDP evaluates them through BufferedFunction)
    outs = [ca.densify(o) for o in (x + h * a1 + h * ca.mtimes(B, u), h * q1 + h * ca.sumsqr(u) / (2 * sigma2),
                                    ca.DM.eye(n) + h * J_a, h * B, h * g_q, h * u / sigma2, h * H_q,
                                    ca.DM.eye(m) * (h / sigma2), ca.DM.zeros(n, m))]
    deriv = ca.Function("step_derivatives", [x, u], outs, ["x", "u"],
                        ["xnext", "l", "Fx", "Fu", "Lx", "Lu", "Lxx", "Luu", "Lxu"])
    # the curvature libraries give the Lagrangian's d2(q + lam^T a): the cost's part taken off
    H_L = _parts_sum(libs, functions.curvature_names, x, theta, lam)
    curv = ca.Function("step_curvature", [x, u, lam],
                       [ca.densify(o) for o in (h * (H_L - H_q), ca.DM.zeros(m, m), ca.DM.zeros(n, m))],
                       ["x", "u", "lam"], ["xx", "uu", "xu"])
    step, stage, _ = model_functions(problem, h, parametric=False, derivatives=False)
    return DiscreteModel(problem, h, step, stage, value, deriv, curv, info)


def _parts_sum(libs: dict, names: tuple, *args):
    """The sum of a node Hessian's parts (the libraries ``names``) at ``args``."""
    return sum((libs[name](*args) for name in names[1:]), libs[names[0]](*args))


def _node_library(evaluators: CompiledEvaluators, functions: NodeFunctions, made: str, name: str) -> tuple:
    """``(library, info)`` of node Function ``name`` for :func:`node_model`: the optimised build if
    cached or landed, else the quick build if it is (``info["quick"]``), else compiled (waited for)."""
    for flags in (DEFAULT_FLAGS, QUICK_FLAGS):
        state = compile_state(name, made, flags)
        g = None
        if state == "cached":
            g, info = load_recorded(name, made, node_check(functions, name), flags)
        elif state == "landed":
            g, info = library_or_uncompiled(functions.function(name), made, flags)
        if g is not None:
            return g, info
    return evaluators.nodes(functions, name)
