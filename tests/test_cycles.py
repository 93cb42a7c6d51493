"""The distinct cycles of a multistart study (periodic_ocp.studies.cycles): the phase-, closure-
and winding-aligned distance, the grouping of many solves, and a cycle's Floquet stability.

Every reference is built here by hand (rings shifted node by node, orbits continued through the
closure with ``P x + c``, spreads by ``np.std``, the double pendulum's cycles told apart by the
elbow's angle), never by the code under test."""

import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import load_plan, load_problem, problem_from_expressions, solve
from periodic_ocp.errors import InputError
from periodic_ocp.problem.winding import wrap_state
from periodic_ocp.results.status import Status
from periodic_ocp.studies.cycles import (DEFAULT_TOL, aligned_distance, cycle_spread, cycle_stability,
                                         distinct_cycles)
from periodic_ocp.studies.robustness import floquet_multipliers

TURN = 2 * np.pi


@pytest.fixture(scope="module")
def pendulum():
    """The double pendulum and three seeded solves: seeds 0 and 2 find the folded cycle, seed 1
    the straight one (docs/rotation.md, "Seeded starts"); about 0.2 s a solve."""
    problem, plan = load_problem("double_pendulum"), load_plan("double_pendulum")
    results = [solve(problem, seed=k, plan=plan) for k in range(3)]
    assert all(r.converged for r in results), [r.message for r in results]
    return problem, results


@pytest.fixture(scope="module")
def oscillator_solved():
    problem = load_problem("oscillator")
    result = solve(problem, seed=0, plan=load_plan("oscillator"))
    assert result.converged, result.message
    return problem, result


def small_problem(n, P=None, c=None, winding=None, N=40):
    """A problem of n states that only carries a closure and winding turns (the distance reads
    nothing else)."""
    x = ca.SX.sym("x", n)
    return problem_from_expressions("small", x, -x, ca.DM.eye(n)[:, :1], ca.sumsqr(x), sigma=1.0,
                                    state_names=tuple(f"x{i}" for i in range(n)), N=N, period=1.0,
                                    closure_P=P, closure_c=c, winding=winding or {})


def smooth_ring(N, n, seed):
    """A generic smooth ring (N, n): a few random harmonics per component, none of them
    symmetric under the closures used here."""
    rng = np.random.default_rng(seed)
    t = 2 * np.pi * np.arange(N) / N
    return sum(rng.normal(size=n) * np.cos(h * t[:, None] + rng.uniform(0, 2 * np.pi, size=n)) for h in (1, 2, 3))


def test_a_ring_shifted_by_s_nodes_is_at_distance_zero_at_shift_s(oscillator_solved):
    """B is A started s nodes earlier (B_j = A_{j-s}, the identity closure: np.roll is the
    continuation), so A_i = B_{i+s}."""
    problem, result = oscillator_solved
    A = result.means
    for s in (0, 1, 37, result.N - 1):
        d, shift = aligned_distance(A, np.roll(A, s, axis=0), problem)
        assert d < 1e-12 and shift == s, (s, d, shift)


def test_a_shift_through_a_winding_closure_adds_a_turn(pendulum):
    """The double pendulum closes with a turn of q1 (x_N = x_0 + c): B started s nodes earlier
    has its first s nodes one turn back, ``A_{j-s+N} - c``, by hand. Any turn more on either
    angle is the same cycle."""
    problem, (folded, _, _) = pendulum
    A, N, c = folded.means, folded.N, problem.closure_c
    for s in (3, 60):
        B = np.vstack([A[N - s:] - c, A[:N - s]])
        d, shift = aligned_distance(A, B, problem)
        assert d < 1e-9 and shift == s, (s, d, shift)
    B = A + np.array([TURN, -2 * TURN, 0, 0, 0, 0])
    d, shift = aligned_distance(A, B, problem)
    assert d < 1e-9 and shift == 0


def mirror_like(order, size=2):
    """P of order k over k blocks of ``size`` states: for 2 the two blocks swapped and the second
    state of each negated (a walker's legs swapped, its lateral coordinate mirrored); for 3
    block b moved to block b + 1 (mod 3), a three-legged rotation."""
    n = order * size
    D = np.diag([1.0, -1.0] + [1.0] * (size - 2)) if order == 2 else np.eye(size)
    P = np.zeros((n, n))
    for b in range(order):
        to = (b + 1) % order
        P[to * size:(to + 1) * size, b * size:(b + 1) * size] = D
    return P


@pytest.mark.parametrize("order", [2, 3])
def test_a_ring_rolled_past_N_continues_through_a_closure_of_order_k(order):
    """With a closure of order k the cycle is k rings long. The orbit O = [A, T A, ..., T^{k-1} A]
    is built here with ``P x + c``; B = O's nodes s .. s + N - 1 (mod k N) is the ring started s
    nodes later, so A_i = B_{i - s}: the distance is 0 at shift ``(k N - s) mod k N``, which for
    small s is past N (only a continuation through T finds it; wrapping B's own nodes round
    does not)."""
    N, size = 40, 2
    P = mirror_like(order, size)
    n = order * size
    # T^k = id needs (I + P + ... + P^{k-1}) c = 0: a shift that the k copies cancel
    c = np.zeros(n)
    c[0], c[n - size] = 0.7, -0.7
    problem = small_problem(n, P, c, N=N)
    A = smooth_ring(N, n, seed=order)
    O = [A]
    for _ in range(order - 1):
        O.append(O[-1] @ P.T + c)
    O = np.vstack(O)
    assert np.allclose(O[-N:] @ P.T + c, A)  # the orbit closes: T^k A = A
    kN = order * N
    for s in (7, N + 7, kN - 1):
        B = O[(s + np.arange(N)) % kN]
        d, shift = aligned_distance(A, B, problem)
        assert d < 1e-9 and shift == (kN - s) % kN, (s, d, shift)
    # the mirror image T A is the same cycle, A = T^{k-1} (T A): at shift (k - 1) N; a ring that is
    # not on the orbit is not
    d, shift = aligned_distance(A, A @ P.T + c, problem)
    assert d < 1e-9 and shift == (order - 1) * N
    assert aligned_distance(A, smooth_ring(N, n, seed=9), problem)[0] > 0.3


def test_a_closure_that_never_returns_shifts_both_ways_through_it():
    """P a rotation by 1 rad (no order) and a shift: the ring started s nodes earlier, B_j = A_{j-s},
    has its first s nodes ``T^-1(A_{j-s+N}) = P^-1 (A_{j-s+N} - c)``, by hand (shift s); started s
    nodes later its last s nodes are ``T(A_{j+s-N})`` (shift -s)."""
    N, s = 30, 4
    P = np.array([[np.cos(1.0), -np.sin(1.0)], [np.sin(1.0), np.cos(1.0)]])
    c = np.array([0.3, -0.2])
    problem = small_problem(2, P, c, N=N)
    A = smooth_ring(N, 2, seed=5)
    earlier = np.vstack([np.linalg.solve(P, (A[N - s:] - c).T).T, A[:N - s]])
    later = np.vstack([A[s:], A[:s] @ P.T + c])
    for B, expected in ((earlier, s), (later, -s)):
        d, shift = aligned_distance(A, B, problem)
        assert d < 1e-9 and shift == expected, (expected, d, shift)


def test_the_distance_is_in_spreads_along_the_cycle():
    """A small error E on a ring shifted by s, by hand: max |E_ij| / s_j with s_j the larger of
    the two rings' standard deviations of component j; the units of a component (times 30 or 0.1)
    do not matter."""
    problem = small_problem(3)
    A = smooth_ring(50, 3, seed=1)
    E = 1e-4 * smooth_ring(50, 3, seed=2)
    for units in (np.ones(3), np.array([1.0, 30.0, 0.1])):
        Au, B = A * units, (np.roll(A, 5, axis=0) + E) * units
        spread = np.maximum(Au.std(axis=0), B.std(axis=0))
        expected = np.max(np.abs(Au - np.roll(B, -5, axis=0)) / spread)
        d, shift = aligned_distance(Au, B, problem)
        assert shift == 5 and d == pytest.approx(expected, rel=1e-12)


def test_a_constant_component_counts_in_the_cycle_s_overall_size():
    """A component that neither ring moves has no spread: it is measured against 1e-3 of the
    largest component's spread, not divided by zero."""
    problem = small_problem(3)
    A = smooth_ring(50, 3, seed=3)
    A[:, 2] = 1.0
    B = A.copy()
    B[:, 2] += 2e-5
    d, shift = aligned_distance(A, B, problem)
    assert shift == 0 and d == pytest.approx(2e-5 / (1e-3 * A.std(axis=0).max()), rel=1e-9)


def test_the_spread_of_a_winding_angle_is_that_of_the_path_it_runs(pendulum):
    """The straight cycle's elbow swings about 0; stored modulo the turn (in [0, 2 pi)) its nodes
    jump between 0 and 2 pi, but its spread is still that of the swing (np.std of the solver's
    unwrapped means)."""
    problem, (_, straight, _) = pendulum
    A = straight.means
    np.testing.assert_allclose(cycle_spread(wrap_state(A, problem.turns), problem), A.std(axis=0), rtol=1e-9)


def elbow(result):
    """Folded (the second link laid back, |q2| near pi) or straight, by hand."""
    q2 = np.mod(result.means[:, 1] + np.pi, TURN) - np.pi
    return "folded" if np.mean(np.abs(q2)) > np.pi / 2 else "straight"


def test_the_double_pendulum_s_two_cycles_are_far_apart_and_its_seeds_group_by_them(pendulum):
    """Seeds 0 and 2 (folded) are one cycle, seed 1 (straight) another: within a cycle far below
    the default tol, between them far above it (measured 0.021 and 11.55)."""
    problem, results = pendulum
    assert [elbow(r) for r in results] == ["folded", "straight", "folded"]
    assert aligned_distance(results[0].means, results[2].means, problem)[0] < DEFAULT_TOL / 5
    assert aligned_distance(results[0].means, results[1].means, problem)[0] > 10 * DEFAULT_TOL
    groups = distinct_cycles(results, problem)
    assert [g.members for g in groups] == [(0, 2), (1,)]
    assert [elbow(results[g.representative]) for g in groups] == ["folded", "straight"]


def test_groups_are_cheapest_first_with_the_cheapest_member_as_representative(pendulum):
    problem, results = pendulum
    groups = distinct_cycles(results, problem)
    costs = [r.cost for r in results]
    folded = min((0, 2), key=lambda i: costs[i])
    g = groups[0]
    assert g.representative == folded and g.count == 2 and g.cost == costs[folded]
    assert g.cost_rate == results[folded].mean_cycle_rate and g.period == results[folded].period
    assert g.distances[g.members.index(folded)] == 0.0 and 0 < max(g.distances) < DEFAULT_TOL
    assert groups[0].cost < groups[1].cost
    table = json.loads(json.dumps(groups.to_dict()))
    assert table["cycles"][0]["members"] == [0, 2] and table["unconverged"] == [] and table["tol"] == DEFAULT_TOL
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.count = 3
    # started straight first: the groups still come cheapest first, each led by its cheapest
    reordered = [results[1], results[2], results[0]]
    groups = distinct_cycles(reordered, problem)
    assert [g.members for g in groups] == [(1, 2), (0,)]
    assert groups[0].representative == min((1, 2), key=lambda i: reordered[i].cost)


def test_unconverged_results_join_no_group(pendulum):
    """A copy of seed 2's solve marked not converged: its means match the folded cycle exactly,
    yet it is in no group, only in ``unconverged``."""
    problem, results = pendulum
    stalled = dataclasses.replace(results[2], status=Status.MAX_ITERATIONS)
    groups = distinct_cycles([results[0], stalled, results[1]], problem)
    assert [g.members for g in groups] == [(0,), (2,)]
    assert groups.unconverged == (1,)
    assert distinct_cycles([stalled], problem) == [] and distinct_cycles([stalled], problem).unconverged == (0,)


def test_bad_input_names_the_field(pendulum, oscillator_solved):
    problem, results = pendulum
    r = results[0]
    A = r.means
    for call, field in (
            (lambda: aligned_distance(A, A[:-1], problem), "B"),
            (lambda: aligned_distance(A[:, :5], A[:, :5], problem), "A"),
            (lambda: aligned_distance(np.full_like(A, np.nan), A, problem), "A"),
            (lambda: distinct_cycles([], problem), "results"),
            (lambda: distinct_cycles(r, problem), "results"),
            (lambda: distinct_cycles([r, A], problem), "results"),
            (lambda: distinct_cycles([r, dataclasses.replace(r, N=r.N - 1, means=A[:-1])], problem), "results"),
            (lambda: distinct_cycles([r, dataclasses.replace(r, period=2 * r.period)], problem), "results"),
            (lambda: distinct_cycles([r], oscillator_solved[0]), "results"),
            (lambda: distinct_cycles([oscillator_solved[1]], small_problem(2, c=np.array([0.0, 1.0]),
                                                                           winding={"x1": 1.0})), "problem"),
            (lambda: distinct_cycles(results, problem, tol=float("nan")), "tol"),
            (lambda: distinct_cycles(results, problem, tol=0.0), "tol"),
            (lambda: distinct_cycles(results, problem, tol="0.5"), "tol"),
            (lambda: cycle_stability(dataclasses.replace(r, status=Status.MAX_ITERATIONS), problem), "result")):
        with pytest.raises(InputError) as e:
            call()
        assert e.value.field == field, (field, e.value)


def test_cycle_stability_is_the_closed_loop_s_floquet_multipliers(oscillator_solved):
    """The multipliers are floquet_multipliers' (the clock law, Euler); the summary reads them:
    the oscillator's closed loop is stable. Under RK4 the note says the cycle is not its orbit."""
    problem, result = oscillator_solved
    st = cycle_stability(result, problem)
    expected = floquet_multipliers(result, problem)
    np.testing.assert_allclose(st.multipliers, expected, rtol=1e-12)
    assert st.largest_modulus == pytest.approx(np.abs(expected).max())
    assert st.stable == bool(np.all(np.abs(expected) < 1)) and st.stable and st.note == ""
    summary = json.loads(json.dumps(st.to_dict()))
    assert summary["stable"] is True and len(summary["multipliers"]) == problem.n
    assert "orbit" in cycle_stability(result, problem, integrator="rk4", substeps=4).note
    with pytest.raises(InputError) as e:
        cycle_stability(result, problem, policy="mixture")
    assert e.value.field == "policy"
