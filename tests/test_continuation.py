"""The default continuation ("auto": the plain solve first, the period continuation only when it
fails, stalls or collapses) and the coupled-oscillator family it is measured on (issue 19)."""

import numpy as np
import pytest

from periodic_ocp import load_problem, solve
from periodic_ocp.errors import InputError
from periodic_ocp.ring.measures import rms_spread as spread
from periodic_ocp.options import Options
from periodic_ocp.problems.coupled_oscillators import near_cycle_guess, oscillator_cycle
from periodic_ocp.solver.outcome import MeanSolution
from periodic_ocp.results.status import Status
from periodic_ocp.solver.pipeline import build_ring, solve_mean

CYCLE_COST = 14.2046769101168  # the oscillator's cycle at N = 150, T = 7.5
FIXED_POINT_COST = 28.901062   # T q(0): every node at the origin


# ---- the coupled-oscillator family -------------------------------------------------------------
def reference_drift(x, coupling, ends):
    """k coupled oscillators in plain numpy, written from the formula, not from the module."""
    q, v = x[0::2], x[1::2]
    if ends == "free":
        padded = np.concatenate([q[:1], q, q[-1:]])
    else:
        padded = np.concatenate([[0.0], q, [0.0]])
    lap = padded[:-2] - 2 * q + padded[2:]
    a = np.empty_like(x)
    a[0::2] = v
    a[1::2] = -(q ** 3 + v ** 3) / 6 + coupling * lap
    return a


@pytest.mark.parametrize("k", [1, 2, 3, 6])
@pytest.mark.parametrize("ends", ["free", "fixed"])
def test_coupled_drift_noise_and_cost_match_a_numpy_reference(k, ends):
    coupling = 0.2 if ends == "free" else 0.37
    p = load_problem("coupled_oscillators", k=k, coupling=coupling, ends=ends)
    assert (p.n, p.m, p.N, p.period, p.name) == (2 * k, k, 150, 7.5, "coupled_oscillators")
    assert p.state_names[:2] == ("q1", "v1") and p.sigma == pytest.approx(0.5)
    rng = np.random.default_rng(k)
    for _ in range(5):
        x = rng.uniform(-3, 3, 2 * k)
        np.testing.assert_allclose(np.array(p.drift(x)).ravel(), reference_drift(x, coupling, ends),
                                   rtol=1e-13, atol=1e-13)
        B = np.array(p.noise(x))
        expect = np.zeros((2 * k, k))
        expect[2 * np.arange(k) + 1, np.arange(k)] = 1.0
        np.testing.assert_array_equal(B, expect)
        v = x[1::2]
        q_ref = np.sum(4.0 * (1 - np.exp(-(v - 2) ** 2) - np.exp(-(v + 2) ** 2)))
        assert float(p.cost(x)) == pytest.approx(q_ref, rel=1e-13)


def test_one_free_copy_is_the_oscillator(oscillator):
    p = load_problem("coupled_oscillators", k=1)
    x = np.array([0.7, -1.3])
    np.testing.assert_array_equal(np.array(p.drift(x)), np.array(oscillator.drift(x)))
    assert float(p.cost(x)) == float(oscillator.cost(x))
    np.testing.assert_array_equal(p.make_initial_guess(150, 7.5, 3), oscillator.make_initial_guess(150, 7.5, 3))


def test_coupled_parameters_are_validated():
    for field, bad in [("k", 0), ("k", 2.0), ("k", True), ("coupling", -0.1), ("coupling", float("nan")),
                       ("ends", "open"), ("guess", "cycle"), ("sigma2", 0.0), ("guess_range", -1.0),
                       ("N", 2), ("period", 0.0), ("c_x", "four")]:
        with pytest.raises(InputError) as err:
            load_problem("coupled_oscillators", **{field: bad})
        assert err.value.field == field, (field, bad, err.value)


def test_the_random_start_is_the_oscillators_on_every_state():
    p = load_problem("coupled_oscillators", k=3)
    X = p.make_initial_guess(150, 7.5, 0)
    assert X.shape == (150, 6) and np.abs(X).max() <= 4.0
    np.testing.assert_array_equal(X, np.random.default_rng(0).uniform(-4, 4, size=(150, 6)))


def test_near_cycle_guess_is_a_noisy_tiled_cycle():
    p = load_problem("coupled_oscillators", k=3)
    cycle = oscillator_cycle(p)
    X = near_cycle_guess(p, noise=0.3, seed=5)
    assert X.shape == (150, 6)
    np.testing.assert_array_equal(X, near_cycle_guess(p, noise=0.3, seed=5))  # seeded
    dev = X - np.tile(cycle, (1, 3))
    assert 0.25 < dev.std() < 0.35 and abs(dev.mean()) < 0.03
    np.testing.assert_array_equal(near_cycle_guess(p, noise=0.0), np.tile(cycle, (1, 3)))
    with pytest.raises(InputError) as err:
        near_cycle_guess(p, noise=-1.0)
    assert err.value.field == "noise"
    with pytest.raises(InputError) as err:
        near_cycle_guess(load_problem("oscillator"))
    assert err.value.field == "problem"


def test_with_free_ends_the_tiled_cycle_is_a_cycle_of_the_coupled_ring():
    """In phase the springs pull nothing: k copies of the oscillator's cycle are stationary for
    the coupled ring, at k times its cost."""
    k = 3
    p = load_problem("coupled_oscillators", k=k)
    r = solve(p, X0=near_cycle_guess(p, noise=0.0), continuation="none")
    assert r.converged and r.iterations <= 3, r.message
    assert r.cost == pytest.approx(k * CYCLE_COST, rel=1e-9)


# ---- "auto" ------------------------------------------------------------------------------------
def test_auto_is_the_default_and_keeps_a_good_plain_solve():
    """From the near-cycle start the default solve is the plain one: at most 1.2 x the
    iterations of continuation="none" (the same run), where the period continuation pays many
    times more."""
    k = 2
    p = load_problem("coupled_oscillators", k=k)
    X0 = near_cycle_guess(p, noise=0.3, seed=0)
    ring = build_ring(p)
    auto = solve(p, X0=X0, ring=ring)
    none = solve(p, X0=X0, ring=ring, continuation="none")
    period = solve(p, X0=X0, ring=ring, continuation="period")
    assert auto.options["continuation"] == "auto"
    assert auto.converged and none.converged and period.converged
    assert auto.iterations <= 1.2 * none.iterations
    assert period.iterations >= 3 * none.iterations  # what the default no longer pays here
    assert auto.cost == pytest.approx(none.cost, rel=1e-10) == pytest.approx(k * CYCLE_COST, rel=1e-9)
    assert auto.continuation_periods == (7.5,) and {h["stage"] for h in auto.history} == {0}


def given_start(problem, seed):
    """The oscillator's random start of ``seed``, given as X0: "auto" tries the plain solve first
    only from a start it is given (the generator's own start gets the continuation at once)."""
    return problem.make_initial_guess(150, 7.5, seed)


@pytest.mark.parametrize("seed", range(15))
def test_auto_from_the_generator_is_the_period_continuation(oscillator, seed):
    """A cold start (the problem's generator, no X0): "auto" runs the period continuation at
    once, with the iterations and cycle of continuation="period" (the default before "auto")."""
    ring = build_ring(oscillator)
    auto = solve(oscillator, seed=seed, ring=ring)
    period = solve(oscillator, seed=seed, ring=ring, continuation="period")
    assert auto.options["continuation"] == "auto" and auto.converged
    assert auto.iterations == period.iterations and auto.cost == period.cost
    assert auto.cost == pytest.approx(CYCLE_COST, rel=1e-9)
    assert len(auto.continuation_periods) == 3


@pytest.mark.parametrize("seed", [0, 2])
def test_auto_reaches_the_cycle_from_starts_that_collapse_without_continuation(oscillator, seed):
    """Seed 0 collapses onto the fixed point and crawls along it to max_iter; seed 2 converges
    there. "auto" recognises both, stops the plain solve within a few iterations of the collapse
    and reaches the cycle by the period continuation from the same start."""
    ring = build_ring(oscillator)
    X0 = given_start(oscillator, seed)
    none = solve(oscillator, X0=X0, ring=ring, continuation="none")
    assert none.cost == pytest.approx(FIXED_POINT_COST, rel=1e-6) and spread(none.means) < 1e-6
    starts = {}
    r = solve(oscillator, X0=X0, ring=ring,
              callback=lambda info: starts.setdefault(info["stage"], info["X"]))
    assert r.converged, r.message
    assert r.cost == pytest.approx(CYCLE_COST, rel=1e-9)
    assert r.continuation_periods == pytest.approx((7.5, 12.0, 12.0 / 1.6 ** 0.5, 7.5), rel=1e-12)
    plain = [h for h in r.history if h["stage"] == 0]
    assert 5 <= len(plain) <= 20  # stopped at the collapse, not at max_iter
    assert all(h["period"] == 7.5 for h in plain)
    assert r.iterations == len(r.history) > len(plain)  # the plain attempt counts in the total
    assert [h["iter"] for h in r.history if h["stage"] == 1][0] == 1
    # the continuation starts from the start, not from the collapsed plain iterate
    np.testing.assert_array_equal(starts[1], X0)
    np.testing.assert_array_equal(starts[0], starts[1])
    mean = solve_mean(oscillator, X0=X0, options=Options(), ring=ring)
    assert mean.fallback.startswith("collapsed onto a fixed point") and mean.last_stage == 3


def test_auto_keeps_the_plain_solve_that_reaches_the_cycle(oscillator):
    r = solve(oscillator, X0=given_start(oscillator, 1))
    assert r.converged and r.cost == pytest.approx(CYCLE_COST, rel=1e-9)
    assert r.continuation_periods == (7.5,)
    assert r.iterations == solve(oscillator, X0=given_start(oscillator, 1), continuation="none").iterations


def test_auto_falls_back_from_a_saddle(oscillator):
    """Ipopt's plain solve from seed 1 converges to a saddle (cost 29.7, not collapsed): the
    Hessian's inertia tells it, and the continuation reaches the cycle."""
    plain = solve(oscillator, X0=given_start(oscillator, 1), backend="ipopt", continuation="none")
    assert plain.status is Status.SADDLE_POINT and spread(plain.means) > 0.1
    r = solve(oscillator, X0=given_start(oscillator, 1), backend="ipopt")
    assert r.converged and r.cost == pytest.approx(CYCLE_COST, rel=1e-8)
    assert len(r.continuation_periods) == 4 and r.iterations > plain.iterations


def test_auto_falls_back_when_the_plain_solve_fails(oscillator, monkeypatch):
    """A plain solve that fails (here: its line search, injected) is followed by the continuation."""
    from periodic_ocp.solver import mean as mean_module
    real = mean_module.solve_stage
    calls = []

    def failing_first(ring, X, options, callback, period, noise_floor):
        calls.append(period)
        if len(calls) == 1:
            return MeanSolution(Status.LINE_SEARCH_FAILED, X, None, 4, tuple(dict(iter=i + 1) for i in range(4)),
                                "injected failure")
        return real(ring, X, options, callback, period, noise_floor)

    monkeypatch.setattr(mean_module, "solve_stage", failing_first)
    mean = solve_mean(oscillator, X0=given_start(oscillator, 1), options=Options())
    assert calls == pytest.approx([7.5, 12.0, 12.0 / 1.6 ** 0.5, 7.5])
    assert mean.status is Status.CONVERGED and "line_search_failed" in mean.fallback
    assert mean.iterations == 4 + sum(1 for h in mean.history if h["stage"] > 0)
    assert mean.ring.value(mean.X, 7.5) == pytest.approx(CYCLE_COST, rel=1e-9)


@pytest.mark.parametrize("continuation_ends", ["numerical_error", "converged_higher"])
def test_a_converged_plain_minimum_beats_a_worse_continuation(oscillator, monkeypatch, continuation_ends):
    """A plain solve that converged onto the fixed point (as Ipopt's, judged at its end, can) is
    still compared with the continuation: it is kept over a continuation that fails, or that
    converges to a higher cost (both injected), and reported as stage 0, named ``collapsed``:
    a fixed point is no cycle, whichever attempt found it."""
    from periodic_ocp.solver import mean as mean_module
    calls = []
    fixed_point = np.zeros((150, 2))

    def injected(ring, X, options, callback, period, noise_floor):
        calls.append(period)
        if len(calls) == 1:
            return MeanSolution(Status.CONVERGED, fixed_point, None, 5, tuple(dict(iter=i + 1) for i in range(5)),
                                "injected: converged")
        if continuation_ends == "numerical_error":
            return MeanSolution(Status.NUMERICAL_ERROR, X, None, 1, (dict(iter=1),), "injected NaN")
        return MeanSolution(Status.CONVERGED, X, None, 2, (dict(iter=1), dict(iter=2)), "injected: converged")

    monkeypatch.setattr(mean_module, "solve_stage", injected)
    mean = solve_mean(oscillator, X0=given_start(oscillator, 2), options=Options())
    assert mean.status is Status.COLLAPSED and mean.last_stage == 0 and mean.X is fixed_point
    assert mean.fallback.startswith("collapsed onto a fixed point")
    assert len(mean.stages) == (2 if continuation_ends == "numerical_error" else 4)
    assert mean.iterations == 5 + (1 if continuation_ends == "numerical_error" else 6)


def test_auto_with_a_one_stage_continuation_is_the_plain_solve(oscillator):
    r = solve(oscillator, X0=given_start(oscillator, 0), continuation_start=1.0, max_iter=30)
    ref = solve(oscillator, X0=given_start(oscillator, 0), continuation="none", max_iter=30)
    assert r.iterations == ref.iterations == 30 and r.continuation_periods == (7.5,)


def test_an_unconverged_fallback_says_why_it_ran(oscillator):
    mean = solve_mean(oscillator, X0=given_start(oscillator, 0), options=Options(max_iter=2))
    assert mean.status is Status.MAX_ITERATIONS and len(mean.stages) == 4
    assert mean.message.startswith("continuation stage 4 of 4 (period 7.5, floor 1e-06): ")
    assert "because the plain solve did not converge (max_iterations" in mean.message
    assert mean.iterations == 8


def test_spread():
    X = np.tile([1.0, -2.0], (10, 1))
    assert spread(X) == 0.0
    X[0] += [3.0, 4.0]
    assert spread(X) == pytest.approx(np.sqrt(np.mean(np.sum((X - X.mean(0)) ** 2, axis=1))))
