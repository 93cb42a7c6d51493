"""The ring's neighbourhood: where a closed loop still counts as running on the ring's cycle.

A rollout can leave the cycle without any number overflowing: the collapsed ring of a short
period (the oscillator at T = 5, h = 0.05) drives its states tens to millions of marginal spreads
away while the state cost stays bounded, and its average cost rate came out as 1e38 with no
rollout flagged. :class:`Neighbourhood` is the test that catches it: a state's distance to the
ring is ``min_i max_j |x_j - xbar_ij| / s_ij``, the number of marginal spreads
(``s_ij = sqrt(S_i[j, j])``, the posterior's per-coordinate standard deviation at node i) by which
it misses the nearest node in the worst coordinate, and a rollout farther than ``radius`` spreads
for ``steps`` consecutive steps has diverged.

Why marginal spreads per coordinate rather than a Mahalanobis distance: the marginals have an
almost unbounded variance along the cycle's tangent (the phase, method notes 5), and completing
that direction with the node spacing (as node selection does, :mod:`periodic_ocp.control.policies`) makes
a collapsed ring, whose nodes almost coincide, infinitely precise along it: every state would be
far. The diagonal spreads include the phase's variance, so the test is lenient along the cycle
and strict only about leaving it. Measured on the oscillator: on its cycle (T = 7.5) under the
model's full noise, 20 rollouts of 20,000 steps of the nearest, clock and mixture laws never came
farther than 0.16 spreads; on the collapsed ring (T = 5) the clock law's states sat at a median of
57 spreads and the nearest law's at millions. The default radius of 10 lies between, with room
on both sides.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..errors import InputError
from ..problem.winding import wrap
from ..ring.measures import component_scale
from ..validation import integer

DEFAULT_RADIUS = 10.0  # marginal spreads: far beyond any noisy excursion of a cycle that holds
_CHUNK_ELEMENTS = 2 ** 20  # states x nodes per block of the distance computation


@dataclasses.dataclass(frozen=True)
class Neighbourhood:
    """The states within ``radius`` marginal spreads of some node of the ring.

    means: (N, n) the nodes (the law's, unfolded over the closure's orbit); spreads: (N, n) the
    marginal standard deviations, > 0; radius: spreads, > 0; steps: how many consecutive steps
    outside make a rollout diverged, >= 1; turns: (n,) the winding coordinates' turns (0 where a
    coordinate does not wind; None: none winds), along which differences are taken modulo the turn.
    """

    means: np.ndarray
    spreads: np.ndarray
    radius: float = DEFAULT_RADIUS
    steps: int = 1
    turns: Optional[np.ndarray] = None

    def __post_init__(self):
        means = np.asarray(self.means, dtype=float)
        spreads = np.asarray(self.spreads, dtype=float)
        if means.ndim != 2 or not np.all(np.isfinite(means)):
            raise InputError("means", f"must be a finite (N, n) array, got shape {means.shape}")
        if spreads.shape != means.shape or not np.all(np.isfinite(spreads)) or not np.all(spreads > 0):
            raise InputError("spreads", f"must be a finite positive array of the means' shape {means.shape}, "
                                        f"got shape {spreads.shape}")
        radius = float(self.radius)
        if not (np.isfinite(radius) and radius > 0):
            raise InputError("radius", f"must be a finite number of spreads > 0, got {self.radius!r}")
        object.__setattr__(self, "means", means)
        object.__setattr__(self, "spreads", spreads)
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "steps", integer("steps", self.steps, 1))
        turns = np.zeros(means.shape[1]) if self.turns is None else np.asarray(self.turns, dtype=float)
        if turns.shape != (means.shape[1],) or not np.all(np.isfinite(turns)) or np.any(turns < 0):
            raise InputError("turns", f"must be {means.shape[1]} finite turns >= 0 (0: not winding), got {self.turns!r}")
        object.__setattr__(self, "turns", turns)

    @property
    def _by_coordinate(self):
        """(means^T, 1 / spreads^T), each (n, N) and contiguous: the rows the distance loops over."""
        cached = self.__dict__.get("_cols")
        if cached is None:
            cached = (np.ascontiguousarray(self.means.T), np.ascontiguousarray(1.0 / self.spreads.T))
            object.__setattr__(self, "_cols", cached)
        return cached

    def _difference(self, Y: np.ndarray, means_t: np.ndarray, j: int) -> np.ndarray:
        """Coordinate j of every state minus every node, (r, N), modulo its turn if it winds."""
        return wrap(Y[:, j:j + 1] - means_t[j], self.turns[j])

    @classmethod
    def of_law(cls, law, radius: float = DEFAULT_RADIUS, steps: int = 1) -> "Neighbourhood":
        """The neighbourhood of a :class:`periodic_ocp.control.law.FeedbackLaw` (its unfolded means and
        marginals). A spread below 1e-9 of the largest is raised to that, so that a coordinate the
        posterior pins down (the noise floor's 1e-6 is the smallest variance in practice) cannot
        make every state far. A spread above the cycle's own size (the largest of its components'
        scales over the nodes, :func:`periodic_ocp.ring.measures.component_scale`) is lowered to it:
        a ring near the end of its cycles has marginals far wider than the cycle (the oscillator
        at T = 6: spreads up to 29 around a cycle of scale 1.1), and a law whose states wander 20
        cycle sizes away, at a closed-loop rate of 6.6e5 against 2.1 on the cycle, would count
        as running on it. On the cycle (T = 7.5) under the full noise the farthest state of 20
        rollouts is 0.16 of the (uncapped) spreads, well inside either bound."""
        spreads = np.sqrt(np.maximum(np.einsum("nii->ni", np.asarray(law.cov, dtype=float)), 0.0))
        floor = 1e-9 * max(float(spreads.max()), 1e-300)
        size = float(component_scale(law.means).max())
        return cls(law.means, np.clip(spreads, floor, max(size, floor)), radius, steps, law.turns)

    def distance(self, X: np.ndarray) -> np.ndarray:
        """Each state's distance to the ring in marginal spreads: X (R, n) -> (R,), inf for a
        non-finite state."""
        X = np.asarray(X, dtype=float)
        N, n = self.means.shape
        if X.ndim != 2 or X.shape[1] != n:
            raise InputError("X", f"must be (R, {n}) states, got shape {X.shape}")
        means_t, inv_t = self._by_coordinate
        out = np.empty(X.shape[0])
        block = max(1, _CHUNK_ELEMENTS // N)
        for start in range(0, X.shape[0], block):  # bounded memory for many rollouts
            Y = X[start:start + block]
            # one coordinate at a time: an (r, N) running maximum is several times faster than a
            # reduction over an (r, N, n) array's short last axis
            acc = np.abs(self._difference(Y, means_t, 0)) * inv_t[0]
            for j in range(1, n):
                np.maximum(acc, np.abs(self._difference(Y, means_t, j)) * inv_t[j], out=acc)
            out[start:start + block] = acc.min(axis=1)
        return np.where(np.all(np.isfinite(X), axis=1), out, np.inf)

    def outside(self, X: np.ndarray) -> np.ndarray:
        """(R,) bool: states farther than ``radius`` spreads from every node."""
        return self.distance(X) > self.radius
