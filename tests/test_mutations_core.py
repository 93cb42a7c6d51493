"""Reference checks of the core numerics with closures whose P is not symmetric (or not the
identity): the ring's derivatives, the posterior and the three gain sources, the node selection,
the ridge, lmdp's deterministic step and the robustness study's perturbation mask.

Every reference is built here, independently of the code it checks: central finite differences of
``Ring.value``, CasADi's whole-ring Hessian ``Ring.full``, dense inverses of dense matrices
assembled here, and a NumPy DDP backward pass written here.
"""

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

from periodic_ocp import problem_from_expressions
from periodic_ocp.baselines.lmdp_grid import build_lmdp
from periodic_ocp.baselines.lmdp import solve_lmdp
from periodic_ocp.ring.euler_model import discrete_model
from periodic_ocp.solver.gains import chain_gains, conditional_gains, riccati_gains, ring_costates
from periodic_ocp.linalg.kkt import kkt_blocks, ridge_shift
from periodic_ocp.options import Options
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.control.policies import NearestMeanPolicy
from periodic_ocp.solver.posterior import Posterior, compute_posterior
from periodic_ocp.ring.likelihood import Ring
from periodic_ocp.studies.robustness import perturbation_study

from conftest import rotor_problem

SWAP = np.array([[0.0, 1.0], [1.0, 0.0]])
MIX = np.array([[0.6, 0.8], [-0.8, 0.6]])
SHEAR = np.array([[1.0, 0.5], [0.0, 1.0]])
CLOSURES = {"swap": (SWAP, np.zeros(2)), "mix": (MIX, np.array([0.1, -0.2])),
            "shear": (SHEAR, np.array([0.3, 0.0]))}
N, T = 6, 1.5  # h = 0.25


def closed_problem(P, c, tall: bool = False):
    """A nonlinear 2-state problem closing with ``x_N = P x_0 + c``: full state-dependent B (its
    log-determinant enters), or a tall constant B (n = 2, m = 1) for the exact singular-noise mode."""
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1] + 0.1 * ca.sin(x[0]), -x[0] - 0.3 * x[1] + 0.2 * x[0] ** 2)
    if tall:
        B = ca.DM([[0.3], [1.0]])
    else:
        B = ca.horzcat(ca.vertcat(1 + 0.2 * x[0] ** 2, 0.3), ca.vertcat(0.1 * x[1], 1.0))
    cost = x[0] ** 2 + 0.5 * x[1] ** 2 + 0.1 * x[0] ** 2 * x[1]
    return problem_from_expressions("closed", x, drift, B, cost, sigma=0.6, state_names=("a", "b"),
                                    N=N, period=T, closure_P=P, closure_c=c)


def states(seed: int = 3) -> np.ndarray:
    return 0.3 * np.random.default_rng(seed).normal(size=(N, 2))


def dense_from(diag, sub):
    """The dense block-cyclic matrix with ``M[i, i] = diag[i]``, ``M[i+1, i] = sub[i]`` (mod N)."""
    n_, k = diag.shape[0], diag.shape[1]
    M = np.zeros((n_ * k, n_ * k))
    for i in range(n_):
        j = (i + 1) % n_
        M[i * k:(i + 1) * k, i * k:(i + 1) * k] += diag[i]
        M[j * k:(j + 1) * k, i * k:(i + 1) * k] += sub[i]
        M[i * k:(i + 1) * k, j * k:(j + 1) * k] += sub[i].T
    return M


def dense_chain(diag, sub, periods):
    """The dense open chain of ``periods`` copies of the ring's blocks (no corner block)."""
    Nr, k = diag.shape[0], diag.shape[1]
    L = periods * Nr
    M = np.zeros((L * k, L * k))
    for j in range(L):
        M[j * k:(j + 1) * k, j * k:(j + 1) * k] = diag[j % Nr]
        if j + 1 < L:
            M[(j + 1) * k:(j + 2) * k, j * k:(j + 1) * k] = sub[j % Nr]
            M[j * k:(j + 1) * k, (j + 1) * k:(j + 2) * k] = sub[j % Nr].T
    return M


def block(M, i, j, k, n):
    return M[i * k:i * k + n, j * k:j * k + n]


# ---- the ring's derivatives ------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(CLOSURES))
def test_ring_derivatives_with_nonsymmetric_closure(name):
    """Gradient and Hessian blocks against central differences of Ring.value and against CasADi's
    whole-ring Hessian (the closure taken through P by CasADi, not by the block assembly)."""
    P, c = CLOSURES[name]
    ring = Ring(closed_problem(P, c), N, T)
    X = states()
    d = ring.derivatives(X, exact_hessian=True)
    x0 = X.ravel()

    def val(x):
        return ring.value(x.reshape(N, 2))

    step = 1e-5
    g_fd = central_jacobian(val, x0, step)[0]
    g_scale = np.abs(g_fd).max()
    # truncation O(step^2 |l'''|) and rounding O(eps |l| / step): both far below this
    assert np.abs(d.grad.ravel() - g_fd).max() <= 1e-7 * g_scale + 1e-9
    H = dense_from(d.diag, d.sub)
    _, grad_full, H_full = ring.full()["function"](x0)
    np.testing.assert_allclose(np.asarray(grad_full).ravel(), d.grad.ravel(), rtol=0, atol=1e-11 * g_scale)
    H_full = np.array(H_full)
    assert np.abs(H - H_full).max() <= 1e-10 * np.abs(H_full).max()
    hs = 1e-4  # the differences of the value's differences: second differences of l itself
    H_fd = central_jacobian(lambda y: central_jacobian(val, y, hs)[0], x0, hs)
    f0 = val(x0)
    assert abs(f0 - d.value) <= 1e-12 * max(1.0, abs(f0))
    assert np.abs(H - H_fd).max() <= 1e-5 * np.abs(H).max()


# ---- the posterior and the ring's and chain's gains ------------------------------------------------
def _posterior(name):
    P, c = CLOSURES[name]
    ring = Ring(closed_problem(P, c), N, T)
    X = states()
    post = compute_posterior(ring, X, None, T, Options(ridge=0.5))  # a firm ridge: X is not a mode
    assert isinstance(post, Posterior), post
    H_full = np.array(ring.full()["function"](X.ravel())[2]) + post.shift * np.eye(2 * N)
    return P, post, np.linalg.inv(H_full)


@pytest.mark.parametrize("name", sorted(CLOSURES))
def test_posterior_and_ring_gains_against_dense_inverse(name):
    P, post, Sigma = _posterior(name)
    S_ref = np.array([block(Sigma, i, i, 2, 2) for i in range(N)])
    C_ref = np.array([block(Sigma, (i + 1) % N, i, 2, 2) for i in range(N)])
    scale = np.abs(Sigma).max()
    assert np.abs(post.cov - S_ref).max() <= 1e-9 * scale
    assert np.abs(post.cov_next - C_ref).max() <= 1e-9 * scale
    K_ref = np.array([C_ref[i] @ np.linalg.inv(S_ref[i]) for i in range(N)])
    K_ref[-1] = P @ K_ref[-1]
    K = conditional_gains(post.cov, post.cov_next, P)
    assert np.abs(K - K_ref).max() <= 1e-8 * np.abs(K_ref).max()


@pytest.mark.parametrize("name", sorted(CLOSURES))
def test_chain_gains_against_dense_conditional(name):
    """The state-block chain: its Riccati recursion against the dense conditional of the middle
    period of the unrolled open chain."""
    P, post, _ = _posterior(name)
    periods = 3
    Sig = np.linalg.inv(dense_chain(*post.blocks, periods))
    mid = N
    K_ref = np.array([block(Sig, j + 1, j, 2, 2) @ np.linalg.inv(block(Sig, j, j, 2, 2))
                      for j in range(mid, mid + N)])
    K_ref[-1] = P @ K_ref[-1]
    K = chain_gains(*post.blocks, periods, P, 2)
    assert np.abs(K - K_ref).max() <= 1e-8 * np.abs(K_ref).max()


@pytest.mark.parametrize("name", ["swap", "mix"])
def test_exact_mode_chain_gains_against_dense_kkt_conditional(name):
    """The KKT chain (k = n + r blocks) of the exact singular-noise mode: the states' conditional
    in the middle period of the unrolled open KKT chain, from a dense inverse."""
    P, c = CLOSURES[name]
    ring = Ring(closed_problem(P, c, tall=True), N, T, singular_noise="exact")
    assert ring.r == 1
    X = states()
    lam = 0.1 * np.random.default_rng(5).normal(size=(N, 1))
    d = ring.derivatives(X, lam, exact_hessian=True)
    blocks = kkt_blocks(d, 0.05)
    periods, k = 3, 3
    Sig = np.linalg.inv(dense_chain(*blocks, periods))
    K_ref = np.array([block(Sig, j + 1, j, k, 2) @ np.linalg.inv(block(Sig, j, j, k, 2))
                      for j in range(N, 2 * N)])
    K_ref[-1] = P @ K_ref[-1]
    K = chain_gains(*blocks, periods, P, 2)
    assert np.abs(K - K_ref).max() <= 1e-8 * np.abs(K_ref).max()


# ---- the riccati gains -----------------------------------------------------------------------------
def _numpy_riccati(prob, X, U, P, h, periods, seam=True):
    """A DDP backward pass written here over the unrolled periods: (K, L) of the first period.
    The value Hessian is carried across each seam by the closure's chain rule (x_N = P x_0 + c),
    or (``seam=False``) left as it is, the costates through the closure either way."""
    N = X.shape[0]
    model = discrete_model(prob, h)
    out = [np.asarray(v) for v in model.step_derivatives.map(N)(X.T, U.T)]
    n, m = 2, 2
    Fx = [out[2][:, i * n:(i + 1) * n] for i in range(N)]
    Fu = [out[3][:, i * m:(i + 1) * m] for i in range(N)]
    mu = ring_costates(np.array(Fx), out[4].reshape(n, N).T, P)
    cur = [np.asarray(v) for v in model.step_curvature.map(N)(X.T, U.T, mu.T)]
    Lxx = [out[6][:, i * n:(i + 1) * n] + cur[0][:, i * n:(i + 1) * n] for i in range(N)]
    Luu = [out[7][:, i * m:(i + 1) * m] + cur[1][:, i * m:(i + 1) * m] for i in range(N)]
    Lxu = [out[8][:, i * m:(i + 1) * m] + cur[2][:, i * m:(i + 1) * m] for i in range(N)]
    Pinv = np.linalg.inv(P)
    V = np.zeros((n, n))  # value Hessian at x_{i+1} of the node being processed
    K_ref, L_ref = np.zeros((N, n, n)), np.zeros((N, m, n))
    for p in range(periods - 1, -1, -1):
        if p < periods - 1 and seam:  # V is over x_0 of period p + 1; x_0' = P^-1 (x_N - c)
            V = Pinv.T @ V @ Pinv
        for i in range(N - 1, -1, -1):
            Qxx = Lxx[i] + Fx[i].T @ V @ Fx[i]
            Quu = Luu[i] + Fu[i].T @ V @ Fu[i]
            Qux = Lxu[i].T + Fu[i].T @ V @ Fx[i]
            Li = -np.linalg.inv(Quu) @ Qux
            V = Qxx + Qux.T @ Li
            V = 0.5 * (V + V.T)
            if p == 0:
                K_ref[i], L_ref[i] = Fx[i] + Fu[i] @ Li, Li
    return K_ref, L_ref


@pytest.mark.parametrize("name", sorted(CLOSURES))
def test_riccati_gains_against_numpy_backward_pass(name):
    """riccati_gains against the backward pass written here (:func:`_numpy_riccati`)."""
    P, c = CLOSURES[name]
    prob = closed_problem(P, c)
    h = T / N
    X, U = states(), 0.2 * np.random.default_rng(7).normal(size=(N, 2))
    K, L = riccati_gains(prob, X, U, P, h, 3)
    K_ref, L_ref = _numpy_riccati(prob, X, U, P, h, 3)
    assert np.abs(L - L_ref).max() <= 1e-9 * np.abs(L_ref).max()
    assert np.abs(K - K_ref).max() <= 1e-9 * np.abs(K_ref).max()


def test_riccati_seam_map_matters_for_a_swap():
    """The seam map of V matters for the swap closure: the gains differ from those of the same
    pass with V carried across the seam unmapped (the costates through the closure in both), so
    the check above would see it dropped."""
    P, c = CLOSURES["swap"]
    prob = closed_problem(P, c)
    X, U = states(), 0.2 * np.random.default_rng(7).normal(size=(N, 2))
    K_swap, _ = riccati_gains(prob, X, U, P, T / N, 3)
    K_unmapped, _ = _numpy_riccati(prob, X, U, P, T / N, 3, seam=False)
    assert np.abs(K_swap - K_unmapped).max() > 1e-4 * np.abs(K_swap).max()


# ---- the node selection ----------------------------------------------------------------------------
def _synthetic_law():
    """An ellipse of 12 means (spacing far from 1) with anisotropic marginals."""
    rng = np.random.default_rng(11)
    Nn = 12
    t = 2 * np.pi * np.arange(Nn) / Nn
    means = np.column_stack([3.0 * np.cos(t), 1.5 * np.sin(t)])
    cov = np.empty((Nn, 2, 2))
    for i in range(Nn):
        A = rng.normal(size=(2, 2))
        cov[i] = A @ np.diag([0.02, 0.5]) @ A.T + 0.01 * np.eye(2)
    # a carrier problem without winding coordinates: the selection compares plain differences
    law = FeedbackLaw(closed_problem(np.eye(2), np.zeros(2)), means, np.roll(means, -1, axis=0), np.zeros((Nn, 2, 2)), cov, 0.1)
    chord = np.roll(means, -1, axis=0) - np.roll(means, 1, axis=0)
    s = 0.5 * np.linalg.norm(chord, axis=1)
    tan = chord / np.linalg.norm(chord, axis=1)[:, None]
    Lam_ref = np.array([np.linalg.inv(cov[i]) + np.outer(tan[i], tan[i]) / s[i] ** 2 for i in range(Nn)])
    return law, Lam_ref


def test_selection_precisions_against_direct_formula():
    law, Lam_ref = _synthetic_law()
    assert np.abs(law.selection_precisions() - Lam_ref).max() <= 1e-10 * np.abs(Lam_ref).max()


def test_mahalanobis_selection_against_direct_argmin():
    law, Lam_ref = _synthetic_law()
    rng = np.random.default_rng(12)
    Xs = law.means[rng.integers(0, 12, 400)] + 0.6 * rng.normal(size=(400, 2))
    D = np.einsum("rni,nij,rnj->rn", Xs[:, None] - law.means[None], Lam_ref, Xs[:, None] - law.means[None])
    ref = np.argmin(D, axis=1)
    got = NearestMeanPolicy(law, "mahalanobis").select(Xs)
    assert np.array_equal(got, ref)
    assert not np.array_equal(NearestMeanPolicy(law, "euclidean").select(Xs), ref)  # the metric matters here


# ---- the ridge -------------------------------------------------------------------------------------
def test_ridge_shift_against_its_formula():
    """Rotor: B = (0, 1), so lambda_min(B^T B) = 1 and the physical shift is ridge / (h sigma^2)."""
    p = rotor_problem()
    Nr, Tr = 40, 2 * np.pi
    ring = Ring(p, Nr, Tr)
    X = p.initial_guess(Nr, Tr, np.random.default_rng(0))
    d = ring.derivatives(X, exact_hessian=True)
    h = Tr / Nr
    assert ridge_shift(ring, X, d, None, 1e-3) == pytest.approx(1e-3 / (h * 0.7 ** 2), rel=1e-12)
    assert ridge_shift(ring, X, d, 2 * Tr, 1e-3) == pytest.approx(1e-3 / (2 * h * 0.7 ** 2), rel=1e-12)
    floor = 1e3 * 2 * np.finfo(float).eps * np.abs(d.diag).max()
    assert ridge_shift(ring, X, d, None, 1e-300) == pytest.approx(floor, rel=1e-12)


# ---- lmdp's deterministic step ---------------------------------------------------------------------
def test_lmdp_deterministic_step_is_exact_on_a_node():
    """b0: B = (0, x1) vanishes on x1 = 0, where x2' = x2 exactly (a node): all of x2's mass stays
    on that node, and the chain never leaves the zero-cost line x2 = 0 (cost rate 0)."""
    x = ca.SX.sym("x", 2)
    prob = problem_from_expressions("b0", x, ca.vertcat(x[1], -x[0]), ca.vertcat(0, x[0]),
                                    x[1] ** 2, sigma=0.5, state_names=("x1", "x2"))
    G = 21
    m = build_lmdp(prob, grid=G, bounds=(-2, 2), dt=0.1)
    axis = np.linspace(-2, 2, G)
    S1, S2 = np.meshgrid(axis, axis, indexing="ij")
    x2 = S2.ravel()
    rows = np.flatnonzero(np.abs(S1.ravel()) < 1e-12)
    Pm = m.P.tocsr()
    mean2 = Pm[rows] @ x2
    var2 = Pm[rows] @ x2 ** 2 - mean2 ** 2
    np.testing.assert_allclose(mean2, x2[rows], atol=1e-12)
    assert np.abs(var2).max() <= 1e-12
    res = solve_lmdp(prob, grid=G, bounds=(-2, 2), dt=0.1)
    assert abs(res.cost_rate) <= 1e-9


# ---- the robustness study's perturbation mask ------------------------------------------------------
def test_mask_leaves_the_unmasked_components_on_the_cycle(oscillator, oscillator_result):
    """With only component 0 perturbed, each run's first recorded state has component 1 equal to
    some cycle node's, and component 0 off it (recovered from the recorded projection)."""
    st = perturbation_study(oscillator_result, oscillator, magnitudes=[1.0], runs=6, periods=1,
                            integrators=(("euler", 1),), mask=np.array([True, False]), reference="cycle")
    law = FeedbackLaw.from_result(oscillator_result, oscillator)
    scale = st.scale
    Mz = law.means / scale
    centre = Mz.mean(axis=0)
    _, _, Vt = np.linalg.svd(Mz - centre, full_matrices=False)
    proj = st.projections["feedback/euler"][0, :, 0, :]  # (R, 2) at the first recorded state
    X0 = (proj @ Vt[:2] + centre) * scale
    gap1 = np.abs(X0[:, None, 1] - law.means[None, :, 1]).min(axis=1)
    assert gap1.max() <= 1e-9 * np.abs(law.means).max()
    gap0 = np.abs(X0[:, 0] - law.means[np.argmin(np.abs(X0[:, None, 1] - law.means[None, :, 1]), axis=1), 0])
    assert gap0.min() > 1e-3 * np.abs(law.means).max()
