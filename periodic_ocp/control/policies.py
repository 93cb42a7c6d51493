"""The policies a simulation runs: which node's feedback law applies to a state.

A policy is called as ``policy(X, k) -> U``: states X (R, n) at control step k to controls
U (R, m) (:class:`Policy`). The clock policy takes node ``k mod N`` (the ring's own clock, from a
start node per rollout if given); the feed-forward policy plays the cycle's open-loop controls
on that clock; the time-invariant policies choose the node by the state: the nearest mean
(Euclidean, or Mahalanobis in the selection precisions of :mod:`periodic_ocp.control.law`) or
the Gaussian-mixture conditional over all pairwise joints ``p(x_i, x_{i+1})``. The
receding-horizon policy (:mod:`periodic_ocp.control.receding`) plans instead;
:func:`periodic_ocp.control.factory.make_policy` builds any of them from a result.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .law import FeedbackLaw
from ..errors import InputError
from ..problem.winding import wrap

LAW_POLICIES = ("nearest", "nearest-mahalanobis", "mixture", "clock")


@runtime_checkable
class Policy(Protocol):
    """What the simulator runs: ``name``; ``law``, the :class:`~periodic_ocp.control.law.FeedbackLaw`
    it applies (the simulator's neighbourhood test measures against its nodes);
    ``running_rows_only``, whether it is given only the running rollouts' rows (a costly policy
    whose rows are independent: a planner) or every row, the ended ones held where they ended (a
    policy with per-rollout state, such as start nodes); and the call ``(X (R, n), k) -> U (R, m)``.

    Optional: ``row_bytes()``, the memory one call works with per state row, which the simulator
    adds to its own when it checks a run's memory before it starts
    (:func:`periodic_ocp.simulation.simulate.rollout_bytes`)."""

    name: str
    law: FeedbackLaw
    running_rows_only: bool

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray: ...


class ClockPolicy:
    """The time-varying law: node ``(start + k) mod N`` at step k (the ring's own clock).

    ``start``: the node at step 0, one for every rollout (an int) or one per rollout ((R,) ints:
    the robustness study's runs each start on their own node)."""

    name = "clock"
    running_rows_only = False

    def __init__(self, law: FeedbackLaw, start=0):
        self.law = law
        self.start = start if np.isscalar(start) else np.asarray(start, dtype=int)

    def row_bytes(self) -> int:
        """Memory a call works with per state row: the node's gain gathered for each row and
        the products with it, about three n x n (see :func:`_selection_bytes`)."""
        n = self.law.means.shape[1]
        return 8 * 3 * n * n

    def nodes(self, R: int, k: int) -> np.ndarray:
        """The node (R,) of each of R rollouts at step k."""
        if np.isscalar(self.start):
            return np.full(R, (k + self.start) % self.law.N)
        return (self.start + k) % self.law.N

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        return self.law.controls(X, self.law.targets(X, self.nodes(X.shape[0], k)))


class FeedforwardPolicy(ClockPolicy):
    """The cycle's open-loop controls on the ring's clock (no feedback), from ``start`` as
    :class:`ClockPolicy`."""

    name = "feedforward"

    def __init__(self, law: FeedbackLaw, start=0):
        super().__init__(law, start)
        self.u = law.feedforward()  # (N', m)

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        return self.u[self.nodes(X.shape[0], k)]


def _quadratic_forms(Lam: np.ndarray, means: np.ndarray, turns=None):
    """Precompute ``(x - m_i)^T Lam_i (x - m_i)`` for all nodes as three matrix products
    (vectorised over states and nodes; the policies call this every simulation step). With
    winding coordinates (``turns`` (n,), 0 elsewhere) the differences are taken modulo the turns,
    node by node: (R, N, n) differences instead of the expansion."""
    N, n = means.shape
    if turns is not None and np.any(turns):
        return lambda X: _forms_of(_wrapped_differences(X, means, turns), Lam)
    iu, ju = np.triu_indices(n)
    # the form's coefficients of x_i x_j (i <= j, the symmetric part counted twice off the
    # diagonal), of x_i, and its constant, stacked: (n (n + 1) / 2 + n + 1, N)
    quad = (Lam + np.swapaxes(Lam, 1, 2))[:, iu, ju] / np.where(iu == ju, 2.0, 1.0)
    lin = -2 * np.einsum("nij,nj->ni", Lam, means)
    const = np.einsum("ni,nij,nj->n", means, Lam, means)
    coef = np.ascontiguousarray(np.concatenate([quad, lin, const[:, None]], axis=1).T)

    def forms(X: np.ndarray) -> np.ndarray:
        R = X.shape[0]
        terms = np.empty((R, coef.shape[0]))
        terms[:, :iu.size] = X[:, iu] * X[:, ju]
        terms[:, iu.size:iu.size + n] = X
        terms[:, -1] = 1.0
        # a product per row (a stack of vector-matrix products), not one matrix product: BLAS
        # sums a row's terms in an order that depends on the number of rows, and a rollout's
        # control must not depend on which rollouts share its batch
        return np.matmul(terms[:, None, :], coef)[:, 0]  # (R, N)

    return forms


def _wrapped_differences(X: np.ndarray, means: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """``x - m_i`` for every state X (R, n) and node means (N, n), modulo the turns: (R, N, n)."""
    return wrap(X[:, None, :] - means[None], turns)


def _selection_bytes(law: FeedbackLaw, per_node: int, per_node_wound: int) -> int:
    """Memory per state row of a policy that scores every node: ``per_node`` (R, N) arrays live at
    once, or ``per_node_wound`` (R, N, n) ones with winding coordinates (their differences are
    taken node by node), plus the clock law's share (:meth:`ClockPolicy.row_bytes`).

    The counts are 1.5 to 2 times what was measured (the slope of the peak resident memory over
    R = 10^4 to 10^5 rollouts, less the clock law's run): nearest 2.1 (R, N) arrays on the
    oscillator (N = 150) and 2.7 on four coupled oscillators (N = 150, n = 8), 2.9 (R, N, n) on
    the rotating pendulum (N = 100, winding); mixture 4.3 and 5.4 (R, N), 3.3 (R, N, n) winding.
    A count too low would pass a run that then does not fit."""
    N, n = law.means.shape
    wound = per_node_wound * N * n if np.any(law.turns) else per_node * N
    return 8 * (wound + 3 * n * n)


def _forms_of(D: np.ndarray, Lam: np.ndarray) -> np.ndarray:
    """``d_ri^T Lam_i d_ri`` for differences D (R, N, n): (R, N)."""
    return np.einsum("rni,nij,rnj->rn", D, Lam, D)


class NearestMeanPolicy:
    """Time-invariant: the law of the nearest mean, Euclidean or Mahalanobis."""

    running_rows_only = False

    def __init__(self, law: FeedbackLaw, metric: str = "euclidean"):
        if metric not in ("euclidean", "mahalanobis"):
            raise InputError("metric", f"must be 'euclidean' or 'mahalanobis', got {metric!r}")
        self.law, self.metric = law, metric
        self.name = "nearest" if metric == "euclidean" else "nearest-mahalanobis"
        n = law.means.shape[1]
        Lam = law.selection_precisions() if metric == "mahalanobis" else np.broadcast_to(np.eye(n), law.cov.shape)
        self._forms = _quadratic_forms(np.ascontiguousarray(Lam), law.means, law.turns)

    def row_bytes(self) -> int:
        """Memory a call works with per state row (:func:`_selection_bytes`)."""
        return _selection_bytes(self.law, 4, 5)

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
    running_rows_only = False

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

    def row_bytes(self) -> int:
        """Memory a call works with per state row (:func:`_selection_bytes`), the mixed gain
        (n x n per row) included."""
        n = self.law.means.shape[1]
        return _selection_bytes(self.law, 8, 6) + 8 * 2 * n * n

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
        W = self.weights(X)[:, None, :]  # (R, 1, N): a product per row, as in _quadratic_forms
        Kbar = np.matmul(W, self._K)[:, 0].reshape(R, n, n)
        target = np.einsum("rij,rj->ri", Kbar, X) + np.matmul(W, self._b)[:, 0]
        return self.law.controls(X, target)


def policy_for_law(law: FeedbackLaw, kind: str = "nearest"):
    """The policy of :data:`LAW_POLICIES` named ``kind`` over an existing law (every policy but the
    receding one, which plans with the result's model:
    :func:`periodic_ocp.control.factory.make_policy`)."""
    if kind == "nearest":
        return NearestMeanPolicy(law, "euclidean")
    if kind == "nearest-mahalanobis":
        return NearestMeanPolicy(law, "mahalanobis")
    if kind == "mixture":
        return MixturePolicy(law)
    if kind == "clock":
        return ClockPolicy(law)
    raise InputError("policy", f"the policies over a law are {', '.join(LAW_POLICIES)}, not {kind!r}; the receding "
                               "policy is built from a result (periodic_ocp.control.factory.make_policy)")
