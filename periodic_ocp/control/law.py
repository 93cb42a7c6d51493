"""The feedback law of a ring (method notes 4 and 4b): per-node affine laws and the control that
makes the Euler step produce their conditional means.

The conditional mean of the next node given the current one is
``E[x_{i+1} | x_i = x] = xbar_{i+1} + K_i (x - xbar_i)``, ``K_i = S_{i+1,i} S_i^-1``, and the control
is the one that makes the Euler step produce it::

    u(x) = B(x)^+ ((E[x' | x] - x) / h - a(x))

(the paper's printed eq. 10 drops both the 1/h and the current state). With the closure
``x_N = P x_0 + c`` the successor of node N-1 is ``P xbar_0 + c`` and its gain is ``P K_{N-1}``.

The gains come from one of three sources, ``"ring"``, ``"chain"`` and ``"riccati"``
(:mod:`periodic_ocp.solver.gains`). Which is the default is decided by closed-loop cost (see
``benchmarks/bench_policy.py``); ``Options.gains`` holds it.

With a closure other than the identity (the walker's mirror map: one step per ring, the next step
the same with the legs swapped) one ring is only part of the orbit in state space: the law is
unfolded over ``T^j`` of the ring, ``T(x) = P x + c``, until ``T^k`` is the identity (k = 2 for a
mirror), with means ``T^j xbar_i``, gains ``P^j K_i P^-j`` and marginals ``P^j S_i P^-jT``, so that
a time-invariant policy finds the state's node in any copy
(:func:`periodic_ocp.problem.closure.unfold_law`).

Node selection (:mod:`periodic_ocp.control.policies`) needs a precision along the cycle: the
marginals S_i have an (almost) unbounded variance along the cycle's tangent (the phase
direction, method notes 5), which would make a Mahalanobis distance or a mixture weight blind
along the cycle. For node selection only, the precision is therefore completed along the unit
tangent t_i with the node spacing s_i: ``Lambda_i = S_i^+ + t_i t_i^T / s_i^2``
(:meth:`FeedbackLaw.selection_precisions`), i.e. each component covers its own stretch of the
cycle and the mixture covers the cycle once. The gains themselves are untouched.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError
from ..problem.closure import unfold_law
from ..problem.problem import Problem
from ..problem.winding import wrap
from ..ring.controls import control_from_target, feedforward_controls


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
        source = result.gain_source(gains)
        if problem.n != result.n or problem.m != result.m:
            raise InputError("problem", f"has n={problem.n}, m={problem.m}; the result has n={result.n}, m={result.m}")
        K = result.gains_from(source)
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

    def feedforward(self) -> np.ndarray:
        """The open-loop controls (N', m) along the unfolded cycle: node i's control that takes
        its mean to its successor's."""
        return feedforward_controls(self.problem, self.means, self.next_means, self.h)
