"""Tests of the Problem data type: validation, loading by name and by path, batch evaluation."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import available_problems, load_problem, problem_from_expressions
from periodic_ocp.errors import InputError, ProblemNotFoundError
from periodic_ocp.problem.problem import Problem
from periodic_ocp.validation import validate_guess
from periodic_ocp.solver.pipeline import solve

REPO = Path(__file__).resolve().parents[1]


# ---- helpers ---------------------------------------------------------------------------------
def _x2():
    return ca.SX.sym("x", 2)


def make_2d(**overrides) -> Problem:
    """A valid 2-D problem (damped spring, one channel) with any field replaced by ``overrides``."""
    x = overrides.pop("x") if "x" in overrides else _x2()
    drift = overrides.pop("drift", ca.vertcat(x[1], -x[0] - 0.1 * x[1]))
    noise = overrides.pop("noise", ca.DM([[0.0], [1.0]]))
    cost = overrides.pop("cost", x[0] ** 2 + x[1] ** 2)
    fields = dict(sigma=0.5, state_names=("p", "v"), N=10, period=2.0)
    fields.update(overrides)
    return problem_from_expressions("spring", x, drift, noise, cost, **fields)


def raises_field(expected, fn, *args, exc=InputError, **kwargs):
    """Call fn and check it raises ``exc`` whose ``.field`` is ``expected``."""
    with pytest.raises(exc) as info:
        fn(*args, **kwargs)
    assert info.value.field == expected, f"field {info.value.field!r} != {expected!r}: {info.value}"
    assert str(info.value).startswith(f"{expected}: ")
    return info.value


@pytest.fixture(scope="module")
def osc():
    return load_problem("oscillator")


USER_PROBLEM = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    from periodic_ocp import problem_from_expressions


    def _build(name, k):
        x = ca.SX.sym("x", 2)
        drift = ca.vertcat(x[1], -k * x[0] - x[1] ** 3)
        cost = 1 - ca.exp(-(x[0] ** 2 + x[1] ** 2 - 1) ** 2)
        return problem_from_expressions(name, x, drift, ca.DM([[0.0], [1.0]]), cost, sigma=0.5,
                                        state_names=("p", "v"), N=40, period=6.0, params=dict(k=k))


    def make_problem(k: float = 1.0):
        return _build("mine", k)


    def other_factory(k: float = 2.0):
        return _build("mine_other", k)


    def not_a_problem():
        return 42
''')


@pytest.fixture(scope="module")
def user_problem_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("user_problem")
    path = d / "mine.py"
    path.write_text(USER_PROBLEM)
    (d / "nofactory.py").write_text("x = 1\n")
    return path


# ---- a valid problem -------------------------------------------------------------------------
def test_valid_problem_fields_normalised():
    p = make_2d(sigma=1, state_names=["p", "v"], N=np.int64(12), period=3)
    assert (p.n, p.m) == (2, 1)
    assert isinstance(p.sigma, float) and p.sigma == 1.0
    assert p.state_names == ("p", "v")
    assert p.N == 12 and type(p.N) is int
    assert p.period == 3.0 and isinstance(p.period, float)
    assert np.array_equal(p.closure_P, np.eye(2)) and np.array_equal(p.closure_c, np.zeros(2))
    assert p.has_identity_closure
    assert not p.closure_P.flags.writeable and not p.closure_c.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.sigma = 2.0


def test_non_identity_closure_kept():
    p = make_2d(closure_P=[[1, 0], [0, -1]], closure_c=[2 * np.pi, 0], winding={"p": 2 * np.pi})
    assert not p.has_identity_closure
    assert np.array_equal(p.closure_P, np.diag([1.0, -1.0]))
    assert np.array_equal(p.closure_c, [2 * np.pi, 0.0])
    assert p.winding == {"p": 2 * np.pi} and np.array_equal(p.turns, [2 * np.pi, 0.0])


def test_a_shift_that_never_returns_says_what_to_declare():
    err = raises_field("closure_c", make_2d, closure_c=[2 * np.pi, 0])
    assert "'p'" in str(err) and f"winding={{'p': {2 * np.pi!r}}}" in str(err)
    # declared winding, but shifted by part of a turn (a half turn too): refused, a winding
    # coordinate closes by whole turns
    for part in (1.0, np.pi):
        err = raises_field("closure_c", make_2d, closure_c=[part, 0], winding={"p": 2 * np.pi})
        assert "whole number of turns" in str(err)
    # two whole turns of a winding angle, and a mirror of a winding angle: both return
    assert make_2d(closure_c=[4 * np.pi, 0], winding={"p": 2 * np.pi}).winding == {"p": 2 * np.pi}
    make_2d(closure_P=[[-1, 0], [0, -1]], winding={"p": 2 * np.pi, "v": 1.0})


@pytest.mark.parametrize("winding, fragment", [
    ({"theta": 2 * np.pi}, "'theta' is not a state name"),
    ({"p": 0.0}, "finite number > 0"),
    ({"p": -1.0}, "finite number > 0"),
    ({"p": float("inf")}, "finite number > 0"),
    ({"p": float("nan")}, "finite number > 0"),
    ({"p": "a turn"}, "finite number > 0"),
    ([("p", 1.0)], "must be a mapping"),
])
def test_bad_winding_names_the_field(winding, fragment):
    err = raises_field("winding", make_2d, winding=winding)
    assert fragment in str(err)


def test_a_closure_must_respect_the_circle():
    # v, which does not wind, would depend on the winding p
    err = raises_field("closure_P", make_2d, closure_P=[[1, 0], [1, 1]], winding={"p": 2 * np.pi})
    assert "'v'" in str(err) and "depend on the winding 'p'" in str(err)
    # a winding coordinate onto another of a different turn
    raises_field("closure_P", make_2d, closure_P=[[0, 1], [1, 0]], winding={"p": 2 * np.pi, "v": 1.0})
    # a fractional coefficient on a winding coordinate
    raises_field("closure_P", make_2d, closure_P=[[0.5, 0], [0, 1]], winding={"p": 2 * np.pi})


def test_with_options_revalidates():
    p = make_2d()
    assert p.with_options(sigma=2.0).sigma == 2.0
    raises_field("sigma", p.with_options, sigma=-1.0)
    raises_field("N", p.with_options, N=2)


# ---- shape validation ------------------------------------------------------------------------
def test_drift_wrong_shape():
    x = _x2()
    err = raises_field("drift", make_2d, x=x, drift=ca.vertcat(x[1], -x[0], x[0]))
    assert "(3, 1)" in str(err)


def test_noise_wrong_rows():
    err = raises_field("noise", make_2d, noise=ca.DM([[0.0], [1.0], [0.0]]))
    assert "(3, 1)" in str(err)


def test_noise_more_columns_than_states():
    err = raises_field("noise", make_2d, noise=ca.DM([[0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]))
    assert "(2, 3)" in str(err)


def test_cost_not_scalar():
    x = _x2()
    raises_field("cost", make_2d, x=x, cost=ca.vertcat(x[0], x[1]))


def test_drift_not_a_function():
    x = _x2()
    noise = ca.Function("noise", [x], [ca.DM([[0.0], [1.0]])])
    cost = ca.Function("cost", [x], [x[0] ** 2])
    err = raises_field("drift", Problem, "p", "not a function", noise, cost, 0.5, ("a", "b"))
    assert "str" in str(err)


def test_function_with_two_outputs_refused():
    x = _x2()
    drift = ca.Function("drift", [x], [x, x])
    noise = ca.Function("noise", [x], [ca.DM([[0.0], [1.0]])])
    cost = ca.Function("cost", [x], [x[0] ** 2])
    raises_field("drift", Problem, "p", drift, noise, cost, 0.5, ("a", "b"))


@pytest.mark.parametrize("sigma", [float("nan"), float("inf"), -float("inf"), 0, 0.0, -1.0, "abc", None, [1.0]])
def test_sigma_invalid(sigma):
    raises_field("sigma", make_2d, sigma=sigma)


@pytest.mark.parametrize("N", [2, 0, -5])
def test_N_too_small(N):
    err = raises_field("N", make_2d, N=N)
    assert "at least 3" in str(err)


@pytest.mark.parametrize("N", [3.0, 5.5, "5", True, None])
def test_N_not_integer(N):
    err = raises_field("N", make_2d, N=N)
    assert "integer" in str(err)


@pytest.mark.parametrize("period", [0, 0.0, -1.0, float("nan"), float("inf"), "x"])
def test_period_invalid(period):
    raises_field("period", make_2d, period=period)


def test_state_names_wrong_length():
    err = raises_field("state_names", make_2d, state_names=("only_one",))
    assert "need 2" in str(err)
    raises_field("state_names", make_2d, state_names=("a", "b", "c"))


@pytest.mark.parametrize("P", [np.eye(3), np.ones(2), [[1.0, np.nan], [0.0, 1.0]], [[np.inf, 0.0], [0.0, 1.0]]])
def test_closure_P_invalid(P):
    raises_field("closure_P", make_2d, closure_P=P)


@pytest.mark.parametrize("P", [[[1.0, 0.0], [0.0, 0.0]], [[1.0, 2.0], [0.5, 1.0]], np.zeros((2, 2))])
def test_a_singular_closure_is_refused_up_front(P):
    """A closure map that is not invertible (it crashed the riccati pass after the solve, with
    nothing saved): refused when the problem is made, the field and the fix named."""
    err = raises_field("closure_P", make_2d, closure_P=P)
    assert "invertible" in str(err) and "rank" in str(err)


@pytest.mark.parametrize("c", [[0.0, 0.0, 0.0], [1.0], [0.0, np.nan], [np.inf, 0.0]])
def test_closure_c_invalid(c):
    raises_field("closure_c", make_2d, closure_c=c)


def test_noise_perp_wrong_shape():
    x = ca.SX.sym("x", 2)
    raises_field("noise_perp", make_2d, x=x, noise_perp=ca.Function("np", [x], [ca.DM([[1.0, 0.0], [0.0, 1.0]])]))


def test_initial_guess_not_callable():
    raises_field("initial_guess", make_2d, initial_guess=np.zeros((10, 2)))


# ---- solve() argument validation -------------------------------------------------------------
@pytest.mark.parametrize("N", [2, 30.0])
def test_solve_N_invalid(osc, N):
    raises_field("N", solve, osc, N=N)


@pytest.mark.parametrize("period", [0.0, -7.5, float("nan")])
def test_solve_period_invalid(osc, period):
    raises_field("period", solve, osc, N=30, period=period)


def test_validate_guess_shape_and_nan():
    good = validate_guess(np.ones((5, 2)), 5, 2)
    assert good.shape == (5, 2) and good.dtype == float
    err = raises_field("initial_guess", validate_guess, np.zeros((4, 2)), 5, 2)
    assert "(5, 2)" in str(err) and "(4, 2)" in str(err)
    X = np.zeros((5, 2))
    X[3, 1] = np.nan
    err = raises_field("initial_guess", validate_guess, X, 5, 2)
    assert "node 3, state 1" in str(err)
    raises_field("X0", validate_guess, [["a", "b"]] * 5, 5, 2, field="X0")


def test_solve_X0_validated(osc):
    err = raises_field("initial_guess", solve, osc, N=30, X0=np.zeros((29, 2)))
    assert "(30, 2)" in str(err)
    X0 = np.zeros((30, 2))
    X0[7, 0] = np.inf
    err = raises_field("initial_guess", solve, osc, N=30, X0=X0)
    assert "node 7, state 0" in str(err)


# ---- loading ---------------------------------------------------------------------------------
def test_load_oscillator_by_name(osc):
    assert osc.name == "oscillator"
    assert (osc.n, osc.m, osc.N, osc.period) == (2, 1, 150, 7.5)
    assert osc.sigma == pytest.approx(0.5, abs=1e-15)
    assert osc.state_names == ("x1", "x2")
    assert "oscillator" in available_problems()


def test_load_unknown_name_lists_available():
    err = raises_field("problem", load_problem, "no_such_problem", exc=ProblemNotFoundError)
    assert "no_such_problem" in str(err) and "oscillator" in str(err)
    err = raises_field("problem", load_problem, "no-such-problem", exc=ProblemNotFoundError)
    assert "oscillator" in str(err)


def test_load_empty_or_non_string_spec():
    raises_field("problem", load_problem, "", exc=ProblemNotFoundError)
    raises_field("problem", load_problem, None, exc=ProblemNotFoundError)


def test_load_by_path(user_problem_file):
    p = load_problem(str(user_problem_file))
    assert isinstance(p, Problem)
    assert (p.name, p.n, p.m, p.N, p.period) == ("mine", 2, 1, 40, 6.0)
    assert p.params == {"k": 1.0}
    p3 = load_problem(str(user_problem_file), k=3.0)
    assert p3.params == {"k": 3.0}
    a = np.asarray(p3.drift([1.0, 0.0])).ravel()
    assert np.allclose(a, [0.0, -3.0], rtol=0, atol=1e-15)


def test_load_by_path_and_factory(user_problem_file):
    p = load_problem(f"{user_problem_file}:other_factory")
    assert p.name == "mine_other" and p.params == {"k": 2.0}


def test_load_path_errors(user_problem_file, tmp_path):
    err = raises_field("problem", load_problem, str(tmp_path / "missing.py"), exc=ProblemNotFoundError)
    assert "missing.py" in str(err)
    err = raises_field("problem", load_problem, str(user_problem_file.parent / "nofactory.py"),
                       exc=ProblemNotFoundError)
    assert "make_problem" in str(err)
    err = raises_field("problem", load_problem, f"{user_problem_file}:no_such_factory", exc=ProblemNotFoundError)
    assert "no_such_factory" in str(err)
    err = raises_field("problem", load_problem, f"{user_problem_file}:not_a_problem", exc=ProblemNotFoundError)
    assert "int" in str(err)


def test_unknown_factory_parameter():
    err = raises_field("param", load_problem, "oscillator", foo=1)
    assert "foo" in str(err)
    for name in ("c_x", "sigma2", "N", "period", "guess", "guess_range"):
        assert name in str(err)


def test_unknown_parameter_of_user_factory(user_problem_file):
    err = raises_field("param", load_problem, str(user_problem_file), kk=1)
    assert "kk" in str(err) and "accepts: k" in str(err)


@pytest.mark.parametrize("params, field", [
    (dict(c_x=float("nan")), "c_x"),
    (dict(c_x="abc"), "c_x"),
    (dict(sigma2=-1), "sigma2"),
    (dict(sigma2=0.0), "sigma2"),
    (dict(guess="bogus"), "guess"),
    (dict(guess_range=0.0), "guess_range"),
    (dict(N=2), "N"),
    (dict(period=float("nan")), "period"),
])
def test_factory_bad_values(params, field):
    raises_field(field, load_problem, "oscillator", **params)


def test_factory_params_recorded():
    p = load_problem("oscillator", c_x=8.0, sigma2=1.0, N=40, period=5.0, guess="circle")
    assert p.params == dict(c_x=8.0, sigma2=1.0, N=40, period=5.0, guess="circle", guess_range=4.0)
    assert (p.N, p.period, p.sigma) == (40, 5.0, 1.0)


def test_factory_is_pure():
    from periodic_ocp.problems.oscillator import make_problem
    rng = np.random.default_rng(11)
    X = rng.uniform(-3, 3, size=(25, 2))
    p1 = make_problem()
    # a call with other parameters in between must not leak into later default calls
    other = make_problem(c_x=9.0, sigma2=2.0, guess="circle")
    p2 = make_problem()
    for f1, f2 in zip(p1.evaluate(X), p2.evaluate(X)):
        assert np.array_equal(f1, f2)
    assert not np.array_equal(other.eval_cost(X), p1.eval_cost(X))
    g1 = p1.make_initial_guess(150, 7.5, seed=5)
    g2 = p2.make_initial_guess(150, 7.5, seed=5)
    assert g1.shape == (150, 2)
    assert np.array_equal(g1, g2)
    assert not np.array_equal(g1, p1.make_initial_guess(150, 7.5, seed=6))
    assert p1.params == p2.params and p1.sigma == p2.sigma


def test_the_default_initial_guess_is_a_seeded_standard_normal():
    """Not zeros: a ring started with every node at one state never leaves that fixed point."""
    p = make_2d()
    g = p.make_initial_guess(7, 1.0, seed=0)
    assert g.shape == (7, 2) and np.array_equal(g, p.make_initial_guess(7, 1.0, seed=0))
    assert not np.array_equal(g, p.make_initial_guess(7, 1.0, seed=1))
    big = p.make_initial_guess(4000, 1.0, seed=2)
    assert abs(big.mean()) < 0.05 and abs(big.std() - 1.0) < 0.05


# ---- batch evaluation ------------------------------------------------------------------------
def _oscillator_closed_form(X):
    x1, x2 = X[:, 0], X[:, 1]
    a = np.column_stack([x2, -(x1 ** 3 + x2 ** 3) / 6])
    B = np.broadcast_to(np.array([[0.0], [1.0]]), (X.shape[0], 2, 1))
    q = 4 * (1 - np.exp(-(x2 - 2) ** 2) - np.exp(-(x2 + 2) ** 2))
    return a, B, q


@pytest.mark.parametrize("R", [1, 3, 64, 257])
def test_oscillator_evaluate_matches_formulas(osc, R):
    X = np.random.default_rng(R).uniform(-4, 4, size=(R, 2))
    a, B, q = osc.evaluate(X)
    ea, eB, eq = _oscillator_closed_form(X)
    assert a.shape == (R, 2) and B.shape == (R, 2, 1) and q.shape == (R,)
    np.testing.assert_allclose(a, ea, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(B, eB)
    np.testing.assert_allclose(q, eq, rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(osc.eval_drift(X), a)
    np.testing.assert_array_equal(osc.eval_noise(X), B)
    np.testing.assert_array_equal(osc.eval_cost(X), q)


def test_evaluate_returns_fresh_arrays(osc):
    rng = np.random.default_rng(0)
    X1, X2 = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    a1, B1, q1 = osc.evaluate(X1)
    keep = a1.copy(), q1.copy()
    osc.evaluate(X2)  # same batch size: same cached evaluator and buffers
    assert np.array_equal(a1, keep[0]) and np.array_equal(q1, keep[1])


def test_evaluate_single_row_and_bad_columns(osc):
    a, B, q = osc.evaluate(np.array([1.0, 2.0]))
    assert a.shape == (1, 2) and B.shape == (1, 2, 1) and q.shape == (1,)
    np.testing.assert_allclose(a[0], [2.0, -(1 + 8) / 6], rtol=1e-14)
    raises_field("X", osc.evaluate, np.zeros((4, 3)))


def state_dependent_problem():
    x = ca.SX.sym("x", 3)
    drift = ca.vertcat(x[1], x[2] * x[0], -x[0] - x[2] ** 3)
    B = ca.horzcat(ca.vertcat(ca.cos(x[0]), x[1] * x[2], 1.0 + x[2] ** 2),
                   ca.vertcat(0.5, ca.sin(x[2]), x[0] ** 2))
    cost = x[0] ** 2 + ca.sin(x[1]) * x[2]
    return problem_from_expressions("sd", x, drift, B, cost, sigma=0.3, state_names=("a", "b", "c"),
                                    N=10, period=1.0)


@pytest.mark.parametrize("R", [1, 4, 33])
def test_state_dependent_noise_evaluate(R):
    p = state_dependent_problem()
    assert (p.n, p.m) == (3, 2) and not p.noise_is_constant
    X = np.random.default_rng(100 + R).normal(size=(R, 3))
    a, B, q = p.evaluate(X)
    assert a.shape == (R, 3) and B.shape == (R, 3, 2) and q.shape == (R,)
    for r in range(R):
        np.testing.assert_allclose(B[r], np.array(p.noise(X[r])), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(a[r], np.array(p.drift(X[r])).ravel(), rtol=1e-14, atol=1e-14)
        assert q[r] == pytest.approx(float(p.cost(X[r])), rel=1e-14, abs=1e-14)
    # B is genuinely not symmetric in its index order: a transposed layout would fail above
    assert not np.allclose(B[:, 0, 1], B[:, 1, 0])


def test_oscillator_noise_is_constant(osc):
    assert osc.noise_is_constant


# ---- installation ----------------------------------------------------------------------------
def test_loadable_by_name_outside_repository(tmp_path):
    """The problems must ship with the distribution as ``periodic_ocp.problems``, not only live
    in the checkout.

    Run from tmp_path, so the repository root is not on sys.path (the current directory is, for
    ``-c``). This passes with an editable install (the editable finder maps
    ``periodic_ocp.problems`` to ``problems/``) and with a regular ``pip install .``; it fails if
    the problems are importable only because the repository is the working directory.
    """
    env = dict(os.environ)
    paths = [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
             if p and Path(p).resolve() != REPO]
    env["PYTHONPATH"] = os.pathsep.join(paths)
    code = ("from periodic_ocp import load_problem, available_problems; "
            "print(load_problem('oscillator').n); print('oscillator' in available_problems())")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["2", "True"]


def test_loadable_by_name_from_a_source_checkout(tmp_path):
    """Without the installed package's finder (periodic_ocp imported from the checkout), loading
    by name finds ``problems/`` beside the package and registers it as periodic_ocp.problems."""
    code = ("import sys; sys.meta_path = [f for f in sys.meta_path if 'editable' not in "
            "getattr(f, '__module__', '')]; sys.modules.pop('periodic_ocp', None); "
            f"sys.path.insert(0, {str(REPO)!r}); "
            "import periodic_ocp; from periodic_ocp import load_problem, available_problems; "
            "print(load_problem('oscillator').n); print(available_problems()); "
            "import periodic_ocp.problems.oscillator as o; print(o.__file__)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    n, names, where = proc.stdout.split("\n")[:3]
    assert n == "2" and "'oscillator'" in names and "'walker'" in names
    assert where == str(REPO / "problems" / "oscillator.py")


def test_a_file_without_a_plan_gets_an_empty_plan_with_its_factory(user_problem_file):
    from periodic_ocp import SolvePlan, load_plan
    plan = load_plan(str(user_problem_file))
    assert plan.options == {} and plan.recipe == () and plan.compare == {} and callable(plan.factory)
    assert load_plan("oscillator") == SolvePlan() and load_plan("oscillator").factory is not None


def test_problem_is_pure_data(osc):
    """No solver concerns and no caches on the Problem: those are the plan's and evaluation's."""
    fields = {f.name for f in dataclasses.fields(Problem)}
    assert not fields & {"solver_defaults", "solver_recipe", "factory", "_batch"}
    with pytest.raises(TypeError):
        dataclasses.replace(osc, solver_defaults={"max_iter": 3})


def test_batch_evaluators_are_cached_outside_the_problem(osc):
    from periodic_ocp.problem import batched as evaluation
    X = np.random.default_rng(0).normal(size=(7, 2))
    first = evaluation.batch_evaluator(osc, 7)
    assert evaluation.batch_evaluator(osc, 7) is first
    a, B, q = osc.evaluate(X)
    np.testing.assert_array_equal(a, evaluation.evaluate(osc, X)[0])
    assert a.shape == (7, 2) and B.shape == (7, 2, 1) and q.shape == (7,)
    for R in range(1, evaluation.CACHE_SIZE + 3):  # bounded: the oldest entries are dropped
        evaluation.batch_evaluator(osc, R)
    assert evaluation.cached_evaluators() <= evaluation.CACHE_SIZE


# ---- solve plans -----------------------------------------------------------------------------
def test_solve_plan_validates_on_construction():
    from periodic_ocp import RecipeStage, SolvePlan
    plan = SolvePlan(options={"max_iter": 5}, recipe=(("a", {"continuation": "none"}, {"c_x": 3.0}),
                                                       RecipeStage("b")))
    assert plan.recipe == (RecipeStage("a", {"continuation": "none"}, {"c_x": 3.0}), RecipeStage("b", {}, {}))
    assert plan.stage_options(plan.recipe[0]) == {"max_iter": 5, "continuation": "none"}
    with pytest.raises(InputError) as e:
        SolvePlan(options={"max_iters": 3})
    assert e.value.field == "max_iters" and "max_iter" in str(e.value)
    cases = [
        (dict(options=[("max_iter", 3)]), "options", "mapping"),
        (dict(recipe=(("a", {"backend": "magic"}),)), "recipe", "stage 0 ('a')"),
        (dict(recipe=(("a", {}, {"c_x": 2.0}),)), "recipe", "last stage"),
        (dict(recipe=(("a",),)), "recipe", "stage 0"),
        (dict(recipe="stages"), "recipe", "sequence"),
        (dict(compare=3), "compare", "mapping"),
        (dict(factory=3), "factory", "callable"),
    ]
    for kwargs, field, fragment in cases:
        with pytest.raises(InputError) as e:
            SolvePlan(**kwargs)
        assert e.value.field == field and fragment in str(e.value), (kwargs, str(e.value))
    with pytest.raises(InputError) as e:
        RecipeStage("a", options=3)
    assert "options" in e.value.field


def test_solve_plan_check_for_a_problem(osc):
    from periodic_ocp import SolvePlan
    from periodic_ocp.problems.oscillator import make_problem
    stages = (("coarse", {}, {"c_x": 3.0}), ("final", {}))
    with pytest.raises(InputError, match="factory"):
        SolvePlan(recipe=stages).check_for(osc)  # c_x is a factory parameter here
    SolvePlan(recipe=stages, factory=make_problem).check_for(osc)
    with pytest.raises(InputError, match=r"unknown problem params \['c_y'\]"):
        SolvePlan(recipe=(("coarse", {}, {"c_y": 3.0}), ("final", {})), factory=make_problem).check_for(osc)


def test_loading_by_entry_point_with_its_plan(tmp_path, monkeypatch):
    """A distribution registers a problem under the group ``periodic_ocp.problems``; its module's
    solve_plan comes with it."""
    from periodic_ocp import SolvePlan, load_plan
    (tmp_path / "ep_problem_mod.py").write_text(textwrap.dedent('''
        from periodic_ocp import SolvePlan, load_problem

        def make_problem(c_x=4.0):
            return load_problem("oscillator", c_x=c_x)

        def solve_plan(c_x=4.0):
            return SolvePlan(options={"max_iter": 7})
    '''))
    info = tmp_path / "ep_problem_dist-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: ep-problem-dist\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[periodic_ocp.problems]\nep_mine = ep_problem_mod:make_problem\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "ep_mine" in available_problems()
    assert load_problem("ep_mine", c_x=3.0).params["c_x"] == 3.0
    plan = load_plan("ep_mine", c_x=3.0)
    assert plan == SolvePlan(options={"max_iter": 7}) and callable(plan.factory)


def test_solve_refuses_a_negative_seed(osc):
    err = raises_field("seed", solve, osc, seed=-1)
    assert ">= 0" in str(err)
    raises_field("seed", solve, osc, seed=1.5)


def test_complex_initial_guess_refused(osc):
    X = osc.make_initial_guess(osc.N, osc.period, 0).astype(complex)
    X[0, 0] += 1e-3j
    err = raises_field("initial_guess", validate_guess, X, osc.N, osc.n)
    assert "complex" in str(err)
    raises_field("initial_guess", solve, osc, X0=X)
    raises_field("initial_guess", validate_guess, X.tolist(), osc.N, osc.n)


def test_a_boolean_is_not_a_number():
    from periodic_ocp.validation import finite_float
    raises_field("sigma2", load_problem, "oscillator", sigma2=True)
    raises_field("x", finite_float, "x", np.bool_(False))
    raises_field("x", finite_float, "x", 1 + 2j)
    assert finite_float("x", 2) == 2.0
