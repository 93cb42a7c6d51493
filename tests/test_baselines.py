"""The finite-horizon and transcription baselines: the discrete model's derivatives, Crocoddyl DDP
(long horizon, attached ends), periodic direct transcription, and their clear errors."""

from __future__ import annotations

import sys

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

from periodic_ocp.baselines.ddp import (INSTALL_HINT, MissingDependencyError, require_crocoddyl,
                                        solve_attached_constraint, solve_horizon)
from periodic_ocp.ring.euler_model import discrete_model
from periodic_ocp.baselines.transcription import solve_transcription
from periodic_ocp.errors import InputError
from periodic_ocp.problem.problem import Problem, problem_from_expressions

from conftest import coupled_problem

crocoddyl = pytest.importorskip("crocoddyl")


def _fd_check(f, args, index, out_index, expected, eps=1e-6, rtol=1e-6, atol=1e-7):
    """Central differences of output ``out_index`` of f in input ``index`` against ``expected``."""
    base = [np.array(a, dtype=float) for a in args]

    def output(a):
        return np.array(f(*base[:index], a, *base[index + 1:])[out_index])

    np.testing.assert_allclose(central_jacobian(output, base[index], eps), expected, rtol=rtol, atol=atol)


@pytest.mark.parametrize("which", ["oscillator", "coupled"])
def test_discrete_model_derivatives_match_finite_differences(which, oscillator):
    problem = oscillator if which == "oscillator" else coupled_problem()
    model = discrete_model(problem, 0.05)
    rng = np.random.default_rng(3)
    x = rng.normal(size=problem.n)
    u = rng.normal(size=problem.m)
    lam = rng.normal(size=problem.n)
    xn, ell, Fx, Fu, Lx, Lu, Lxx, Luu, Lxu = [np.array(v) for v in model.step_derivatives(x, u)]
    np.testing.assert_allclose(xn.reshape(-1), np.array(model.step(x, u)).reshape(-1))
    a, B, q = problem.evaluate(x[None])
    np.testing.assert_allclose(xn.reshape(-1), x + 0.05 * a[0] + 0.05 * B[0] @ u, rtol=1e-12)
    np.testing.assert_allclose(ell.item(), 0.05 * q[0] + 0.05 * u @ u / (2 * problem.sigma ** 2), rtol=1e-12)
    f = model.step_derivatives
    _fd_check(f, [x, u], 0, 0, Fx)
    _fd_check(f, [x, u], 1, 0, Fu)
    _fd_check(f, [x, u], 0, 4, Lxx)
    _fd_check(f, [x, u], 1, 5, Luu)
    _fd_check(f, [x, u], 1, 4, Lxu)
    # the dynamics' curvature: second derivatives of lam . f
    cxx, cuu, cxu = [np.array(v) for v in model.step_curvature(x, u, lam)]

    def grad_lf(xx, uu):
        _, _, Fx_, Fu_, *_ = model.step_derivatives(xx, uu)
        return [np.array(Fx_).T @ lam, np.array(Fu_).T @ lam]

    _fd_check(grad_lf, [x, u], 0, 0, cxx)
    _fd_check(grad_lf, [x, u], 1, 1, cuu, atol=1e-7)
    _fd_check(grad_lf, [x, u], 1, 0, cxu)


def _callback_problem():
    class NoDerivatives(ca.Callback):
        def __init__(self):
            ca.Callback.__init__(self)
            self.construct("opaque_drift", {})

        def get_n_in(self):
            return 1

        def get_n_out(self):
            return 1

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(2, 1)

        def get_sparsity_out(self, i):
            return ca.Sparsity.dense(2, 1)

        def eval(self, arg):
            x = arg[0]
            return [ca.vertcat(x[1], -x[0])]

    x = ca.SX.sym("x", 2)
    f = NoDerivatives()
    problem = Problem(name="opaque", drift=f, noise=ca.Function("B", [x], [ca.DM([[0], [1]])]),
                      cost=ca.Function("q", [x], [ca.sumsqr(x)]), sigma=1.0, state_names=("a", "b"))
    return problem


def test_problem_without_derivatives_gives_a_clear_error():
    problem = _callback_problem()
    with pytest.raises(InputError, match="drift.*cannot differentiate"):
        discrete_model(problem, 0.1)
    from periodic_ocp.solver.pipeline import solve
    with pytest.raises(InputError, match="drift.*cannot differentiate"):
        solve(problem, N=10, period=1.0)


def test_missing_crocoddyl_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "crocoddyl", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'periodic_ocp\[ddp\]'"):
        require_crocoddyl()
    assert "crocoddyl" in INSTALL_HINT


@pytest.fixture(scope="module")
def short_horizon(oscillator):
    model = discrete_model(oscillator, 0.05)
    x0 = np.array([1.0, -1.5])
    return model, x0, solve_horizon(model, x0, 60, max_iter=300, tol=1e-14)


def test_ddp_meets_first_order_optimality(short_horizon):
    model, x0, run = short_horizon
    assert run.converged, run.message
    assert run.X.shape == (61, 2) and run.U.shape == (60, 1) and run.control_gains.shape == (60, 1, 2)
    np.testing.assert_allclose(run.X, model.rollout(x0, run.U), atol=1e-9)  # feasible
    # gradient of the total cost in the controls, through the rollout, vanishes
    U = ca.MX.sym("U", 1, 60)
    x = ca.DM(x0)
    total = 0
    for t in range(60):
        total += model.stage_cost(x, U[:, t])
        x = model.step(x, U[:, t])
    g = np.array(ca.Function("g", [U], [ca.gradient(total, U)])(run.U.T)).reshape(-1)
    assert np.max(np.abs(g)) < 1e-5
    assert run.cost == pytest.approx(float(np.sum(model.stage_costs(run.X[:-1], run.U))), rel=1e-10)
    assert [r["iter"] for r in run.history] == list(range(1, run.iterations + 1))
    assert all(np.diff([r["time"] for r in run.history]) >= 0)


def test_exact_ddp_gains_are_the_optimal_policy_derivative(short_horizon):
    """The exact backward pass's first gain is d u_0^*(x0) / d x0 (re-solving from perturbed starts)."""
    model, x0, run = short_horizon
    fd = central_jacobian(lambda x: solve_horizon(model, x, 60, us_init=run.U, max_iter=300, tol=1e-14).U[0],
                          x0, 1e-4)
    np.testing.assert_allclose(run.control_gains[0], fd, rtol=1e-4, atol=1e-6)
    gn = solve_horizon(model, x0, 60, max_iter=1000, tol=1e-14, hessian="gauss-newton")
    assert gn.converged
    np.testing.assert_allclose(gn.X, run.X, atol=1e-6)  # same optimum, different gains
    assert np.linalg.norm(gn.control_gains[0] - fd) > 1e-3 * np.linalg.norm(fd)


def test_attached_constraint_matches_ipopt(oscillator):
    model = discrete_model(oscillator, 0.1)
    x0 = np.array([0.5, -2.0])
    ddp = solve_attached_constraint(model, x0, 50)
    assert ddp.converged, ddp.message
    assert np.max(np.abs(ddp.X[-1] - x0)) <= 1e-8
    ip = solve_transcription(model, 50, np.tile(x0, (50, 1)), fixed_start=x0)
    assert ip.converged, ip.message
    np.testing.assert_allclose(ddp.X, ip.X, atol=1e-6)
    np.testing.assert_allclose(ddp.U, ip.U, atol=1e-5)
    assert ddp.cost == pytest.approx(ip.cost, rel=1e-8)


def test_final_cost_attachment_leaves_a_gap_that_shrinks_with_the_weight(oscillator):
    model = discrete_model(oscillator, 0.1)
    x0 = np.array([0.5, -2.0])
    gaps = [np.linalg.norm(solve_horizon(model, x0, 50, terminal_weight=w).X[-1] - x0) for w in (1.0, 10.0, 100.0)]
    assert gaps[0] > gaps[1] > gaps[2] > 0


def test_transcription_reproduces_the_exact_mode_ring(oscillator):
    from periodic_ocp.solver.pipeline import solve
    ring = solve(oscillator, N=60, period=7.5, seed=0, singular_noise="exact")
    assert ring.converged
    model = discrete_model(oscillator, 7.5 / 60)
    run = solve_transcription(model, 60, oscillator.make_initial_guess(60, 7.5, 0))
    assert run.converged, run.message
    assert run.cost == pytest.approx(ring.cost, rel=1e-9)
    assert run.control_gains is None and run.X.shape == (61, 2)
    np.testing.assert_allclose(run.X[-1], run.X[0])  # the closure
    assert run.history and all(np.diff([h["time"] for h in run.history]) >= 0)


def test_a_stationary_cost_to_go_as_final_cost_gives_the_stationary_gains_at_every_step():
    """A linear plant with a quadratic cost: with the discrete algebraic Riccati solution
    (scipy's, the reference) as its final cost, three steps of DDP have the infinite-horizon
    LQR gain at every step, and its cost is the quadratic form of that solution."""
    from scipy.linalg import solve_discrete_are
    x = ca.SX.sym("x", 2)
    problem = problem_from_expressions("lq", x, ca.vertcat(x[1], -x[0] - 0.2 * x[1]), ca.DM([[0.0], [1.0]]),
                                       x[0] ** 2 + 0.5 * x[1] ** 2, sigma=0.8, state_names=("p", "v"), N=20,
                                       period=2.0)
    h = 0.1
    model = discrete_model(problem, h)
    A, Bm = np.eye(2) + h * np.array([[0, 1], [-1, -0.2]]), h * np.array([[0.0], [1.0]])
    Q, R = 2 * h * np.diag([1.0, 0.5]), np.array([[h / 0.8 ** 2]])  # l = 1/2 x^T Q x + 1/2 u^T R u
    S = solve_discrete_are(A, Bm, Q, R)
    L_star = -np.linalg.solve(R + Bm.T @ S @ Bm, Bm.T @ S @ A)
    x0 = np.array([0.7, -0.3])
    run = solve_horizon(model, x0, 3, terminal_target=np.zeros(2), terminal_hessian=S)
    assert run.converged
    np.testing.assert_allclose(run.control_gains, np.repeat(L_star[None], 3, axis=0), rtol=1e-6, atol=1e-9)
    assert run.cost == pytest.approx(0.5 * x0 @ S @ x0, rel=1e-8)


def test_the_rings_cost_to_go_as_final_cost_reproduces_the_riccati_gains(oscillator, oscillator_result):
    """On the cycle, with the riccati pass's value at node 0 as the final cost of K = 3 periods,
    DDP is already at its optimum (two iterations) and its gains are the ring's riccati gains in
    every period: the two backward passes (Crocoddyl's, this project's) agree. FDDP raised its
    regularisation to 1e-3 on the way; the gains are recomputed at the least (at 1e-3 they were
    40 % off)."""
    from periodic_ocp.solver.gains import riccati_pass
    r = oscillator_result
    X, U, P, h = r.means, r.controls, np.asarray(r.closure_P), r.period / r.N
    model = discrete_model(oscillator, h)
    _, L, V, g = riccati_pass(oscillator, X, U, P, h, 5, model=model)
    V0, g0 = V[0], g[0]
    K = 3
    run = solve_horizon(model, X[0], K * r.N, us_init=np.tile(U, (K, 1)), xs_init=np.vstack([X] * K + [X[:1]]),
                        terminal_target=X[0], terminal_gradient=g0, terminal_hessian=V0)
    assert run.converged
    np.testing.assert_allclose(run.X[:-1], np.vstack([X] * K), atol=1e-4)  # the floor mode's mean: 1e-5 off
    for k in range(K):
        np.testing.assert_allclose(run.control_gains[k * r.N:(k + 1) * r.N], L, rtol=1e-3, atol=1e-4)
    # from another node, one period to the same node's cost-to-go: the gains of every node again
    j = 37
    Xj, Uj = np.roll(X, -j, axis=0), np.roll(U, -j, axis=0)
    run = solve_horizon(model, X[j], r.N, us_init=Uj, xs_init=np.vstack([Xj, X[j:j + 1]]), terminal_target=X[j],
                        terminal_gradient=g[j], terminal_hessian=V[j])
    assert run.converged
    np.testing.assert_allclose(run.control_gains, np.roll(L, -j, axis=0), rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("kwargs, field", [
    (dict(steps=0), "steps"), (dict(x0=[1.0]), "x0"), (dict(x0=[np.nan, 0.0]), "x0"),
    (dict(terminal_weight=-1.0), "terminal_weight"), (dict(hessian="newton"), "hessian"),
    (dict(us_init=np.zeros((3, 1))), "us_init"), (dict(terminal_gradient=[1.0]), "terminal_gradient"),
    (dict(terminal_hessian=np.ones((2, 3))), "terminal_hessian"),
    (dict(terminal_hessian=[[1.0, 2.0], [0.0, 1.0]]), "terminal_hessian"),
    (dict(terminal_hessian=[[np.inf, 0.0], [0.0, 1.0]]), "terminal_hessian")])
def test_horizon_bad_input(kwargs, field, oscillator):
    model = discrete_model(oscillator, 0.05)
    args = dict(x0=[1.0, 0.0], steps=10)
    args.update(kwargs)
    with pytest.raises(InputError) as info:
        solve_horizon(model, args.pop("x0"), args.pop("steps"), **args)
    assert info.value.field == field


def test_transcription_bad_input(oscillator):
    model = discrete_model(oscillator, 0.05)
    with pytest.raises(InputError, match="X0"):
        solve_transcription(model, 10, np.zeros((9, 2)))
    with pytest.raises(InputError, match="fixed_start"):
        solve_transcription(model, 10, np.zeros((10, 2)), fixed_start=[1.0])
