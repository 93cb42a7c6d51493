"""The posterior stage of ``solve``: at a converged mean, the ridge, the check that it is a
minimum, and the selected inversion of the precision.

One block LDL^T (:mod:`periodic_ocp.linalg.blocks`) of the precision -- the KKT matrix in the
exact singular-noise mode -- gives both the definiteness check, by its pivots' inertia, and the
selected inverse: the marginal covariances ``S_i = cov(x_i)`` and the pairwise ones
``C_i = cov(x_{i+1}, x_i)`` that the gains stage conditions on. A stationary point whose
inertia is wrong is a saddle and has no posterior; in the exact mode, where the block LDL^T of a
badly conditioned KKT matrix can miscount, a dense check of the reduced Hessian (up to
:data:`DENSE_CHECK_MAX` states) tells a saddle from an unreliable factorization.
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Union

import numpy as np

from ..linalg.blocks import factorize, selected_inverse
from ..linalg.kkt import kkt_blocks, reduced_hessian_min_eig, ridge_shift
from ..linalg.threads import single_blas_thread
from ..options import Options
from ..results.status import Status
from ..ring.likelihood import Ring, RingDerivatives

DENSE_CHECK_MAX = 4000  # states up to which the exact mode's minimum check may go dense


@dataclasses.dataclass(frozen=True)
class Posterior:
    """The Gaussian posterior at a converged mean of N nodes of n states.

    cov: (N, n, n) marginal covariances ``S_i``. cov_next: (N, n, n) ``cov(x_{i+1}, x_i)`` (the
    last one ``cov(x_0, x_{N-1})``, across the closure). blocks: the factorized precision
    ``(diag, sub)``, each (N, k, k) with k = n, or n + r for the KKT matrix of the exact
    singular-noise mode (layout of :mod:`periodic_ocp.linalg.blocks`). shift: the ridge added to
    its state diagonal (:func:`~periodic_ocp.linalg.kkt.ridge_shift`).
    """

    cov: np.ndarray
    cov_next: np.ndarray
    blocks: tuple
    shift: float


@dataclasses.dataclass(frozen=True)
class PosteriorFailure:
    """Why a stationary point has no posterior: ``SADDLE_POINT`` or ``POSTERIOR_FAILED``."""

    status: Status
    message: str


def compute_posterior(ring: Ring, X: np.ndarray, lam: Optional[np.ndarray], period: float,
                      options: Options) -> Union[Posterior, PosteriorFailure]:
    """The posterior at a converged mean X (N, n) with multipliers lam (N, r) (exact
    singular-noise mode; None otherwise), after checking that it is a minimum."""
    n = ring.n
    with single_blas_thread():
        blocks, fact, shift, failure = check_minimum(ring, X, lam, period, options)
        if failure is not None:
            return failure
        Sk, Ck = selected_inverse(*blocks, fact)
    return Posterior(cov=Sk[:, :n, :n], cov_next=Ck[:, :n, :n], blocks=blocks, shift=shift)


def check_minimum(ring: Ring, X: np.ndarray, lam: Optional[np.ndarray], period: float,
                  options: Options) -> tuple:
    """The posterior's test that X (N, n) is a minimum: the inertia of the exact Hessian (or of
    the KKT matrix) with the ridge, one derivative evaluation and one block LDL^T. Returns
    ``(blocks, factorization, shift, failure)``, ``failure`` None at a minimum, else the
    :func:`not_a_minimum` failure (the factorization then None where it broke down). Call it
    under :func:`~periodic_ocp.linalg.threads.single_blas_thread`, as the factorization wants."""
    N, n, r = ring.N, ring.n, ring.r
    d = ring.derivatives(X, lam, period, exact_hessian=True)
    shift = ridge_shift(ring, X, d, period, options.ridge)
    blocks = kkt_blocks(d, shift) if ring.exact_constraints else (d.diag + shift * np.eye(n), d.sub)
    try:
        fact = factorize(*blocks)
        inertia = fact.inertia()
    except np.linalg.LinAlgError:
        fact, inertia = None, None
    failure = None if inertia == (N * n, N * r, 0) else not_a_minimum(ring, d, shift, inertia)
    return blocks, fact, shift, failure


def not_a_minimum(ring: Ring, d: RingDerivatives, shift: float, inertia) -> PosteriorFailure:
    """The failure for a precision whose inertia is not ``(N n, N r, 0)`` (``inertia`` None: its
    factorization broke down). In the exact mode the reduced Hessian, checked densely when the
    ring is small enough, tells a saddle from a minimum the block LDL^T cannot factor reliably."""
    N, n, r = ring.N, ring.n, ring.r
    if not ring.exact_constraints:
        return PosteriorFailure(Status.SADDLE_POINT, (
            "stationary point with an indefinite Hessian: a saddle, not a posterior mode; "
            "try another initial guess or continuation"))
    lam_min = reduced_hessian_min_eig(d, shift) if N * n <= DENSE_CHECK_MAX else None
    if lam_min is not None and lam_min > 0:
        return PosteriorFailure(Status.POSTERIOR_FAILED, (
            f"a minimum (the reduced Hessian, checked densely, is positive definite: smallest "
            f"eigenvalue {lam_min:.3g}), but the block LDL^T of the KKT matrix is unreliable at "
            f"this conditioning (inertia {inertia} instead of {(N * n, N * r, 0)}): no covariance; "
            "solve again from these means with singular_noise='floor' for the posterior"))
    detail = (f"smallest reduced-Hessian eigenvalue {lam_min:.3g}" if lam_min is not None
              else "too large for the dense check")
    message = (f"KKT inertia {inertia} instead of {(N * n, N * r, 0)} ({detail}): the reduced "
               "Hessian is not positive definite (a saddle on the constraint manifold)")
    if lam_min is None:
        return PosteriorFailure(Status.POSTERIOR_FAILED, message.replace(
            "the reduced Hessian is not positive definite (a saddle on the constraint manifold)",
            "inconclusive: the block LDL^T may be unreliable here; no covariance"))
    return PosteriorFailure(Status.SADDLE_POINT, message)
