"""The receding-horizon policy (periodic_ocp.control.receding): a finite horizon ending in the ring's
cost-to-go, re-planned at every step."""

import dataclasses
import sys

import casadi as ca
import numpy as np
import pytest

pytest.importorskip("crocoddyl")

from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.control.factory import make_policy  # noqa: E402
from periodic_ocp.problem.problem import problem_from_expressions  # noqa: E402
from periodic_ocp.control.receding import RecedingHorizonPolicy  # noqa: E402
from periodic_ocp.simulation.simulate import simulate, simulate_result  # noqa: E402
from periodic_ocp.solver.pipeline import solve  # noqa: E402


def test_on_a_linear_plant_the_first_control_is_the_infinite_horizon_lqr_law():
    """A linear plant with a quadratic cost: its ring is the origin, and three steps ending in the
    ring's cost-to-go give the stationary LQR control ``L* x`` of scipy's discrete Riccati
    solution (the reference), from any state; without the cost-to-go they would not."""
    from scipy.linalg import solve_discrete_are
    x = ca.SX.sym("x", 2)
    problem = problem_from_expressions("lq", x, ca.vertcat(x[1], -x[0] - 0.2 * x[1]), ca.DM([[0.0], [1.0]]),
                                       x[0] ** 2 + 0.5 * x[1] ** 2, sigma=0.8, state_names=("p", "v"), N=20,
                                       period=2.0, initial_guess=lambda N, T, rng: 0.1 * rng.standard_normal((N, 2)))
    # the pass from V = 0 has 500 steps to settle; a regulator's ring is a point, accepted as one
    ring = solve(problem, seed=0, chain_periods=25, fixed_point="accept")
    assert ring.converged, ring.message
    np.testing.assert_allclose(ring.means, 0.0, atol=1e-9)
    h = 0.1
    A, Bm = np.eye(2) + h * np.array([[0, 1], [-1, -0.2]]), h * np.array([[0.0], [1.0]])
    Q, R = 2 * h * np.diag([1.0, 0.5]), np.array([[h / 0.8 ** 2]])
    S = solve_discrete_are(A, Bm, Q, R)
    L_star = -np.linalg.solve(R + Bm.T @ S @ Bm, Bm.T @ S @ A)
    X = np.array([[0.7, -0.3], [-1.2, 0.4]])
    for start in ("cycle", "clock"):
        policy = make_policy(ring, problem, "receding", "riccati", horizon=3, iterations=5, start=start)
        np.testing.assert_allclose(policy(X, 7), X @ L_star.T, rtol=1e-6, atol=1e-9)
    short = RecedingHorizonPolicy(ring, problem, horizon=3, iterations=5)
    short.V[:] = 0.0
    short.g[:] = 0.0
    assert np.abs(short(X, 7) - X @ L_star.T).max() > 1e-2  # the horizon alone is not the law


def test_near_the_cycle_it_agrees_with_the_clock_law_to_second_order(oscillator, oscillator_result):
    """Both are the same stationary law to first order: the receding control differs from the
    clock law's by O(|dx|^2), and on the cycle it is the feed-forward control."""
    r = oscillator_result
    policy = make_policy(r, oscillator, "receding", "riccati", horizon=10)
    clock = make_policy(r, oscillator, "clock", "riccati")
    k = 40
    on = r.means[k][None]
    np.testing.assert_allclose(policy(on, k), clock(on, k), atol=1e-5)
    gaps = []
    for eps in (1e-2, 1e-3):
        x = on + eps * np.array([[1.0, -0.5]])
        gaps.append(np.abs(policy(x, k) - clock(x, k)).max())
        assert gaps[-1] < 0.2 * np.abs(policy(x, k) - policy(on, k)).max()
    assert gaps[1] < gaps[0] / 30  # quadratic: a tenth of the step, a hundredth of the gap


def test_a_mirror_closure_unfolds_the_cost_to_go(oscillator):
    """The half-period ring closed by P = -I (the oscillator is point-symmetric): in the orbit's
    second copy the state -x gets the control -u of x in the first, also where the horizon
    crosses a copy's seam (copy 1's cost-to-go is the mirror of node r's: V the same, g of the
    opposite sign)."""
    half = dataclasses.replace(oscillator, closure_P=-np.eye(2), name="half-oscillator")
    r = solve(half, N=75, period=3.75, seed=0)
    assert r.converged, r.message
    policy = make_policy(r, half, "receding", "riccati", horizon=12)
    assert policy.law.N == 150
    np.testing.assert_allclose(policy.g[75:], -policy.g[:75], atol=1e-12)
    for k in (20, 70):  # the horizon from 70 crosses into the second copy, from 145 back to the first
        x = policy.law.means[k][None] + np.array([[0.3, -0.2]])
        u = policy(x, k)
        assert np.abs(u - policy(policy.law.means[k][None], k)).max() > 1e-2  # off the cycle
        np.testing.assert_allclose(policy(-x, k + 75), -u, rtol=1e-6, atol=1e-8)


def test_winding_states_plan_in_their_own_frame(pendulum, pendulum_result):
    """The rotating pendulum: a state whole turns from its clock node gets the same control, and
    a horizon across the ring's seam (where the node means drop a turn) sees one continuous
    reference: on the cycle it keeps the feed-forward control."""
    r = pendulum_result
    policy = make_policy(r, pendulum, "receding", "riccati", horizon=10)
    clock = make_policy(r, pendulum, "clock", "riccati")
    turn = np.zeros(r.n)
    turn[list(pendulum.state_names).index(next(iter(pendulum.winding)))] = 2 * np.pi
    k = r.N - 4
    x = r.means[k][None] + 0.05
    np.testing.assert_allclose(policy(x + 3 * turn, k), policy(x, k), atol=1e-8)
    on = r.means[k][None]
    np.testing.assert_allclose(policy(on, k), clock(on, k), atol=1e-4)
    # a later period: the clock has gone round (k >= N) and the state with it, a turn on; the
    # horizon from there crosses the seam again and still sees one continuous reference
    for laps in (1, 2):
        later = on + laps * turn
        np.testing.assert_allclose(policy(later, k + laps * r.N), clock(later, k + laps * r.N), atol=1e-4)


def test_the_cost_to_go_of_each_copy_is_its_nodes_through_the_closure(oscillator, oscillator_result):
    """Copy j of node r values the state y by node r's cost-to-go at T^-j(y): V = A^T V_r A and
    g = A^T g_r with A = P^-j, written out here. A quarter-turn closure (order four, P^T V P not V)
    tells each copy from the others, which the mirror P = -I cannot."""
    from periodic_ocp.control.law import FeedbackLaw
    from periodic_ocp.control.receding import ring_cost_to_go
    from periodic_ocp.solver.gains import riccati_pass
    P = np.array([[0.0, -1.0], [1.0, 0.0]])
    r = dataclasses.replace(oscillator_result, closure_P=P)
    law = FeedbackLaw.from_result(r, oscillator, "riccati")
    assert law.N == 4 * r.N
    V, g = ring_cost_to_go(r, oscillator, law)
    _, _, Vr, gr = riccati_pass(oscillator, r.means, r.controls, P, r.h, int(r.options.get("chain_periods", 5)))
    for j in range(4):
        A = np.linalg.matrix_power(np.linalg.inv(P), j)
        rows = slice(j * r.N, (j + 1) * r.N)
        np.testing.assert_allclose(V[rows], np.einsum("ji,njk,kl->nil", A, Vr, A), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(g[rows], gr @ A, rtol=1e-12, atol=1e-12)


def test_the_clock_start_is_the_clock_laws_closed_loop(oscillator, oscillator_result):
    """A feasible start: each state is the model's step from the last under the clock law's
    control, so that a plan that accepts no step applies that law's control; from a state five
    nodes off its clock node, where three iterations from the cycle's nodes accept no step (and
    leave the feed-forward control), it moves."""
    r = oscillator_result
    policy = make_policy(r, oscillator, "receding", "riccati", horizon=8, start="clock")
    clock = make_policy(r, oscillator, "clock", "riccati")
    x = r.means[5] + np.array([0.4, -0.3])
    nodes, xs, us = policy.warm_start(x, 147)
    np.testing.assert_array_equal(nodes, (147 + np.arange(9)) % 150)
    np.testing.assert_allclose(xs[0], x)
    for t in range(8):
        np.testing.assert_allclose(us[t], clock(xs[t][None], 147 + t)[0], atol=1e-12)
        np.testing.assert_allclose(xs[t + 1], np.asarray(policy.model.step(xs[t], us[t])).ravel(), atol=1e-12)
    cycle = make_policy(r, oscillator, "receding", "riccati", horizon=10)
    x = r.means[5][None]
    assert cycle(x, 0)[0, 0] == pytest.approx(cycle.U[0, 0], abs=1e-12)  # stuck: node 0's feed-forward
    clocked = make_policy(r, oscillator, "receding", "riccati", horizon=10, start="clock")
    assert abs(clocked(x, 0)[0, 0] - cycle.U[0, 0]) > 1e-2


class _Counting:
    """The clock law, recording how many rows each call gets; row 0's control blows up at step 0."""

    def __init__(self, law, running_rows_only):
        self.law, self.rows, self.running_rows_only = law, [], running_rows_only

    def __call__(self, X, k):
        self.rows.append(X.shape[0])
        U = self.law(X, k)
        if k == 0:
            U[0] = np.inf
        return U


@pytest.mark.parametrize("running_rows_only, rows", [(True, [3, 2, 2, 2, 2]), (False, [3, 3, 3, 3, 3])])
def test_simulate_asks_only_for_the_running_rollouts(running_rows_only, rows, oscillator, oscillator_result):
    """A planning policy pays for every row it is given: one that says ``running_rows_only`` no
    longer gets a rollout that has ended (here by its control at step 0); the others (whose rows
    may be per-rollout, as the robustness study's are) always get all of them, with the same
    fates and states."""
    policy = _Counting(make_policy(oscillator_result, oscillator, "clock"), running_rows_only)
    run = simulate(oscillator, policy, oscillator_result.means[0], steps=5, h=oscillator_result.h, rollouts=3,
                   seed=0, keep_states=True)
    assert policy.rows == rows
    assert [str(f) for f in run.fate] == ["diverged", "ok", "ok"]
    other = simulate(oscillator, _Counting(policy.law, not running_rows_only), oscillator_result.means[0], steps=5,
                     h=oscillator_result.h, rollouts=3, seed=0, keep_states=True)
    np.testing.assert_array_equal(run.states, other.states)


def test_simulate_result_runs_the_receding_policy(oscillator, oscillator_result):
    roll = simulate_result(oscillator_result, oscillator, "receding", steps=60, rollouts=2, seed=1,
                           gains="riccati", policy_options=dict(horizon=5, iterations=2))
    assert roll.policy == "receding" and not roll.diverged.any()


@pytest.mark.parametrize("options, field", [
    (dict(horizon=0), "horizon"), (dict(iterations=0), "iterations"), (dict(hessian="newton"), "hessian"),
    (dict(start="rollout"), "start"), (dict(depth=3), "depth")])
def test_bad_options_are_refused(options, field, oscillator, oscillator_result):
    with pytest.raises(InputError) as err:
        make_policy(oscillator_result, oscillator, "receding", **options)
    assert err.value.field == field


def test_other_policies_take_no_options(oscillator, oscillator_result):
    with pytest.raises(InputError) as err:
        make_policy(oscillator_result, oscillator, "clock", horizon=5)
    assert err.value.field == "horizon" and "receding" in str(err.value)


def test_without_crocoddyl_it_says_how_to_install_it(oscillator, oscillator_result, monkeypatch):
    monkeypatch.setitem(sys.modules, "crocoddyl", None)  # import crocoddyl raises ImportError
    with pytest.raises(InputError) as err:
        make_policy(oscillator_result, oscillator, "receding")
    assert "pip install" in str(err.value)
