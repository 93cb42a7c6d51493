"""Feedback laws from the ring posterior (method notes 4 and 4b).

The conditional mean of the next node given the current one is
``E[x_{i+1} | x_i = x] = xbar_{i+1} + K_i (x - xbar_i)``, ``K_i = S_{i+1,i} S_i^-1``, and the control
is the one that makes the Euler step produce it::

    u(x) = B(x)^+ ((E[x' | x] - x) / h - a(x))

(the paper's printed eq. 10 drops both the 1/h and the current state). With the closure
``x_N = P x_0 + c`` the successor of node N-1 is ``P xbar_0 + c`` and its gain is ``P K_{N-1}``.

The gains come from one of three sources, ``"ring"``, ``"chain"`` and ``"riccati"``
(:mod:`periodic_ocp.gains`). Which is the default is decided by closed-loop cost (see
``benchmarks/bench_policy.py``); ``Options.gains`` holds it.

With a closure other than the identity (the walker's mirror map: one step per ring, the next step
the same with the legs swapped) one ring is only part of the orbit in state space: the law is
unfolded over ``T^j`` of the ring, ``T(x) = P x + c``, until ``T^k`` is the identity (k = 2 for a
mirror), with means ``T^j xbar_i``, gains ``P^j K_i P^-j`` and marginals ``P^j S_i P^-jT``, so that
a time-invariant policy finds the state's node in any copy
(:func:`periodic_ocp.closure.unfold_law`).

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

import numpy as np

from .closure import unfold_law
from .winding import wrap
from .controls import control_from_target
from .errors import InputError
from .problem import Problem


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
        """The law of a converged result with the gains of source ``gains`` (``"default"``: the
        result's ``Options.gains``), unfolded over the closure's orbit (N' = order x N rows)."""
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
                                      "noise-floor mode: a result of the exact singular-noise mode has none); "
                                      "choose 'ring' or 'chain', or solve again with singular_noise='floor'")
        means, nxt, K, cov = unfold_law(result.means, result.next_means, K, result.cov,
                                        result.closure_P, result.closure_c, turns=problem.turns)
        return cls(problem, means, nxt, K, cov, result.h)

    @property
    def N(self) -> int:
        """The number of node laws (the unfolded orbit's nodes)."""
        return self.means.shape[0]

    @property
    def turns(self) -> np.ndarray:
        """The problem's winding turns (n,), 0 where a coordinate does not wind."""
        return self.problem.turns

    def errors(self, X: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """``x - xbar_i`` for states X (R, n) and nodes idx (R,), modulo the winding turns: (R, n)."""
        return wrap(X - self.means[idx], self.turns)

    def targets(self, X: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Conditional means for states X (R, n) under node laws idx (R,): (R, n), in X's own
        unwrapped frame: ``x + (xbar_{i+1} - xbar_i) + (K_i - I) d`` with ``d`` the error modulo
        the turns (without winding coordinates exactly ``xbar_{i+1} + K_i (x - xbar_i)``)."""
        if not np.any(self.turns):
            dx = X - self.means[idx]
            return self.next_means[idx] + np.einsum("rij,rj->ri", self.gains[idx], dx)
        d = self.errors(X, idx)
        step = self.next_means[idx] - self.means[idx]
        return X + step + np.einsum("rij,rj->ri", self.gains[idx], d) - d

    def controls(self, X: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """The controls (R, m) whose Euler step takes states X (R, n) to ``targets`` (R, n)."""
        return control_from_target(self.problem, X, targets, self.h)

    def selection_precisions(self) -> np.ndarray:
        """Lambda_i = S_i^+ + t_i t_i^T / s_i^2 (N, n, n): see the module docstring."""
        w, V = np.linalg.eigh(self.cov)
        cutoff = w.max(axis=1, keepdims=True) * 1e-12
        winv = np.where(w > cutoff, 1.0 / np.maximum(w, cutoff), 0.0)
        Lam = np.einsum("nij,nj,nkj->nik", V, winv, V)
        chord = wrap(np.roll(self.means, -1, axis=0) - np.roll(self.means, 1, axis=0), self.turns)
        s = 0.5 * np.linalg.norm(chord, axis=1)
        s = np.where(s > 0, s, 1.0)
        t = chord / (2 * s[:, None])
        return Lam + np.einsum("ni,nj->nij", t, t) / s[:, None, None] ** 2


class ClockPolicy:
    """The time-varying law: node ``k mod N`` at step k (the ring's own clock)."""

    name = "clock"

    def __init__(self, law: FeedbackLaw, offset: int = 0):
        self.law, self.offset = law, offset

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        idx = np.full(X.shape[0], (k + self.offset) % self.law.N)
        return self.law.controls(X, self.law.targets(X, idx))


def _quadratic_forms(Lam: np.ndarray, means: np.ndarray, turns=None):
    """Precompute ``(x - m_i)^T Lam_i (x - m_i)`` for all nodes as three matrix products
    (vectorised over states and nodes; the policies call this every simulation step). With
    winding coordinates (``turns`` (n,), 0 elsewhere) the differences are taken modulo the turns,
    node by node: (R, N, n) differences instead of the expansion."""
    N, n = means.shape
    if turns is not None and np.any(turns):
        return lambda X: _forms_of(_wrapped_differences(X, means, turns), Lam)
    quad = Lam.reshape(N, n * n).T                      # (n^2, N)
    lin = -2 * np.einsum("nij,nj->ni", Lam, means).T    # (n, N)
    const = np.einsum("ni,nij,nj->n", means, Lam, means)

    def forms(X: np.ndarray) -> np.ndarray:
        XX = np.einsum("ri,rj->rij", X, X).reshape(X.shape[0], n * n)
        return XX @ quad + X @ lin + const[None, :]     # (R, N)

    return forms


def _wrapped_differences(X: np.ndarray, means: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """``x - m_i`` for every state X (R, n) and node means (N, n), modulo the turns: (R, N, n)."""
    return wrap(X[:, None, :] - means[None], turns)


def _forms_of(D: np.ndarray, Lam: np.ndarray) -> np.ndarray:
    """``d_ri^T Lam_i d_ri`` for differences D (R, N, n): (R, N)."""
    return np.einsum("rni,nij,rnj->rn", D, Lam, D)


class NearestMeanPolicy:
    """Time-invariant: the law of the nearest mean, Euclidean or Mahalanobis."""

    def __init__(self, law: FeedbackLaw, metric: str = "euclidean"):
        if metric not in ("euclidean", "mahalanobis"):
            raise InputError("metric", f"must be 'euclidean' or 'mahalanobis', got {metric!r}")
        self.law, self.metric = law, metric
        self.name = "nearest" if metric == "euclidean" else "nearest-mahalanobis"
        n = law.means.shape[1]
        Lam = law.selection_precisions() if metric == "mahalanobis" else np.broadcast_to(np.eye(n), law.cov.shape)
        self._forms = _quadratic_forms(np.ascontiguousarray(Lam), law.means, law.turns)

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
        self._forms = _quadratic_forms(self._Lam, law.means, law.turns)
        N, n = law.means.shape
        self._K = law.gains.reshape(N, n * n)
        # E[x'|x] = (sum_i w_i K_i) x + sum_i w_i b_i with b_i = xbar_{i+1} - K_i xbar_i
        self._b = law.next_means - np.einsum("nij,nj->ni", law.gains, law.means)

    def weights(self, X: np.ndarray) -> np.ndarray:
        """Mixture responsibilities (R, N), rows sum to 1."""
        return self._weights_of(self._forms(X))

    def _weights_of(self, forms: np.ndarray) -> np.ndarray:
        """The responsibilities (R, N) from the quadratic forms (R, N) of the states."""
        logw = -0.5 * forms + self._half_logdet[None, :]
        logw -= logw.max(axis=1, keepdims=True)
        w = np.exp(logw)
        return w / w.sum(axis=1, keepdims=True)

    def __call__(self, X: np.ndarray, k: int = 0) -> np.ndarray:
        R, n = X.shape
        turns = self.law.turns
        if np.any(turns):  # each component's target in X's own frame (FeedbackLaw.targets)
            D = _wrapped_differences(X, self.law.means, turns)  # (R, N, n), for the weights too
            W = self._weights_of(_forms_of(D, self._Lam))
            step = self.law.next_means - self.law.means
            parts = step[None] + np.einsum("nij,rnj->rni", self.law.gains, D) - D
            return self.law.controls(X, X + np.einsum("rn,rni->ri", W, parts))
        W = self.weights(X)
        Kbar = (W @ self._K).reshape(R, n, n)
        target = np.einsum("rij,rj->ri", Kbar, X) + W @ self._b
        return self.law.controls(X, target)


POLICIES = ("nearest", "nearest-mahalanobis", "mixture", "clock", "receding")


def make_policy(result, problem: Problem, kind: str = "nearest", gains: str = "default", **options):
    """A policy ``u = pi(X, k)`` (X (R, n) -> U (R, m)) from a converged result.

    ``options`` are the receding-horizon policy's (``horizon``, ``iterations``, ``hessian``, ``start``:
    :class:`periodic_ocp.receding.RecedingHorizonPolicy`); the other policies take none."""
    if kind == "receding":
        from .receding import RecedingHorizonPolicy  # lazy: it needs Crocoddyl, an optional extra

        unknown = sorted(set(options) - {"horizon", "iterations", "hessian", "start"})
        if unknown:
            raise InputError(unknown[0], "is not an option of the receding policy; it takes horizon, iterations, "
                                         "hessian and start")
        return RecedingHorizonPolicy(result, problem, gains=gains, **options)
    if options:
        raise InputError(sorted(options)[0], f"is an option of the receding policy only; the {kind!r} policy "
                                             "takes none")
    return policy_for_law(FeedbackLaw.from_result(result, problem, gains), kind)


def policy_for_law(law: FeedbackLaw, kind: str = "nearest"):
    """The policy of :data:`POLICIES` named ``kind`` over an existing law (all but the receding
    one, which plans with the result's model)."""
    if kind == "nearest":
        return NearestMeanPolicy(law, "euclidean")
    if kind == "nearest-mahalanobis":
        return NearestMeanPolicy(law, "mahalanobis")
    if kind == "mixture":
        return MixturePolicy(law)
    if kind == "clock":
        return ClockPolicy(law)
    if kind == "receding":
        raise InputError("policy", "the receding policy is built from a result, not a law: use make_policy")
    raise InputError("policy", f"unknown policy {kind!r}; choose one of {', '.join(POLICIES)}")
