"""The measures of a comparison (:mod:`periodic_ocp.studies.compare`, whose docstring defines them):
a cycle aligned in phase onto the ring's, the control gains of the ring's law, the cycle's unit
tangents and the gains' errors along and across it.
"""

from __future__ import annotations

import math

from typing import Optional

import casadi as ca
import numpy as np

from ..problem import closure
from ..problem.problem import Problem
from ..problem.winding import wrap
from .search import golden_section


def align_phase(segment: np.ndarray, means: np.ndarray, P: np.ndarray, c: np.ndarray,
                search: Optional[range] = None, turns: Optional[np.ndarray] = None) -> tuple[float, float]:
    """Best constant phase shift of ``segment`` (K, n) onto the ring: ``(shift, rms)``.

    Integer search over ``search`` (default: one ring before to two after, enough for a
    segment within a period of the ring's copies), then a golden-section refinement in the
    neighbouring node interval. ``turns`` (n,): the winding coordinates' turns (0 elsewhere), in
    the segment's units; their differences are taken modulo the turn, so a segment that has gone
    round more or fewer times than the copy it is matched with is as close. Copies that differ
    by whole turns then match equally well; of those the one nearest in the unwrapped angle is
    taken, so that the shift counts the segment's turns as well as its phase.
    """
    N = means.shape[0]
    turns = np.zeros(means.shape[1]) if turns is None else np.asarray(turns, dtype=float)
    j = np.arange(segment.shape[0], dtype=float)
    if search is None:
        search = range(-N, 2 * N)
    # the integer search on whole copies at once: distances of every segment row to every node
    ks = sorted({int(np.floor(s / N)) for s in (search.start, search.stop + segment.shape[0])}
                | set(range(search.start // N, (search.stop + segment.shape[0]) // N + 1)))
    copies = closure.copies(means, P, c, ks)
    orbit = np.vstack([copies[k] for k in ks])
    base = ks[0] * N
    diff = segment[:, None, :] - orbit[None, :, :]
    D = (wrap(diff, turns) ** 2).sum(axis=2)  # (K, nodes)
    starts = np.array([s for s in search if 0 <= s - base and s - base + segment.shape[0] <= orbit.shape[0]])
    idx = (starts[:, None] - base) + np.arange(segment.shape[0])[None, :]
    rows = np.arange(segment.shape[0])[None, :]
    costs = D[rows, idx].mean(axis=1)
    if np.any(turns):  # of the shifts as good modulo the turns, the nearest in the unwrapped angle
        ties = costs <= costs.min() * (1 + 1e-9) + 1e-300
        unwrapped = (diff ** 2).sum(axis=2)[rows, idx].mean(axis=1)
        costs = np.where(ties, unwrapped, np.inf)
    s0 = int(starts[int(np.argmin(costs))])

    def mse(s):
        return float(np.mean(np.sum(wrap(segment - closure.cycle_at(means, P, c, j + s), turns) ** 2, axis=1)))

    # refined in the neighbouring node interval (52 calls); the best point is kept in the bracket
    calls = golden_section(mse, s0 - 1.0, s0 + 1.0, 52)
    best = min([(mse(s0), float(s0))] + [(v, x) for x, v in calls])
    return float(best[1]), float(math.sqrt(best[0]))


# ---- gains ---------------------------------------------------------------------------------
def ring_control_gains(problem: Problem, means: np.ndarray, next_means: np.ndarray, gains: np.ndarray,
                       h: float) -> np.ndarray:
    """Control gains ``L_i = du/dx`` (N, m, n) of the ring's law at each node's mean.

    ``u(x) = B(x)^+ ((xbar_{i+1} + K_i (x - xbar_i) - x) / h - a(x))`` differentiated by CasADi
    at ``x = xbar_i`` (B^+ as the least-squares solve; B may depend on x).
    """
    n = problem.n
    x, xb, xn = ca.SX.sym("x", n), ca.SX.sym("xb", n), ca.SX.sym("xn", n)
    K = ca.SX.sym("K", n, n)
    B = problem.noise(x)
    u = ca.solve(ca.mtimes(B.T, B), ca.mtimes(B.T, (xn + ca.mtimes(K, x - xb) - x) / h - problem.drift(x)))
    J = ca.Function("ring_control_gain", [x, xb, xn, K], [ca.jacobian(u, x)]).map(means.shape[0])
    out = np.asarray(J(means.T, means.T, next_means.T, ca.horzcat(*[ca.DM(k) for k in gains])))
    return out.reshape(problem.m, means.shape[0], n).transpose(1, 0, 2)


def unit_tangents(means: np.ndarray, next_means: np.ndarray, prev_means: np.ndarray) -> np.ndarray:
    """Unit tangents of the cycle at each node (central differences): (N, n)."""
    t = next_means - prev_means
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def gain_errors(L: np.ndarray, L_ref: np.ndarray, tangents: np.ndarray) -> dict:
    """Relative Frobenius errors of gains L (K, m, n) against L_ref: overall, along, across the cycle."""
    D = L - L_ref
    along = np.einsum("kmn,kn->km", D, tangents)
    along_ref = np.einsum("kmn,kn->km", L_ref, tangents)
    proj = np.eye(L.shape[2])[None] - tangents[:, :, None] * tangents[:, None, :]
    across = np.einsum("kmn,knp->kmp", D, proj)
    across_ref = np.einsum("kmn,knp->kmp", L_ref, proj)
    per_node = np.linalg.norm(D, axis=(1, 2)) / np.linalg.norm(L_ref, axis=(1, 2))
    return dict(relative_frobenius=float(np.linalg.norm(D) / np.linalg.norm(L_ref)),
                along_cycle=float(np.linalg.norm(along) / np.linalg.norm(along_ref)),
                across_cycle=float(np.linalg.norm(across) / np.linalg.norm(across_ref)),
                per_node_median=float(np.median(per_node)), per_node_max=float(np.max(per_node)))
