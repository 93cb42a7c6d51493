"""The gains of the ring's feedback law, the costates of its mean, and the gains stage of ``solve``.

The law's state gains K_i (N, n, n) give ``E[x_{i+1} | x_i = x] = xbar_{i+1} + K_i (x - xbar_i)``;
with the closure ``x_N = P x_0 + c`` the last gain is mapped through it (``P K_{N-1}``). Three
sources (see :mod:`periodic_ocp.control.policies` for the law that uses them):

* ``"ring"``: the ring's own pairwise conditional, ``K_i = S_{i+1,i} S_i^-1``
  (:func:`conditional_gains`). The ring must return to x_i after exactly one period, so this is
  the mean of a *bridge*: on a system whose phase is free it spends control to keep the cycle on
  the ring's clock.
* ``"chain"``: the same local quadratic model (the Hessian blocks at the converged mean) unrolled
  into an open chain of ``chain_periods`` periods and conditioned in the middle period: the
  stationary (infinite-horizon) controller (:func:`chain_gains`). The end nodes keep their ring
  diagonal blocks, a mild prior at the chain's ends. Its effect on the middle period decays
  geometrically in the directions across the cycle, but only like 1 / periods along it: the phase
  direction is neutral (on the oscillator the gains change by 0.38%, 0.14%, 0.07% from 3 to 5, 7,
  9 periods). By the Markov property the conditional in the middle depends only on the chain to
  its right, so this is a finite-horizon Riccati (DDP-like) backward pass of 2 to 3 periods.
* ``"riccati"``: the same stationary law computed in control space (:func:`riccati_gains`): the
  exact DDP backward pass (second-order dynamics term included) around the ring's cycle and its
  feed-forward controls, with the costates of the ring's mean from the adjoint equations around
  the cycle (:func:`ring_costates`: the multipliers of the dynamics at the mean), run over
  ``chain_periods`` periods from a free end, the first period kept. It never forms the stiff
  noise-floor precision ``1/(eps h)``, and needs no ridge: on a stiff model (the walker, whose
  floor-mode Hessian has entries up to 1e13) the state-space chain needs a diagonal ridge far
  above the physical curvature of the controls to factorise, and that ridge shapes its gains.
  Measured against Crocoddyl's DDP over a long horizon: 2.9 % on the oscillator, against 18 %
  for the state-space chain (``benchmarks/bench_compare.py``). Computed with the floor-mode
  posterior only (None in the exact mode, which the walker's recipe uses for the mean alone).

:func:`compute_gains` is the gains stage of :func:`periodic_ocp.solver.pipeline.solve`: all three sources
at a converged mean and its posterior, as one :class:`Gains`.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve

from ..linalg.blocks import selected_inverse
from ..linalg.threads import single_blas_thread
from ..problem.problem import Problem
from ..ring.euler_model import discrete_model


def conditional_gains(S: np.ndarray, C: np.ndarray, P: Optional[np.ndarray] = None) -> np.ndarray:
    """``K_i = C_i S_i^-1`` for marginals S (N, n, n) and ``C_i = cov(x_{i+1}, x_i)`` (N, n, n).

    The last gain is mapped through the closure (``P K_{N-1}``). Uses solves, not inverses:
    S_i is ill-conditioned along the phase direction.
    """
    K = np.linalg.solve(S, C.transpose(0, 2, 1)).transpose(0, 2, 1)
    if P is not None:
        K[-1] = P @ K[-1]
    return K


def chain_gains(diag: np.ndarray, sub: np.ndarray, periods: int, P: Optional[np.ndarray], n: int) -> np.ndarray:
    """Stationary gains (N, n, n) from the ring's Hessian blocks unrolled into an open chain.

    ``diag``, ``sub``: the ring's block-cyclic precision (N, k, k) (k = n, or n + r for the KKT
    matrix of the exact singular-noise mode, whose leading n x n parts are the states).

    With state blocks (k = n) the conditional of the chain's middle period is computed by the
    backward (Riccati) recursion of the Markov property: eliminating the chain from its right end,
    ``M_{L-1} = D_{L-1}``, ``M_j = D_j - S_j^T M_{j+1}^-1 S_j`` (``S_j = H[j+1, j]``), and
    ``E[x_{j+1} | x_j] - xbar_{j+1} = -M_{j+1}^-1 S_j (x_j - xbar_j)``; the left part of the chain
    does not enter. With KKT blocks the conditional is on the states alone, not on the
    multipliers, so it comes from the selected inverse's state blocks instead.
    """
    N = diag.shape[0]
    mid = (periods // 2) * N
    if diag.shape[1] == n:
        L = periods * N
        K = np.empty((N, n, n))
        with single_blas_thread():
            M = diag[(L - 1) % N]
            for j in range(L - 2, mid - 1, -1):
                Sj = sub[j % N]
                X = np.linalg.solve(M, Sj)  # M_{j+1}^-1 S_j
                if j < mid + N:
                    K[j - mid] = -X
                M = diag[j % N] - Sj.T @ X
        if P is not None:
            K[-1] = P @ K[-1]
        return K
    dc = np.tile(diag, (periods, 1, 1))
    sc = np.tile(sub, (periods, 1, 1))
    sc[-1] = 0.0  # open the chain
    S, C = selected_inverse(dc, sc)
    sel = slice(mid, mid + N)
    return conditional_gains(S[sel, :n, :n], C[sel, :n, :n], P)


def ring_costates(Fx: np.ndarray, Lx: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The costates ``m_i`` (N, n) of the ring's mean: ``m_i`` is the multiplier of edge i's
    dynamics ``x_{i+1} = f(x_i, u_i)``, the value gradient at node i + 1 that a DDP backward pass
    carries. Fx (N, n, n): the Euler model's ``df/dx`` at each node; Lx (N, n): its stage cost's
    gradient ``h q'(x_i)``; P (n, n): the closure ``x_N = P x_0 + c``.

    They solve the adjoint equations around the cycle, one per node (the ring's stationarity in
    ``x_i``)::

        m_{i-1} = Lx_i + Fx_i^T m_i   (i = 1 .. N-1),      P^T m_{N-1} = Lx_0 + Fx_0^T m_0

    a sparse block-cyclic linear system (N n unknowns), solved directly. Why not the residual form
    ``m_i = Sigma_i^-1 d_i``, ``d_i = xbar_i + h a(xbar_i) - xbar_{i+1}``, which is the same at an
    exact stationary point: on the noiseless rows ``Sigma^-1`` is ``1 / (eps h)`` (1.25e8 for the
    walker's floor), so the mean's last digits decide it. On the walker's gait a relative change
    of 1e-12 in the mean moved those costates by 0.30 (of at most 0.36) and the riccati gains by
    4.5e4 (of at most 1.2e3); the stationary law's Floquet multiplier over a stride came out at
    0.19 or 0.32 for two solves of the same gait. The adjoint equations
    involve only the model's derivatives at the mean and are as well conditioned as the
    linearised dynamics around the cycle (singular only for a Floquet multiplier of exactly 1).
    """
    Fx = np.asarray(Fx, dtype=float)
    Lx = np.asarray(Lx, dtype=float)
    N, n = Lx.shape
    # the row of node i: + m_{i-1} (P^T m_{N-1} at the seam) - Fx_i^T m_i, assembled as one COO
    # (duplicates add: on a one-node ring the seam shares the diagonal block); a bmat of N^2
    # blocks took 80 ms at the walker's size (this, 11 ms), about half of the riccati gains' time
    a, b = (x.ravel() for x in np.meshgrid(np.arange(n), np.arange(n), indexing="ij"))
    nodes, k = np.arange(N), np.arange(n)
    rows = [(nodes[:, None] * n + a).ravel(), (nodes[1:, None] * n + k).ravel(), a]
    cols = [(nodes[:, None] * n + b).ravel(), (nodes[:-1, None] * n + k).ravel(), (N - 1) * n + b]
    vals = [-np.transpose(Fx, (0, 2, 1)).ravel(), np.ones((N - 1) * n), np.asarray(P, dtype=float).T.ravel()]
    A = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                          shape=(N * n, N * n)).tocsc()
    m = spsolve(A, Lx.reshape(-1))
    return np.asarray(m, dtype=float).reshape(N, n)


def riccati_gains(problem: Problem, means: np.ndarray, controls: np.ndarray, P: np.ndarray, h: float,
                  periods: int = 5, model=None) -> tuple[np.ndarray, np.ndarray]:
    """``(K, L)`` of :func:`riccati_pass` (its docstring)."""
    K, L, _, _ = riccati_pass(problem, means, controls, P, h, periods, model)
    return K, L


def riccati_pass(problem: Problem, means: np.ndarray, controls: np.ndarray, P: np.ndarray, h: float,
                 periods: int = 5, model=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The stationary law by a backward pass around the cycle (the ``"riccati"`` source).

    means (N, n), controls (N, m): the ring's cycle and feed-forward controls. Returns
    ``(K, L, V, g)``: state gains K (N, n, n) of ``E[x'|x] = xbar' + K (x - xbar)`` (the last
    mapped through the closure, like the other sources), control gains L (N, m, n),
    ``u = ubar + L (x - xbar)``, and the ring's cost-to-go at each node to second order,
    ``V_i(x) ~ V_i(xbar_i) + g_i . (x - xbar_i) + 1/2 (x - xbar_i)^T V_i (x - xbar_i)``: the
    pass's value Hessians V (N, n, n) and the value gradients g (N, n) of the adjoint equations
    (``g_i = m_{i-1}``, ``g_0 = P^T m_{N-1}``, :func:`ring_costates`). Per node, with the next
    node's value Hessian V and costate mu::

        Qxx = l_xx + mu.f_xx + Fx^T V Fx,  Quu = l_uu + mu.f_uu + Fu^T V Fu,
        Qux = l_ux + mu.f_ux + Fu^T V Fx,  L = -Quu^-1 Qux,  V <- Qxx + Qux^T L,  K = Fx + Fu L

    from ``V = 0`` at the end of ``periods`` periods (the closure maps V across the ring's seam:
    ``V_N = P^-T V_0 P^-1``), keeping the first period, furthest from the free end. ``model``: a
    :func:`periodic_ocp.ring.euler_model.discrete_model` at step h to reuse.
    """
    X = np.asarray(means, dtype=float)
    U = np.asarray(controls, dtype=float)
    N, n = X.shape
    m = U.shape[1]
    model = model or discrete_model(problem, h)
    deriv = model.step_derivatives.map(N)(X.T, U.T)
    Fx, Fu, Lxx, Luu, Lxu = (np.asarray(deriv[k]) for k in (2, 3, 6, 7, 8))
    mu = ring_costates(Fx.reshape(n, N, n).transpose(1, 0, 2), np.asarray(deriv[4]).reshape(n, N).T, P)
    cxx, cuu, cxu = (np.asarray(v) for v in model.step_curvature.map(N)(X.T, U.T, mu.T))

    def block(M, rows, i):  # the i-th (rows, cols) block of a horizontally mapped output
        cols = M.shape[1] // N
        return M[:rows, i * cols:(i + 1) * cols]

    P_inv = np.linalg.inv(P)
    V = np.zeros((n, n))
    K = np.empty((N, n, n))
    L = np.empty((N, m, n))
    values = np.empty((N, n, n))
    with single_blas_thread():
        for t in range(periods * N - 1, -1, -1):
            i = t % N
            if i == N - 1 and t != periods * N - 1:
                V = P_inv.T @ V @ P_inv
            fx, fu = block(Fx, n, i), block(Fu, n, i)
            Qxx = block(Lxx, n, i) + block(cxx, n, i) + fx.T @ V @ fx
            Quu = block(Luu, m, i) + block(cuu, m, i) + fu.T @ V @ fu
            Qux = (block(Lxu, n, i) + block(cxu, n, i)).T + fu.T @ V @ fx
            Li = -np.linalg.solve(Quu, Qux)
            V = Qxx + Qux.T @ Li
            V = 0.5 * (V + V.T)
            if t < N:
                L[i] = Li
                K[i] = fx + fu @ Li
                values[i] = V
    gradients = np.vstack([(np.asarray(P, dtype=float).T @ mu[N - 1])[None], mu[:N - 1]])
    return K, L, values, gradients


@dataclasses.dataclass(frozen=True)
class Gains:
    """The gains stage's result: the state gains K (N, n, n) of each source.

    ring: the ring's pairwise conditional; chain: the open chain's middle period; riccati: the
    control-space backward pass, None in the exact singular-noise mode.
    """

    ring: np.ndarray
    chain: np.ndarray
    riccati: Optional[np.ndarray]


def compute_gains(*, problem: Problem, means: np.ndarray, controls: np.ndarray, cov: np.ndarray,
                  cov_next: np.ndarray, blocks: tuple, P: np.ndarray, h: float, chain_periods: int,
                  model=None) -> Gains:
    """The gains stage: the three sources at a converged mean and its posterior.

    means (N, n), controls (N, m): the cycle and its feed-forward controls; cov (N, n, n) the
    marginals S_i and cov_next (N, n, n) ``cov(x_{i+1}, x_i)``; blocks: the factorised
    precision's ``(diag, sub)`` (N, k, k) (k = n, or n + r for the KKT matrix of the exact
    mode); P (n, n): the closure; h: the Euler step; model: the
    :class:`~periodic_ocp.ring.euler_model.DiscreteModel` at step h for the riccati gains, or None in
    the exact singular-noise mode (no riccati gains).
    """
    n = means.shape[1]
    with single_blas_thread():
        ring = conditional_gains(cov, cov_next, P)
        chain = chain_gains(*blocks, chain_periods, P, n)
        riccati = None
        if model is not None:
            riccati, _ = riccati_gains(problem, means, controls, P, h, chain_periods, model=model)
    return Gains(ring=ring, chain=chain, riccati=riccati)
