"""The symbolic edge Functions of the ring likelihood (:mod:`periodic_ocp.ring.likelihood`).

One edge ``(x_i, x_{i+1})`` of the ring contributes (method notes, section 1)::

    l_i = h q(x_i) + 1/2 d_i^T Sigma_i^-1 d_i + 1/2 log det Sigma_i,    d_i = x_i + h a(x_i) - x_{i+1}

with the noise floor ``Sigma + eps h I`` or, in the exact singular-noise mode, the part of d_i in
range B penalised and the rest an equality constraint. Every Function here is built from the
problem's own parametric CasADi Functions; their names, inputs and graphs key the compiled
libraries on disk (:mod:`periodic_ocp.compiled`).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..errors import InputError
from ..problem.problem import Problem


def has_exact_constraints(problem: Problem, singular_noise: str) -> bool:
    """Whether a ring of ``problem`` in this singular-noise mode has the exact mode's equality
    constraints (B tall: ``N_perp^T d_i = 0``)."""
    return singular_noise == "exact" and problem.m < problem.n


def _floor_terms(p: Problem, singular_noise: str, Bi, d, h, eps) -> tuple:
    """``(quad, logdet, gn_weight)`` of an edge without exact constraints: the noise floor (or
    none, B square) added to Sigma."""
    n, sigma2 = p.n, p.sigma ** 2
    floor = eps if singular_noise == "floor" else 0
    if p.noise_is_constant:
        Bn = np.asarray(ca.DM(p.noise(np.zeros(n))))
        # Sigma = h (sigma^2 B B^T + eps I) = h U diag(sigma^2 lam + eps) U^T, with the
        # eigen-decomposition of the constant B B^T done once, numerically
        lam_B, U = np.linalg.eigh(Bn @ Bn.T)
        lam_B = np.where(lam_B > 1e-12 * max(lam_B.max(), 1e-300), lam_B, 0.0)
        W1 = ca.mtimes([ca.DM(U), ca.diag(1 / (sigma2 * ca.DM(lam_B) + floor)), ca.DM(U.T)])
        gn_weight = W1 / h
        logdet = 0
    else:
        S1 = sigma2 * ca.mtimes(Bi, Bi.T) + floor * ca.SX.eye(n)
        gn_weight = ca.inv(S1) / h
        # 1/2 log det Sigma less the X-independent floor part 1/2 (n-m) log(eps h), so
        # that l(floor) -> l(exact) as eps -> 0, normaliser included
        logdet = 0.5 * ca.log(ca.det(h * S1))
        if singular_noise == "floor" and p.m < n:
            logdet -= 0.5 * (n - p.m) * ca.log(eps * h)
    quad = 0.5 * ca.dot(d, ca.mtimes(gn_weight, d))
    return quad, logdet, gn_weight


def _exact_terms(p: Problem, xi, Bi, d, h) -> tuple:
    """``(quad, logdet, gn_weight, constraint)`` of an edge in the exact singular-noise mode:
    the part of d in range B penalised, the rest ``N_perp^T d`` a constraint (r,)."""
    sigma2 = p.sigma ** 2
    if p.noise_is_constant:
        Bn = np.asarray(ca.DM(p.noise(np.zeros(p.n))))
        U_, s_, _ = np.linalg.svd(Bn)
        if s_.min() <= 1e-12 * s_.max():
            raise InputError("noise", "B has dependent columns; exact singular noise needs full column rank")
        Bplus = ca.DM(np.linalg.pinv(Bn))
        Nperp = ca.DM(U_[:, p.m:])
        logdet = 0
    else:
        if p.noise_perp is None:
            raise InputError("noise_perp", "B depends on x: the exact singular-noise mode needs "
                                           "Problem.noise_perp (an orthonormal basis of the complement "
                                           "of range B(x)); or use singular_noise='floor'")
        Bplus = ca.solve(ca.mtimes(Bi.T, Bi), Bi.T)
        Nperp = p.noise_perp(xi)
        # 1/2 log pdet Sigma = 1/2 (m log(h sigma^2) + log det B^T B)
        logdet = 0.5 * (p.m * ca.log(h * sigma2) + ca.log(ca.det(ca.mtimes(Bi.T, Bi))))
    e = ca.mtimes(Bplus, d)
    quad = ca.dot(e, e) / (2 * h * sigma2)
    gn_weight = ca.mtimes(Bplus.T, Bplus) / (h * sigma2)
    return quad, logdet, gn_weight, ca.mtimes(Nperp.T, d)


class EdgeFunctions:
    """The symbolic edge Functions of one problem in one singular-noise mode.

    Each takes ``(x_i (n,), x_next (n,), h, eps, theta (k,))``; the step h, the noise floor eps and
    the runtime parameters theta are inputs, so continuation in the period or the floor and other
    runtime-parameter values reuse one build. ``edge_value -> l``; ``edge_first -> (l, g (2n,)[,
    c (r,), J (r, 2n)])``; ``edge_constraint -> c`` (exact mode only, else None);
    ``derivatives(kind)`` (``kind`` ``"exact"`` or ``"gauss-newton"``, built on first call)
    ``"edge_derivs"``: ``(..., theta[, lam (r,)]) -> (l, g, H (2n, 2n)[, c, J])``;
    ``hessian_times(kind)``: ``(..., dz (2n,)) -> H dz``, built without H (a loaded library's
    check). ``edge_pattern``: the sparsity of one edge's Hessian over ``(x_i, x_next)``.
    """

    def __init__(self, problem: Problem, singular_noise: str):
        self.problem, self.singular_noise = problem, singular_noise
        p, n = problem, problem.n
        xi, xj, h = ca.SX.sym("x_i", n), ca.SX.sym("x_next", n), ca.SX.sym("h")
        eps = ca.SX.sym("eps")
        theta = ca.SX.sym("theta", len(problem.theta))
        ai, Bi = p.parametric("drift")(xi, theta), p.noise(xi)
        d = xi + h * ai - xj
        Jd = ca.jacobian(d, ca.vertcat(xi, xj))  # used by Gauss-Newton
        state_cost = h * p.parametric("cost")(xi, theta)
        self.exact_constraints = has_exact_constraints(p, singular_noise)
        self.r = n - p.m if self.exact_constraints else 0
        constraint = None
        if not self.exact_constraints:
            quad, logdet, gn_weight = _floor_terms(p, singular_noise, Bi, d, h, eps)
        else:
            quad, logdet, gn_weight, constraint = _exact_terms(p, xi, Bi, d, h)
        le = state_cost + quad + logdet
        z = ca.vertcat(xi, xj)
        gradient = ca.gradient(le, z)
        ge = ca.densify(gradient)
        lam = ca.SX.sym("lam", self.r)
        lag = le + (ca.dot(lam, constraint) if self.exact_constraints else 0)
        # the edge Hessian's pattern by sparsity propagation through the gradient (milliseconds;
        # equal to the pattern of ca.hessian, tested)
        self.edge_pattern = ca.jacobian_sparsity(gradient, z)

        def edge_hessian(kind):
            if kind == "exact":
                return ca.densify(ca.hessian(lag, z)[0])
            Hq = ca.hessian(state_cost, xi)[0]
            return ca.densify(ca.diagcat(Hq, ca.SX.zeros(n, n)) + ca.mtimes([Jd.T, gn_weight, Jd]))
        dz = ca.SX.sym("dz", 2 * n)

        def edge_hessian_times(kind):  # H dz by directional derivatives
            if kind == "exact":
                return ca.jtimes(ca.gradient(lag, z), z, dz)
            Hq_dz = ca.jtimes(ca.gradient(state_cost, xi), xi, dz[:n])
            return ca.vertcat(Hq_dz, ca.SX.zeros(n)) + ca.mtimes([Jd.T, gn_weight, ca.mtimes(Jd, dz)])
        names = ["x_i", "x_next", "h", "eps", "theta"]
        self.edge_value = ca.Function("edge_value", [xi, xj, h, eps, theta], [le], names, ["l"])
        ins, in_names = [xi, xj, h, eps, theta], list(names)
        extra, extra_names = [], []
        self.edge_constraint = None
        if self.exact_constraints:
            ins.append(lam)
            in_names.append("lam")
            extra = [ca.densify(constraint), ca.densify(ca.jacobian(constraint, z))]
            extra_names = ["c", "J"]
            self.edge_constraint = ca.Function("edge_constraint", [xi, xj, h, eps, theta], [ca.densify(constraint)],
                                               names, ["c"])
        # first order only (Ipopt asks for gradients and Jacobians apart from the Hessian)
        self.edge_first = ca.Function("edge_first", [xi, xj, h, eps, theta], [le, ge] + extra, names,
                                      ["l", "g"] + extra_names)
        # the edge derivatives with the Hessian of each kind: the Gauss-Newton ring's exact one
        # (the posterior and its definiteness check always use it) is the exact ring's own
        # Function (same graph, same name), so that its library is the exact ring's too
        self.derivatives = functools.lru_cache(maxsize=None)(
            lambda kind: ca.Function("edge_derivs", ins, [le, ge, edge_hessian(kind)] + extra, in_names,
                                     ["l", "g", "H"] + extra_names))
        # the symbolic H dz of each kind, to check a loaded library's H (which tells the two
        # kinds apart, as its first-order outputs cannot) without building H
        self.hessian_times = functools.lru_cache(maxsize=None)(
            lambda kind: ca.Function("edge_hessian_times", ins + [dz], [edge_hessian_times(kind)]))
