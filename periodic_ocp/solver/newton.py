"""The custom damped Newton back end (paper eq. 7) for the ring's posterior mean.

Floor mode: each iteration factors the block-cyclic Hessian as a banded matrix (see
:mod:`periodic_ocp.linalg.banded`); when the Cholesky factorisation fails the Hessian is not
positive definite and a diagonal shift ``delta I`` is added and grown until it succeeds (inertia
correction, as in Ipopt), so every step is a descent direction and Newton is not drawn to saddles. A
backtracking Armijo line search on ``l`` globalises the step. It stops when the largest gradient
component is below ``gtol`` and the largest step component below ``xtol (1 + max|x|)``.
``Options.globalization="trust-region"`` replaces shift-and-backtrack by a More-Sorensen trust
region on the exact model (:func:`_trust_region`).

Exact singular-noise mode: a Newton-SQP iteration on the KKT system of ``min l s.t. c(X) = 0``,
reordered per node so that it is block-cyclic too (blocks of size n + r), factored by the block
LDL^T of :mod:`periodic_ocp.linalg.blocks`, whose pivots give the inertia; the line search uses
the l1 merit function ``l + nu |c|_1``.

A non-finite value or derivative stops the loop cleanly with ``numerical_error`` and the last
good iterate.
"""

from __future__ import annotations

import logging
import time
from typing import Callable, Optional

import numpy as np
from ..linalg.threads import single_blas_thread

from ..linalg.banded import cyclic_banded
from ..linalg.blocks import factorize
from ..linalg.kkt import kkt_blocks, lagrangian_gradient, ridge_shift
from ..options import Options
from ..results.status import Status
from ..ring.likelihood import Ring, RingDerivatives
from .outcome import MeanSolution

log = logging.getLogger("periodic_ocp")

_HEADER = f"{'iter':>4} {'cost':>16} {'|grad|':>10} {'|step|':>10} {'alpha':>8} {'reg':>8} {'|c|':>9}"


def _log_row(h: dict):
    log.info(f"{h['iter']:4d} {h['cost']:16.9e} {h['grad_inf']:10.3e} {h['step_inf']:10.3e} "
             f"{h['alpha']:8.2e} {h['reg']:8.1e} {h['cons_inf']:9.2e}")


def newton_solve(ring: Ring, X0: np.ndarray, options: Options,
                 callback: Optional[Callable[[dict], None]] = None,
                 period: Optional[float] = None, noise_floor: Optional[float] = None) -> MeanSolution:
    """Find the ring's posterior mean from X0 (N, n) at ``period`` and ``noise_floor`` (default:
    the ring's).

    Returns a :class:`MeanSolution`. ``callback(info)`` is called once per iteration with the
    history entry and the current iterate ``X`` (a copy).
    """
    with single_blas_thread():  # tiny blocks: BLAS threads cost more than they give
        if ring.exact_constraints:
            return _sqp(ring, X0, options, callback, period, noise_floor)
        return _newton(ring, X0, options, callback, period, noise_floor)


def gradient_tolerance(d: RingDerivatives, X: np.ndarray, gtol: float) -> float:
    """``gtol``, or the roundoff floor of the gradient if that is larger.

    The gradient is a sum of Hessian-sized terms times states, so it cannot be computed more
    accurately than ``eps |H| |x|``; a stiff noise floor (``|H| ~ 1/(eps h)``) makes that floor
    larger than a fixed tolerance, and Newton would then stall instead of stopping.
    """
    rows = np.abs(d.diag).sum(axis=2).max() + np.abs(d.sub).sum(axis=2).max() + np.abs(d.sub).sum(axis=1).max()
    return max(gtol, 10 * np.finfo(float).eps * float(rows) * (1 + float(np.abs(X).max())))


def _rounding_level(d: RingDerivatives) -> float:
    """How accurately l can be evaluated: 10 eps times the sum of its terms' magnitudes. A Newton
    decrement below this promises a decrease no line search could see."""
    return 10 * np.finfo(float).eps * d.value_abs


def _record(history: list, entry: dict, X: np.ndarray, callback) -> None:
    """Keep, log and report one iteration's entry (the callback also gets a copy of X)."""
    history.append(entry)
    _log_row(entry)
    if callback is not None:
        callback(dict(entry, X=X.copy()))


def _floor_start(ring: Ring, X0, period, noise_floor):
    """The floor-mode loops' common start: ``(X, d)``, or ``(None, failure)`` when the value or
    derivatives at the initial guess are not finite."""
    X = X0.copy()
    log.info(_HEADER)
    d = ring.derivatives(X, period=period, noise_floor=noise_floor)
    if not _finite(d):
        return None, MeanSolution(Status.NUMERICAL_ERROR, X, None, 0, (),
                                  "non-finite value or derivatives at the initial guess")
    return X, d


def _finite(d: RingDerivatives) -> bool:
    return bool(np.isfinite(d.value) and np.all(np.isfinite(d.grad)) and np.all(np.isfinite(d.diag))
                and np.all(np.isfinite(d.sub)))


class _Regularizer:
    """The diagonal shift of the inertia correction: grows by 8x until the factorisation
    succeeds, and starts each iteration from a third of the last shift that worked."""

    def __init__(self, options: Options):
        self.lo, self.hi, self.last = options.reg_min, options.reg_max, 0.0

    def attempts(self, base: float, scale: float = 1.0):
        """Shifts to try: first the ridge alone (``base``, always present: it pins the near-null
        phase direction, see :func:`~periodic_ocp.linalg.kkt.ridge_shift`), then growing
        corrections from ``reg_min`` (absolute) up to ``reg_max * scale``, scale being
        ``max(1, max|diag H|)``."""
        yield base
        delta = max(self.lo, self.last / 3) if self.last else self.lo
        while delta <= self.hi * scale:
            yield base + delta
            delta *= 8

    def accept(self, shift: float, base: float):
        self.last = max(shift - base, 0.0)

    def corrected(self, shift: float, base: float) -> bool:
        """True when the shift went beyond the ridge: the Hessian was not positive definite."""
        return shift > base * (1 + 1e-12)


def _hessian_quadratic(d: RingDerivatives, S: np.ndarray) -> float:
    """``s^T H s`` for a step S (N, n) with the block-cyclic H of d (diag and sub blocks)."""
    return float(np.einsum("ni,nij,nj->", S, d.diag, S)
                 + 2 * np.einsum("ni,nij,nj->", np.roll(S, -1, axis=0), d.sub, S))


def _trust_region(ring: Ring, X0, options: Options, callback, period, noise_floor) -> MeanSolution:
    """Trust-region Newton (More and Sorensen): the step minimises the exact quadratic model
    ``g^T s + s^T H s / 2`` within ``|s|_2 <= Delta``, i.e. solves ``(H + mu I) s = -g`` with the
    smallest ``mu >= 0`` that makes the matrix positive definite and the step fit. ``mu`` comes
    from a few Newton iterations on the secular equation ``1/|s(mu)| = 1/Delta``, each one banded
    Cholesky factorisation and two solves, and ``Delta`` adapts to how well the model predicted
    the actual decrease.

    Why it exists: a line search behind a fixed inertia correction damps *every* direction by the
    shift needed for the most negative curvature. On the walker the soft directions (activations
    and the trajectories they drive: curvature 1e-3 to 1e-2, set by the cheap control cost) carry
    most of the gradient, while contact events make the Hessian indefinite by up to 1e2 from
    iterate to iterate; each line-search step then moved them by grad / shift, and Newton crept
    for thousands of iterations with consecutive steps parallel. The trust region only restricts
    the step when the model is wrong, and uses the negative curvature instead of hiding it.
    """
    band = cyclic_banded(ring.N, ring.n)
    history = []
    t0 = time.perf_counter()
    X, d = _floor_start(ring, X0, period, noise_floor)
    if X is None:
        return d
    radius = options.tr_radius
    mu = 0.0
    for it in range(1, options.max_iter + 1):
        ab = band.assemble(d.diag, d.sub)
        base = ridge_shift(ring, X, d, period, options.ridge)
        gtol = gradient_tolerance(d, X, options.gtol)
        grad_inf = float(np.abs(d.grad).max())
        step, mu, corrected = _tr_step(band, ab, d.grad, base, radius, mu, options)
        if step is None:
            return MeanSolution(Status.REGULARIZATION_FAILED, X, None, it - 1, tuple(history),
                                "trust-region subproblem: no positive definite shift found")
        step_inf = float(np.abs(step).max())
        step_norm = float(np.linalg.norm(step))
        predicted = -(float(np.sum(d.grad * step)) + 0.5 * _hessian_quadratic(d, step))
        trial = X + step
        v = ring.value(trial, period, noise_floor)
        actual = d.value - v if np.isfinite(v) else -np.inf
        rho = actual / predicted if predicted > 0 else (-np.inf if actual < 0 else 0.0)
        accepted = bool(np.isfinite(v) and actual > 0 and rho > options.tr_accept)
        small_step = step_inf <= options.xtol * (1 + float(np.abs(X).max()))
        entry = dict(iter=it, cost=d.value, grad_inf=grad_inf, step_inf=step_inf,
                     alpha=float(rho) if np.isfinite(rho) else -1.0, reg=mu + base, cons_inf=0.0,
                     radius=radius, time=time.perf_counter() - t0)
        _record(history, entry, X, callback)
        if grad_inf <= gtol and small_step:
            return MeanSolution(Status.CONVERGED, X, None, it, tuple(history), "gradient and step below tolerance")
        if predicted <= _rounding_level(d) and not corrected and mu == 0.0:
            return MeanSolution(Status.CONVERGED, X, None, it, tuple(history),
                                "Newton decrement below the rounding level of l")
        if rho < 0.25 or not accepted:
            radius = 0.25 * min(radius, step_norm) if step_norm > 0 else 0.25 * radius
        elif rho > 0.75 and step_norm >= 0.8 * radius:
            radius = min(2.0 * radius, options.tr_radius_max)
        if radius < options.min_step * (1 + float(np.abs(X).max())):
            if grad_inf <= gtol:
                return MeanSolution(Status.CONVERGED, X, None, it, tuple(history),
                                    "gradient below tolerance; no further decrease possible")
            return MeanSolution(Status.LINE_SEARCH_FAILED, X, None, it, tuple(history),
                                "trust region collapsed: the model predicts no decrease the function shows")
        if accepted:
            d_new = ring.derivatives(trial, period=period, noise_floor=noise_floor)
            if not _finite(d_new):
                radius *= 0.25
                continue
            X, d = trial, d_new
    return MeanSolution(Status.MAX_ITERATIONS, X, None, options.max_iter, tuple(history),
                        f"no convergence in {options.max_iter} iterations")


def _row_sum_bound(ab: np.ndarray) -> float:
    """Largest absolute row sum of the symmetric matrix in lower banded storage ``ab``."""
    A = np.abs(ab)
    rows = A.sum(axis=0)  # column sums of the lower triangle (diagonal included)
    for k in range(1, A.shape[0]):
        rows[k:] += A[k, :-k]  # row r gets |H[r, r-k]| from the lower band's column r-k
    return float(rows.max())


def _tr_step(band, ab, grad, base, radius, mu_prev, options: Options):
    """Solve the trust-region subproblem approximately: the step of ``(H + mu I) s = -g`` with
    ``|s|`` in ``[0.8, 1.25] radius`` (More-Sorensen: Newton on the secular equation
    ``1/|s(mu)| = 1/radius`` inside a bracket ``(mu_lo, mu_hi)`` that keeps the shifted matrix
    definite; a failed factorisation raises ``mu_lo``), or the unshifted Newton step when it is
    definite and fits. Returns (step, mu, corrected) or (None, mu, True)."""
    def factor(mu):
        try:
            return band.cholesky(_shifted(ab, base + mu))
        except np.linalg.LinAlgError:
            return None

    chol = factor(0.0)
    if chol is not None:
        step = -band.solve(chol, grad)
        if np.linalg.norm(step) <= 1.25 * radius:
            return step, 0.0, False
    mu_lo, mu_hi = 0.0, np.inf
    # Gershgorin: any shift above the largest absolute row sum makes the matrix definite
    cap = 2.0 * _row_sum_bound(ab) + 1.0
    mu = 0.0 if chol is not None else min(max(options.reg_min, mu_prev / 4), cap)
    best = (None, mu) if chol is None else (step, 0.0)
    if chol is None:
        chol = factor(mu)
        if chol is not None:
            step = -band.solve(chol, grad)
    for _ in range(options.tr_subproblem_iter + 40):
        if chol is None:
            if mu >= cap:
                break
            mu_lo = max(mu_lo, mu)
            mu = min(8 * mu, cap) if not np.isfinite(mu_hi) else 0.5 * (mu_lo + mu_hi)
            chol = factor(mu)
            if chol is not None:
                step = -band.solve(chol, grad)
            continue
        norm = float(np.linalg.norm(step))
        best = (step, mu)
        if 0.8 * radius <= norm <= 1.25 * radius:
            break
        if norm > radius:
            mu_lo = max(mu_lo, mu)
        else:
            mu_hi = mu
        if np.isfinite(mu_hi) and mu_hi - mu_lo <= 1e-10 * max(1.0, mu_hi):
            break  # the hard case: the bracket has closed on -lambda_min
        w = band.solve(chol, step)
        trial = mu + (norm / radius - 1.0) * norm ** 2 / float(np.sum(step * w))
        if not (mu_lo < trial < mu_hi):
            trial = 0.5 * (mu_lo + mu_hi) if np.isfinite(mu_hi) else max(2 * mu_lo, trial)
        mu = trial
        chol = factor(mu)
        if chol is not None:
            step = -band.solve(chol, grad)
    step, mu = best
    return step, mu, True  # step None: no definite shift up to the Gershgorin cap


def _newton(ring: Ring, X0, options: Options, callback, period, noise_floor) -> MeanSolution:
    if options.globalization == "trust-region":
        return _trust_region(ring, X0, options, callback, period, noise_floor)
    band = cyclic_banded(ring.N, ring.n)
    history = []
    reg = _Regularizer(options)
    t0 = time.perf_counter()
    X, d = _floor_start(ring, X0, period, noise_floor)
    if X is None:
        return d
    for it in range(1, options.max_iter + 1):
        ab = band.assemble(d.diag, d.sub)
        base = ridge_shift(ring, X, d, period, options.ridge)
        chol = shift = None
        for shift in reg.attempts(base, max(1.0, float(np.abs(ab[0]).max()))):
            try:
                chol = band.cholesky(_shifted(ab, shift))
                break
            except np.linalg.LinAlgError:
                continue
        if chol is None:
            return MeanSolution(Status.REGULARIZATION_FAILED, X, None, it - 1, tuple(history),
                                f"Hessian not made positive definite by shifts up to {options.reg_max:g} x max|diag H|")
        reg.accept(shift, base)
        corrected = reg.corrected(shift, base)
        gtol = gradient_tolerance(d, X, options.gtol)
        step = -band.solve(chol, d.grad)
        grad_inf = float(np.abs(d.grad).max())
        step_inf = float(np.abs(step).max())
        slope = float(np.sum(d.grad * step))
        # line search (Armijo backtracking)
        alpha, accepted = 1.0, False
        while alpha >= options.min_step:
            trial = X + alpha * step
            v = ring.value(trial, period, noise_floor)
            if np.isfinite(v) and v <= d.value + options.armijo * alpha * slope:
                accepted = True
                break
            alpha *= 0.5
        small_step = step_inf <= options.xtol * (1 + float(np.abs(X).max()))
        entry = dict(iter=it, cost=d.value, grad_inf=grad_inf, step_inf=step_inf,
                     alpha=alpha if accepted else 0.0, reg=shift, cons_inf=0.0,
                     time=time.perf_counter() - t0)
        _record(history, entry, X, callback)
        # Stationarity is decided here; whether it is a minimum is checked on the exact Hessian
        # by the posterior (a saddle is reported there), so a corrected H does not block it.
        if grad_inf <= gtol and small_step:
            return MeanSolution(Status.CONVERGED, X, None, it, tuple(history), "gradient and step below tolerance")
        if -slope <= _rounding_level(d) and not corrected:
            return MeanSolution(Status.CONVERGED, X, None, it, tuple(history),
                                "Newton decrement below the rounding level of l")
        if not accepted:
            if grad_inf <= gtol:
                # roundoff floor: no decrease possible and the gradient is already negligible
                return MeanSolution(Status.CONVERGED, X, None, it, tuple(history),
                                    "gradient below tolerance; no further decrease possible")
            return MeanSolution(Status.LINE_SEARCH_FAILED, X, None, it, tuple(history),
                                f"no sufficient decrease down to step {options.min_step:g}")
        d_new = ring.derivatives(trial, period=period, noise_floor=noise_floor)
        if not _finite(d_new):
            return MeanSolution(Status.NUMERICAL_ERROR, X, None, it, tuple(history),
                                "non-finite derivatives at the accepted step; last good iterate kept")
        X, d = trial, d_new
    return MeanSolution(Status.MAX_ITERATIONS, X, None, options.max_iter, tuple(history),
                        f"no convergence in {options.max_iter} iterations")


def _shifted(ab, shift):
    ab = ab.copy()
    ab[0] += shift
    return ab


# ---- exact singular noise: SQP on the per-node KKT system ---------------------------------------
def _sqp(ring: Ring, X0, options: Options, callback, period, noise_floor) -> MeanSolution:
    N, n, r = ring.N, ring.n, ring.r
    X = X0.copy()
    lam = np.zeros((N, r))
    nu = 1.0
    history = []
    reg = _Regularizer(options)
    t0 = time.perf_counter()
    log.info(_HEADER)
    d = ring.derivatives(X, lam, period)
    if not (_finite(d) and np.all(np.isfinite(d.constraints))):
        return MeanSolution(Status.NUMERICAL_ERROR, X, lam, 0, (), "non-finite value or derivatives "
                                                                       "at the initial guess")
    for it in range(1, options.max_iter + 1):
        base = ridge_shift(ring, X, d, period, options.ridge)
        fact = shift = None
        for shift in reg.attempts(base, max(1.0, float(np.abs(d.diag).max()))):
            kd, ks = kkt_blocks(d, shift)
            try:
                f = factorize(kd, ks)
            except np.linalg.LinAlgError:
                continue
            pos, neg, zero = f.inertia()
            if pos == N * n and neg == N * r and zero == 0:
                fact = f
                break
        if fact is None:
            return MeanSolution(Status.REGULARIZATION_FAILED, X, lam, it - 1, tuple(history),
                                "KKT inertia not corrected by shifts up to "
                                f"{options.reg_max:g} x max|diag H| (constraints may be dependent)")
        reg.accept(shift, base)
        gtol = gradient_tolerance(d, X, options.gtol)
        rhs = np.concatenate([-d.grad, -d.constraints], axis=1)
        sol = fact.solve(rhs)
        step, lam_new = sol[:, :n], sol[:, n:]
        grad_L = lagrangian_gradient(d, lam)
        grad_inf = float(np.abs(grad_L).max())
        cons_l1 = float(np.abs(d.constraints).sum())
        cons_inf = float(np.abs(d.constraints).max())
        step_inf = float(np.abs(step).max())
        nu = max(nu, 1.1 * float(np.abs(lam_new).max()))
        merit = d.value + nu * cons_l1
        slope = float(np.sum(d.grad * step)) - nu * cons_l1
        alpha, accepted = 1.0, False
        while alpha >= options.min_step:
            trial = X + alpha * step
            v = ring.value(trial, period, noise_floor) + nu * float(np.abs(ring.constraints(trial, period)).sum())
            if np.isfinite(v) and v <= merit + options.armijo * alpha * min(slope, 0.0):
                accepted = True
                break
            alpha *= 0.5
        small_step = step_inf <= options.xtol * (1 + float(np.abs(X).max()))
        entry = dict(iter=it, cost=d.value, grad_inf=grad_inf, step_inf=step_inf,
                     alpha=alpha if accepted else 0.0, reg=shift, cons_inf=cons_inf,
                     time=time.perf_counter() - t0)
        _record(history, entry, X, callback)
        kkt_ok = grad_inf <= gtol and cons_inf <= gtol
        if kkt_ok and (small_step or -slope <= _rounding_level(d)):
            return MeanSolution(Status.CONVERGED, X, lam, it, tuple(history), "KKT conditions satisfied")
        if not accepted:
            if grad_inf <= gtol and cons_inf <= gtol:
                return MeanSolution(Status.CONVERGED, X, lam, it, tuple(history),
                                    "KKT conditions satisfied; no further decrease possible")
            return MeanSolution(Status.LINE_SEARCH_FAILED, X, lam, it, tuple(history),
                                f"no sufficient decrease of the merit function down to step {options.min_step:g}")
        lam_trial = lam + alpha * (lam_new - lam)
        d_new = ring.derivatives(trial, lam_trial, period)
        if not (_finite(d_new) and np.all(np.isfinite(d_new.constraints))):
            return MeanSolution(Status.NUMERICAL_ERROR, X, lam, it, tuple(history),
                                "non-finite derivatives at the accepted step; last good iterate kept")
        X, lam, d = trial, lam_trial, d_new
    return MeanSolution(Status.MAX_ITERATIONS, X, lam, options.max_iter, tuple(history),
                        f"no convergence in {options.max_iter} iterations")
