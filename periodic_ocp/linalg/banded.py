"""A block-cyclic-tridiagonal matrix as a banded one, for LAPACK's banded Cholesky.

Ordering the ring's nodes as 0, N-1, 1, N-2, 2, ... puts every pair of ring neighbours (the corner
pair 0, N-1 included) at most two positions apart, so the block-cyclic matrix becomes banded with
``3 k - 1`` sub-diagonals. ``scipy.linalg.cholesky_banded`` then factors it in one LAPACK call,
O(N k^3), and says when the matrix is not positive definite, which the Newton loop needs for its
inertia correction. The index arrays are built once per (N, k).
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg as sla


@functools.lru_cache(maxsize=32)
def cyclic_banded(N: int, k: int) -> "CyclicBanded":
    """A shared :class:`CyclicBanded` for (N, k): its index arrays are built once."""
    return CyclicBanded(N, k)


class CyclicBanded:
    """Scatter block-cyclic blocks ``diag (N, k, k)``, ``sub (N, k, k)`` into lower banded storage."""

    def __init__(self, N: int, k: int):
        self.N, self.k = N, k
        order = np.empty(N, dtype=int)  # order[p] = node at position p
        order[0::2] = np.arange((N + 1) // 2)
        order[1::2] = N - 1 - np.arange(N // 2)
        pos = np.empty(N, dtype=int)
        pos[order] = np.arange(N)
        self.order, self.pos = order, pos
        # scalar index of (node, component) in the permuted vector
        self.perm = (pos[:, None] * k + np.arange(k)[None, :]).reshape(-1)  # (N k,) node-major -> permuted
        a, b = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        # diagonal blocks: lower triangle of each block
        low = a >= b
        rows_d = (pos[:, None, None] * k + a[None]) [:, low]
        cols_d = (pos[:, None, None] * k + b[None]) [:, low]
        self._diag_mask = np.broadcast_to(low, (N, k, k))
        # sub[i] = H[i+1, i]: row block i+1, column block i; store whichever half is lower
        nxt = (np.arange(N) + 1) % N
        rows_s = pos[nxt][:, None, None] * k + a[None]
        cols_s = pos[:, None, None] * k + b[None]
        swap = rows_s < cols_s
        r_s = np.where(swap, cols_s, rows_s)
        c_s = np.where(swap, rows_s, cols_s)
        rows = np.concatenate([rows_d.ravel(), r_s.ravel()])
        cols = np.concatenate([cols_d.ravel(), c_s.ravel()])
        self.bandwidth = int((rows - cols).max())
        self._ab_index = ((rows - cols), cols)
        self.shape = (self.bandwidth + 1, N * k)

    def assemble(self, diag: np.ndarray, sub: np.ndarray, shift: float = 0.0) -> np.ndarray:
        """Lower banded storage ``ab`` of the matrix (plus ``shift * I``)."""
        ab = np.zeros(self.shape)
        vals = np.concatenate([diag[self._diag_mask], sub.reshape(-1)])
        ab[self._ab_index] = vals
        if shift:
            ab[0] += shift
        return ab

    def cholesky(self, ab: np.ndarray):
        """Cholesky factor of banded ``ab``; raises ``numpy.linalg.LinAlgError`` if not SPD."""
        return sla.cholesky_banded(ab, lower=True, check_finite=False)

    def solve(self, chol: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve with a factor from :meth:`cholesky`; ``rhs`` (N, k) node-major -> (N, k)."""
        b = np.empty(self.N * self.k)
        b[self.perm] = rhs.reshape(-1)
        y = sla.cho_solve_banded((chol, True), b, check_finite=False)
        return y[self.perm].reshape(self.N, self.k)
