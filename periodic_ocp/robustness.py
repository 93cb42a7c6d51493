"""Robustness of the feedback law under state perturbations (the paper's Fig. 4).

Start runs from states on the cycle pushed off it at increasing magnitudes, simulate the closed
loop for several periods and classify each run:

* ``recovered``: over the last period every recorded state is within ``tol`` of the cycle, the
  distance being the scaled nearest-node distance ``min_i max_j |x_j - xbar_ij| / s_j``;
* ``failed``: the problem's failure test fired at some point (for the walker: the trunk fell), or
  the run diverged;
* ``other``: neither (still on the way back, or settled elsewhere).

Perturbations. The start ``x = xbar_i + m D w`` takes a random node i, a magnitude m and
``w ~ N(0, I)``; ``D = diag(s)`` scales each component by its spread over the cycle (its standard
deviation over the nodes, floored at ``1e-3`` of the largest), so that m is dimensionless and a
perturbation of m = 1 is as large as the cycle's own excursion in every component. ``mask``
restricts the perturbed components (the walker perturbs positions and velocities, not the
activation filters). The same (node, w) draws are used at every magnitude and for every policy, so
the comparison is paired.

Policies. ``"feedback"``: the law of the posterior, time-invariant (nearest mean by default, or
Mahalanobis nearest, or the mixture) or ``"clock"`` (node ``start + k``, the time-indexed law from
each run's start node); ``"feedforward"``: the cycle's open-loop controls
``u_i = B^+((xbar_{i+1} - xbar_i)/h - a(xbar_i))`` played on the ring's clock from the start node,
no state feedback. Simulations are deterministic by default (``noise=0``): the question is
whether the law brings a perturbed state back, not the stationary spread; ``noise=1`` adds the
model's noise.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Sequence

import numpy as np

from .errors import InputError
from .policy import FeedbackLaw, control_from_target, policy_for_law
from .problem import Problem
from .simulate import simulate
from .validation import integer, positive_float

OUTCOMES = ("recovered", "failed", "other")


@dataclasses.dataclass(frozen=True)
class RobustnessStudy:
    """Outcomes of a perturbation study.

    magnitudes (M,); outcome[key] (M, R) strings of :data:`OUTCOMES` for each key
    ``"{policy}/{integrator}"``; final_distance[key] (M, R) scaled distance to the cycle over the
    last period (inf for failed runs); projections[key] (M, R, K, 2) the recorded states projected
    on the two leading principal directions of the cycle's means (for the figure); cycle_projection
    (N', 2) the means so projected; scale (n,) the per-component scale s; settings: what was run.
    """

    magnitudes: np.ndarray
    outcome: dict
    final_distance: dict
    projections: dict
    cycle_projection: np.ndarray
    scale: np.ndarray
    last_period_mean: dict
    settings: dict

    def fraction(self, key: str, outcome: str = "recovered") -> np.ndarray:
        """Fraction of runs per magnitude with that outcome: (M,)."""
        return (self.outcome[key] == outcome).mean(axis=1)

    def table(self) -> list[dict]:
        """One row per magnitude: the recovered and failed fractions for every key."""
        rows = []
        for k, m in enumerate(self.magnitudes):
            row = {"magnitude": float(m)}
            for key in self.outcome:
                row[f"{key} recovered"] = float(self.fraction(key)[k])
                row[f"{key} failed"] = float(self.fraction(key, "failed")[k])
            rows.append(row)
        return rows

    def summary(self) -> dict:
        """JSON-ready: settings, magnitudes and the fractions (no trajectories)."""
        return dict(settings=self.settings, magnitudes=self.magnitudes.tolist(),
                    recovered={k: self.fraction(k).tolist() for k in self.outcome},
                    failed={k: self.fraction(k, "failed").tolist() for k in self.outcome},
                    table=self.table())


class StartClockPolicy:
    """The clock-indexed feedback law from per-run start nodes: node ``(start + k) mod N``."""

    name = "clock"

    def __init__(self, law: FeedbackLaw, start_nodes: np.ndarray):
        self.law = law
        self.start = np.asarray(start_nodes, dtype=int)

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        idx = (self.start + k) % self.law.N
        return self.law.controls(X, self.law.targets(X, idx))


class FeedforwardPolicy:
    """Open-loop cycle controls on the ring's clock from per-run start nodes (no feedback)."""

    name = "feedforward"

    def __init__(self, law: FeedbackLaw, start_nodes: np.ndarray):
        self.law = law
        self.start = np.asarray(start_nodes, dtype=int)
        self.u = control_from_target(law.problem, law.means, law.next_means, law.h)  # (N', m)

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        return self.u[(self.start + k) % self.law.N]


def principal_directions(means: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and the two leading principal directions (2, n) of the scaled means (N, n)."""
    Z = means / scale
    centre = Z.mean(axis=0)
    _, _, Vt = np.linalg.svd(Z - centre, full_matrices=False)
    return centre, Vt[:2]


def perturbation_study(result, problem: Problem, *, magnitudes: Sequence[float], runs: int = 20,
                       periods: int = 5, feedback: str = "nearest", gains: str = "default",
                       integrators: Sequence[tuple[str, int]] = (("euler", 1), ("rk4", 4)),
                       failure: Optional[Callable[[np.ndarray], np.ndarray]] = None,
                       mask: Optional[np.ndarray] = None, distance_mask: Optional[np.ndarray] = None,
                       tol: float = 0.25, noise: float = 0.0,
                       seed: int = 0, record_every: int = 1, progress: bool = False) -> RobustnessStudy:
    """Run the study (module docstring) for the feedback and the feed-forward policy.

    Args:
        result: a converged :class:`RingResult`; problem: its problem.
        magnitudes: perturbation sizes m (in units of the cycle's spread, > 0).
        runs: R runs per magnitude; periods: simulated length in periods of the *orbit* (for a
            mirror ring, one period is two rings: a stride).
        failure: ``failure(X (R, n)) -> (R,) bool``, true where a state counts as failed.
        mask: (n,) bool, the components to perturb (default all).
        distance_mask: (n,) bool, the components the distance to the cycle is measured on
            (default all; the walker uses its positions and velocities: its activation filters,
            tau = 2 h, are integrated differently by a finer integrator).
        tol: recovered when the scaled distance to the cycle stays below this over the last period.
        integrators: (name, substeps) pairs for :func:`periodic_ocp.simulate.simulate`; the
            substep is ``h / substeps``.
    """
    mags = np.asarray(magnitudes, dtype=float).reshape(-1)
    if mags.size == 0 or not np.all(np.isfinite(mags)) or np.any(mags <= 0):
        raise InputError("magnitudes", f"must be a non-empty list of positive finite numbers, got {magnitudes!r}")
    R = integer("runs", runs, 1)
    periods = integer("periods", periods, 1)
    tol = positive_float("tol", tol)
    if not (np.isfinite(noise) and noise >= 0):
        raise InputError("noise", f"must be a finite number >= 0, got {noise!r}")
    law = FeedbackLaw.from_result(result, problem, gains)
    fb = None if feedback == "clock" else policy_for_law(law, feedback)
    n = law.means.shape[1]
    if mask is None:
        mask = np.ones(n, dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (n,) or not mask.any():
        raise InputError("mask", f"must be a boolean array of shape ({n},) with at least one True")
    dmask = np.ones(n, dtype=bool) if distance_mask is None else np.asarray(distance_mask, dtype=bool)
    if dmask.shape != (n,) or not dmask.any():
        raise InputError("distance_mask", f"must be a boolean array of shape ({n},) with at least one True")
    spread = law.means.std(axis=0)
    scale = np.maximum(spread, 1e-3 * spread.max() if spread.max() > 0 else 1.0)
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, law.N, size=R)
    W = rng.standard_normal((R, n)) * mask
    M = mags.size
    start_nodes = np.tile(nodes, M)
    X0 = law.means[start_nodes] + (np.repeat(mags, R)[:, None] * W[None].repeat(M, 0).reshape(M * R, n)) * scale
    steps = periods * law.N
    last = law.N // record_every
    centre, V = principal_directions(law.means, scale)

    def distance(S):  # S (K, RR, n) -> (K, RR) scaled nearest-node distance
        K, RR, _ = S.shape
        Z = (S / scale)[..., dmask].reshape(K * RR, int(dmask.sum()))
        Mz = (law.means / scale)[:, dmask]
        best = np.full(K * RR, np.inf)
        for i in range(law.N):  # nodes in a loop keep memory at O(K R n)
            best = np.minimum(best, np.abs(Z - Mz[i]).max(axis=1))
        return best.reshape(K, RR)

    outcome, final_distance, projections, last_mean = {}, {}, {}, {}
    if fb is None:  # the clock must start at each run's own node
        fb = StartClockPolicy(law, start_nodes)
    policies = (("feedback", fb), ("feedforward", FeedforwardPolicy(law, start_nodes)))
    for integrator, substeps in integrators:
        for pname, pol in policies:
            key = f"{pname}/{integrator}"
            roll = simulate(problem, pol, X0, steps=steps, h=law.h, seed=seed, record_every=record_every,
                            progress=progress, name=key, integrator=integrator, substeps=substeps,
                            noise_scale=noise)
            S = roll.states  # (K, M R, n)
            failed = roll.diverged.copy()
            if failure is not None:
                for k in range(S.shape[0]):
                    failed |= np.asarray(failure(S[k]), dtype=bool)
            dist = distance(S[-last:]).max(axis=0)
            dist[failed] = np.inf
            out = np.where(failed, "failed", np.where(dist <= tol, "recovered", "other"))
            outcome[key] = out.reshape(M, R)
            final_distance[key] = dist.reshape(M, R)
            last_mean[key] = S[-last:].mean(axis=0).reshape(M, R, n)
            projections[key] = (((S / scale) - centre) @ V.T).transpose(1, 0, 2).reshape(M, R, S.shape[0], 2)
    settings = dict(runs=R, periods=periods, feedback=feedback, gains=gains, tol=tol, noise=noise,
                    seed=seed, integrators=[list(i) for i in integrators], steps=steps, h=law.h,
                    perturbed=int(mask.sum()), distance_on=int(dmask.sum()), nodes_in_orbit=law.N)
    return RobustnessStudy(mags, outcome, final_distance, projections,
                           ((law.means / scale) - centre) @ V.T, scale, last_mean, settings)
