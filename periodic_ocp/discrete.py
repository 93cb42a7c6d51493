"""The ring's controlled discrete model, for the finite-horizon and transcription baselines.

The ring is the posterior of the Euler-discretised diffusion (method notes 1). Its deterministic
counterpart, which DDP and direct transcription optimise, is the controlled Euler step and the
same per-step cost::

    x_{i+1} = f(x_i, u_i) = x_i + h a(x_i) + h B(x_i) u_i          (n,)
    l(x_i, u_i) = h q(x_i) + h |u_i|^2 / (2 sigma^2)               scalar

With ``d_i = h B u_i`` the ring's dynamics term ``1/2 d^T (h sigma^2 B B^T)^+ d`` is exactly
``h |u|^2 / (2 sigma^2)``: the ring's mean in the exact singular-noise mode is the optimum of the
periodic problem below, and its feed-forward controls are these u. Every Function here is built
from the problem's own CasADi Functions, so the baselines share the ring's dynamics and cost and
get exact derivatives from CasADi; nothing is written a second time by hand.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from .errors import InputError
from .problem import Problem


@dataclasses.dataclass(frozen=True)
class DiscreteModel:
    """The controlled Euler model of a problem at step h.

    step: (x (n,), u (m,)) -> x' (n,).   stage_cost: (x, u) -> l scalar.
    step_derivatives: (x, u) -> (x', l, Fx (n, n), Fu (n, m), Lx (n,), Lu (m,),
    Lxx (n, n), Luu (m, m), Lxu (n, m)), all dense.
    step_curvature: (x, u, lam (n,)) -> the second derivatives of ``lam^T f(x, u)``:
    (xx (n, n), uu (m, m), xu (n, m)), the dynamics' second-order term of an exact DDP backward
    pass (``lam`` the next node's value gradient).
    """

    problem: Problem
    h: float
    step: ca.Function
    stage_cost: ca.Function
    step_value: ca.Function
    step_derivatives: ca.Function
    step_curvature: ca.Function
    compile_info: tuple = ()  # codegen.compiled's info per library loaded for this model

    @property
    def n(self) -> int:
        return self.problem.n

    @property
    def m(self) -> int:
        return self.problem.m

    def stage_costs(self, X, U) -> np.ndarray:
        """``l(x_t, u_t)`` for rows of X (T, n) and U (T, m): (T,)."""
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        return np.asarray(self.stage_cost.map(X.shape[0])(X.T, U.T)).reshape(-1)

    def rollout(self, x0, U) -> np.ndarray:
        """States (T + 1, n) of the open-loop controls U (T, m) from x0."""
        X = [np.asarray(x0, dtype=float).reshape(-1)]
        for u in np.asarray(U, dtype=float):
            X.append(np.asarray(self.step(X[-1], u)).reshape(-1))
        return np.array(X)


# compiled (value, derivatives, curvature) of a model, keyed by what they are built from (the
# parametric Functions: every value of the runtime parameters shares them); see discrete_model
_COMPILED: dict = {}


def discrete_model(problem: Problem, h: float, compile: bool = False) -> DiscreteModel:
    """Build the controlled Euler model and its exact first and second derivatives.

    ``compile=True`` generates C for the per-node Functions DDP calls (value, derivatives,
    curvature) and loads them from the on-disk cache of :mod:`periodic_ocp.codegen` (compiled
    once per problem and step); worth it for large models such as the walker. They are compiled
    with the problem's runtime parameters (``Problem.runtime_params``) as an input and bound to
    the problem's values, so a problem at other values reuses them; within one process they are
    also kept in memory, which skips their symbolic build (on the walker a cached model takes
    0.012 s, against 0.36 s when the derivatives were built symbolically each time).

    Raises ``InputError`` naming the problem's field when a Function cannot be differentiated
    (for example a ``casadi.Callback`` without derivatives): DDP and Ipopt both need them.
    """
    if not (isinstance(h, (int, float)) and h > 0):
        raise InputError("h", f"the step must be a number > 0, got {h!r}")
    problem.check_derivatives()
    h = float(h)
    info = ()
    if not compile:
        step, stage, value, deriv, curv = _functions(problem, h, parametric=False)
        return DiscreteModel(problem, h, step, stage, value, deriv, curv, info)
    from .codegen import compiled
    built_from = _provenance(problem, h)
    if built_from not in _COMPILED:
        loaded = _load_recorded(problem, h, built_from)
        if loaded is None:
            loaded = [compiled(f, provenance=built_from) for f in _functions(problem, h, parametric=True)[2:]]
        _COMPILED[built_from] = tuple(f for f, _ in loaded)
        info = tuple(i for _, i in loaded)
    step, stage, _ = _functions(problem, h, parametric=False, derivatives=False)
    value, deriv, curv = (_bind(f, problem.theta) for f in _COMPILED[built_from])
    return DiscreteModel(problem, h, step, stage, value, deriv, curv, info)


_LIBRARIES = ("step_value", "step_derivatives", "step_curvature")  # what discrete_model compiles


def _load_recorded(problem: Problem, h: float, built_from: str) -> "list | None":
    """The three libraries from their provenance records, without building their derivatives
    symbolically (0.8-1.1 s of CasADi's on the walker, in every process that loads them):
    ``[(function, info)] * 3``, or None when a record is missing or a check fails (the caller
    then builds and loads them as usual). The checks, at one seeded random input: the value and
    derivatives libraries' step and cost against the symbolic ones (cheap to build); the
    curvature ``d2(lam^T f)`` along a direction against central differences of the checked
    derivatives' ``lam^T Fx`` and ``lam^T Fu``: a library of another problem or step fails them."""
    from .codegen import _agrees, load_recorded
    value = _functions(problem, h, parametric=True, derivatives=False)[2]
    libs = []
    for name in _LIBRARIES[:2]:
        libs.append(load_recorded(name, built_from, lambda g: _agrees(value, g, outputs=(0, 1))))
        if libs[-1][0] is None:
            return None
    libs.append(load_recorded("step_curvature", built_from, lambda g: _curvature_agrees(libs[1][0], g, problem)))
    return None if libs[-1][0] is None else libs


def _curvature_agrees(deriv: ca.Function, curv: ca.Function, problem: Problem, delta: float = 1e-6) -> bool:
    """Whether ``curv`` computes the second derivatives of ``lam^T f`` that central differences
    of ``deriv``'s ``Fx`` and ``Fu`` give along one random direction (to 1e-5 relative).
    Both take theta last (the compiled, parametric Functions)."""
    n, m = problem.n, problem.m
    if (deriv.n_in(), curv.n_in(), curv.n_out()) != (3, 4, 3) or curv.size1_in(2) != n:
        return False
    rng = np.random.default_rng(0)
    x, u, lam = rng.uniform(0.05, 0.5, n), rng.uniform(0.05, 0.5, m), rng.uniform(0.05, 0.5, n)
    dx, theta = rng.normal(size=n), problem.theta
    plus, minus = deriv(x + delta * dx, u, theta), deriv(x - delta * dx, u, theta)
    xx, _, xu = (np.asarray(o) for o in curv(x, u, lam, theta))
    # d/de of lam^T Fx and lam^T Fu at x + e dx: fxx dx and fxu^T dx
    want = [(lam @ np.asarray(plus[k]) - lam @ np.asarray(minus[k])) / (2 * delta) for k in (2, 3)]
    for w, g in zip(want, (xx @ dx, xu.T @ dx)):
        scale = max(np.abs(w).max(), np.abs(g).max(), 1e-12)
        if not (np.all(np.isfinite(g)) and np.abs(w - g).max() <= 1e-5 * scale):
            return False
    return True


def _provenance(problem: Problem, h: float) -> str:
    from .codegen import provenance, source_of
    return provenance("discrete", source_of(__file__), *problem.compiled_from(), float(h))


def start_compiles(problem: Problem, h: float) -> list[str]:
    """Start compiling, in the background, the libraries of ``discrete_model(problem, h,
    compile=True)`` that the on-disk cache lacks (:func:`periodic_ocp.codegen.start_compile`);
    that call then waits for them. Returns the names started; costs a provenance digest and a
    few file checks when all are cached, compiling already or loaded in this process."""
    from .codegen import is_cached_or_compiling, start_compile
    built_from = _provenance(problem, h)
    if built_from in _COMPILED or all(is_cached_or_compiling(name, built_from) for name in _LIBRARIES):
        return []
    return [f.name() for f in _functions(problem, float(h), parametric=True)[2:]
            if start_compile(f, provenance=built_from)]


def _functions(problem: Problem, h: float, parametric: bool, derivatives: bool = True) -> tuple:
    """(step, stage_cost, step_value, step_derivatives, step_curvature); with ``parametric``
    each takes the runtime parameters theta as its last input. ``derivatives=False``: the first
    three only (the compiled model binds the rest from its cache, skipping their symbolic build)."""
    n, m = problem.n, problem.m
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    theta = ca.SX.sym("theta", len(problem.theta))
    if parametric:
        a, q = problem.parametric("drift")(x, theta), problem.parametric("cost")(x, theta)
        extra, extra_names = [theta], ["theta"]
    else:
        a, q = problem.drift(x), problem.cost(x)
        extra, extra_names = [], []
    B = problem.noise(x)
    xn = x + h * a + h * ca.mtimes(B, u)
    ell = h * q + h * ca.sumsqr(u) / (2 * problem.sigma ** 2)
    ins, names = [x, u] + extra, ["x", "u"] + extra_names
    step = ca.Function("step", ins, [xn], names, ["xnext"])
    stage = ca.Function("stage_cost", ins, [ell], names, ["l"])
    value = ca.Function("step_value", ins, [xn, ell], names, ["xnext", "l"])
    if not derivatives:
        return step, stage, value
    Fx = ca.jacobian(xn, x)
    Fu = ca.jacobian(xn, u)
    Lxx, Lx = ca.hessian(ell, x)
    Luu, Lu = ca.hessian(ell, u)
    Lxu = ca.jacobian(ca.gradient(ell, x), u)
    outs = [xn, ell, Fx, Fu, Lx, Lu, Lxx, Luu, Lxu]
    deriv = ca.Function("step_derivatives", ins, [ca.densify(o) for o in outs], names,
                        ["xnext", "l", "Fx", "Fu", "Lx", "Lu", "Lxx", "Luu", "Lxu"])
    lam = ca.SX.sym("lam", n)
    lf = ca.dot(lam, xn)
    fxx, gx = ca.hessian(lf, x)
    fuu, _ = ca.hessian(lf, u)
    fxu = ca.jacobian(gx, u)
    curv = ca.Function("step_curvature", [x, u, lam] + extra, [ca.densify(fxx), ca.densify(fuu), ca.densify(fxu)],
                       ["x", "u", "lam"] + extra_names, ["xx", "uu", "xu"])
    return step, stage, value, deriv, curv


def _bind(f: ca.Function, theta: np.ndarray) -> ca.Function:
    """``f`` (its last input theta) as a Function of its other inputs, at ``theta``."""
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in() - 1)]
    outs = f(*ins, ca.DM(theta.reshape(-1, 1)))
    outs = [outs] if f.n_out() == 1 else list(outs)
    return ca.Function(f.name(), ins, outs, [f.name_in(i) for i in range(f.n_in() - 1)],
                       [f.name_out(i) for i in range(f.n_out())])
