r"""Block LDL^T factorization and selected inversion of symmetric block-cyclic-tridiagonal matrices.

The Newton Hessian of the ring's negative log-likelihood (and the KKT matrix of its
equality-constrained variant, reordered per node) couples each node only to its two neighbours
on the ring. Its inverse is dense, but the posterior covariance needs only the blocks on that
pattern: ``Z[i, i]`` (the marginal covariances) and ``Z[i+1, i]`` (the pairwise ones that give
the feedback law). This module computes them in O(N k^3) time and O(N k^2) memory.

Data layout (shared with the rest of the package): a symmetric matrix ``A`` of N x N blocks of
size k x k (N >= 3) is stored as

* ``diag`` (N, k, k): ``diag[i] = A[i, i]`` (symmetric blocks),
* ``sub`` (N, k, k): ``sub[i] = A[(i+1) % N, i]``; ``sub[N-1] = A[0, N-1]`` closes the ring and
  ``A[i, i+1] = sub[i].T``. ``sub[N-1] = 0`` is an open chain (plain block tridiagonal).

``A`` may be SPD or symmetric indefinite (a KKT matrix whose diagonal blocks are saddle-point
blocks with zeros on the diagonal), so the pivot blocks are factorized with LU with partial
pivoting *inside* each block; there is no pivoting *between* blocks.

Factorization (arrowhead ordering). Node 0 is treated as a border and eliminated last: the
elimination order is 1, 2, ..., N-1, 0. Eliminating node j (1 <= j <= N-2) touches only node j+1
and node 0, so the only fill is in node 0's row. With ``S_j`` the current (Schur-complemented)
diagonal block of node j and ``C_j`` the current coupling ``A'[0, j]``::

    D_j      = S_j                                 S_1 = A[1,1],  C_1 = A[0,1] = sub[0]^T
    L[j+1,j] = sub[j] D_j^{-1}                     (sub-diagonal, j = 1..N-2)
    L[0, j]  = C_j D_j^{-1}                        (border,       j = 1..N-1)
    S_{j+1}  = A[j+1,j+1] - L[j+1,j] sub[j]^T
    C_{j+1}  = A[0,j+1]   - L[0,j] sub[j]^T        (A[0,j+1] = 0 except A[0,N-1] = sub[N-1])
    S_0     -= L[0,j] C_j^T                        and finally D_0 = S_0.

At the last chain node N-1 the sub-diagonal neighbour *is* node 0, so that column of L has only
its border block. Then ``P A P^T = L D L^T`` with ``D = blockdiag(D_j)``, and by Sylvester's law of
inertia the eigenvalue signs of ``A`` are those of the symmetric blocks ``D_j``.

Selected inversion (Takahashi et al., 1973). ``Z = A^{-1}``, permuted to elimination order,
satisfies ``Z = D^{-1} L^{-1} + (I - L^T) Z``; since ``L^{-1}`` is unit lower triangular, the
blocks of Z on L's pattern (plus the diagonal) close under this recursion when it is run
backwards in the elimination order. With ``s(j)`` the later nodes coupled to j (``{j+1, 0}``;
``{0}`` for j = N-1)::

    Z[0, 0] = D_0^{-1}
    Z[i, j] = - sum_{m in s(j)} Z[i, m] L[m, j]            for i in s(j)
    Z[j, j] = D_j^{-1} - sum_{m in s(j)} L[m, j]^T Z[m, j]

which yields ``Z[j, j]``, ``Z[j+1, j]`` and ``Z[0, j]`` for every j -- the ring's corner
``Z[0, N-1]`` and ``Z[1, 0] = Z[0, 1]^T`` among them.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from scipy.linalg import get_lapack_funcs

from ..errors import InputError
from .threads import single_blas_thread

__all__ = ["BlockLDL", "check_blocks", "dense_from_blocks", "factorize", "selected_inverse"]

# The LAPACK routines behind scipy.linalg.lu_factor / lu_solve, called directly: the wrappers'
# argument handling costs 5-10 us a call, more than the 2x2 factorization itself. The (lu, piv)
# pairs they produce are exactly lu_factor's output (0-based pivots), usable with lu_solve.
_getrf, _getrs = get_lapack_funcs(("getrf", "getrs"), dtype=np.float64)

# Asymmetry of the diagonal blocks above this (relative to the largest entry) is taken as a
# layout error rather than rounding.
_SYMMETRY_RTOL = 1e-8

def _float_array(field: str, value: Any) -> np.ndarray:
    if np.iscomplexobj(value):
        raise InputError(field, "complex blocks are not supported; pass real float arrays")
    try:
        return np.array(value, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise InputError(field, f"not convertible to a float array ({exc})") from None


def check_blocks(diag: Any, sub: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate a block-cyclic-tridiagonal matrix and return float64 copies ``(diag, sub)``.

    ``diag`` and ``sub`` must both have shape (N, k, k) with N >= 3 and k >= 1, finite entries, and
    symmetric ``diag`` blocks (up to rounding: the returned copy is exactly symmetrized).
    Raises :class:`~periodic_ocp.errors.InputError` with ``field`` ``'diag'`` or ``'sub'``.
    """
    d = _float_array("diag", diag)
    s = _float_array("sub", sub)
    if d.ndim != 3:
        raise InputError("diag", f"expected a 3-D array of shape (N, k, k), got shape {d.shape}")
    n, k, k2 = d.shape
    if k != k2:
        raise InputError("diag", f"blocks must be square (N, k, k), got shape {d.shape}")
    if k < 1:
        raise InputError("diag", f"block size k must be >= 1, got shape {d.shape}")
    if n < 3:
        raise InputError("diag", f"need N >= 3 nodes on the ring, got N = {n}; "
                                 "assemble small systems densely")
    if s.shape != d.shape:
        raise InputError("sub", f"shape {s.shape} must equal diag's shape {d.shape}")
    for field, arr in (("diag", d), ("sub", s)):
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise InputError(field, f"block {i} has non-finite entries (NaN or inf)")
    asym = np.abs(d - d.transpose(0, 2, 1)).max(axis=(1, 2))
    scale = float(np.abs(d).max())
    if asym.max() > _SYMMETRY_RTOL * scale:
        i = int(np.argmax(asym))
        raise InputError("diag", f"block {i} is not symmetric (max |D - D^T| = {asym[i]:.3g}); "
                                 "diag[i] must be the symmetric block A[i, i]")
    d = 0.5 * (d + d.transpose(0, 2, 1))
    return d, s


def dense_from_blocks(diag: Any, sub: Any) -> np.ndarray:
    """The dense (N k, N k) matrix of ``(diag, sub)`` -- for tests and small problems only."""
    d, s = check_blocks(diag, sub)
    n, k, _ = d.shape
    a = np.zeros((n * k, n * k))
    for i in range(n):
        j = (i + 1) % n
        a[i * k:(i + 1) * k, i * k:(i + 1) * k] = d[i]
        a[j * k:(j + 1) * k, i * k:(i + 1) * k] = s[i]
        a[i * k:(i + 1) * k, j * k:(j + 1) * k] = s[i].T
    return a


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True)
class BlockLDL:
    """Block LDL^T factorization ``P A P^T = L D L^T`` in elimination order 1, ..., N-1, 0.

    Fields (all read-only arrays; node indices are the original ring indices):
        D: (N, k, k) symmetric pivot blocks, ``D[j]`` for node j (``D[0]`` is eliminated last).
        lu: (N, k, k), piv: (N, k) -- ``(lu[j], piv[j])`` is ``scipy.linalg.lu_factor(D[j])``.
        L_sub: (N-2, k, k), ``L_sub[j-1] = L[j+1, j]`` for j = 1..N-2.
        L_border: (N-1, k, k), ``L_border[j-1] = L[0, j]`` for j = 1..N-1 (includes the fill).
    """

    D: np.ndarray
    lu: np.ndarray
    piv: np.ndarray
    L_sub: np.ndarray
    L_border: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.D.shape[0]

    @property
    def block_size(self) -> int:
        return self.D.shape[1]

    @property
    def is_singular(self) -> bool:
        """True when the last pivot block ``D[0]`` is exactly singular (a zero pivot in its LU).

        Only ``D[0]`` can be: a singular earlier pivot stops :func:`factorize`. A singular
        factorization still gives :meth:`inertia` and :meth:`logdet_abs` (``-inf``), but
        :meth:`solve` and :func:`selected_inverse` refuse it.
        """
        return bool(np.any(np.diagonal(self.lu[0]) == 0.0))

    def _require_nonsingular(self) -> None:
        if self.is_singular:
            raise np.linalg.LinAlgError("the matrix is singular (its last pivot block D[0] is)")

    def solve(self, rhs: Any, *, single_thread: bool = True) -> np.ndarray:
        """Solve ``A y = rhs`` for ``rhs`` of shape (N, k) or (N, k, p); returns the same shape."""
        n, k = self.n_nodes, self.block_size
        b = _float_array("rhs", rhs)
        if b.ndim not in (2, 3) or b.shape[:2] != (n, k):
            raise InputError("rhs", f"expected shape ({n}, {k}) or ({n}, {k}, p), got {b.shape}")
        if not np.all(np.isfinite(b)):
            raise InputError("rhs", "has non-finite entries (NaN or inf)")
        self._require_nonsingular()
        vector = b.ndim == 2
        w = b[:, :, None] if vector else b  # b is our own copy: overwritten in place
        L_sub, L_border, lu, piv = self.L_sub, self.L_border, self.lu, self.piv
        with single_blas_thread(single_thread):
            # Forward substitution with L: the chain recurrence, then node 0 collects the border.
            for j in range(2, n):
                w[j] -= L_sub[j - 2] @ w[j - 1]
            w[0] -= np.einsum("jab,jbp->ap", L_border, w[1:])
            for j in range(n):
                w[j] = _getrs(lu[j], piv[j], w[j])[0]
            # Back substitution with L^T: node 0 is final first; its border term is one batch.
            w[1:] -= np.einsum("jba,bp->jap", L_border, w[0])
            for j in range(n - 2, 0, -1):
                w[j] -= L_sub[j - 1].T @ w[j + 1]
        return w[:, :, 0] if vector else w

    def inertia(self, rtol: float | None = None) -> tuple[int, int, int]:
        """``(n_positive, n_negative, n_zero)`` eigenvalue counts of A (Sylvester's law on D).

        An eigenvalue of a pivot block counts as zero when ``|lam| <= rtol * ||D_j||_2``;
        ``rtol`` defaults to ``100 * k * eps`` (about ``2e-14 k``), the rounding level of the
        Schur complements. Raise it to treat nearly singular directions as zero. Exactly
        singular directions are counted reliably; for a *nearly* singular A the counts are those
        of a nearby matrix (backward error ~ eps ||A|| times the elimination's growth), and a
        tiny eigenvalue of A can show up as a non-tiny one of some D_j when L is ill-conditioned.
        """
        if rtol is None:
            rtol = 100.0 * self.block_size * np.finfo(np.float64).eps
        lam = np.linalg.eigvalsh(self.D)  # batched over all N blocks, ascending per block
        tol = rtol * np.abs(lam).max(axis=1, keepdims=True)
        n_pos = int(np.count_nonzero(lam > tol))
        n_neg = int(np.count_nonzero(lam < -tol))
        return n_pos, n_neg, lam.size - n_pos - n_neg

    def logdet_abs(self) -> float:
        """``log |det A|`` (``-inf`` when singular), from the LU diagonals of the pivot blocks."""
        u = np.abs(np.diagonal(self.lu, axis1=1, axis2=2))
        with np.errstate(divide="ignore"):
            return float(np.log(u).sum())


def factorize(diag: Any, sub: Any, *, single_thread: bool = True) -> BlockLDL:
    """Block LDL^T factorization of the block-cyclic-tridiagonal matrix ``(diag, sub)``.

    ``diag``, ``sub``: (N, k, k), layout as in the module docstring. O(N k^3) time.
    ``single_thread``: limit BLAS to one thread during the loop (faster for small blocks).
    Raises :class:`numpy.linalg.LinAlgError` if a pivot block D_j, j = 1..N-1, is exactly
    singular (no pivoting between blocks can route around it); a singular last pivot ``D[0]`` is
    allowed (see :attr:`BlockLDL.is_singular`).
    """
    d, s = check_blocks(diag, sub)
    n, k, _ = d.shape
    D = np.empty((n, k, k))
    LU = np.empty((n, k, k))
    PIV = np.empty((n, k), dtype=np.int32)
    L_sub = np.empty((n - 2, k, k))
    L_border = np.empty((n - 1, k, k))
    S = d[1].copy()         # current diagonal block of node j
    C = s[0].T.copy()       # current coupling A'[0, j], fill included
    S0 = d[0].copy()        # node 0's diagonal block, collecting every elimination's update
    with single_blas_thread(single_thread):
        for j in range(1, n):
            S = 0.5 * (S + S.T)  # keep D exactly symmetric, so eigvalsh/Sylvester apply
            lu, piv, info = _getrf(S)
            if info > 0:
                raise np.linalg.LinAlgError(
                    f"pivot block of node {j} is singular; block LDL^T without pivoting between "
                    "blocks cannot continue (perturb or regularize the matrix)")
            D[j], LU[j], PIV[j] = S, lu, piv
            last = j == n - 1
            # One solve for both couplings: D_j^{-1} [C_j^T, sub[j]^T] (D_j symmetric).
            rhs = C.T if last else np.concatenate((C.T, s[j].T), axis=1)
            X = _getrs(lu, piv, rhs)[0].T
            Lb = X[:k]
            L_border[j - 1] = Lb
            S0 -= Lb @ C.T
            if not last:
                Ls = X[k:]
                L_sub[j - 1] = Ls
                S = d[j + 1] - Ls @ s[j].T
                C = -(Lb @ s[j].T)
                if j + 1 == n - 1:
                    C += s[n - 1]  # the corner A[0, N-1] meets the fill at the last chain node
        S0 = 0.5 * (S0 + S0.T)
        lu, piv, _ = _getrf(S0)  # a singular D_0 is recorded, not an error (inertia still works)
        D[0], LU[0], PIV[0] = S0, lu, piv
    return BlockLDL(D=_readonly(D), lu=_readonly(LU), piv=_readonly(PIV),
                    L_sub=_readonly(L_sub), L_border=_readonly(L_border))


def selected_inverse(diag: Any, sub: Any, factor: BlockLDL | None = None, *,
                     single_thread: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of ``Z = A^{-1}`` on A's pattern: ``(S_diag, S_sub)``, each (N, k, k).

    ``S_diag[i] = Z[i, i]`` (symmetric) and ``S_sub[i] = Z[(i+1) % N, i]`` -- the same layout as
    ``(diag, sub)``, so ``S_sub[N-1] = Z[0, N-1]``. ``factor`` reuses a :func:`factorize` result of
    the same matrix (only its shape is checked against ``diag``). O(N k^3) time, O(N k^2) memory.
    Raises :class:`numpy.linalg.LinAlgError` if A is singular.
    """
    if factor is None:
        factor = factorize(diag, sub, single_thread=single_thread)
    else:
        d, _ = check_blocks(diag, sub)
        if d.shape != factor.D.shape:
            raise InputError("factor", f"factor is of shape {factor.D.shape}, matrix {d.shape}")
    factor._require_nonsingular()
    n, k = factor.n_nodes, factor.block_size
    L_sub, L_border, lu, piv = factor.L_sub, factor.L_border, factor.lu, factor.piv
    eye = np.eye(k)
    S_diag = np.empty((n, k, k))
    S_sub = np.empty((n, k, k))
    with single_blas_thread(single_thread):
        # D_j^{-1} is formed explicitly only as the leading term of the output block Z[j, j].
        Z00 = _getrs(lu[0], piv[0], eye)[0]
        Z00 = 0.5 * (Z00 + Z00.T)
        # j = N-1: its only later neighbour is node 0 (sub-diagonal and border coincide).
        Lb = L_border[n - 2]
        Z0j = -(Z00 @ Lb)
        Zjj = _getrs(lu[n - 1], piv[n - 1], eye)[0] - Lb.T @ Z0j
        Zjj = 0.5 * (Zjj + Zjj.T)
        S_diag[n - 1], S_sub[n - 1] = Zjj, Z0j
        for j in range(n - 2, 0, -1):
            Ls, Lb = L_sub[j - 1], L_border[j - 1]
            Znn, Z0n = Zjj, Z0j  # Z[j+1, j+1] and Z[0, j+1] from the previous step
            Znj = -(Znn @ Ls + Z0n.T @ Lb)
            Z0j = -(Z0n @ Ls + Z00 @ Lb)
            Zjj = _getrs(lu[j], piv[j], eye)[0] - Ls.T @ Znj - Lb.T @ Z0j
            Zjj = 0.5 * (Zjj + Zjj.T)
            S_diag[j], S_sub[j] = Zjj, Znj
    S_diag[0] = Z00
    S_sub[0] = Z0j.T  # Z[1, 0] = Z[0, 1]^T
    return S_diag, S_sub
