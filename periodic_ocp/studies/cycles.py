"""The distinct cycles of many solves: a multistart study's grouping, and each cycle's stability.

A multistart study solves one problem (one N, one period) from K seeded starts and asks how many
different cycles the starts found. The converged rings' means (N, n) are compared by
:func:`aligned_distance`, which takes what makes two rings the same cycle although their arrays
differ:

* **the phase**: the ring's likelihood does not change when its nodes are rotated, so two starts
  reach the same cycle started at different nodes; ring B is compared with A shifted by s nodes;
* **the closure** ``x_N = P x_0 + c`` (:mod:`periodic_ocp.problem.closure`): node ``r + jN`` of a
  ring is ``T^j(x_r)``, ``T(x) = P x + c``. With a closure of order k (``T^k`` the identity: 1
  for a plain orbit, 2 for the walker's mirror, one step per ring with the legs swapped) the
  cycle is k rings long and the shifts run over its k N nodes; B shifted by N nodes is B's mirror
  image, the same gait half a stride later. Past node N-1 a shifted B continues through the
  closure (``T^j`` of its nodes), never by wrapping its own nodes round;
* **the winding coordinates** (:mod:`periodic_ocp.problem.winding`): an angle that keeps turning
  is the same modulo its turn, and the closure's ``c`` adds whole turns to it, so the
  differences are taken modulo the turn.

:func:`distinct_cycles` groups the results by that distance, :func:`cycle_stability` gives a
cycle's closed-loop Floquet multipliers (:func:`periodic_ocp.studies.robustness.floquet_multipliers`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Optional, Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from ..errors import InputError
from ..problem.closure import closure_order, copies
from ..problem.problem import Problem
from ..problem.winding import wrap
from ..results.provenance import check_problem_fingerprint
from ..results.result import RingResult
from .robustness import floquet_multipliers

# The grouping's default tolerance, in spreads of each component along the cycle (the units of
# aligned_distance). Measured (distinct_cycles' docstring): within one cycle at most 0.054, between
# two cycles at least 1.33 (the acrobot's nearest pair); the bound within a cycle is half a node's
# step along it.
DEFAULT_TOL = 0.3
# a component's spread is floored at this fraction of the largest component's (aligned_distance's
# docstring: a constant component would divide by zero)
SPREAD_FLOOR = 1e-3
# relative agreement of the periods of the results grouped together
PERIOD_RTOL = 1e-9
# entries of the shifted-difference array computed at once (8 bytes each): 16 MiB
CHUNK_ENTRIES = 2 ** 21


def orbit_order(problem: Problem) -> Optional[int]:
    """The order k of the problem's closure modulo its winding turns (1 for the identity and for a
    whole turn of a winding angle, 2 for a mirror), or None when it has none up to 8 (a closure
    that never returns; :func:`periodic_ocp.problem.closure.closure_order`)."""
    try:
        return closure_order(problem.closure_P, problem.closure_c, turns=problem.turns)
    except InputError:
        return None


def continued(means: np.ndarray, problem: Problem, first: int, count: int) -> np.ndarray:
    """Nodes ``first .. first + count - 1`` of the ring continued through its closure: node
    ``r + jN`` is ``T^j(x_r)`` (any integer j). means (N, n) -> (count, n)."""
    N = means.shape[0]
    j = np.arange(first, first + count)
    k, r = np.divmod(j, N)
    by_copy = copies(means, problem.closure_P, problem.closure_c, [int(kk) for kk in np.unique(k)])
    out = np.empty((count, means.shape[1]))
    for kk, block in by_copy.items():
        out[k == kk] = block[r[k == kk]]
    return out


def cycle_spread(means: np.ndarray, problem: Problem) -> np.ndarray:
    """Each component's standard deviation along the whole cycle (n,): over the k N nodes of the
    closure's orbit (one ring when the closure has no order), a winding coordinate unwrapped along
    the nodes first (so a ring stored modulo the turn has the spread of the path it runs)."""
    k = orbit_order(problem) or 1
    X = continued(means, problem, 0, k * means.shape[0])
    if np.any(problem.turns):
        steps = wrap(np.diff(X, axis=0), problem.turns)
        X = np.vstack([X[:1], X[:1] + np.cumsum(steps, axis=0)])
    return X.std(axis=0)


def _ring(field: str, X, problem: Problem) -> np.ndarray:
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 1 or X.shape[1] != problem.n:
        raise InputError(field, f"must be ring means (N, n) with n = {problem.n} (the problem's states), "
                                f"got shape {X.shape}")
    if not np.all(np.isfinite(X)):
        raise InputError(field, "must be finite (a diverged solve's means cannot be compared)")
    return X


def aligned_distance(A, B, problem: Problem) -> tuple[float, int]:
    """How far apart two rings A, B (N, n) of ``problem`` are as cycles: ``(distance, shift)``.

    The distance is ``min_s max_{i, j} |A_ij - B_{i+s, j}| / sigma_j`` over the nodes i of A and the
    components j (a winding coordinate's difference modulo its turn), with B continued through
    the closure past node N-1 (node ``r + mN`` is ``T^m(B_r)``). The shifts s run over the cycle's
    k N nodes, 0 <= s < k N, k the closure's order (module docstring); for a closure with no
    order over -N < s < N, B continued backwards through ``T^-1`` too. ``shift`` is the best s
    (the smallest of equal ones): ``A_i ~ B_{i+shift}``. A is B started ``shift`` nodes later.

    The scale sigma_j is the larger of the two rings' spreads of component j along the cycle
    (:func:`cycle_spread`: its standard deviation over the orbit's k N nodes), floored at
    :data:`SPREAD_FLOOR` of the largest component's (1 for every component when both rings are
    points). Why spreads: the components have different units (rad, rad/s, N m, a filter
    state), and a difference means the same in each when it is measured against how far the
    cycle itself moves that component; the distance is then dimensionless, a fraction of the
    cycle's excursion. Why the larger of the two: the measure is the same whichever ring is A,
    and a component that one cycle holds still and the other swings is not magnified by the
    still one's small spread. Why over the orbit: a mirror's left and right legs get the same
    scale. Why the floor: a component that no cycle moves (a filter at rest, a coordinate the
    gait leaves alone) would divide by zero, and one that barely moves would turn round-off into
    a large distance; floored, it counts in units of the cycle's overall size.

    A, B (N, n), the same N and n = ``problem.n``, finite: InputError ``A`` or ``B`` otherwise.
    Cost: k N shifts of N n differences, in chunks of :data:`CHUNK_ENTRIES`.
    """
    A, B = _ring("A", A, problem), _ring("B", B, problem)
    if B.shape != A.shape:
        raise InputError("B", f"must have A's shape {A.shape} (the same N and n), got {B.shape}")
    N = A.shape[0]
    k = orbit_order(problem)
    first, shifts = (0, k * N) if k is not None else (-(N - 1), 2 * N - 1)
    spread = np.maximum(cycle_spread(A, problem), cycle_spread(B, problem))
    scale = np.maximum(spread, SPREAD_FLOOR * spread.max()) if spread.max() > 0 else np.ones_like(spread)
    # windows[s] is B's nodes first + s .. first + s + N - 1: a view, no copy per shift
    windows = sliding_window_view(continued(B, problem, first, shifts + N - 1), N, axis=0).transpose(0, 2, 1)
    chunk = max(1, CHUNK_ENTRIES // A.size)
    best = np.empty(shifts)
    for lo in range(0, shifts, chunk):
        D = wrap(A[None] - windows[lo:lo + chunk], problem.turns) / scale
        best[lo:lo + chunk] = np.abs(D).max(axis=(1, 2))
    s = int(np.argmin(best))
    return float(best[s]), s + first


@dataclasses.dataclass(frozen=True)
class CycleGroup:
    """One distinct cycle of a multistart study: the results within ``tol`` of its representative.

    representative: the index (into the results given) of the lowest-cost member; members: the
    members' indices in start order; count: how many; cost, cost_rate, period: the
    representative's ``cost``, ``mean_cycle_rate`` and ``period``; distances: each member's
    :func:`aligned_distance` to the representative (in ``members``' order, 0 for itself), and
    shifts the matching shift (the member is the representative started that many nodes later).
    """

    representative: int
    members: tuple
    count: int
    cost: float
    cost_rate: float
    period: float
    distances: tuple
    shifts: tuple

    def to_dict(self) -> dict:
        """The group as plain ints, floats and lists (JSON-able, for a table)."""
        return dict(representative=int(self.representative), members=[int(i) for i in self.members],
                    count=int(self.count), cost=float(self.cost), cost_rate=float(self.cost_rate),
                    period=float(self.period), distances=[float(d) for d in self.distances],
                    max_distance=float(max(self.distances)), shifts=[int(s) for s in self.shifts])


class Cycles(list):
    """The groups of :func:`distinct_cycles` (a list of :class:`CycleGroup`, cheapest first) and,
    apart, ``unconverged``: the indices of the results that did not converge (in no group), and
    ``tol``: the tolerance they were grouped with."""

    def __init__(self, groups, unconverged, tol: float):
        super().__init__(groups)
        self.unconverged = tuple(int(i) for i in unconverged)
        self.tol = float(tol)

    def to_dict(self) -> dict:
        """``{"tol", "cycles": [group dicts], "unconverged": [indices]}``, JSON-able."""
        return dict(tol=self.tol, cycles=[g.to_dict() for g in self], unconverged=list(self.unconverged))


def _checked_results(results, problem: Problem) -> list:
    if not isinstance(problem, Problem):
        raise InputError("problem", f"must be a Problem, got {type(problem).__name__}")
    if isinstance(results, (str, bytes, RingResult)) or not isinstance(results, Sequence):
        raise InputError("results", f"must be a list of RingResult, got {type(results).__name__}")
    if not results:
        raise InputError("results", "is empty: give the ring results of the starts to group")
    first = None
    for i, r in enumerate(results):
        if not isinstance(r, RingResult):
            raise InputError("results", f"entry {i} is a {type(r).__name__}, not a RingResult")
        if r.n != problem.n:
            raise InputError("results", f"entry {i} has n = {r.n} states; the problem has {problem.n}")
        if not (np.allclose(r.closure_P, problem.closure_P) and np.allclose(r.closure_c, problem.closure_c)):
            raise InputError("problem", f"its closure is not the one result {i} was solved with")
        first = first or (i, r)
        i0, r0 = first
        if r.N != r0.N:
            raise InputError("results", f"entry {i} has N = {r.N} nodes, entry {i0} N = {r0.N}: the starts of "
                                        "one study share N (the rings are compared node by node)")
        if abs(r.period - r0.period) > PERIOD_RTOL * r0.period:
            raise InputError("results", f"entry {i} has period {r.period:g}, entry {i0} {r0.period:g}: the "
                                        "starts of one study share the period (a cycle at another period "
                                        "is another cycle)")
    return list(results)


def _checked_tol(tol) -> float:
    value = float(tol) if isinstance(tol, numbers.Real) and not isinstance(tol, bool) else math.nan
    if not (math.isfinite(value) and value > 0):
        raise InputError("tol", f"must be a finite number > 0 (in spreads along the cycle; default "
                                f"{DEFAULT_TOL}), got {tol!r}")
    return value


def distinct_cycles(results: Sequence[RingResult], problem: Problem, *, tol: float = DEFAULT_TOL) -> Cycles:
    """Group the ring results of a multistart study (one problem, one N and period) into cycles.

    The converged results are taken in order of cost (start order among equal costs); each
    joins the first group whose representative is within ``tol`` of it by
    :func:`aligned_distance`, else starts a new group and is its representative. So every
    group's representative is its cheapest member, every member is within ``tol`` of it, and
    the groups come cheapest first. Unconverged results (any status but ``converged``) join no
    group; their indices are ``Cycles.unconverged``.

    ``tol`` (default :data:`DEFAULT_TOL` = 0.3, in spreads of each component along the cycle,
    the units of :func:`aligned_distance`). Why: two solves of one cycle sit up to a fraction of
    a node apart along it (the ring has no phase of its own, each start settles its nodes
    somewhere along the cycle), and after the best whole-node shift they differ by up to half a
    node's step, in spreads about ``pi / N`` on a smooth cycle and more where a component is
    steep. Measured (``benchmarks/bench_double_pendulum.py``'s seeded starts, ten seeds each):
    the double pendulum (N = 110) finds two cycles whose members lie 0.0032 to 0.054 apart (the
    largest node step 0.16 spreads, in v1), the two cycles 11.55 apart; the acrobot
    (``actuated=("joint2",)``) three cycles, members within 1e-9 of each other, the cycles 1.33,
    2.04 and 2.27 apart; the oscillator's eight random starts (N = 150, one cycle) 0.001 to
    0.048 apart (largest node step 0.105). 0.3 is between, near the geometric mean of the
    largest distance within a cycle and the smallest between two (0.27): 5.5 times the one, 4.4
    times below the other. It splits one cycle where half a node's step exceeds it (for the
    double pendulum's steepest component below N = 30); pass a larger tol for coarser rings, a
    smaller one to tell apart cycles nearer than that (with N large enough that half a step is
    below it).

    Returns :class:`Cycles`, a list of :class:`CycleGroup`. InputError: ``results`` (not a
    non-empty list of RingResult, or mismatched n, N or period), ``problem`` (not a Problem, or
    not the results' closure), ``tol`` (not finite and > 0).
    """
    results = _checked_results(results, problem)
    tol = _checked_tol(tol)
    converged = [i for i, r in enumerate(results) if r.converged]
    groups = []  # [representative, [(member, distance, shift)]]
    for i in sorted(converged, key=lambda i: (results[i].cost, i)):
        for rep, members in groups:
            d, s = aligned_distance(results[i].means, results[rep].means, problem)
            if d <= tol:
                members.append((i, d, s))
                break
        else:
            groups.append((i, [(i, 0.0, 0)]))
    out = []
    for rep, members in groups:
        members.sort()
        r = results[rep]
        out.append(CycleGroup(representative=rep, members=tuple(m for m, _, _ in members), count=len(members),
                              cost=float(r.cost), cost_rate=float(r.mean_cycle_rate), period=float(r.period),
                              distances=tuple(float(d) for _, d, _ in members),
                              shifts=tuple(int(s) for _, _, s in members)))
    return Cycles(out, [i for i, r in enumerate(results) if not r.converged], tol)


@dataclasses.dataclass(frozen=True)
class CycleStability:
    """A cycle's closed-loop Floquet multipliers (:func:`cycle_stability`).

    multipliers: (n,) complex, largest modulus first; largest_modulus: its modulus; stable: all
    strictly inside the unit circle (small perturbations die out over a period); options: the
    keywords given to :func:`periodic_ocp.studies.robustness.floquet_multipliers`; note: why the
    numbers may not be the cycle's own ('' when they are).
    """

    multipliers: np.ndarray
    largest_modulus: float
    stable: bool
    options: dict
    note: str = ""

    def to_dict(self) -> dict:
        """JSON-able: the multipliers as ``[real, imag]`` pairs and their moduli, plain floats."""
        return dict(multipliers=[[float(z.real), float(z.imag)] for z in self.multipliers],
                    moduli=[float(abs(z)) for z in self.multipliers], largest_modulus=float(self.largest_modulus),
                    stable=bool(self.stable), options=dict(self.options), note=self.note)


def cycle_stability(result: RingResult, problem: Problem, **floquet_options) -> CycleStability:
    """The closed-loop Floquet multipliers of the cycle of ``result`` and whether it is stable.

    Calls :func:`periodic_ocp.studies.robustness.floquet_multipliers` (``floquet_options``: its
    ``policy`` (``"clock"``, the default, the closed loop; ``"feedforward"`` the open loop),
    ``gains``, ``integrator``, ``substeps``, ``delta``): the monodromy over the closure's whole
    orbit (k N nodes) by central differences of one simulated step from every node, about
    ``2 n k N`` one-step rollouts, no solve.

    Where it does not apply, an InputError says so rather than giving numbers that mean nothing:
    ``result`` when the result has no posterior (not converged: no feedback law); ``problem``
    (:func:`periodic_ocp.results.provenance.check_problem_fingerprint`) when the problem is not the
    one the result was solved with (other sizes, closure, or drift, noise and cost at the
    result's recorded nodes, runtime parameters included): the simulated steps would be another
    system's; ``closure_P`` when the closure has no order up to 8 (no time-invariant law unfolds
    over it, no period of the orbit to take the monodromy over); ``problem`` when the problem's
    fall test fires on the orbit's nodes (the solver refuses a ring whose own nodes fail it, but
    not the closure's copies): the simulator freezes a fallen state, so the one-step Jacobian
    there would be a frozen state's, not the closed loop's. ``note`` says when the multipliers
    are of an integrator whose orbit the cycle is not (anything but Euler at ``substeps=1``:
    under it the cycle is only near an orbit); the options' own errors are
    :func:`~periodic_ocp.studies.robustness.floquet_multipliers`' (``policy``, ``delta``, ...).
    """
    if not isinstance(result, RingResult):
        raise InputError("result", f"must be a RingResult, got {type(result).__name__}")
    if not result.converged or result.cov is None:
        raise InputError("result", f"has status {result.status.value!r}: no posterior, no feedback law "
                                   "and no closed loop to take the multipliers of")
    check_problem_fingerprint(result, problem)
    if orbit_order(problem) is None:
        raise InputError("closure_P", "has no order up to 8: the law cannot be unfolded over the orbit, "
                                      "and the monodromy over one period of it does not exist")
    if problem.fall_test is not None:
        k = orbit_order(problem)
        fallen = np.flatnonzero(np.asarray(problem.fall_test(continued(result.means, problem, 0, k * result.N)),
                                           dtype=bool).reshape(-1))
        if fallen.size:
            raise InputError("problem", f"its fall test fires at node {int(fallen[0])} of the cycle's orbit "
                                        f"({k} x {result.N} nodes): the simulator freezes a fallen state, so "
                                        "the multipliers would not be the closed loop's")
    mult = floquet_multipliers(result, problem, **floquet_options)
    integrator, substeps = floquet_options.get("integrator", "euler"), floquet_options.get("substeps", 1)
    note = "" if (integrator, substeps) == ("euler", 1) else (
        f"{integrator} at substeps={substeps}: the cycle is an orbit of the ring's Euler step only, so "
        "these are the multipliers of a neighbouring map at the cycle, not of an orbit")
    largest = float(np.abs(mult).max())
    return CycleStability(multipliers=mult, largest_modulus=largest, stable=bool(largest < 1.0),
                          options={k: v if isinstance(v, (str, bool, int, float)) else repr(v)
                                   for k, v in floquet_options.items()}, note=note)
