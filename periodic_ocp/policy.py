"""Feedback laws from the ring posterior (method notes 4 and 4b).

The conditional mean of the next node given the current one is
``E[x_{i+1} | x_i = x] = xbar_{i+1} + K_i (x - xbar_i)``, ``K_i = S_{i+1,i} S_i^-1``, and the control
is the one that makes the Euler step produce it::

    u(x) = B(x)^+ ((E[x' | x] - x) / h - a(x))

(the paper's printed eq. 10 drops both the 1/h and the current state). With the closure
``x_N = P x_0 + c`` the successor of node N-1 is ``P xbar_0 + c`` and its gain is ``P K_{N-1}``.

Three sources of gains:

* ``"ring"``: the ring's own pairwise conditional. The ring must return to x_i after exactly one
  period, so this is the mean of a *bridge*: on a system whose phase is free it spends control to
  keep the cycle on the ring's clock.
* ``"chain"``: the same local quadratic model (the Hessian blocks at the converged mean) unrolled
  into an open chain of ``chain_periods`` periods and conditioned in the middle period: the
  stationary (infinite-horizon) controller. The end nodes keep their ring diagonal blocks, a mild
  prior at the chain's ends. Its effect on the middle period decays geometrically in the
  directions across the cycle, but only like 1 / periods along it: the phase direction is
  neutral (on the oscillator the gains change by 0.38%, 0.14%, 0.07% from 3 to 5, 7, 9 periods).
  By the Markov property the conditional in the middle depends only on the chain to its right,
  so this is a finite-horizon Riccati (DDP-like) backward pass of 2 to 3 periods.

* ``"riccati"``: the same stationary law computed in control space: the exact DDP backward pass
  (second-order dynamics term included) around the ring's cycle and its feed-forward controls,
  with the costates of the ring's mean from the adjoint equations around the cycle
  (:func:`ring_costates`: the multipliers of the dynamics at the mean), run over
  ``chain_periods`` periods from a free end, the first period kept. It never forms the stiff
  noise-floor precision ``1/(eps h)``, and needs no ridge: on a stiff model (the walker, whose
  floor-mode Hessian has entries up to 1e13) the state-space chain needs a diagonal ridge far
  above the physical curvature of the controls to factorise, and that ridge shapes its gains.
  Measured against Crocoddyl's DDP over a long horizon: 2.8 % on the oscillator, against 18 %
  for the state-space chain (``benchmarks/bench_compare.py``). Computed with the floor-mode
  posterior only (None in the exact mode, which the walker's recipe uses for the mean alone).

Which is the default is decided by closed-loop cost (see the README's results and
``benchmarks/bench_policy.py``); ``Options.gains`` holds it.

With a closure other than the identity (the walker's mirror map: one step per ring, the next step
the same with the legs swapped) one ring is only part of the orbit in state space: the law is
unfolded over ``T^j`` of the ring, ``T(x) = P x + c``, until ``T^k`` is the identity (k = 2 for a
mirror), with means ``T^j xbar_i``, gains ``P^j K_i P^-j`` and marginals ``P^j S_i P^-jT``, so that
a time-invariant policy finds the state's node in any copy (see :func:`unfold_law`).

Time-invariant policies choose which node's law applies: the nearest mean (Euclidean or
Mahalanobis) or the Gaussian-mixture conditional over all pairwise joints ``p(x_i, x_{i+1})``.
The marginals S_i have an (almost) unbounded variance along the cycle's tangent (the phase
direction, method notes 5), which would make a Mahalanobis distance or a mixture weight blind
along the cycle. For node selection only, the precision is therefore completed along the unit
tangent t_i with the node spacing s_i: ``Lambda_i = S_i^+ + t_i t_i^T / s_i^2``, i.e. each component
covers its own stretch of the cycle and the mixture covers the cycle once. The gains themselves
are untouched.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from . import posterior
from .errors import InputError
from .problem import Problem


# ---- gains --------------------------------------------------------------------------------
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
        from ._threads import single_blas_thread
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
    S, C = posterior.selected_inverse(dc, sc)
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
    0.19 or 0.32 for two solves of the same gait (2026-12-15 and -17). The adjoint equations
    involve only the model's derivatives at the mean and are as well conditioned as the
    linearised dynamics around the cycle (singular only for a Floquet multiplier of exactly 1).
    """
    from scipy import sparse
    from scipy.sparse.linalg import spsolve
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
    """The stationary law by a backward pass around the cycle (the ``"riccati"`` source).

    means (N, n), controls (N, m): the ring's cycle and feed-forward controls. Returns
    ``(K, L)``: state gains K (N, n, n) of ``E[x'|x] = xbar' + K (x - xbar)`` (the last mapped
    through the closure, like the other sources) and control gains L (N, m, n),
    ``u = ubar + L (x - xbar)``. Per node, with the next node's value Hessian V and costate mu
    (:func:`ring_costates`)::

        Qxx = l_xx + mu.f_xx + Fx^T V Fx,  Quu = l_uu + mu.f_uu + Fu^T V Fu,
        Qux = l_ux + mu.f_ux + Fu^T V Fx,  L = -Quu^-1 Qux,  V <- Qxx + Qux^T L,  K = Fx + Fu L

    from ``V = 0`` at the end of ``periods`` periods (the closure maps V across the ring's seam:
    ``V_N = P^-T V_0 P^-1``), keeping the first period, furthest from the free end. ``model``: a
    :func:`periodic_ocp.discrete.discrete_model` at step h to reuse.
    """
    from .discrete import discrete_model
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
    from ._threads import single_blas_thread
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
    return K, L


def control_from_target(problem: Problem, X: np.ndarray, target: np.ndarray, h: float) -> np.ndarray:
    """``u = B(x)^+ ((target - x)/h - a(x))`` for each row: X, target (R, n) -> (R, m)."""
    A, B, _ = problem.evaluate(X)
    rhs = (target - X) / h - A
    # least squares per row: B^+ rhs (B has full column rank)
    BtB = np.einsum("rnm,rnk->rmk", B, B)
    Btr = np.einsum("rnm,rn->rm", B, rhs)
    return np.linalg.solve(BtB, Btr[..., None])[..., 0]


def feedforward_controls(problem: Problem, X: np.ndarray, X_next: np.ndarray, h: float) -> np.ndarray:
    """Open-loop controls along the cycle: ``u_i = B^+((xbar_{i+1} - xbar_i)/h - a(xbar_i))`` (N, m)."""
    return control_from_target(problem, X, X_next, h)


# ---- the feedback law and its policies ----------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FeedbackLaw:
    """Per-node affine laws ``x -> next_means[i] + gains[i] (x - means[i])`` and what selects i.

    means, next_means: (N, n); gains: (N, n, n); cov: (N, n, n) marginals; h: the Euler step.
    """

    problem: Problem
    means: np.ndarray
    next_means: np.ndarray
    gains: np.ndarray
    cov: np.ndarray
    h: float

    @classmethod
    def from_result(cls, result, problem: Problem, gains: str = "default") -> "FeedbackLaw":
        if not result.converged or result.cov is None:
            raise InputError("result", f"has status {result.status.value!r}: no posterior, no feedback law")
        if gains == "default":
            gains = result.options.get("gains", "chain")
        if gains not in ("ring", "chain", "riccati"):
            raise InputError("gains", f"must be 'default', 'ring', 'chain' or 'riccati', got {gains!r}")
        if problem.n != result.n or problem.m != result.m:
            raise InputError("problem", f"has n={problem.n}, m={problem.m}; the result has n={result.n}, m={result.m}")
        K = {"ring": result.gains_ring, "chain": result.gains_chain, "riccati": result.gains_riccati}[gains]
        if K is None:
            raise InputError("gains", f"the result has no {gains!r} gains (the riccati source needs the "
                                      "noise-floor mode, and results saved before it was added lack it); "
                                      "choose 'ring' or 'chain', or solve again")
        means, nxt, K, cov = unfold_law(result.means, result.next_means, K, result.cov,
                                        result.closure_P, result.closure_c)
        return cls(problem, means, nxt, K, cov, result.h)

    @property
    def N(self) -> int:
        return self.means.shape[0]

    def targets(self, X: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Conditional means for states X (R, n) under node laws idx (R,): (R, n)."""
        dx = X - self.means[idx]
        return self.next_means[idx] + np.einsum("rij,rj->ri", self.gains[idx], dx)

    def controls(self, X: np.ndarray, targets: np.ndarray) -> np.ndarray:
        return control_from_target(self.problem, X, targets, self.h)

    def selection_precisions(self) -> np.ndarray:
        """Lambda_i = S_i^+ + t_i t_i^T / s_i^2 (N, n, n): see the module docstring."""
        w, V = np.linalg.eigh(self.cov)
        cutoff = w.max(axis=1, keepdims=True) * 1e-12
        winv = np.where(w > cutoff, 1.0 / np.maximum(w, cutoff), 0.0)
        Lam = np.einsum("nij,nj,nkj->nik", V, winv, V)
        chord = np.roll(self.means, -1, axis=0) - np.roll(self.means, 1, axis=0)
        s = 0.5 * np.linalg.norm(chord, axis=1)
        s = np.where(s > 0, s, 1.0)
        t = chord / (2 * s[:, None])
        return Lam + np.einsum("ni,nj->nij", t, t) / s[:, None, None] ** 2


def closure_order(P: np.ndarray, c: np.ndarray, max_order: int = 8) -> int:
    """Smallest k <= max_order with ``T^k = id`` for ``T(x) = P x + c``; raises InputError if none."""
    n = P.shape[0]
    A, b = np.eye(n), np.zeros(n)
    scale = 1.0 + np.abs(c).max()
    for k in range(1, max_order + 1):
        A, b = P @ A, P @ b + c
        if np.allclose(A, np.eye(n), atol=1e-12) and np.abs(b).max() <= 1e-12 * scale:
            return k
    raise InputError("closure_P", f"the closure map x -> P x + c is not periodic of order <= {max_order}: "
                                  "a time-invariant law cannot be unfolded over it")


def unfold_law(means, next_means, gains, cov, P, c):
    """The per-node law over the whole orbit of the closure ``T(x) = P x + c`` (module docstring).

    means, next_means (N, n), gains, cov (N, n, n) -> the same with k N rows, k the order of T
    (unchanged for the identity closure)."""
    k = closure_order(np.asarray(P, dtype=float), np.asarray(c, dtype=float))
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


class ClockPolicy:
    """The time-varying law: node ``k mod N`` at step k (the ring's own clock)."""

    name = "clock"

    def __init__(self, law: FeedbackLaw, offset: int = 0):
        self.law, self.offset = law, offset

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        idx = np.full(X.shape[0], (k + self.offset) % self.law.N)
        return self.law.controls(X, self.law.targets(X, idx))


def _quadratic_forms(Lam: np.ndarray, means: np.ndarray):
    """Precompute ``(x - m_i)^T Lam_i (x - m_i)`` for all nodes as three matrix products
    (vectorised over states and nodes; the policies call this every simulation step)."""
    N, n = means.shape
    quad = Lam.reshape(N, n * n).T                      # (n^2, N)
    lin = -2 * np.einsum("nij,nj->ni", Lam, means).T    # (n, N)
    const = np.einsum("ni,nij,nj->n", means, Lam, means)

    def forms(X: np.ndarray) -> np.ndarray:
        XX = np.einsum("ri,rj->rij", X, X).reshape(X.shape[0], n * n)
        return XX @ quad + X @ lin + const[None, :]     # (R, N)

    return forms


class NearestMeanPolicy:
    """Time-invariant: the law of the nearest mean, Euclidean or Mahalanobis."""

    def __init__(self, law: FeedbackLaw, metric: str = "euclidean"):
        if metric not in ("euclidean", "mahalanobis"):
            raise InputError("metric", f"must be 'euclidean' or 'mahalanobis', got {metric!r}")
        self.law, self.metric = law, metric
        self.name = "nearest" if metric == "euclidean" else "nearest-mahalanobis"
        n = law.means.shape[1]
        Lam = law.selection_precisions() if metric == "mahalanobis" else np.broadcast_to(np.eye(n), law.cov.shape)
        self._forms = _quadratic_forms(np.ascontiguousarray(Lam), law.means)

    def select(self, X: np.ndarray) -> np.ndarray:
        """Index (R,) of the selected node for each state of X (R, n)."""
        return np.argmin(self._forms(X), axis=1)

    def __call__(self, X: np.ndarray, k: int = 0) -> np.ndarray:
        return self.law.controls(X, self.law.targets(X, self.select(X)))


class MixturePolicy:
    """Time-invariant: the conditional mean under the Gaussian mixture of the pairwise joints.

    ``E[x' | x] = sum_i w_i(x) (xbar_{i+1} + K_i (x - xbar_i))`` with ``w_i`` proportional to
    ``N(x; xbar_i, Lambda_i^-1)`` (equal mixture weights: the ring's nodes are equally likely).
    """

    name = "mixture"

    def __init__(self, law: FeedbackLaw):
        self.law = law
        self._Lam = law.selection_precisions()
        sign, logdet = np.linalg.slogdet(self._Lam)
        self._half_logdet = 0.5 * logdet
        self._forms = _quadratic_forms(self._Lam, law.means)
        N, n = law.means.shape
        self._K = law.gains.reshape(N, n * n)
        # E[x'|x] = (sum_i w_i K_i) x + sum_i w_i b_i with b_i = xbar_{i+1} - K_i xbar_i
        self._b = law.next_means - np.einsum("nij,nj->ni", law.gains, law.means)

    def weights(self, X: np.ndarray) -> np.ndarray:
        """Mixture responsibilities (R, N), rows sum to 1."""
        logw = -0.5 * self._forms(X) + self._half_logdet[None, :]
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        return w / w.sum(axis=1, keepdims=True)

    def __call__(self, X: np.ndarray, k: int = 0) -> np.ndarray:
        W = self.weights(X)
        R, n = X.shape
        Kbar = (W @ self._K).reshape(R, n, n)
        target = np.einsum("rij,rj->ri", Kbar, X) + W @ self._b
        return self.law.controls(X, target)


POLICIES = ("nearest", "nearest-mahalanobis", "mixture", "clock")


def make_policy(result, problem: Problem, kind: str = "nearest", gains: str = "default"):
    """A policy ``u = pi(X, k)`` (X (R, n) -> U (R, m)) from a converged result."""
    return policy_for_law(FeedbackLaw.from_result(result, problem, gains), kind)


def policy_for_law(law: FeedbackLaw, kind: str = "nearest"):
    """The policy of :data:`POLICIES` named ``kind`` over an existing law."""
    if kind == "nearest":
        return NearestMeanPolicy(law, "euclidean")
    if kind == "nearest-mahalanobis":
        return NearestMeanPolicy(law, "mahalanobis")
    if kind == "mixture":
        return MixturePolicy(law)
    if kind == "clock":
        return ClockPolicy(law)
    raise InputError("policy", f"unknown policy {kind!r}; choose one of {', '.join(POLICIES)}")
