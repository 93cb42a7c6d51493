"""The ring's KKT system and Hessian shifts, shared by the Newton back end and the posterior stage.

The derivatives ``d`` are a :class:`~periodic_ocp.ring.likelihood.RingDerivatives` at N nodes of n states
with r constraints per edge (exact singular-noise mode): ``grad`` (N, n), ``diag`` and ``sub``
(N, n, n) the block-cyclic Hessian, ``constraints`` (N, r), ``jac_self`` and ``jac_next``
(N, r, n) the constraint Jacobians ``dc_i/dx_i`` and ``dc_i/dx_{i+1}``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .blocks import dense_from_blocks

if TYPE_CHECKING:  # annotations only: the ring sits above this layer
    from ..ring.likelihood import Ring, RingDerivatives


def kkt_blocks(d: RingDerivatives, shift: float = 0.0):
    """Block-cyclic KKT matrix of the ring in per-node order ``z_i = (x_i, lam_i)``.

    Returns ``diag (N, n+r, n+r)``, ``sub (N, n+r, n+r)`` with the layout of
    :mod:`periodic_ocp.linalg.blocks`: ``diag[i] = [[W_ii + shift I, A_i^T], [A_i, 0]]`` with
    ``A_i = dc_i/dx_i``, and ``sub[i] = K[z_{i+1}, z_i] = [[W_{i+1,i}, B_i^T], [0, 0]]`` with
    ``B_i = dc_i/dx_{i+1}`` (c_i couples x_i and x_{i+1} only, so the KKT matrix stays block-cyclic).
    """
    N, n = d.grad.shape
    r = d.constraints.shape[1]
    k = n + r
    diag = np.zeros((N, k, k))
    sub = np.zeros((N, k, k))
    diag[:, :n, :n] = d.diag + shift * np.eye(n)
    diag[:, n:, :n] = d.jac_self
    diag[:, :n, n:] = d.jac_self.transpose(0, 2, 1)
    sub[:, :n, :n] = d.sub
    sub[:, :n, n:] = d.jac_next.transpose(0, 2, 1)
    return diag, sub


def lagrangian_gradient(d: RingDerivatives, lam: np.ndarray) -> np.ndarray:
    """``grad l + J^T lam`` per node: (N, n), for multipliers lam (N, r)."""
    jt_self = np.einsum("irn,ir->in", d.jac_self, lam)
    jt_next = np.einsum("irn,ir->in", d.jac_next, lam)
    return d.grad + jt_self + np.roll(jt_next, 1, axis=0)


def reduced_hessian_min_eig(d, shift: float = 0.0) -> float:
    """Smallest eigenvalue of ``Z^T (W + shift I) Z``, Z an orthonormal basis of the null space of
    the ring's constraint Jacobian (N r, N n): the second-order test of a constrained minimum, done
    densely (O((N n)^3)) with an SVD, which is reliable where the block LDL^T of the KKT matrix is
    not."""
    N, n = d.grad.shape
    r = d.constraints.shape[1]
    W = dense_from_blocks(d.diag, d.sub) + shift * np.eye(N * n)
    A = np.zeros((N * r, N * n))
    for i in range(N):
        j = (i + 1) % N
        A[i * r:(i + 1) * r, i * n:(i + 1) * n] += d.jac_self[i]
        A[i * r:(i + 1) * r, j * n:(j + 1) * n] += d.jac_next[i]
    _, sv, Vt = np.linalg.svd(A)
    rank = int(np.sum(sv > sv.max() * max(A.shape) * np.finfo(float).eps))
    Z = Vt[rank:].T
    if Z.shape[1] == 0:
        return float("inf")
    return float(np.linalg.eigvalsh(Z.T @ W @ Z)[0])


def ridge_shift(ring: Ring, X: np.ndarray, d: RingDerivatives, period, ridge: float) -> float:
    """The diagonal shift that pins the ring's phase direction (method notes 5), at means X (N, n).

    Sliding the cycle along itself changes l only by an exponentially small amount (a sum over
    a smooth periodic cycle is spectrally insensitive to a shift), so H has an eigenvalue that is
    zero up to that amount and to rounding, of either sign. The shift is ``ridge`` times the
    curvature of the control cost, ``1 / (h sigma^2 lambda_min(B^T B))`` (the physical scale of
    the Hessian), but at least ``1000 k eps max|diag H|`` (k the block size, n + r with exact
    singular noise), above both the rounding level of a stiff noise floor and the zero tolerance
    of the pivots' inertia count. It acts as a weak Gaussian prior on the states (the paper's
    optional leaf prior).
    """
    h = (ring.period if period is None else period) / ring.N
    B = ring.problem.eval_noise(X)
    lam_min = np.linalg.eigvalsh(np.einsum("rnm,rnk->rmk", B, B))[:, 0].min()
    physical = 1.0 / (h * ring.problem.sigma ** 2 * max(lam_min, 1e-300))
    k = ring.n + ring.r
    return max(ridge * physical, 1e3 * k * np.finfo(float).eps * float(np.abs(d.diag).max()))
