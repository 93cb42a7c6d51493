"""RingResult.sample: the cycle at any time, against the result's own node arrays and the closure's
algebra written out here (not through periodic_ocp.problem.closure)."""

import numpy as np
import pytest

from periodic_ocp.errors import InputError


def test_at_the_nodes_the_sample_is_the_nodes(oscillator_result):
    r = oscillator_result
    s = r.sample(np.arange(r.N) * r.h)
    np.testing.assert_allclose(s.state, r.means, atol=1e-12)
    np.testing.assert_allclose(s.cov, r.cov, atol=1e-12)
    np.testing.assert_allclose(s.gains, r.gains, atol=0)
    np.testing.assert_allclose(s.controls, r.controls, atol=0)
    np.testing.assert_allclose(s.phase, np.arange(r.N), atol=1e-9)


def test_between_nodes_state_and_covariance_interpolate_and_the_law_is_held(oscillator_result):
    r = oscillator_result
    i = np.array([0, 17, r.N - 1])
    s = r.sample((i + 0.25) * r.h)
    nxt = (i + 1) % r.N
    np.testing.assert_allclose(s.state, 0.75 * r.means[i] + 0.25 * r.means[nxt], atol=1e-12)
    np.testing.assert_allclose(s.cov, 0.75 * r.cov[i] + 0.25 * r.cov[nxt], atol=1e-12)
    np.testing.assert_allclose(s.gains, r.gains[i], atol=0)      # held over the step
    np.testing.assert_allclose(s.controls, r.controls[i], atol=0)
    ring = r.sample((i + 0.25) * r.h, gains="ring")
    np.testing.assert_allclose(ring.gains, r.gains_ring[i], atol=0)


def test_a_second_period_repeats_the_first(oscillator_result):
    r = oscillator_result
    t = np.linspace(0, r.period, 37, endpoint=False)
    a, b = r.sample(t), r.sample(t + 2 * r.period)
    for name in ("state", "cov", "gains", "controls"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-9, err_msg=name)


def test_a_mirror_closure_continues_into_its_copies(half_ring):
    """P = -I, B = [0, 1]^T: past one ring the state is -x, the covariance and the gains are
    unchanged ((-I) S (-I)), the controls change sign (P B = B Q with Q = -1); two rings on, the
    first ring again."""
    problem, r = half_ring
    t = np.linspace(0, r.period, 31, endpoint=False)
    a = r.sample(t, problem=problem)
    b = r.sample(t + r.period, problem=problem)
    c = r.sample(t + 2 * r.period, problem=problem)
    np.testing.assert_allclose(b.state, -a.state, atol=1e-12)
    np.testing.assert_allclose(b.cov, a.cov, atol=1e-12)
    np.testing.assert_allclose(b.gains, a.gains, atol=1e-12)
    np.testing.assert_allclose(b.controls, -a.controls, atol=1e-12)
    np.testing.assert_allclose(c.state, a.state, atol=1e-12)
    np.testing.assert_allclose(c.controls, a.controls, atol=1e-12)
    # across the seam the state runs on from the last node into -x_0
    last = r.sample((r.N - 0.5) * r.h)
    np.testing.assert_allclose(last.state[0], 0.5 * r.means[-1] - 0.5 * r.means[0], atol=1e-12)
    with pytest.raises(InputError, match="problem"):
        r.sample(t + r.period)  # the controls of the copy need the problem's noise matrix


def test_a_winding_angle_counts_its_turns_unless_wrapped(pendulum, pendulum_result):
    r = pendulum_result
    j = r.state_names.index(next(iter(r.winding)))
    turn = r.winding[r.state_names[j]]
    t = np.linspace(0, r.period, 23, endpoint=False)
    a, b = r.sample(t), r.sample(t + r.period)
    np.testing.assert_allclose(b.state[:, j], a.state[:, j] + turn, atol=1e-9)
    wrapped = r.sample(t + 3 * r.period, wrap=True).state[:, j]
    assert np.all((wrapped >= 0) & (wrapped < turn))
    np.testing.assert_allclose(np.mod(a.state[:, j], turn), wrapped, atol=1e-9)


@pytest.mark.parametrize("t", [-0.1, np.nan, [[0.0, 1.0]]])
def test_bad_times_are_refused(oscillator_result, t):
    with pytest.raises(InputError, match="^t:"):
        oscillator_result.sample(t)


def test_a_missing_gain_source_is_named(oscillator_result):
    with pytest.raises(InputError, match="gains"):
        oscillator_result.sample(0.0, gains="nope")


def test_across_the_seam_of_a_rotation_each_side_is_its_own_copy(oscillator, oscillator_result):
    """A closure P of order 4 (a quarter turn: P S P^T differs from S): between node N-1 and node
    N = copy 1's node 0 the covariance runs from S_{N-1} to P S_0 P^T, the gain of copy 1 is
    P K P^-1, the state runs into P x_0; written out here from the arrays."""
    import dataclasses
    rng = np.random.default_rng(4)
    r0 = oscillator_result
    N = r0.N
    A = rng.standard_normal((N, 2, 2))
    P = np.array([[0.0, -1.0], [1.0, 0.0]])
    r = dataclasses.replace(r0, closure_P=P, means=rng.standard_normal((N, 2)),
                            cov=np.einsum("nij,nkj->nik", A, A) + np.eye(2), gains_chain=rng.standard_normal((N, 2, 2)),
                            options={**r0.options, "gains": "chain"})
    S, K, X = r.cov, r.gains_chain, r.means
    before, after = r.sample((N - 0.75) * r.h), r.sample((N + 0.5) * r.h, problem=oscillator)
    np.testing.assert_allclose(before.cov[0], 0.75 * S[-1] + 0.25 * P @ S[0] @ P.T, atol=1e-12)
    np.testing.assert_allclose(before.state[0], 0.75 * X[-1] + 0.25 * P @ X[0], atol=1e-12)
    np.testing.assert_allclose(before.gains[0], K[-1], atol=1e-12)
    np.testing.assert_allclose(after.cov[0], 0.5 * P @ S[0] @ P.T + 0.5 * P @ S[1] @ P.T, atol=1e-12)
    np.testing.assert_allclose(after.gains[0], P @ K[0] @ np.linalg.inv(P), atol=1e-12)
    np.testing.assert_allclose(after.state[0], P @ (0.5 * X[0] + 0.5 * X[1]), atol=1e-12)
    four = r.sample(4 * N * r.h + 3 * r.h, problem=oscillator)  # four copies on: P^4 = I
    np.testing.assert_allclose(four.cov[0], S[3], atol=1e-12)
