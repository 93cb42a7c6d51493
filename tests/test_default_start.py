"""A user's problem without a start of its own (red-team case 11): the paper's oscillator written
as a user would, with no ``initial_guess``. The default start lets the seed matter and finds the
cycle; a ring that still ends on a fixed point is named ``collapsed`` (exit 1, a hint), with no
gains to use."""

import numpy as np
import pytest

from conftest import bad_input, one_json, problem_file, run_cli, user_oscillator_module

from periodic_ocp import load_problem, solve
from periodic_ocp.results.status import Status

USER_OSCILLATOR = user_oscillator_module(
    'start: str = "default"', ", initial_guess=guess",
    before='guess = (lambda N, T, rng: np.zeros((N, 2))) if start == "zeros" else None')
CYCLE_RATE = 1.894  # the paper's oscillator at N = 150, T = 7.5 (the registered problem's cycle)
FIXED_POINT_RATE = 3.8535  # every node at the origin


@pytest.fixture(scope="module")
def user_file(tmp_path_factory):
    return problem_file(tmp_path_factory, "my_oscillator", USER_OSCILLATOR)


def test_the_default_start_finds_the_cycle_and_the_seed_matters(user_file):
    """Before: zeros, from every seed the same collapsed ring (3 iterations, rate 3.853, converged)."""
    problem = load_problem(str(user_file))
    starts = [problem.make_initial_guess(150, 7.5, seed) for seed in (0, 1)]
    assert not np.allclose(starts[0], starts[1])
    for seed in (0, 1):
        result = solve(problem, seed=seed)
        assert result.status is Status.CONVERGED, result.message
        assert result.mean_cycle_rate == pytest.approx(CYCLE_RATE, abs=1e-3)
        assert np.all(np.isfinite(result.gains_riccati))


def test_a_winding_problem_without_a_start_starts_winding():
    """Where P is the identity the default start spreads the closure's shift over the ring."""
    import dataclasses
    problem = load_problem("pendulum_rotation")
    problem = dataclasses.replace(problem, initial_guess=None)
    X = problem.make_initial_guess(problem.N, problem.period, 0)
    c = np.asarray(problem.closure_c)
    k = np.flatnonzero(c)
    assert k.size
    ramp = np.arange(problem.N) / problem.N * c[k[0]]
    assert np.corrcoef(X[:, k[0]], ramp)[0, 1] > 0.7  # a ramp of sd 1.8 under unit noise: about 0.87; none: about 0


def test_a_collapsed_ring_is_named_with_exit_1_a_hint_and_no_gains(user_file, tmp_path):
    """A start with every node at one state: the ring stays on the fixed point. Before: status
    converged, exit 0, riccati gains NaN (a singular Riccati pass), and simulate diverged."""
    out = tmp_path / "collapsed.npz"
    proc = run_cli("solve", f"{user_file}", "--param", "start=zeros", "--out", out, "--json")
    assert proc.returncode == 1, proc.stderr
    payload = one_json(proc)
    assert payload["status"] == "collapsed"
    assert payload["mean_cycle_rate"] == pytest.approx(FIXED_POINT_RATE, abs=1e-3)
    assert "collapsed onto a fixed point" in payload["message"] and "--period free" in payload["message"]
    from periodic_ocp import RingResult
    result = RingResult.load(out)
    assert result.status is Status.COLLAPSED and result.gains_riccati is None
    bad_input(run_cli("simulate", out, "--problem", user_file, "--rollouts", 2), "collapsed")


def test_a_real_cycle_is_not_taken_for_a_collapse():
    """The registered oscillator from its random start: converged, not collapsed."""
    result = solve(load_problem("oscillator"), seed=0)
    assert result.status is Status.CONVERGED


def test_a_fixed_point_accepted_as_the_answer_has_finite_gains_or_says_why_not(user_file):
    """``fixed_point="accept"`` (a regulator) keeps a collapsed ring converged; the oscillator's
    fixed point then has a singular Riccati pass, whose NaN gains used to sit in a converged
    result. Such a result now says so (numerical_error), with no gains at all."""
    from periodic_ocp.errors import InputError
    problem = load_problem(str(user_file), start="zeros")
    with pytest.warns(Warning, match="singular"):  # scipy's, from the Riccati pass
        result = solve(problem, seed=0, fixed_point="accept")
    assert result.status is Status.NUMERICAL_ERROR and "riccati gains are not finite" in result.message
    assert result.gains_riccati is None and result.gains_chain is None and result.cov is None
    with pytest.raises(InputError, match="fixed_point"):
        solve(problem, seed=0, fixed_point="maybe")
