"""Tests of the grid LMDP baseline (periodic_ocp.baselines.lmdp)."""

import dataclasses
import math
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse.csgraph as csgraph

from periodic_ocp.baselines.lmdp import LMDPResult, solve_lmdp
from periodic_ocp.baselines.lmdp_grid import build_lmdp
from periodic_ocp.errors import InputError
from periodic_ocp import load_problem, problem_from_expressions

# ---- a linear-quadratic problem with a closed-form answer ---------------------------------------
# dx1 = x2 dt, dx2 = (-K_SPRING x1 - C_DAMP x2) dt + (u dt + sigma dw), q = (x1^2 + x2^2) / 2.
K_SPRING, C_DAMP, SIGMA_LQ = 1.0, 1.0, 1.0
A_LQ = np.array([[0.0, 1.0], [-K_SPRING, -C_DAMP]])
B_LQ = np.array([[0.0], [1.0]])
Q_LQ = np.eye(2)
LQ_BOUNDS = (-3.0, 3.0)  # the closed-loop stationary sd is ~0.5 in both states: ~6 sd of room


def make_lq(sigma=SIGMA_LQ):
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1], -K_SPRING * x[0] - C_DAMP * x[1])
    return problem_from_expressions("lq", x, drift, ca.DM([[0.0], [1.0]]), (x[0] ** 2 + x[1] ** 2) / 2,
                                    sigma=sigma, state_names=("x1", "x2"), N=10, period=1.0)


def lq_continuous(sigma=SIGMA_LQ):
    """Ergodic optimum of the continuous LQ problem: (rate, feedback gain K with u = -K x).

    With v(x) = x^T V x / 2 the ergodic HJB
        c = min_u [ q + |u|^2 / (2 sigma^2) + (A x + B u)^T grad v ] + (sigma^2 / 2) tr(B B^T hess v)
    has the minimiser u = -sigma^2 B^T V x and, matching the quadratic terms,
        A^T V + V A - V B (sigma^2) B^T V + Q = 0,
    which is the continuous ARE with control weight R = 1 / sigma^2 (the cost u^T R u / 2); the
    constant terms give the average cost c = (sigma^2 / 2) tr(B^T V B) (noise covariance
    sigma^2 B B^T per unit time).
    """
    R = np.array([[1.0 / sigma ** 2]])
    V = sla.solve_continuous_are(A_LQ, B_LQ, Q_LQ, R)
    return 0.5 * sigma ** 2 * float(np.trace(B_LQ.T @ V @ B_LQ)), sigma ** 2 * (B_LQ.T @ V)


def lq_discrete(h, sigma=SIGMA_LQ):
    """Exact optimum of the *Euler LMDP* of the LQ problem (no grid): (rate, gain K).

    p(x'|x) = N(F x, S) with F = I + h A, S = h sigma^2 B B^T, state cost h q. With
    z(x) = exp(-x^T V x / 2) the Gaussian integral of p z gives
        lambda z(x) = exp(-h q(x)) det(I + S V)^(-1/2) exp(-x^T F^T V (I + S V)^(-1) F x / 2),
    so V = h Q + F^T (V^-1 + S)^-1 F -- by Woodbury the discrete ARE with A = F, B, Q = h Q,
    R = 1 / (h sigma^2) -- and the rate is -log(lambda) / h = log det(I + S V) / (2 h). The
    controlled mean is (I + S V)^-1 F x, so u = B^+ ((I + S V)^-1 - I) F x / h.
    """
    F = np.eye(2) + h * A_LQ
    V = sla.solve_discrete_are(F, B_LQ, h * Q_LQ, np.array([[1.0 / (h * sigma ** 2)]]))
    S = h * sigma ** 2 * B_LQ @ B_LQ.T
    rate = np.linalg.slogdet(np.eye(2) + S @ V)[1] / (2 * h)
    K = -(B_LQ.T @ (np.linalg.inv(np.eye(2) + S @ V) - np.eye(2)) @ F) / h
    return float(rate), K


@pytest.fixture(scope="module")
def lq():
    return make_lq()


@pytest.fixture(scope="module")
def lq_solutions(lq):
    """Grid solutions of the LQ problem at h = 0.05 for grids 41, 81, 161 on [-3, 3]^2."""
    return {g: solve_lmdp(lq, grid=g, bounds=LQ_BOUNDS, dt=0.05) for g in (41, 81, 161)}


@pytest.fixture(scope="module")
def oscillator():
    return load_problem("oscillator")


@pytest.fixture(scope="module")
def osc81(oscillator):
    return solve_lmdp(oscillator, grid=81)


# ---- the transition matrix ------------------------------------------------------------------------
def test_rows_stochastic_and_nonnegative(lq, oscillator):
    for prob in (lq, oscillator):
        m = build_lmdp(prob, grid=41, bounds=(-4, 4), dt=0.05)
        S = 41 * 41
        assert m.P.shape == (S, S)
        assert m.P.nnz > 0 and np.all(m.P.data > 0)
        np.testing.assert_allclose(np.asarray(m.P.sum(axis=1)).ravel(), 1.0, rtol=0, atol=1e-13)


def test_index_convention(lq):
    m = build_lmdp(lq, grid=5, bounds=(-1, 1), dt=0.1)
    np.testing.assert_array_equal(m.x1, np.linspace(-1, 1, 5))
    i1, i2 = 3, 1
    np.testing.assert_array_equal(m.states[i1 * 5 + i2], [m.x1[i1], m.x2[i2]])


def test_x1_interpolation_exact_for_linear_drift(lq):
    g, h = 61, 0.05
    m = build_lmdp(lq, grid=g, bounds=LQ_BOUNDS, dt=h)
    X = m.states
    target1 = X[:, 0] + h * X[:, 1]                      # x1 + h a1, a1 = x2 (linear)
    inside = (target1 >= LQ_BOUNDS[0]) & (target1 <= LQ_BOUNDS[1])
    assert inside.mean() > 0.9
    np.testing.assert_allclose((m.P @ X[:, 0])[inside], target1[inside], rtol=0, atol=1e-12)
    # clamped at the edges: the x1 mean never leaves the grid
    assert np.all(m.P @ X[:, 0] >= LQ_BOUNDS[0] - 1e-12) and np.all(m.P @ X[:, 0] <= LQ_BOUNDS[1] + 1e-12)
    # away from the edges the x2 Gaussian (2.2 cells per sd) is discretised nearly
    # mean-preservingly: the symmetric 4-sd truncation and the cell rounding move the mean by
    # < 2e-6 sd (measured 3.6e-7)
    mean2 = X[:, 1] + h * (-K_SPRING * X[:, 0] - C_DAMP * X[:, 1])
    sd = math.sqrt(h) * SIGMA_LQ
    far = inside & (np.abs(mean2) < LQ_BOUNDS[1] - 5 * sd)
    np.testing.assert_allclose((m.P @ X[:, 1])[far], mean2[far], rtol=0, atol=2e-6 * sd)
    # and its variance is h sigma^2 plus the cell width^2 / 12 of the cell discretisation, less
    # the 0.11 % the truncation at 4 sd removes
    d = (LQ_BOUNDS[1] - LQ_BOUNDS[0]) / (g - 1)
    var2 = m.P @ X[:, 1] ** 2 - (m.P @ X[:, 1]) ** 2
    np.testing.assert_allclose(var2[far], sd ** 2 + d ** 2 / 12, rtol=2e-3)
    m6 = build_lmdp(lq, grid=g, bounds=LQ_BOUNDS, dt=h, truncate=6.0)
    var6 = m6.P @ X[:, 1] ** 2 - (m6.P @ X[:, 1]) ** 2
    np.testing.assert_allclose(var6[far], sd ** 2 + d ** 2 / 12, rtol=1e-4)


def test_deterministic_x2_where_noise_vanishes():
    x = ca.SX.sym("x", 2)
    prob = problem_from_expressions("b0", x, ca.vertcat(x[1], -x[0]), ca.vertcat(0, x[0]),
                                    x[1] ** 2, sigma=0.5, state_names=("x1", "x2"))
    m = build_lmdp(prob, grid=21, bounds=(-2, 2), dt=0.1)
    np.testing.assert_allclose(np.asarray(m.P.sum(axis=1)).ravel(), 1.0, atol=1e-13)
    res = solve_lmdp(prob, grid=21, bounds=(-2, 2), dt=0.1)
    assert np.isfinite(res.cost_rate) and np.all(np.isfinite(res.u))


# ---- the eigenproblem ------------------------------------------------------------------------------
def test_eigen_residuals_and_positivity(oscillator, osc81):
    res = osc81
    m = build_lmdp(oscillator, grid=81)
    A = m.G
    z, r = res.z.ravel(), res.r.ravel()
    lam = res.eigenvalue
    assert 0 < lam < 1
    assert np.abs(A @ z - lam * z).max() <= 1e-12 * z.max()
    assert np.abs(A.T @ r - lam * r).max() <= 1e-12 * r.max()
    assert res.cost_rate == pytest.approx(-math.log(lam) / 0.05, rel=1e-14)
    assert np.all(z > 0) and z.max() == pytest.approx(1.0)
    assert np.all(r >= 0) and np.all(res.mu >= 0)
    assert res.r.sum() == pytest.approx(1.0) and res.mu.sum() == pytest.approx(1.0, abs=1e-12)
    # r is the forward density: clearly positive where the cycle lives (measured min 1.5e-8 of
    # its max on [-2.5, 2.5]^2), while far out it falls below round-off. The oscillator's corners,
    # where the cubic drift throws the state back, cannot be reached at all (a transient set):
    # there r vanishes up to round-off (~1e-19 of its sum)
    box = np.abs(res.x1) <= 2.5
    assert res.r[np.ix_(box, box)].min() > 1e-10 * res.r.max()
    centre = 40 * 81 + 40
    reach = np.zeros(81 * 81, bool)
    reach[csgraph.breadth_first_order(m.P, centre, directed=True, return_predecessors=False)] = True
    assert 0.8 < reach.mean() < 1.0
    assert np.all(r[~reach] <= 1e-15 * r.max())


def test_cost_rate_identity(oscillator, osc81):
    """-log(lambda) / h = E_mu[q] + E_mu[KL(pi || p)] / h: mu is the stationary law of pi."""
    res = osc81
    m = build_lmdp(oscillator, grid=81)
    P = m.P
    z = res.z.ravel()
    Pz = P @ z
    Pi = P.multiply(z[None, :]).multiply(1.0 / Pz[:, None]).tocsr()  # pi(x'|x) ~ p(x'|x) z(x')
    mu = res.mu.ravel()
    np.testing.assert_allclose(Pi.T @ mu, mu, rtol=0, atol=1e-13)
    kl = Pi @ np.log(z) - np.log(Pz)
    assert res.cost_rate == pytest.approx(mu @ m.q + (mu @ kl) / m.dt, rel=1e-9)


# ---- ground truth: the linear-quadratic problem ------------------------------------------------------
def test_lq_rate_converges_to_riccati(lq_solutions):
    rc, _ = lq_continuous()
    rd, _ = lq_discrete(0.05)
    # Euler in time alone (exact discrete Riccati, no grid) is O(h): 4.7 % above the ARE at h = 0.05
    assert 0.0 < rd / rc - 1 < 0.06
    errs = [abs(lq_solutions[g].cost_rate / rd - 1) for g in (41, 81, 161)]
    # the grid error (vs the exact Euler LMDP) falls ~ 3-4x per halving of the spacing:
    # measured 8.9 %, 2.9 %, 0.71 % (and 0.12 % at 321)
    assert errs[0] > errs[1] > errs[2]
    assert errs[1] / errs[2] > 2.5
    assert errs[2] < 0.012
    # so at 161 x 161 the grid rate is within 7 % of the continuous ARE rate (measured 5.5 %)
    assert abs(lq_solutions[161].cost_rate / rc - 1) < 0.07


def test_lq_rate_small_step_within_few_percent(lq):
    """At h = 0.02 the Euler error is 1.8 % and the 161 grid adds ~1.7 %: within 5 % of the ARE."""
    rc, K = lq_continuous()
    res = solve_lmdp(lq, grid=161, bounds=LQ_BOUNDS, dt=0.02)
    assert abs(res.cost_rate / rc - 1) < 0.05   # measured 3.6 %
    # the grid control matches the LQ feedback u = -sigma^2 B^T V x on |x1|, |x2| <= 1
    sel = np.abs(res.x1) <= 1.0
    X = np.stack(np.meshgrid(res.x1[sel], res.x2[sel], indexing="ij"), -1).reshape(-1, 2)
    u_lq = -(X @ K.T)
    u_grid = res.u[np.ix_(sel, sel)].reshape(-1, 1)
    assert np.abs(u_lq).max() > 1.0
    assert np.abs(u_grid - u_lq).max() < 0.03   # measured 0.017, |u| up to 1.07


def test_lq_control_matches_feedback(lq_solutions):
    _, Kc = lq_continuous()
    _, Kd = lq_discrete(0.05)
    res = lq_solutions[161]
    sel = np.abs(res.x1) <= 1.0
    X = np.stack(np.meshgrid(res.x1[sel], res.x2[sel], indexing="ij"), -1).reshape(-1, 2)
    u_grid = res.u[np.ix_(sel, sel)].reshape(-1, 1)
    # vs the exact Euler-LMDP control (grid error only) and vs the continuous LQ feedback
    assert np.abs(u_grid - (-(X @ Kd.T))).max() < 0.01   # measured 0.0045
    assert np.abs(u_grid - (-(X @ Kc.T))).max() < 0.05   # measured 0.031: all of it the Euler gain error
    # the errors shrink as the grid refines
    errs = []
    for g in (41, 81, 161):
        r = lq_solutions[g]
        s = np.abs(r.x1) <= 1.0
        Xg = np.stack(np.meshgrid(r.x1[s], r.x2[s], indexing="ij"), -1).reshape(-1, 2)
        errs.append(np.abs(r.u[np.ix_(s, s)].reshape(-1, 1) + Xg @ Kd.T).max())
    assert errs[0] > errs[1] > errs[2]


# ---- the oscillator -------------------------------------------------------------------------------
def test_oscillator_coarse(oscillator, osc81):
    res = osc81
    m = build_lmdp(oscillator, grid=81)
    q = m.q.reshape(81, 81)
    assert np.isfinite(res.cost_rate) and 0 < res.cost_rate < q.max()
    assert (res.mu * q).sum() < res.cost_rate          # the rest is control cost
    # most stationary mass sits in the two low-cost bands |x2| ~ 2 (42 % of the grid's area)
    band = (np.abs(res.x2) >= 1.0) & (np.abs(res.x2) <= 3.0)
    assert res.mu[:, band].sum() > 0.7                   # measured 0.79
    assert res.mu[q < 2.0].sum() > 0.6                   # measured 0.71
    # the problem is symmetric under x -> -x; so are z, mu and (odd) u
    np.testing.assert_allclose(res.mu, res.mu[::-1, ::-1], atol=1e-10)
    np.testing.assert_allclose(res.z, res.z[::-1, ::-1], rtol=1e-8)
    np.testing.assert_allclose(res.u, -res.u[::-1, ::-1], atol=1e-8)
    # and the mass is on both wells equally
    assert res.mu[:, res.x2 > 0].sum() == pytest.approx(res.mu[:, res.x2 < 0].sum(), abs=1e-8)


def test_result_api(osc81):
    res = osc81
    assert isinstance(res, LMDPResult)
    G = res.grid
    assert res.z.shape == res.r.shape == res.mu.shape == (G, G) and res.u.shape == (G, G, 1)
    assert res.x1.shape == res.x2.shape == (G,)
    d = res.to_dict()
    assert set(d) == {"grid", "dt", "turn", "cost_rate", "eigenvalue", "nnz", "eig_seconds", "build_seconds"}
    assert d["turn"] == 0.0  # a plane grid: no winding state
    import json
    json.dumps(d)
    assert d["nnz"] > 0 and d["build_seconds"] >= 0 and d["eig_seconds"] >= 0
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.cost_rate = 0.0
    with pytest.raises(ValueError):
        res.z[0, 0] = 1.0


def test_policy_interpolation(osc81):
    res = osc81
    nodes = np.array([[res.x1[3], res.x2[7]], [res.x1[40], res.x2[60]]])
    np.testing.assert_allclose(res.policy(nodes), np.array([res.u[3, 7], res.u[40, 60]]), atol=1e-14)
    mid = np.array([[(res.x1[10] + res.x1[11]) / 2, (res.x2[20] + res.x2[21]) / 2]])
    expect = res.u[10:12, 20:22].mean(axis=(0, 1))
    np.testing.assert_allclose(res.policy(mid)[0], expect, atol=1e-14)
    far = np.array([[100.0, -100.0], [-5.0, 0.0]])
    np.testing.assert_allclose(res.policy(far), np.array([res.u[-1, 0], res.u[0, 40]]), atol=1e-14)
    assert res.policy(np.zeros((0, 2))).shape == (0, 1)
    with pytest.raises(InputError):
        res.policy(np.zeros((3, 3)))


# ---- bad input ------------------------------------------------------------------------------------
def _field(exc_info):
    return exc_info.value.field


def test_bad_problems(lq):
    x3 = ca.SX.sym("x", 3)
    p3 = problem_from_expressions("p3", x3, -x3, ca.DM([[0.0], [0.0], [1.0]]), ca.sumsqr(x3),
                                  sigma=1.0, state_names=("a", "b", "c"))
    x = ca.SX.sym("x", 2)
    p_m2 = problem_from_expressions("m2", x, -x, ca.DM.eye(2), ca.sumsqr(x), sigma=1.0,
                                    state_names=("x1", "x2"))
    p_x1 = problem_from_expressions("x1noise", x, -x, ca.DM([[0.5], [1.0]]), ca.sumsqr(x),
                                    sigma=1.0, state_names=("x1", "x2"))
    p_x1_somewhere = problem_from_expressions("x1noise2", x, -x, ca.vertcat(0.1 * x[1] ** 2, 1.0),
                                              ca.sumsqr(x), sigma=1.0, state_names=("x1", "x2"))
    for bad, word in ((p3, "n = 3"), (p_m2, "m = 2"), (p_x1, "first state"),
                      (p_x1_somewhere, "first state"), ("oscillator", "Problem")):
        with pytest.raises(InputError) as ei:
            solve_lmdp(bad, grid=11)
        assert _field(ei) == "problem" and word in str(ei.value)
        assert "support" in str(ei.value) or word == "Problem"


@pytest.mark.parametrize("kwargs, field", [
    (dict(grid=2), "grid"), (dict(grid=0), "grid"), (dict(grid=10.0), "grid"), (dict(grid=True), "grid"),
    (dict(dt=0.0), "dt"), (dict(dt=-0.1), "dt"), (dict(dt=float("nan")), "dt"), (dict(dt=float("inf")), "dt"),
    (dict(dt="x"), "dt"),
    (dict(bounds=(4.0, -4.0)), "bounds"), (dict(bounds=(1.0, 1.0)), "bounds"),
    (dict(bounds=(float("nan"), 1.0)), "bounds"), (dict(bounds=(0.0, float("inf"))), "bounds"),
    (dict(bounds=(1.0,)), "bounds"), (dict(bounds=None), "bounds"),
    (dict(truncate=0.0), "truncate"),
    (dict(truncate=0.5), "truncate"), (dict(truncate=1e-300), "truncate"),
    (dict(bounds=(-1e308, 1e308)), "bounds"),
])
def test_bad_arguments(lq, kwargs, field):
    with pytest.raises(InputError) as ei:
        solve_lmdp(lq, **{"grid": 11, **kwargs})
    assert _field(ei) == field


def test_unresolved_noise_warns(oscillator):
    # dt = 1e-4: the per-step sd 0.005 is 1/40 of a cell of the 41 grid; the x2 steps round to the
    # nearest node and the chain gets stuck (an artefact), so the solver says so
    with pytest.warns(RuntimeWarning, match="does not resolve"):
        try:
            solve_lmdp(oscillator, grid=41, dt=1e-4)
        except InputError as exc:   # or it finds no unique Perron root at all
            assert exc.field == "grid"


# ---- memory check before the build (bounded memory) ----------------------------------------------
def test_grid_beyond_the_memory_is_refused_up_front(lq, monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_MEMORY_LIMIT", "1M")
    with pytest.raises(InputError) as ei:
        solve_lmdp(lq, grid=201, bounds=LQ_BOUNDS)
    assert _field(ei) == "grid"
    assert "bytes" in str(ei.value) and "available" in str(ei.value) and "smaller grid" in str(ei.value)


def test_memory_estimate_covers_the_real_matrix(lq):
    from periodic_ocp.baselines.lmdp_grid import lmdp_memory_need
    need = lmdp_memory_need(lq, 41, LQ_BOUNDS, 0.05, 4.0)
    m = build_lmdp(lq, grid=41, bounds=LQ_BOUNDS)
    assert need["nnz"] >= m.P.nnz
    assert need["bytes"] >= 16 * m.P.nnz


def test_bad_memory_limit_setting(lq, monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_MEMORY_LIMIT", "lots")
    with pytest.raises(InputError) as ei:
        solve_lmdp(lq, grid=11, bounds=LQ_BOUNDS)
    assert _field(ei) == "PERIODIC_OCP_MEMORY_LIMIT"


# ---- extreme steps: refused naming dt, with the direction to change it (issue 18) -----------------
REPO = Path(__file__).resolve().parents[1]


def _limit(msg: str, words: str) -> float:
    """The number after ``words`` in an error message."""
    return float(msg.split(words)[1].split()[0])


@pytest.mark.parametrize("grid", [5, 51, 201])
def test_too_large_dt_is_refused_before_the_solve_with_decrease_advice(oscillator, grid):
    """dt = 1e6 moves (nearly) every node off the grid in one step: refused up front naming dt,
    the limit and the fix, to decrease it (it used to advise increasing dt, or at grid 51 the
    factorisation of a kernel whose weights exp(-dt q) had all underflowed failed)."""
    with pytest.raises(InputError) as ei:
        solve_lmdp(oscillator, grid=grid, dt=1e6)
    msg = str(ei.value)
    assert _field(ei) == "dt"
    assert "too large" in msg and "decrease dt below" in msg and "increase" not in msg
    # where the median node steps the domain's width (the oscillator on [-4, 4]: 0.86 on the 5 x 5
    # grid, 2.2 on the finer ones)
    limit = _limit(msg, "decrease dt below ")
    assert 0.5 < limit < 3.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)    # the coarse grid's resolution warning
        res = solve_lmdp(oscillator, grid=min(grid, 41), dt=0.5 * limit)   # below the limit it solves
    assert np.isfinite(res.cost_rate)


def test_noise_wider_than_the_domain_is_refused():
    """sigma^2 = 1e12: the per-step sd (2e5) dwarfs the domain, the kernel would be the
    truncation's flat one (at sigma^2 = 1e300 every cell mass rounded to 0 and the mass went to one
    node): refused naming dt, decrease it or widen the bounds."""
    for sigma2 in (1e12, 1e300):
        with pytest.raises(InputError) as ei:
            solve_lmdp(load_problem("oscillator", sigma2=sigma2), grid=21, dt=0.05)
        msg = str(ei.value)
        assert _field(ei) == "dt" and "decrease dt below" in msg and "widen the bounds" in msg


def test_too_small_dt_is_refused_with_increase_advice(oscillator):
    """dt = 1e-15: exp(-dt q) is 1 to round-off, the rate -log(lambda) / dt came out as -0."""
    with pytest.raises(InputError) as ei:
        solve_lmdp(oscillator, grid=21, dt=1e-15)
    msg = str(ei.value)
    assert _field(ei) == "dt" and "too small" in msg and "increase dt to at least" in msg
    assert "decrease" not in msg


def test_large_cost_level_does_not_underflow(lq):
    """q + 2e4 at dt = 0.05: exp(-dt q) = exp(-1000) underflows at every node, which used to make
    the shift-invert factor exactly singular. The solve scales by exp(dt min q): the same
    solution, the rate shifted by the constant."""
    x = ca.SX.sym("x", 2)
    shifted = problem_from_expressions("lq+", x, ca.vertcat(x[1], -K_SPRING * x[0] - C_DAMP * x[1]),
                                       ca.DM([[0.0], [1.0]]), (x[0] ** 2 + x[1] ** 2) / 2 + 2e4,
                                       sigma=SIGMA_LQ, state_names=("x1", "x2"), N=10, period=1.0)
    base = solve_lmdp(lq, grid=41, bounds=LQ_BOUNDS, dt=0.05)
    res = solve_lmdp(shifted, grid=41, bounds=LQ_BOUNDS, dt=0.05)
    assert res.cost_rate == pytest.approx(base.cost_rate + 2e4, rel=1e-12)
    np.testing.assert_allclose(res.z, base.z, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.u, base.u, rtol=1e-7, atol=1e-9)
    assert res.eigenvalue == 0.0   # exp(-1000 - ...) is below the float range; the rate is exact


@pytest.mark.parametrize("problem_name, bounds, field, advice", [
    # the LQ grid resolves the noise (1.5 cells): the step is what to change, decrease it
    ("lq", LQ_BOUNDS, "dt", "decrease dt"),
    # the oscillator's 41 grid does not (0.56 cells): refine the grid or increase dt
    ("oscillator", (-4.0, 4.0), "grid", "refine the grid or increase dt"),
])
def test_failed_eigensolve_is_an_input_error_with_the_right_direction(lq, oscillator, monkeypatch,
                                                                      problem_name, bounds, field, advice):
    """Where the factorisation or ARPACK still fails, an InputError says what to change (it used
    to be the bare RuntimeError)."""
    from periodic_ocp.baselines import lmdp

    def singular(*args, **kwargs):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr(lmdp, "_perron_pair", singular)
    problem = lq if problem_name == "lq" else oscillator
    with pytest.raises(InputError) as ei:
        solve_lmdp(problem, grid=41, bounds=bounds, dt=0.05)
    assert _field(ei) == field
    assert advice in str(ei.value) and "Factor is exactly singular" in str(ei.value)


def test_tiny_dt_eigensolve_stays_fast(oscillator, monkeypatch):
    """dt = 1e-9: the spectrum spreads only ~1e-9, so the shift's slack above the bound must be
    smaller still; with a fixed 1e-6 ARPACK took 1736 solves on the 101 grid (and thousands,
    549 s, on the 201 grid)."""
    from periodic_ocp.baselines import lmdp
    solves = []
    splu = lmdp.spla.splu

    class Counting:
        def __init__(self, lu):
            self.lu = lu

        def solve(self, b, trans="N"):
            solves.append(1)
            return self.lu.solve(b, trans=trans)

    monkeypatch.setattr(lmdp.spla, "splu", lambda *a, **k: Counting(splu(*a, **k)))
    with pytest.warns(RuntimeWarning, match="does not resolve"):
        res = solve_lmdp(oscillator, grid=101, dt=1e-9)
    assert len(solves) < 300
    assert res.cost_rate == pytest.approx(build_lmdp(oscillator, grid=101).q.min(), abs=1e-6)


@pytest.mark.parametrize("args", [["--grid", "51", "--dt", "1e6"], ["--dt", "1e6"]])
def test_cli_refuses_too_large_dt_with_exit_2(args):
    """``periodic-ocp lmdp oscillator --grid 51 --dt 1e6`` was a traceback (a singular factor);
    ``--dt 1e6`` on the default grid advised increasing dt."""
    proc = subprocess.run([sys.executable, "-m", "periodic_ocp.cli", "lmdp", "oscillator", *args],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert "periodic-ocp lmdp: error: dt: " in proc.stderr
    assert "decrease dt below" in proc.stderr and "increase" not in proc.stderr


# ---- the cylinder: a winding first state -------------------------------------------------------
def _omega_chain_rate(problem, grid, bounds, dt, truncate=4.0):
    """The free rotor's LMDP on omega alone (theta drops out when nothing depends on it): the same
    cell integration written out densely, the Gaussian cut at +-truncate sd and renormalised."""
    from scipy.stats import norm
    lo, hi = bounds
    w = np.linspace(lo, hi, grid)
    d = (hi - lo) / (grid - 1)
    X = np.column_stack([np.zeros(grid), w])
    a, B, q = problem.evaluate(X)
    mean = w + dt * a[:, 1]
    sd = np.sqrt(dt) * problem.sigma * np.abs(B[:, 1, 0])
    zhi = np.clip((w[None, :] + d / 2 - mean[:, None]) / sd[:, None], -truncate, truncate)
    zlo = np.clip((w[None, :] - d / 2 - mean[:, None]) / sd[:, None], -truncate, truncate)
    P = norm.cdf(zhi) - norm.cdf(zlo)
    P /= P.sum(axis=1, keepdims=True)
    lam = np.max(np.linalg.eigvals(np.exp(-dt * q)[:, None] * P).real)
    return -np.log(lam) / dt


def test_a_free_rotor_on_the_cylinder_is_its_velocity_chain():
    """Without gravity nothing depends on theta: on the cylinder the Perron vector is constant
    along the circle and the optimal rate is the omega chain's own, to round-off."""
    free = load_problem("pendulum_rotation", g_over_l=0.0)
    res = solve_lmdp(free, grid=41, bounds=(-1.0, 5.0), dt=0.05)
    assert res.turn == pytest.approx(2 * np.pi) and res.x1[-1] < 2 * np.pi
    assert res.cost_rate == pytest.approx(_omega_chain_rate(free, 41, (-1.0, 5.0), 0.05), rel=1e-9)
    assert np.allclose(res.z, res.z[:1], rtol=1e-7)  # the same along theta


def test_the_cylinder_has_no_boundary_in_theta():
    pend = load_problem("pendulum_rotation")
    m = build_lmdp(pend, grid=31, bounds=(-1.0, 5.0), dt=0.05)
    assert np.allclose(np.asarray(m.P.sum(axis=1)).ravel(), 1.0)
    G = 31
    # the last theta column sends the fraction h omega / d1 of its mass across the seam into the
    # first (theta' = theta + h omega, interpolated; here h omega is under one cell)
    last = (G - 1) * G + np.arange(5, 25)
    omega = m.states[last, 1]
    assert np.all((omega >= 0) & (0.05 * omega < 2 * np.pi / G))
    across = np.asarray(m.P[last][:, :G].sum(axis=1)).ravel()
    assert np.allclose(across, 0.05 * omega / (2 * np.pi / G), rtol=1e-12, atol=1e-15)
    res = solve_lmdp(pend, grid=31, bounds=(-1.0, 5.0), dt=0.05)
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(0, 2 * np.pi, 9), rng.uniform(0, 4, 9)])
    assert np.allclose(res.policy(X + np.array([4 * np.pi, 0.0])), res.policy(X), rtol=1e-12, atol=1e-12)
    assert np.allclose(res.policy(X - np.array([2 * np.pi, 0.0])), res.policy(X), rtol=1e-12, atol=1e-12)
    # halfway between the last theta node and the first (one turn on): the mean of the two
    j = 12
    seam = np.array([[2 * np.pi * (G - 0.5) / G, res.x2[j]]])
    assert res.policy(seam)[0, 0] == pytest.approx(0.5 * (res.u[G - 1, j, 0] + res.u[0, j, 0]), rel=1e-9)


def test_a_winding_second_state_is_refused():
    x = ca.SX.sym("x", 2)
    p = problem_from_expressions("w2", x, ca.vertcat(x[1], 1.0), ca.DM([[0.0], [1.0]]), x[0] ** 2, sigma=0.5,
                                 state_names=("p", "phi"), winding={"phi": 2 * np.pi})
    with pytest.raises(InputError) as err:
        build_lmdp(p, grid=11)
    assert err.value.field == "problem" and "first state only" in str(err.value)
