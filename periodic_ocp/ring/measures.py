"""Measures of a ring's node states, shared by the solver and the studies: how far the nodes
spread around their centroid (a ring collapsed onto a fixed point spreads 0) and the scale of
each component over the cycle (what the studies measure distances in), and whether a ring has
collapsed onto a fixed point."""

from __future__ import annotations

import numpy as np


def rms_spread(X: np.ndarray) -> float:
    """The nodes' RMS distance from their centroid, X (N, n): 0 for a ring collapsed onto one state."""
    X = np.asarray(X, dtype=float)
    return float(np.sqrt(np.mean(np.sum((X - X.mean(axis=0)) ** 2, axis=1))))


def component_scale(states: np.ndarray) -> np.ndarray:
    """The scale s (n,) of each component over a cycle's states (N, n): its standard deviation
    over the nodes, floored at 1e-3 of the largest (a component that barely moves would otherwise
    magnify noise), and 1 for every component of a cycle that is a point."""
    s = np.std(np.asarray(states, dtype=float), axis=0)
    return np.maximum(s, 1e-3 * s.max() if s.max() > 0 else 1.0)


def collapsed(X: np.ndarray, start_spread: float = 0.0, rtol: float = 1e-6) -> bool:
    """Whether the nodes X (N, n) all sit on one state, the fixed point a ring collapses onto: a
    spread (:func:`rms_spread`) at most ``rtol`` of ``start_spread`` (the start's), or, from a
    start that had none, of round-off size (1e-12 of the states' magnitude). A collapse ends at
    round-off (the oscillator at T = 5: 2.5e-11 of a start's 3.4), a cycle at its own size."""
    X = np.asarray(X, dtype=float)
    return rms_spread(X) <= max(rtol * start_spread, 1e-12 * (1.0 + float(np.abs(X).max())))
