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

from ..errors import InputError
from ..problem.problem import Problem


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
    compile_info: tuple = ()  # the load info of each compiled library (periodic_ocp.ring.compiled_models)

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


def checked_step(problem: Problem, h: float) -> float:
    """The step h as a float, after checking that it is a number > 0 and that the problem's
    Functions can be differentiated (DDP and Ipopt both need their derivatives).

    Raises ``InputError`` naming ``h`` or the problem's field (for example a ``casadi.Callback``
    without derivatives)."""
    if not (isinstance(h, (int, float)) and h > 0):
        raise InputError("h", f"the step must be a number > 0, got {h!r}")
    problem.check_derivatives()
    return float(h)


def discrete_model(problem: Problem, h: float) -> DiscreteModel:
    """Build the controlled Euler model and its exact first and second derivatives, in CasADi's
    virtual machine (:func:`periodic_ocp.ring.compiled_models.compiled_model` compiles them: worth it
    for large models such as the walker).

    Raises ``InputError`` naming the problem's field when a Function cannot be differentiated
    (for example a ``casadi.Callback`` without derivatives): DDP and Ipopt both need them.
    """
    h = checked_step(problem, h)
    step, stage, value, deriv, curv = model_functions(problem, h, parametric=False)
    return DiscreteModel(problem, h, step, stage, value, deriv, curv, ())


def model_functions(problem: Problem, h: float, parametric: bool, derivatives: bool = True) -> tuple:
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

