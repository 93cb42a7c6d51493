"""The problem fingerprint a result records: the problem's a(x), B(x), q(x) and sigma at a few
of the cycle's nodes, so that a result is not used with a problem edited since its solve.

:func:`problem_fingerprint` makes it at the solve; :func:`fingerprint_difference` compares a
rebuilt problem's values with it (:func:`periodic_ocp.results.provenance.check_problem_fingerprint`);
:func:`check_fingerprint` checks a file's record for its form, and :func:`check_step` that the
file's period is the one its cycle was solved at.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from ..errors import ResultFileError
from ..ring.controls import least_squares_controls

FINGERPRINT_NODES = 8  # nodes of the cycle the fingerprint evaluates the problem at
FINGERPRINT_KEYS = ("nodes", "drift", "noise", "cost", "sigma")
# How close a rebuilt problem's values must be to the recorded ones. Both are the problem's own
# (uncompiled) CasADi Functions evaluated in double precision at the same inputs, the recorded
# means, which the file keeps bit for bit: on one machine and CasADi version they agree exactly.
# Across machines (libm's exp, sin, ... differ by an ulp) and CasADi versions (which may order or
# fold operations differently) they differ by a few ulps, amplified by cancellation inside an
# entry, or by an ill-conditioned solve inside a drift (a rigid body's mass matrix), to perhaps
# 1e-12 of the quantity's size. FINGERPRINT_RTOL leaves three orders of margin above that, and
# any edit that matters to the result changes these values far more (1e-9 relative is below
# the solve's own tolerances). The denominator of each entry's relative difference is floored
# at FINGERPRINT_FLOOR times the largest magnitude of that quantity over the nodes, i.e. an
# absolute tolerance of 1e-12 times the quantity's scale: an entry that is zero, or cancels to
# nearly zero, is compared against its quantity's scale, not its own rounding.
FINGERPRINT_RTOL = 1e-9
FINGERPRINT_FLOOR = 1e-3
# How close a file's feed-forward controls must be to the Euler controls recomputed at its step
# (check_step), relative to the larger of the controls and the drift's share B^+ a. The same
# numbers through the same least squares, on another machine's LAPACK at most: rounding times the
# conditioning of B^T B, far below this; a period changed by a thousandth is far above it.
STEP_RTOL = 1e-6


def fingerprint_nodes(N: int, count: int = FINGERPRINT_NODES) -> list[int]:
    """``count`` evenly spaced node indices of a ring of N nodes (all N when N <= count)."""
    if N <= count:
        return list(range(N))
    return [(j * N) // count for j in range(count)]


def fingerprint_values(problem, X: np.ndarray) -> dict:
    """``{"drift": (k, n), "noise": (k, n, m), "cost": (k,), "sigma": float}`` as JSON lists: the
    problem's a, B and q at the rows of X (k, n) (:meth:`periodic_ocp.problem.problem.Problem.evaluate`,
    at its runtime parameters' values), and its sigma. The controlled drift ``a(x) + B(x) u`` at
    the result's feed-forward controls is fixed by a and B."""
    return _values(problem, *problem.evaluate(np.asarray(X, dtype=float).reshape(-1, problem.n)))


def _values(problem, A: np.ndarray, B: np.ndarray, q: np.ndarray) -> dict:
    return {"drift": A.tolist(), "noise": B.tolist(), "cost": q.tolist(), "sigma": float(problem.sigma)}


def problem_fingerprint(problem, means: np.ndarray) -> dict:
    """The fingerprint a result records of its problem: :func:`fingerprint_values` at
    :func:`fingerprint_nodes` of ``means`` (N, n) (those whose state is finite), with the node
    indices. It evaluates the problem at all N means and keeps those nodes: in a solve the
    feed-forward controls have just evaluated it there, so this reuses their evaluator (about
    0.15 ms on the oscillator at N = 150)."""
    means = np.asarray(means, dtype=float)
    nodes = [i for i in fingerprint_nodes(means.shape[0]) if np.all(np.isfinite(means[i]))]
    A, B, q = problem.evaluate(means)
    return {"nodes": nodes, **_values(problem, A[nodes], B[nodes], q[nodes])}


def relative_difference(old, new) -> tuple[float, Optional[tuple]]:
    """The largest entrywise relative difference of two arrays of one shape, with the floor of
    :data:`FINGERPRINT_FLOOR` times ``old``'s largest magnitude on the denominator (see
    :data:`FINGERPRINT_RTOL`), and its index (None when they are equal). Equal non-finite
    entries count as equal, any other non-finite difference as inf; other shapes: inf."""
    old, new = np.asarray(old, dtype=float), np.asarray(new, dtype=float)
    if old.shape != new.shape:
        return math.inf, None
    if old.size == 0:
        return 0.0, None
    finite = np.isfinite(old)
    scale = float(np.max(np.abs(old[finite]))) if finite.any() else 0.0
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        denom = np.maximum(np.maximum(np.abs(old), np.abs(new)), FINGERPRINT_FLOOR * scale)
        rel = np.abs(new - old) / denom
    same = (old == new) | (np.isnan(old) & np.isnan(new))
    rel = np.where(same, 0.0, np.where(np.isfinite(rel), rel, math.inf))
    k = int(np.argmax(rel))
    worst = float(rel.reshape(-1)[k])
    return worst, (tuple(int(i) for i in np.unravel_index(k, rel.shape)) if worst > 0 else None)


def fingerprint_difference(recorded: dict, current: dict) -> tuple[float, str, Optional[int]]:
    """The largest relative difference (:func:`relative_difference`) between a recorded
    fingerprint and the values :func:`fingerprint_values` gives now at its nodes, and where:
    ``(difference, quantity, node index, or None for sigma or when they agree)``."""
    worst = (0.0, "drift", None)
    for key in ("drift", "noise", "cost", "sigma"):
        rel, index = relative_difference(recorded[key], current[key])
        if rel > worst[0]:
            node = recorded["nodes"][index[0]] if index and key != "sigma" else None
            worst = (rel, key, node)
    return worst


def check_fingerprint(path, fp, N: int, n: int, m: int) -> None:
    """The metadata's ``problem_fingerprint``, checked for its form: ``{}``, or the keys
    :data:`FINGERPRINT_KEYS` with increasing node indices in [0, N) and values of their shapes."""
    if not isinstance(fp, dict):
        raise ResultFileError(path, f"'problem_fingerprint' must be an object, got {type(fp).__name__}")
    if not fp:
        return
    if set(fp) != set(FINGERPRINT_KEYS):
        raise ResultFileError(path, f"'problem_fingerprint' must have the entries {', '.join(FINGERPRINT_KEYS)}, "
                                    f"got {', '.join(sorted(map(str, fp)))}")
    nodes = fp["nodes"]
    if (not isinstance(nodes, list) or not all(isinstance(i, int) and not isinstance(i, bool) for i in nodes)
            or nodes != sorted(set(nodes)) or any(not 0 <= i < N for i in nodes)):
        raise ResultFileError(path, f"'problem_fingerprint' nodes must be increasing node indices in [0, {N}), "
                                    f"got {nodes!r}")
    k = len(nodes)
    for key, shape in (("drift", (k, n)), ("noise", (k, n, m)), ("cost", (k,)), ("sigma", ())):
        try:
            a = np.asarray(fp[key], dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.shape != shape or not _numbers(fp[key]):
            raise ResultFileError(path, f"'problem_fingerprint' {key} must be numbers of shape {shape}")


def _numbers(v) -> bool:
    if isinstance(v, list):
        return all(_numbers(x) for x in v)
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_step(path, res) -> None:
    """ResultFileError unless the result's feed-forward controls at the fingerprint's nodes are
    the Euler step's at ``h = period / N``, ``u_i = B_i^+ ((x_{i+1} - x_i) / h - a_i)``
    (:func:`periodic_ocp.ring.controls.feedforward_controls`) under the drift a and noise B the
    fingerprint records. The period is a scalar of the metadata, which the checksums cannot keep
    a forger from rewriting and resealing, while the controls were computed from it at the solve:
    so the period is checked against them, whatever it is (a free period's too). A file without a
    fingerprint is not checked (it is used unchecked, :mod:`periodic_ocp.results.provenance`)."""
    fp = res.problem_fingerprint
    if not fp or res.controls is None:
        return
    nodes = fp["nodes"]
    A, B = np.asarray(fp["drift"], dtype=float), np.asarray(fp["noise"], dtype=float)
    X, Xn, U = res.means[nodes], res.next_means[nodes], res.controls[nodes]
    h = res.period / res.N
    try:
        with np.errstate(all="ignore"):
            want = least_squares_controls(A, B, X, Xn, h)
            drift_share = least_squares_controls(A, B, X, X, 1.0)  # -B^+ a
    except np.linalg.LinAlgError:
        raise ResultFileError(path, "'problem_fingerprint' noise is rank-deficient at a node: not a "
                                    "problem's") from None
    rows = np.all(np.isfinite(np.concatenate([want, U, drift_share], axis=1)), axis=1)
    if not rows.any():
        return
    scale = max(float(np.max(np.abs(np.concatenate([U[rows], want[rows], drift_share[rows]])))), 1e-300)
    gap = np.abs(U[rows] - want[rows]).max(axis=1) / scale
    if gap.max() <= STEP_RTOL:
        return
    # the step the controls were computed at: u - (-B^+ a) = B^+ (x_{i+1} - x_i) / h
    moved = least_squares_controls(np.zeros_like(A[rows]), B[rows], X[rows], Xn[rows], 1.0)
    inv_h = float(np.sum(moved * (U[rows] - drift_share[rows])) / max(np.sum(moved * moved), 1e-300))
    fitted = (f"those of a step h = {1 / inv_h:.6g}, a period of {res.N / inv_h:.6g}, not of" if inv_h > 0
              else "not those of")
    node = np.asarray(nodes)[rows][int(np.argmax(gap))]
    raise ResultFileError(path, f"period {res.period:g} does not match its cycle: the feed-forward controls "
                                f"(at node {node}, a relative {gap.max():.3g} off) are {fitted} the step "
                                f"T / N = {h:.6g} under the drift and noise of its fingerprint: the period "
                                "(or the fingerprint) was changed after the solve; re-solve")
