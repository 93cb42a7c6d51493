"""Solo-8 in the sagittal plane (``problems/solo8.py``): the problem, its guess and parameter
checks (fast), and the recipe's trot against the gait bars (slow)."""

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
pytest.importorskip("example_robot_data")

import periodic_ocp  # noqa: E402
from periodic_ocp.errors import InputError  # noqa: E402
from periodic_ocp.legged.metrics import kinematics  # noqa: E402
from periodic_ocp.problems import solo8  # noqa: E402
from periodic_ocp.solver.recipe import solve_recipe  # noqa: E402
from periodic_ocp.results.status import Status  # noqa: E402

JOINTS = ("FL_HFE", "FL_KFE", "FR_HFE", "FR_KFE", "HL_HFE", "HL_KFE", "HR_HFE", "HR_KFE")


@pytest.fixture(scope="module")
def problem(solo8_problem):
    return solo8_problem


@pytest.fixture(scope="module")
def guess(problem):
    return problem.make_initial_guess(problem.N, problem.period, seed=0)


def test_problem_builds_with_the_documented_params(problem):
    assert problem.name == "solo8"
    assert problem.n == 29 and problem.N == 40 and problem.period == pytest.approx(0.25)
    names = problem.state_names
    assert names[:10] == ("z", "pitch") + JOINTS
    assert names[10:13] == ("vx", "vz", "pitch_rate") and names[21:] == tuple(f"c_{j}" for j in JOINTS)
    p = problem.params
    assert (p["gait"], p["speed"], p["gain"], p["sigma"], p["friction_work"]) == ("trot", 0.4, 2.5, 1.0, 0.05)
    assert problem.sigma == pytest.approx(1.0)
    # the trot's closure swaps FL with FR and HL with HR
    P = problem.closure_P
    assert P is not None and np.array_equal(P @ P, np.eye(29))
    x = np.arange(29.0)
    y = P @ x
    assert (y[2], y[3], y[6], y[7]) == (x[4], x[5], x[8], x[9])  # FL <- FR, HL <- HR
    assert y[0] == x[0] and y[10] == x[10]


def test_load_problem_and_plan_by_name():
    p = periodic_ocp.load_problem("solo8", speed=0.5)
    assert p.n == 29 and p.params["speed"] == 0.5
    plan = periodic_ocp.load_plan("solo8")
    labels = [s.label for s in plan.recipe]
    assert labels == ["contact s = 3, Ipopt", "contact s = 1.73, Ipopt", "contact s = 1, Ipopt",
                      "contact s = 0.55, Ipopt", "contact s = 0.3, Ipopt", "noise floor 1e-6, Newton"]
    bound = solo8.make_problem(gait="bound").closure_P  # the bound: the identity closure
    assert bound is None or np.array_equal(bound, np.eye(29))


def test_guess_is_a_trot_on_the_ground_that_closes(problem, guess):
    X = guess
    assert X.shape == (40, 29) and np.all(np.isfinite(X))
    assert np.all(X[:, 21:] == 0.0) and np.allclose(X[:, 10], 0.4)
    # one Euler step from the last node lands near the mirrored first one (x_N ~ P x_0);
    # measured 6.6e-4 on the positions (the central differences' error)
    h = problem.period / problem.N
    nxt = X[-1, :10] + h * X[-1, 11:21]
    assert np.abs(nxt - (problem.closure_P @ X[0])[:10]).max() < 2e-3
    # pinocchio: the stance pair (FL, HR) on the ground and (nearly) still, the swing pair lifted mid-ring
    kin = kinematics(solo8.legged_of(problem), X)
    z, vx = kin["z"], kin["vx"]
    # (the velocities are central differences: measured 1.7e-5 m/s against the hip's 0.4)
    assert np.abs(z[:, [0, 3]]).max() < 1e-9 and np.abs(vx[1:, [0, 3]]).max() < 1e-4
    assert z[20, 1] == pytest.approx(0.04, abs=1e-9) and z[20, 2] == pytest.approx(0.04, abs=1e-9)
    assert kin["com_velocity"][:, 0].mean() == pytest.approx(0.4, rel=1e-3)


@pytest.mark.parametrize("param, value", [
    ("gait", "gallop"), ("gain", -1.0), ("sigma", 0.0), ("speed", float("nan")), ("N", 2),
    ("friction", 10.0), ("friction_work", -0.1), ("contact_compliance", 2.0), ("tau", 0.0),
    ("period", -0.25), ("lift", -0.01)])
def test_bad_params_are_refused_by_name(param, value):
    with pytest.raises(InputError) as excinfo:
        solo8.make_problem(**{param: value})
    assert excinfo.value.field == param


def test_solve_plan_refuses_unknown_params():
    with pytest.raises(InputError):
        solo8.solve_plan(no_such_param=1)


@pytest.mark.slow
def test_recipe_trots_at_the_target_speed():
    """The recipe converges on a trot that meets the bars: centre-of-mass speed within 5 % of
    the target, penetration under 2 % of the leg, worst loaded slide under 5 % of the step."""
    problem = solo8.make_problem()
    plan = solo8.solve_plan()
    result, stages = solve_recipe(problem, plan, seed=0)
    assert result.status is Status.CONVERGED and result.converged, (result.message, [s.status for s in stages])
    X = np.asarray(result.means)
    assert X.shape == (40, 29) and np.all(np.isfinite(X))
    m = solo8.metrics(problem, X)
    assert abs(m["com_speed_mean"] - 0.4) < 0.05 * 0.4, m["com_speed_mean"]
    assert m["max_penetration_over_leg_length"] < 0.02, m["max_penetration_over_leg_length"]
    assert m["worst_loaded_slide_over_step"] < 0.05, m["loaded_slide_over_step"]
    # a trot: the diagonal pairs carry the load in turn (FL with HR, FR with HL)
    F = solo8.legged_of(problem).contact_forces(X, problem)[:, :, 1]
    loaded = F > 0.1 * solo8.legged_of(problem).weight
    assert np.mean(loaded[:, 0] == loaded[:, 3]) > 0.8  # measured 0.9 (the front foot lands first)
