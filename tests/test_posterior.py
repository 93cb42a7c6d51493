"""The posterior stage: the covariance at a converged mean, and the failures that say why a
stationary point has none (a saddle, or an unreliable factorization in the exact mode)."""

from types import SimpleNamespace


import numpy as np

from periodic_ocp.linalg.kkt import reduced_hessian_min_eig, ridge_shift
from periodic_ocp.options import Options
from periodic_ocp.solver.posterior import Posterior, PosteriorFailure, compute_posterior, not_a_minimum
from periodic_ocp.results.status import Status
from periodic_ocp.solver.pipeline import build_ring, solve


def test_posterior_stage_gives_the_results_covariance(oscillator, oscillator_result):
    r = oscillator_result
    ring = build_ring(oscillator)
    post = compute_posterior(ring, r.means, r.multipliers, r.period, Options())
    assert isinstance(post, Posterior)
    assert post.cov.shape == post.cov_next.shape == (r.N, 2, 2)
    assert np.array_equal(post.cov, r.cov) and np.array_equal(post.cov_next, r.cov_next)
    assert post.shift == r.ridge_shift
    diag, sub = post.blocks
    assert diag.shape == sub.shape == (r.N, 2, 2)


def test_saddle_is_reported_not_passed_off_as_posterior(oscillator):
    """At T = 12 the collapsed fixed point is a saddle; started exactly on it the gradient is zero
    and Newton stops there, so the solver must say so."""
    r = solve(oscillator, N=60, period=12.0, X0=np.zeros((60, 2)), continuation="none")
    assert r.status is Status.SADDLE_POINT and not r.converged
    assert r.cov is None
    assert "saddle" in r.message


def _constrained(fixed: int, N: int = 5, n: int = 2):
    """Derivatives with W = diag(1, -1) per node and the constraint x[fixed] = 0 at every node."""
    jac = np.zeros((N, 1, n))
    jac[:, 0, fixed] = 1.0
    return SimpleNamespace(grad=np.zeros((N, n)), constraints=np.zeros((N, 1)),
                           diag=np.tile(np.diag([1.0, -1.0]), (N, 1, 1)), sub=np.zeros((N, n, n)),
                           jac_self=jac, jac_next=np.zeros((N, 1, n)))


def test_failures_tell_a_saddle_from_an_unreliable_factorization():
    exact = SimpleNamespace(N=5, n=2, r=1, exact_constraints=True)
    minimum = not_a_minimum(exact, _constrained(1), 0.0, (9, 6, 0))
    assert isinstance(minimum, PosteriorFailure) and minimum.status is Status.POSTERIOR_FAILED
    assert minimum.message.startswith("a minimum (the reduced Hessian, checked densely")
    saddle = not_a_minimum(exact, _constrained(0), 0.0, (9, 6, 0))
    assert saddle.status is Status.SADDLE_POINT and "a saddle on the constraint manifold" in saddle.message
    floor = not_a_minimum(SimpleNamespace(N=5, n=2, r=0, exact_constraints=False), _constrained(0), 0.0, None)
    assert floor.status is Status.SADDLE_POINT and floor.message.startswith("stationary point with an indefinite")


def test_exact_mode_minimum_has_a_positive_reduced_hessian(oscillator):
    r = solve(oscillator, seed=0, singular_noise="exact", backend="ipopt")
    assert r.converged
    ring = build_ring(oscillator, options=dict(singular_noise="exact"))
    d = ring.derivatives(r.means, r.multipliers, None, exact_hessian=True)
    assert reduced_hessian_min_eig(d, ridge_shift(ring, r.means, d, None, 1e-8)) > 0
