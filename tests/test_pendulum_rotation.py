"""The rotating pendulum (``problems/pendulum_rotation.py``): its model against the formulas, the
ring it solves to, and its closed loop turning under the model's noise."""

import numpy as np
import pytest
from conftest import bad_input, run_cli

from periodic_ocp import load_problem
from periodic_ocp.errors import InputError
from periodic_ocp.simulation.simulate import simulate_result
from periodic_ocp import solve

TURN = 2 * np.pi


def test_the_model_is_the_damped_driven_pendulum(pendulum):
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-10, 10, 7), rng.uniform(-3, 5, 7)])
    A, B, q = pendulum.evaluate(X)
    assert np.allclose(A, np.column_stack([X[:, 1], -np.sin(X[:, 0]) - 0.3 * X[:, 1]]), rtol=1e-14, atol=1e-14)
    assert np.allclose(B, np.tile([[0.0], [1.0]], (7, 1, 1))) and pendulum.sigma == pytest.approx(0.5)
    assert np.allclose(q, (X[:, 1] - 2.0) ** 2, rtol=1e-14)
    assert pendulum.winding == {"theta": TURN} and np.array_equal(pendulum.closure_c, [TURN, 0.0])
    backwards = load_problem("pendulum_rotation", target_rate=-1.5)
    assert np.array_equal(backwards.closure_c, [-TURN, 0.0])
    assert backwards.make_initial_guess(10, 3.5)[1, 0] < 0


def test_the_ring_turns_once_per_period(pendulum, pendulum_result):
    r = pendulum_result
    assert r.means[-1, 0] - r.means[0, 0] == pytest.approx(TURN * (r.N - 1) / r.N, rel=0.05)
    rates = r.means[:, 1]
    mean_rate = TURN / r.period
    assert rates.min() < mean_rate < rates.max() and rates.max() - rates.min() > 0.5  # gravity
    slow = np.argmin(rates)
    assert np.cos(r.means[slow, 0]) < -0.5  # the slowest node is near the top (theta = pi)
    for seed in (1, 2):
        again = solve(pendulum, seed=seed)
        assert again.converged and again.cost == pytest.approx(r.cost, rel=1e-9)


@pytest.mark.parametrize("policy", ["nearest", "mixture", "clock"])
def test_the_closed_loop_keeps_turning_under_the_models_noise(pendulum, pendulum_result, policy):
    roll = simulate_result(pendulum_result, pendulum, policy, gains="riccati", steps=5000, rollouts=8, seed=3)
    assert list(roll.fate) == ["ok"] * 8
    assert roll.rotation_rate["theta"] == pytest.approx(TURN / pendulum_result.period, rel=0.03)
    assert roll.closed_loop_rate < 3.0  # bounded: a pendulum that stopped would pay (0 - 2)^2 = 4 per unit time


@pytest.mark.parametrize("params, field", [(dict(target_rate=0.0), "target_rate"), (dict(damping=-1.0), "damping"),
                                           (dict(g_over_l=-1.0), "g_over_l"), (dict(sigma2=0.0), "sigma2"),
                                           (dict(weight=float("nan")), "weight")])
def test_bad_parameters_name_the_field(params, field):
    with pytest.raises(InputError) as err:
        load_problem("pendulum_rotation", **params)
    assert err.value.field == field


def test_the_cli_solves_and_simulates_it(tmp_path):
    out = tmp_path / "pend.npz"
    assert run_cli("solve", "pendulum_rotation", "--out", out).returncode == 0
    proc = run_cli("simulate", out, "--steps", "3000", "--rollouts", "4")
    assert proc.returncode == 0, proc.stderr
    assert "theta winds at" in proc.stdout and "turns)" in proc.stdout
    bad_input(run_cli("solve", "pendulum_rotation", "--param", "target_rate=0", "--out", tmp_path / "x.npz"),
              "target_rate")
