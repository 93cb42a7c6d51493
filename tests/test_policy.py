"""Feedback laws: the conditional formula against the joint Gaussian, the control formula, the
mixture, the unrolled chain, and closed-loop quality against the grid optimum."""

import numpy as np
import pytest

from periodic_ocp.errors import InputError
from periodic_ocp.solver.gains import chain_gains
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.control.policies import MixturePolicy
from periodic_ocp.control.factory import make_policy
from periodic_ocp.linalg.blocks import dense_from_blocks
from periodic_ocp.solver.pipeline import build_ring, solve


@pytest.fixture(scope="module")
def small(oscillator):
    """A converged small ring (N = 40) and its dense posterior covariance (the reference).

    A larger floor and ridge than the defaults keep H well enough conditioned (about 1e6) for
    the dense inverse to be an accurate reference.
    """
    opts = dict(noise_floor=1e-2, ridge=1e-4)
    r = solve(oscillator, N=40, period=7.5, seed=0, **opts)
    assert r.converged
    ring = build_ring(oscillator, N=40, options=opts)
    d = ring.derivatives(r.means, exact_hessian=True)
    # the ridge from its formula (method notes 5), not from ridge_shift:
    # ridge / (h sigma^2 lambda_min(B^T B)), at least 1000 n eps max|diag H|
    B = oscillator.eval_noise(r.means)
    lam_min = min(np.linalg.eigvalsh(b.T @ b)[0] for b in B)
    shift = max(1e-4 / (7.5 / 40 * oscillator.sigma ** 2 * lam_min), 2e3 * np.finfo(float).eps * np.abs(d.diag).max())
    assert shift == pytest.approx(r.ridge_shift, rel=1e-12)
    H = dense_from_blocks(d.diag + shift * np.eye(2), d.sub)
    return r, np.linalg.inv(H), np.linalg.cond(H)


def test_covariance_blocks_equal_dense_inverse(small):
    r, S, cond = small
    assert cond < 1e8
    N, n = r.N, r.n
    for i in range(N):
        j = (i + 1) % N
        Sii = S[i * n:(i + 1) * n, i * n:(i + 1) * n]
        Sji = S[j * n:(j + 1) * n, i * n:(i + 1) * n]
        scale = np.abs(S).max()
        tol = max(1e-10, 10 * cond * np.finfo(float).eps)  # the inverse's own accuracy
        assert np.abs(r.cov[i] - Sii).max() <= tol * scale
        assert np.abs(r.cov_next[i] - Sji).max() <= tol * scale


def test_ring_conditional_equals_joint_gaussian_conditional(oscillator, small):
    """E[x_{i+1} | x_i = x] computed directly from the dense joint covariance."""
    r, S, _ = small
    law = FeedbackLaw.from_result(r, oscillator, gains="ring")
    rng = np.random.default_rng(0)
    n = 2
    for i in (0, 7, 39):
        j = (i + 1) % r.N
        x = r.means[i] + 0.1 * rng.standard_normal(n)
        Sii = S[i * n:(i + 1) * n, i * n:(i + 1) * n]
        Sji = S[j * n:(j + 1) * n, i * n:(i + 1) * n]
        direct = r.means[j] + Sji @ np.linalg.solve(Sii, x - r.means[i])
        got = law.targets(x[None], np.array([i]))[0]
        assert np.allclose(got, direct, rtol=1e-8, atol=1e-10)


def test_control_makes_the_euler_step_hit_the_conditional_mean(oscillator, oscillator_result):
    """u = B^+((E[x'|x] - x)/h - a(x)): the controlled Euler mean equals the target wherever
    noise can reach (x2), and the paper's printed eq. 10 (no 1/h, no -x) would not."""
    r = oscillator_result
    law = FeedbackLaw.from_result(r, oscillator)
    rng = np.random.default_rng(1)
    X = r.means[:20] + 0.05 * rng.standard_normal((20, 2))
    idx = np.arange(20)
    T = law.targets(X, idx)
    U = law.controls(X, T)
    a, B, _ = oscillator.evaluate(X)
    nxt = X + r.h * (a + np.einsum("rnm,rm->rn", B, U))
    assert np.allclose(nxt[:, 1], T[:, 1], atol=1e-12)
    printed = (T - a)[:, 1]  # eq. 10 as printed: B^-1 (E[x'|x] - a(xbar))
    assert not np.allclose(printed, U[:, 0], rtol=0.1)


def test_mixture_weights_and_conditional(oscillator, oscillator_result):
    r = oscillator_result
    pol = MixturePolicy(FeedbackLaw.from_result(r, oscillator))
    X = r.means[::15] + 0.02
    W = pol.weights(X)
    assert W.shape == (X.shape[0], r.N)
    assert np.allclose(W.sum(axis=1), 1.0)
    # the weight peaks at (or next to) the node the state sits by
    nearest = np.argmin(((X[:, None] - r.means[None]) ** 2).sum(-1), axis=1)
    peak = np.argmax(W, axis=1)
    assert np.all(np.minimum((peak - nearest) % r.N, (nearest - peak) % r.N) <= 2)
    # against a direct loop over the components
    law = pol.law
    # the selection precisions from their formula: S_i^+ + t_i t_i^T / s_i^2, t_i the unit
    # central chord and s_i half its length
    chord = np.roll(law.means, -1, axis=0) - np.roll(law.means, 1, axis=0)
    s = 0.5 * np.linalg.norm(chord, axis=1)
    t = chord / (2 * s[:, None])
    Lam = np.array([np.linalg.pinv(law.cov[i], rcond=1e-12, hermitian=True) + np.outer(t[i], t[i]) / s[i] ** 2
                    for i in range(law.N)])
    for k in range(X.shape[0]):
        logw = np.array([-0.5 * (X[k] - law.means[i]) @ Lam[i] @ (X[k] - law.means[i])
                         + 0.5 * np.linalg.slogdet(Lam[i])[1] for i in range(r.N)])
        w = np.exp(logw - logw.max())
        w /= w.sum()
        target = sum(w[i] * (law.next_means[i] + law.gains[i] @ (X[k] - law.means[i])) for i in range(r.N))
        u_direct = law.controls(X[k:k + 1], target[None])
        assert np.allclose(pol(X[k:k + 1]), u_direct, rtol=1e-10, atol=1e-12)


def test_chain_gains_converge_with_the_number_of_periods(oscillator, oscillator_result):
    ring = build_ring(oscillator)
    r = oscillator_result
    d = ring.derivatives(r.means, exact_hessian=True)
    blocks = (d.diag + r.ridge_shift * np.eye(2), d.sub)
    K = {k: chain_gains(*blocks, k, ring.P, 2) for k in (3, 5, 7, 9)}
    assert np.allclose(K[5], r.gains_chain)
    rel = lambda A, B: np.linalg.norm(A - B) / np.linalg.norm(B)
    steps = [rel(K[a], K[b]) for a, b in ((3, 5), (5, 7), (7, 9))]
    # the phase direction is neutral, so its end effect decays like 1/periods, not geometrically
    # (see periodic_ocp.solver.gains); the changes shrink steadily and are already small at 5 periods
    assert steps[0] > steps[1] > steps[2]
    assert steps[1] < 5e-3


def test_policy_errors(oscillator, oscillator_result):
    with pytest.raises(InputError) as err:
        make_policy(oscillator_result, oscillator, "bogus")
    assert err.value.field == "policy"
    with pytest.raises(InputError) as err:
        make_policy(oscillator_result, oscillator, "nearest", gains="bogus")
    assert err.value.field == "gains"
    unconverged = solve(oscillator, seed=0, max_iter=2, continuation="none")
    with pytest.raises(InputError) as err:
        make_policy(unconverged, oscillator)
    assert err.value.field == "result"


def test_nearest_mean_policy_within_five_percent_of_grid_optimum(oscillator, oscillator_result):
    """Acceptance 4 (the correctness half): the ring's nearest-mean policy in closed loop costs
    within 5% of the optimal average cost rate of the 201 x 201 grid LMDP at the same step."""
    from periodic_ocp.baselines.lmdp import solve_lmdp
    from periodic_ocp.simulation.simulate import simulate_result
    grid = solve_lmdp(oscillator, grid=201, dt=oscillator_result.h)
    roll = simulate_result(oscillator_result, oscillator, "nearest", steps=20000, rollouts=16, seed=3)
    assert roll.diverged.sum() == 0
    assert roll.closed_loop_rate >= grid.cost_rate - 3 * roll.closed_loop_stderr  # nobody beats the optimum
    assert roll.closed_loop_rate <= 1.05 * grid.cost_rate


def test_chain_recursion_equals_the_chain_posterior_conditional(oscillator, oscillator_result):
    """The backward recursion gives the same gains as conditioning the selected inverse of the
    whole unrolled chain (the Markov property), to rounding."""
    from periodic_ocp.linalg import blocks
    from periodic_ocp.solver.gains import conditional_gains
    ring = build_ring(oscillator)
    r = oscillator_result
    d = ring.derivatives(r.means, exact_hessian=True)
    diag, sub = d.diag + r.ridge_shift * np.eye(2), d.sub
    N, periods = r.N, 5
    dc, sc = np.tile(diag, (periods, 1, 1)), np.tile(sub, (periods, 1, 1))
    sc[-1] = 0.0
    S, C = blocks.selected_inverse(dc, sc)
    mid = slice(2 * N, 3 * N)
    reference = conditional_gains(S[mid], C[mid], ring.P)
    got = chain_gains(diag, sub, periods, ring.P, 2)
    assert np.abs(got - reference).max() <= 1e-9 * np.abs(reference).max()  # measured 1e-10


def test_mirror_closure_law_is_unfolded_over_the_orbit(oscillator, oscillator_result, half_ring):
    half, r = half_ring
    assert r.cost == pytest.approx(oscillator_result.cost / 2, rel=1e-8)
    law = FeedbackLaw.from_result(r, half)
    assert law.N == 150
    np.testing.assert_allclose(law.next_means, np.roll(law.means, -1, axis=0), atol=1e-12)
    np.testing.assert_allclose(law.means[75:], -law.means[:75], atol=0)
    np.testing.assert_allclose(law.gains[75:], law.gains[:75], atol=1e-15)  # (-I) K (-I) = K
    # the unfolded means trace the full ring's cycle
    full = oscillator_result.means
    gap = np.min(np.linalg.norm(law.means[:, None] - full[None], axis=2), axis=1)
    assert gap.max() < 0.05 * np.abs(full).max()


def test_half_ring_policy_controls_the_whole_cycle(oscillator, oscillator_result, half_ring):
    """Closed loop with the unfolded half-ring law costs what the full ring's law costs."""
    from periodic_ocp.simulation.simulate import simulate_result
    half, r = half_ring
    a = simulate_result(r, half, steps=4000, rollouts=10, seed=5)
    b = simulate_result(oscillator_result, oscillator, steps=4000, rollouts=10, seed=5)
    assert abs(a.closed_loop_rate - b.closed_loop_rate) < 3 * np.hypot(a.closed_loop_stderr, b.closed_loop_stderr)


# ---- the stationary law in control space ("riccati") ------------------------------------------
def test_riccati_gains_at_a_fixed_point_solve_the_discrete_riccati_equation():
    """Linear dynamics, quadratic cost, the cycle collapsed to the origin: the backward pass around
    the ring converges to the infinite-horizon LQR of the Euler model (scipy's DARE)."""
    import casadi as ca
    from scipy.linalg import solve_discrete_are
    from periodic_ocp import problem_from_expressions
    from periodic_ocp.solver.gains import riccati_gains
    x = ca.SX.sym("x", 2)
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    W = np.array([[3.0, 0.5], [0.5, 1.0]])
    sigma, h, N = 0.7, 0.05, 40
    lin = problem_from_expressions("lin", x, ca.mtimes(ca.DM(A), x), ca.DM([[0], [1]]),
                                   0.5 * ca.bilin(ca.DM(W), x, x), sigma=sigma, state_names=("p", "v"))
    K, L = riccati_gains(lin, np.zeros((N, 2)), np.zeros((N, 1)), np.eye(2), h, periods=31)
    Ad, Bd = np.eye(2) + h * A, h * np.array([[0.0], [1.0]])
    Qd, Rd = h * W, np.array([[h / sigma ** 2]])
    V = solve_discrete_are(Ad, Bd, Qd, Rd)
    L_lqr = -np.linalg.solve(Rd + Bd.T @ V @ Bd, Bd.T @ V @ Ad)
    np.testing.assert_allclose(L, np.broadcast_to(L_lqr, L.shape), rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(K, np.broadcast_to(Ad + Bd @ L_lqr, K.shape), rtol=1e-8, atol=1e-10)


def _model_derivatives(problem, X, U, h):
    from periodic_ocp.ring.euler_model import discrete_model
    N, n = X.shape
    der = discrete_model(problem, h).step_derivatives.map(N)(X.T, U.T)
    return np.asarray(der[2]).reshape(n, N, n).transpose(1, 0, 2), np.asarray(der[4]).reshape(n, N).T


def test_ring_costates_solve_the_adjoint_equations_and_match_the_multipliers(oscillator, oscillator_result):
    """At the converged mean the adjoint costates are the ring's multipliers Sigma^-1 d (the
    noise floor's residual form); unlike that form, they barely move when the mean does."""
    from periodic_ocp.solver.gains import ring_costates
    r = oscillator_result
    X, U, h, P = r.means, r.controls, r.h, np.eye(2)
    Fx, Lx = _model_derivatives(oscillator, X, U, h)
    mu = ring_costates(Fx, Lx, P)
    # the equations themselves, node by node, the seam through P
    for i in range(1, r.N):
        np.testing.assert_allclose(mu[i - 1], Lx[i] + Fx[i].T @ mu[i], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(P.T @ mu[-1], Lx[0] + Fx[0].T @ mu[0], rtol=1e-10, atol=1e-12)

    def residual_form(X):
        A, B, _ = oscillator.evaluate(X)
        d = X + h * A - np.vstack([X[1:], X[:1]])
        Sig = h * oscillator.sigma ** 2 * np.einsum("rnm,rkm->rnk", B, B) + r.options["noise_floor"] * h * np.eye(2)
        return np.linalg.solve(Sig, d[..., None])[..., 0]
    np.testing.assert_allclose(mu, residual_form(X), rtol=0, atol=1e-4 * np.abs(mu).max())
    # a change of 1e-9 in the mean: the residual form moves by about 1e-9 / (eps h) on the
    # noiseless row, the adjoint costates by about 1e-9
    dX = 1e-9 * np.random.default_rng(0).standard_normal(X.shape)
    moved = np.abs(ring_costates(*_model_derivatives(oscillator, X + dX, U, h), P) - mu).max()
    moved_residual = np.abs(residual_form(X + dX) - residual_form(X)).max()
    assert moved < 1e-7 * np.abs(mu).max() and moved_residual > 1e3 * moved


def test_ring_costates_follow_the_closure():
    """A one-node ring closed by P: P^T m = Lx + Fx^T m."""
    from periodic_ocp.solver.gains import ring_costates
    rng = np.random.default_rng(1)
    Fx, Lx, P = rng.standard_normal((1, 3, 3)), rng.standard_normal((1, 3)), rng.standard_normal((3, 3))
    np.testing.assert_allclose(ring_costates(Fx, Lx, P)[0], np.linalg.solve(P.T - Fx[0].T, Lx[0]), rtol=1e-12)
    # and three nodes against the dense system
    Fx, Lx = rng.standard_normal((3, 2, 2)), rng.standard_normal((3, 2))
    P = np.array([[0.0, 1.0], [1.0, 0.0]])
    m = ring_costates(Fx, Lx, P)
    np.testing.assert_allclose(P.T @ m[2], Lx[0] + Fx[0].T @ m[0], rtol=1e-12)
    np.testing.assert_allclose(m[0], Lx[1] + Fx[1].T @ m[1], rtol=1e-12)
    np.testing.assert_allclose(m[1], Lx[2] + Fx[2].T @ m[2], rtol=1e-12)


def test_riccati_gains_stored_and_used(oscillator, oscillator_result, tmp_path):
    from periodic_ocp.results.result import RingResult
    r = oscillator_result
    assert r.gains_riccati is not None and r.gains_riccati.shape == (r.N, 2, 2)
    path = tmp_path / "r.npz"
    r.save(path)
    back = RingResult.load(path)
    np.testing.assert_array_equal(back.gains_riccati, r.gains_riccati)
    law = FeedbackLaw.from_result(back, oscillator, gains="riccati")
    np.testing.assert_array_equal(law.gains, r.gains_riccati)
    import dataclasses
    old = dataclasses.replace(r, gains_riccati=None)  # a result from before the source existed
    with pytest.raises(InputError, match="riccati"):
        FeedbackLaw.from_result(old, oscillator, gains="riccati")


def test_riccati_gains_follow_the_mirror_closure(oscillator, oscillator_result, half_ring):
    """The half ring closed by -I carries the full ring's stationary law."""
    half, r = half_ring
    law = FeedbackLaw.from_result(r, half, gains="riccati")
    full = FeedbackLaw.from_result(oscillator_result, oscillator, gains="riccati")
    # nearest nodes of the two (equally spaced, phase-shifted) rings
    idx = np.argmin(np.linalg.norm(law.means[:, None] - full.means[None], axis=2), axis=1)
    err = np.linalg.norm(law.gains - full.gains[idx], axis=(1, 2)) / np.linalg.norm(full.gains[idx], axis=(1, 2))
    assert np.median(err) < 0.02
