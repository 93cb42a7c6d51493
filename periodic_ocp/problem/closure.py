"""The algebra of the ring's closure ``T(x) = P x + c``.

A ring of N nodes closes with ``x_N = P x_0 + c``: the identity for a plain periodic orbit, a
shift for a rotor's turn (``c`` a multiple of 2 pi in the angle), a mirror for a gait whose next
step is the same with the legs swapped. Node ``r + kN`` (any integer k) is then ``T^k(xbar_r)``.
Everything that continues the ring through its closure goes through this module: the powers of
T, its order, the successor stacking of the nodes, the copies of the means over the orbit (and
the cycle at any phase along it), and the unfolding of the per-node feedback law over the orbit.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from ..errors import InputError
from .winding import wrap


def affine_power(P: np.ndarray, c: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, b)`` with ``T^k(x) = A x + b`` for the closure ``T(x) = P x + c`` (any integer k).

    P (n, n), c (n,) -> A (n, n), b (n,); a negative k uses ``T^-1(x) = P^-1 x - P^-1 c``.
    """
    n = P.shape[0]
    if k < 0:
        P_inv = np.linalg.inv(P)
        P, c, k = P_inv, -P_inv @ c, -k
    A, b = np.eye(n), np.zeros(n)
    for _ in range(k):
        A, b = P @ A, P @ b + c
    return A, b


def linear_power(P: np.ndarray, k: int) -> np.ndarray:
    """``P^k`` (n, n) for any integer k: the linear part of ``T^k`` (:func:`affine_power`), or of
    the controls' closure map ``u -> Q u``."""
    return affine_power(P, np.zeros(P.shape[0]), k)[0]


def control_map(P: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Q (m, m), the closure's action on the controls: ``P B = B Q`` (least squares) for the
    noise matrix B (n, m) at a state of the cycle. Copy k of a node's control is ``Q^k u``."""
    return np.linalg.lstsq(B, P @ B, rcond=None)[0]


def closure_order(P: np.ndarray, c: np.ndarray, max_order: int = 8, turns=None) -> int:
    """Smallest k <= max_order with ``T^k = id`` for ``T(x) = P x + c``; raises InputError if none.

    P (n, n), c (n,); turns (n,): each winding coordinate's turn, 0 elsewhere
    (:mod:`periodic_ocp.problem.winding`), along which ``T^k`` need only return modulo the turn. The
    identity has order 1, a mirror (``P^2 = I``, ``P c = -c``) order 2, a rotor's whole turn on a
    winding angle order 1.
    """
    n = P.shape[0]
    turns = np.zeros(n) if turns is None else np.asarray(turns, dtype=float)
    A, b = np.eye(n), np.zeros(n)
    scale = 1.0 + np.abs(c).max()
    for k in range(1, max_order + 1):
        A, b = P @ A, P @ b + c
        if np.allclose(A, np.eye(n), atol=1e-12) and np.abs(wrap(b, turns)).max() <= 1e-12 * scale:
            return k
    raise InputError("closure_P", f"the closure map x -> P x + c is not periodic of order <= {max_order}: "
                                  "a time-invariant law cannot be unfolded over it")


def successors(X: np.ndarray, P: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The successor of each node, ``x_{i+1}``, with ``x_N = P x_0 + c``: X (N, n) -> (N, n)."""
    Xn = np.empty_like(X)
    Xn[:-1] = X[1:]
    Xn[-1] = P @ X[0] + c
    return Xn


def predecessors(X: np.ndarray, P: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The predecessor of each node, ``x_{i-1}``, with ``x_{-1} = P^-1 (x_{N-1} - c)``: X (N, n) -> (N, n)."""
    return np.vstack([np.linalg.solve(P, X[-1] - c), X[:-1]])


def copies(means: np.ndarray, P: np.ndarray, c: np.ndarray, ks: Iterable[int]) -> dict:
    """Copy k of the means, ``T^k(xbar_i)``, for each k of ``ks``: {k: (N, n)}; means (N, n)."""
    return {k: (lambda Ab: means @ Ab[0].T + Ab[1])(affine_power(P, c, k)) for k in ks}


def cycle_at(means: np.ndarray, P: np.ndarray, c: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The ring's cycle at fractional node phases ``phi`` (K,): means (N, n) -> (K, n), linear
    between nodes.

    Node ``r + kN`` (any integer k) is ``T^k(xbar_r)`` with the closure ``T(x) = P x + c``: phases
    past one ring continue into the closure's copies (a mirrored gait's next step, a rotor's next
    turn).
    """
    N = means.shape[0]
    phi = np.asarray(phi, dtype=float)
    i = np.floor(phi).astype(int)
    f = (phi - i)[:, None]
    j = np.concatenate([i, i + 1])
    k, r = np.divmod(j, N)
    by_copy = copies(means, P, c, np.unique(k))
    pts = np.array([by_copy[kk][rr] for kk, rr in zip(k, r)])
    return (1 - f) * pts[: len(i)] + f * pts[len(i):]


def orbit(means: np.ndarray, P: np.ndarray, c: np.ndarray, turns=None) -> np.ndarray:
    """The means over the closure's orbit: means (N, n) -> (order N, n), copy k is ``T^k(xbar)``;
    one copy when the closure returns modulo the winding coordinates' ``turns`` at once (a
    rotor's turn) or never returns."""
    try:
        order = closure_order(P, c, turns=turns)
    except InputError:
        order = 1
    return np.vstack([copies(means, P, c, [k])[k] for k in range(order)])


def gains_at(L: np.ndarray, tangents: np.ndarray, phi: np.ndarray, P: np.ndarray, Q: np.ndarray):
    """The ring's control gains and unit tangents at the nodes nearest to phases ``phi``.

    L (N, m, n), tangents (N, n), phi (K,), P (n, n), Q (m, m) -> ``(L', t')`` (K, m, n), (K, n).
    Node ``r + kN`` is copy k of node r: the law there acts on ``T^k x``, so its control gain is
    ``Q^k L_r P^-k`` (Q the closure's action on the controls, ``P B = B Q``) and its tangent
    ``P^k t_r``."""
    N = L.shape[0]
    k, r = np.divmod(np.rint(phi).astype(int), N)
    Ls, ts = [], []
    for kk, rr in zip(k, r):
        A, _ = affine_power(P, np.zeros(P.shape[0]), int(kk))
        Qk = np.linalg.matrix_power(Q, int(kk)) if kk >= 0 else np.linalg.matrix_power(np.linalg.inv(Q), int(-kk))
        Ls.append(Qk @ L[rr] @ np.linalg.inv(A))
        t = A @ tangents[rr]
        ts.append(t / np.linalg.norm(t))
    return np.array(Ls), np.array(ts)


def unfold_law(means, next_means, gains, cov, P, c, turns=None):
    """The per-node law over the whole orbit of the closure ``T(x) = P x + c``.

    One ring is only part of the orbit in state space when T is not the identity. Copy j of the
    law has means ``T^j xbar_i``, gains ``P^j K_i P^-j`` and marginals ``P^j S_i P^-jT``, so that a
    time-invariant policy finds the state's node in any copy.

    means, next_means (N, n), gains, cov (N, n, n), P (n, n), c (n,) -> the same four with k N
    rows, k the order of T modulo the winding coordinates' ``turns`` (unchanged for the identity
    closure and for a whole turn of a winding angle)."""
    k = closure_order(np.asarray(P, dtype=float), np.asarray(c, dtype=float), turns=turns)
    out = [[means], [next_means], [gains], [cov]]
    P_inv = np.linalg.inv(P) if k > 1 else None
    Pj, Pj_inv = np.eye(P.shape[0]), np.eye(P.shape[0])
    for _ in range(1, k):
        m, nx = out[0][-1], out[1][-1]
        out[0].append(m @ P.T + c)
        out[1].append(nx @ P.T + c)
        Pj, Pj_inv = P @ Pj, Pj_inv @ P_inv
        out[2].append(np.einsum("ij,njk,kl->nil", Pj, gains, Pj_inv))
        out[3].append(np.einsum("ij,njk,lk->nil", Pj, cov, Pj))
    return tuple(np.concatenate(parts, axis=0) for parts in out)
