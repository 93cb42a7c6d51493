"""problems/double_pendulum.py: the bridge's dynamics against Pinocchio's own numeric algorithms,
the derivatives against Pinocchio's analytic ABA derivatives, the ring turning the first link
once per period, the default law keeping it turning under noise, and bad factory arguments.

The references (``pinocchio.aba``, ``pinocchio.computeABADerivatives``) never call the code under
test: the expected accelerations are Pinocchio's, from the torques the model's equation says the
motors and the damping apply.
"""

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
pytest.importorskip("example_robot_data")

import casadi as ca  # noqa: E402

from periodic_ocp import load_plan, load_problem, solve  # noqa: E402
from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.simulation.simulate import simulate_result  # noqa: E402

TURN = 2 * np.pi


def _model():
    import example_robot_data
    return example_robot_data.load("double_pendulum").model


def _random_states(rng, k, m):
    q = rng.uniform(-2 * np.pi, 2 * np.pi, size=(k, 2))
    v = rng.uniform(-15, 15, size=(k, 2))
    c = rng.uniform(-1, 1, size=(k, m))
    return np.hstack([q, v, c])


def _expected_drift(model, x, joints, damping, tau_motor):
    """a(x) from pinocchio.aba: tau = S c - D v (x = (q, v, c))."""
    data = model.createData()
    q, v, c = x[:2], x[2:4], x[4:]
    tau = -damping * v
    for j, cj in zip(joints, c):
        tau[j] += cj
    return np.concatenate([v, pin.aba(model, data, q, v, tau), -c / tau_motor])


@pytest.mark.parametrize("actuated,joints", [(("joint1", "joint2"), [0, 1]), (("joint2",), [1])])
def test_drift_matches_pinocchio_aba(actuated, joints):
    model = _model()
    problem = load_problem("double_pendulum", actuated=actuated)
    X = _random_states(np.random.default_rng(3), 12, len(joints))
    got = problem.eval_drift(X)
    want = np.array([_expected_drift(model, x, joints, np.array(model.damping), 0.02) for x in X])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    B = problem.eval_noise(X[:1])[0]
    np.testing.assert_allclose(B[4:], np.eye(len(joints)) / 0.02)
    assert not B[:4].any()  # the noise enters the motors only


def test_derivatives_match_pinocchio_aba_derivatives():
    model, data = _model(), None
    problem = load_problem("double_pendulum")
    problem.check_derivatives()
    x = ca.SX.sym("x", problem.n)
    jac = ca.Function("drift_jacobian", [x], [ca.jacobian(problem.drift(x), x)])
    damping = np.array(model.damping)
    for xk in _random_states(np.random.default_rng(5), 6, 2):
        data = model.createData()
        q, v, c = xk[:2], xk[2:4], xk[4:]
        tau = c - damping * v
        pin.computeABADerivatives(model, data, q, v, tau)
        Minv = np.array(data.Minv)
        Minv = np.triu(Minv) + np.triu(Minv, 1).T
        J = np.array(jac(xk))
        np.testing.assert_allclose(J[2:4, 0:2], data.ddq_dq, rtol=1e-7, atol=1e-7)
        # d acc / d v = ddq_dv + ddq_dtau d tau / d v = ddq_dv - Minv D
        np.testing.assert_allclose(J[2:4, 2:4], data.ddq_dv - Minv * damping, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(J[2:4, 4:6], Minv, rtol=1e-7, atol=1e-7)
    # the cost's Hessian against central differences of its gradient
    H = ca.Function("cost_hessian", [x], [ca.hessian(problem.cost(x), x)[0]])
    g = ca.Function("cost_gradient", [x], [ca.gradient(problem.cost(x), x)])
    xk = _random_states(np.random.default_rng(6), 1, 2)[0]
    e = 1e-6
    fd = np.column_stack([(np.array(g(xk + e * d)) - np.array(g(xk - e * d))).ravel() / (2 * e)
                          for d in np.eye(problem.n)])
    np.testing.assert_allclose(np.array(H(xk)), fd, atol=1e-5)


@pytest.fixture(scope="module")
def solved():
    problem = load_problem("double_pendulum")
    result = solve(problem, seed=0, plan=load_plan("double_pendulum"))
    return problem, result


def test_ring_turns_the_first_link_once_per_period(solved):
    problem, result = solved
    assert result.converged, result.message
    M = result.means
    assert np.all(M[:, 2] > 0)  # the first link always turns forwards
    # x_{i+1} = x_i + h a(x_i) in the positions, around the ring and through the closure:
    # one whole turn of the first link per period, none of the elbow
    np.testing.assert_allclose(result.h * M[:, 2].sum(), TURN, atol=1e-6)
    np.testing.assert_allclose(result.h * M[:, 3].sum(), 0.0, atol=1e-6)
    np.testing.assert_allclose(problem.closure_c, [TURN, 0, 0, 0, 0, 0])
    assert set(problem.winding) == {"q1", "q2"}


def test_default_law_keeps_twenty_rollouts_turning(solved):
    problem, result = solved
    roll = simulate_result(result, problem, "nearest", steps=1500, rollouts=20, seed=11)
    assert roll.summary()["fates"]["ok"] == 20
    # about one turn per period (the law lets the phase drift; it does not stop or reverse)
    assert abs(roll.rotation_rate["q1"] / (TURN / result.period) - 1) < 0.1
    assert abs(roll.rotation_rate["q2"]) < 0.05 * TURN / result.period


@pytest.mark.parametrize("kwargs,field", [
    (dict(actuated=("joint3",)), "actuated"),
    (dict(actuated=()), "actuated"),
    (dict(actuated="joint1"), "actuated"),
    (dict(actuated=("joint1", "joint1")), "actuated"),
    (dict(target_rate=0.0), "target_rate"),
    (dict(target_rate=float("nan")), "target_rate"),
    (dict(weight=0.0), "weight"),
    (dict(sigma2=-1.0), "sigma2"),
    (dict(damping=-0.1), "damping"),
    (dict(damping=(0.1, 0.1, 0.1)), "damping"),
    (dict(damping="none"), "damping"),
    (dict(tau_motor=0.0), "tau_motor"),
    (dict(N=2), "N"),
    (dict(period=-1.0), "period"),
])
def test_bad_arguments_name_the_field(kwargs, field):
    with pytest.raises(InputError) as err:
        load_problem("double_pendulum", **kwargs)
    assert err.value.field == field
