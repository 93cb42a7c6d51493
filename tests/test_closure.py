"""The closure algebra ``T(x) = P x + c``: powers, order, successors, copies, the cycle at any
phase, the gains of the copies and the unfolded law, each against a direct computation."""

from __future__ import annotations

import numpy as np
import pytest

from periodic_ocp.problem import closure
from periodic_ocp.errors import InputError

MIRROR = np.diag([-1.0, 1.0, -1.0])
MIRROR_C = np.array([0.0, 0.4, 0.0])  # along the kept component: T is not periodic, only invertible
SHIFT_C = np.array([2 * np.pi, 0.0, 0.0])


def _apply(P, c, x, k):
    """T^k(x) by applying T (or its inverse) |k| times."""
    for _ in range(abs(k)):
        x = P @ x + c if k > 0 else np.linalg.solve(P, x - c)
    return x


@pytest.mark.parametrize("k", [-3, -1, 0, 1, 2, 5])
def test_affine_power_is_repeated_application(k):
    rng = np.random.default_rng(0)
    P = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    c = rng.standard_normal(3)
    x = rng.standard_normal(3)
    A, b = closure.affine_power(P, c, k)
    np.testing.assert_allclose(A @ x + b, _apply(P, c, x, k), rtol=1e-12, atol=1e-12)


def test_closure_order_of_identity_mirror_and_rotation():
    assert closure.closure_order(np.eye(3), np.zeros(3)) == 1
    # a mirror with an offset along its flipped component: T(T(x)) = x
    c = np.array([0.7, 0.0, -0.2])
    assert closure.closure_order(MIRROR, c) == 2
    cyclic = np.roll(np.eye(3), 1, axis=0)  # a permutation of order 3
    assert closure.closure_order(cyclic, np.zeros(3)) == 3
    assert closure.closure_order(cyclic, np.zeros(3), max_order=3) == 3
    with pytest.raises(InputError) as e:
        closure.closure_order(cyclic, np.zeros(3), max_order=2)
    assert e.value.field == "closure_P"


def test_closure_that_never_returns_is_an_error():
    assert closure.closure_order(np.eye(3), np.zeros(3)) == 1
    assert closure.closure_order(np.array([[0.0, 1.0], [1.0, 0.0]]), np.zeros(2)) == 2
    with pytest.raises(InputError) as e:
        closure.closure_order(2 * np.eye(2), np.zeros(2))
    assert e.value.field == "closure_P"
    with pytest.raises(InputError):
        closure.closure_order(np.eye(2), np.array([1.0, 0.0]))  # a shift: T^k x = x + k c, never back


def test_successors_and_predecessors_close_through_the_map():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((5, 3))
    P, c = MIRROR, MIRROR_C
    nxt = closure.successors(X, P, c)
    prv = closure.predecessors(X, P, c)
    for i in range(4):
        assert np.array_equal(nxt[i], X[i + 1])
        assert np.array_equal(prv[i + 1], X[i])
    np.testing.assert_array_equal(nxt[4], np.array([-X[0, 0], X[0, 1] + 0.4, -X[0, 2]]))
    np.testing.assert_allclose(P @ prv[0] + c, X[4], rtol=1e-15)
    # the identity closure: a plain cyclic shift
    np.testing.assert_array_equal(closure.successors(X, np.eye(3), np.zeros(3)), np.roll(X, -1, axis=0))


def test_copies_orbit_and_cycle_at():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((4, 3))
    c = np.array([0.7, 0.0, -0.2])
    got = closure.copies(X, MIRROR, c, [-1, 0, 2])
    for k, Y in got.items():
        np.testing.assert_allclose(Y, np.array([_apply(MIRROR, c, x, k) for x in X]), atol=1e-14)
    orb = closure.orbit(X, MIRROR, c)
    assert orb.shape == (8, 3)
    np.testing.assert_allclose(orb[4:], np.array([MIRROR @ x + c for x in X]), atol=1e-15)
    # a rotor's turn never returns: one copy
    np.testing.assert_array_equal(closure.orbit(X, np.eye(3), SHIFT_C), X)
    # node r + kN is copy k of node r; half-way between nodes is the midpoint
    at = closure.cycle_at(X, np.eye(3), SHIFT_C, np.array([5.0, -1.0, 1.5]))
    np.testing.assert_allclose(at[0], X[1] + SHIFT_C, atol=1e-15)
    np.testing.assert_allclose(at[1], X[3] - SHIFT_C, atol=1e-15)
    np.testing.assert_allclose(at[2], 0.5 * (X[1] + X[2]), atol=1e-15)


def test_gains_at_maps_the_copies():
    rng = np.random.default_rng(3)
    N, n, m = 4, 3, 2
    L = rng.standard_normal((N, m, n))
    t = rng.standard_normal((N, n))
    Q = np.array([[0.0, 1.0], [1.0, 0.0]])
    Ls, ts = closure.gains_at(L, t, np.array([1.2, 5.0, -3.0]), MIRROR, Q)
    # phase 1.2 -> node 1 of copy 0; 5 -> node 1 of copy 1; -3 -> node 1 of copy -1
    np.testing.assert_allclose(Ls[0], L[1], atol=1e-15)
    np.testing.assert_allclose(Ls[1], Q @ L[1] @ MIRROR, atol=1e-15)  # MIRROR^-1 = MIRROR
    np.testing.assert_allclose(Ls[2], Q @ L[1] @ MIRROR, atol=1e-15)  # Q^-1 = Q
    for k, tt in zip((0, 1, -1), ts):
        ref = MIRROR @ t[1] if k else t[1]
        np.testing.assert_allclose(tt, ref / np.linalg.norm(ref), atol=1e-15)


def test_unfold_law_over_a_mirror_and_the_identity():
    rng = np.random.default_rng(4)
    N, n = 3, 3
    means, nxt = rng.standard_normal((N, n)), rng.standard_normal((N, n))
    K = rng.standard_normal((N, n, n))
    A = rng.standard_normal((N, n, n))
    S = A @ A.transpose(0, 2, 1)
    same = closure.unfold_law(means, nxt, K, S, np.eye(n), np.zeros(n))
    for a, b in zip(same, (means, nxt, K, S)):
        np.testing.assert_array_equal(a, b)
    c = np.array([0.7, 0.0, -0.2])
    m2, n2, K2, S2 = closure.unfold_law(means, nxt, K, S, MIRROR, c)
    assert m2.shape == (2 * N, n) and K2.shape == (2 * N, n, n)
    for i in range(N):
        np.testing.assert_allclose(m2[N + i], MIRROR @ means[i] + c, atol=1e-15)
        np.testing.assert_allclose(n2[N + i], MIRROR @ nxt[i] + c, atol=1e-15)
        np.testing.assert_allclose(K2[N + i], MIRROR @ K[i] @ MIRROR, atol=1e-14)
        np.testing.assert_allclose(S2[N + i], MIRROR @ S[i] @ MIRROR.T, atol=1e-14)


def test_unfold_law_over_a_closure_of_order_three():
    """A cyclic permutation of three coordinates (order 3, not an involution) with a shift that
    its orbit cancels: copy j of the law is T^j(means), P^j K P^-j and P^j S P^jT, the powers
    accumulated over the copies (an order-two closure cannot tell P^-j from P^-1)."""
    rng = np.random.default_rng(5)
    N, n = 4, 3
    P = np.roll(np.eye(n), 1, axis=0)  # x -> (x3, x1, x2)
    c = np.array([0.5, -0.2, -0.3])    # P^2 c + P c + c = 0: the orbit closes after three maps
    assert np.allclose(c + P @ c + P @ P @ c, 0)
    means, nxt = rng.standard_normal((N, n)), rng.standard_normal((N, n))
    K = rng.standard_normal((N, n, n))
    A = rng.standard_normal((N, n, n))
    S = A @ A.transpose(0, 2, 1)
    m3, n3, K3, S3 = closure.unfold_law(means, nxt, K, S, P, c)
    assert m3.shape == (3 * N, n)
    for j in range(3):
        Pj = np.linalg.matrix_power(P, j)
        for i in range(N):
            np.testing.assert_allclose(m3[j * N + i], _apply(P, c, means[i], j), atol=1e-14)
            np.testing.assert_allclose(n3[j * N + i], _apply(P, c, nxt[i], j), atol=1e-14)
            np.testing.assert_allclose(K3[j * N + i], Pj @ K[i] @ np.linalg.inv(Pj), atol=1e-13)
            np.testing.assert_allclose(S3[j * N + i], Pj @ S[i] @ Pj.T, atol=1e-13)


@pytest.mark.parametrize("turns", [0.5, 1.5, -0.5, 1 + 1e-6])
def test_a_shift_of_part_of_a_turn_is_refused(turns):
    """The ring closes a winding angle by whole turns: a half turn (or one and a half) of a
    winding angle would be taken as a closure of order two, the rates then per half cycle."""
    import casadi as ca
    from periodic_ocp import problem_from_expressions
    x = ca.SX.sym("x", 2)
    fields = dict(sigma=0.5, state_names=("theta", "omega"), N=10, period=2.0, winding={"theta": 2 * np.pi})

    def rotor(c0):
        return problem_from_expressions("rot", x, ca.vertcat(x[1], -0.3 * x[1]), ca.DM([[0.0], [1.0]]),
                                        (x[1] - 2) ** 2, closure_c=np.array([c0, 0.0]), **fields)

    with pytest.raises(InputError) as err:
        rotor(turns * 2 * np.pi)
    assert err.value.field == "closure_c" and "'theta'" in str(err.value)
    assert f"{turns:.6g} turns" in str(err.value) and "whole number of turns" in str(err.value)
    # whole turns, either way round, and rounding far below the tolerance, are closures
    for k in (1, -1, 2, 0):
        assert rotor(k * 2 * np.pi * (1 + 1e-13)).winding == {"theta": 2 * np.pi}
    from periodic_ocp.problem.winding import check_shift
    check_shift(np.array([4 * np.pi, 0.3]), np.array([2 * np.pi, 0.0]), ("theta", "omega"))  # omega does not wind
