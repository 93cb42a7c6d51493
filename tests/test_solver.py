"""The mean solvers end to end: random starts, quadratic convergence, back ends, statuses."""

import dataclasses

import numpy as np
import pytest

from periodic_ocp import SolvePlan, load_plan, load_problem
from periodic_ocp.problem.plan import RecipeStage
from periodic_ocp.errors import InputError
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.results.status import Status
from periodic_ocp.solver.pipeline import build_ring, solve

CYCLE_COST = None


def test_fifteen_random_starts_reach_the_same_cycle(oscillator):
    """Acceptance 1: seeds 0..14, means uniform on [-4, 4]^2, N = 150, T = 7.5. Under the default
    ("auto") a cold start (the generator's, no X0) runs the period continuation at once."""
    ring = build_ring(oscillator)
    costs, amplitudes, schedules = [], [], set()
    for seed in range(15):
        r = solve(oscillator, seed=seed, ring=ring)
        assert r.status is Status.CONVERGED, (seed, r.message)
        costs.append(r.cost)
        amplitudes.append(np.abs(r.means).max(axis=0))
        schedules.add(len(r.continuation_periods))
    assert schedules == {3}  # 12, 9.49, 7.5
    costs = np.array(costs)
    assert (costs.max() - costs.min()) / costs.min() < 1e-6
    # none is the collapsed fixed point (all nodes at the origin, cost T * q(0) = 28.9)
    assert np.all(np.array(amplitudes) > 1.0)
    assert costs.max() < 7.5 * oscillator.eval_cost(np.zeros((1, 2)))[0] / 2


def test_without_continuation_random_starts_collapse(oscillator):
    """Why the default falls back to the continuation: at T = 7.5 the collapsed fixed point is a
    local minimum that catches most random starts (periodic_ocp.solver.mean's docstring derives it)."""
    ring = build_ring(oscillator)
    collapsed = 0
    for seed in range(8):
        r = solve(oscillator, seed=seed, ring=ring, continuation="none", max_iter=300)
        collapsed += np.abs(r.means).max() < 0.1
    assert collapsed >= 4


def test_final_iterations_converge_quadratically(oscillator):
    iterates = []
    r = solve(oscillator, seed=3, callback=lambda info: iterates.append((info["stage"], info["X"])))
    last_stage = max(s for s, _ in iterates)
    X_final = r.means
    err = np.array([np.abs(X - X_final).max() for s, X in iterates if s == last_stage])
    err = err[err > 1e-11]  # below this the error is roundoff
    assert len(err) >= 3
    ratios = err[1:] / err[:-1] ** 2
    # quadratic: e_{k+1} <= C e_k^2 with a moderate C over the last steps, and superlinear
    assert np.all(ratios[-2:] < 50), (err, ratios)
    assert err[-1] / err[-2] < 0.05


def test_newton_and_ipopt_agree(oscillator):
    rn = solve(oscillator, seed=1)
    ri = solve(oscillator, seed=1, backend="ipopt")
    assert rn.converged and ri.converged, ri.message
    assert ri.cost == pytest.approx(rn.cost, rel=1e-8)
    # the phase along the cycle is free, so compare points, not indices: Ipopt's answer is a
    # stationary point of the Newton back end's objective (Newton barely moves from it)
    polish = solve(oscillator, X0=ri.means, continuation="none")
    assert polish.converged and polish.iterations <= 3
    assert np.abs(polish.means - ri.means).max() < 1e-5


@pytest.mark.parametrize("backend", ["newton", "ipopt"])
def test_exact_singular_noise_is_the_limit_of_the_floor(oscillator, backend):
    exact = solve(oscillator, seed=0, singular_noise="exact", backend=backend)
    assert exact.converged, exact.message
    assert exact.multipliers.shape == (150, 1)
    gaps = []
    for eps in (1e-2, 1e-4, 1e-6):
        r = solve(oscillator, seed=0, noise_floor=eps, backend=backend)
        assert r.converged
        gaps.append(abs(r.cost - exact.cost) / exact.cost)
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[2] < 1e-5


def test_gauss_newton_reaches_the_same_cycle(oscillator):
    exact = solve(oscillator, seed=2)
    gn = solve(oscillator, seed=2, hessian="gauss-newton", max_iter=500)
    assert gn.converged, gn.message
    assert gn.cost == pytest.approx(exact.cost, rel=1e-8)


def test_max_iterations_status_and_no_posterior(oscillator):
    r = solve(oscillator, seed=0, max_iter=3, continuation="none")
    assert r.status is Status.MAX_ITERATIONS and not r.converged
    assert r.iterations == 3 and len(r.history) == 3
    assert r.cov is None and r.gains_ring is None


def test_numerical_error_keeps_last_good_iterate(oscillator):
    """A NaN appearing mid-solve (injected into the third derivative evaluation) stops the loop
    cleanly with the last finite iterate."""
    ring = build_ring(oscillator)
    real = ring.derivatives
    calls = {"n": 0}

    def faulty(X, lam=None, period=None, **kw):
        calls["n"] += 1
        d = real(X, lam, period, **kw)
        if calls["n"] == 3:
            d.grad[0, 0] = np.nan
        return d

    ring.derivatives = faulty
    seen = []
    r = solve(oscillator, seed=0, ring=ring, continuation="none", callback=lambda i: seen.append(i["X"]))
    assert r.status is Status.NUMERICAL_ERROR and not r.converged
    assert np.all(np.isfinite(r.means))
    assert np.array_equal(r.means, seen[-1])


def test_nan_initial_guess_is_rejected(oscillator):
    from periodic_ocp.errors import InputError
    X0 = np.zeros((150, 2))
    X0[4, 1] = np.nan
    with pytest.raises(InputError) as err:
        solve(oscillator, X0=X0)
    assert err.value.field == "initial_guess" and "node 4" in str(err.value)


def test_line_search_failure_status(oscillator):
    r = solve(oscillator, seed=0, min_step=0.99, continuation="none")
    assert r.status is Status.LINE_SEARCH_FAILED and not r.converged


def test_general_problems_converge(rotor, coupled):
    for p in (rotor, coupled):
        r = solve(p, seed=0, continuation="none")
        assert r.converged, (p.name, r.message)
        assert r.cov.shape == (p.N, p.n, p.n)
        # the posterior blocks are symmetric positive definite
        assert np.allclose(r.cov, r.cov.transpose(0, 2, 1))
        assert np.all(np.linalg.eigvalsh(r.cov) > 0)


def test_rotor_exact_mode_with_state_dependent_noise():
    from conftest import rotor_problem
    p = rotor_problem(state_dependent_noise=True)
    exact = solve(p, seed=0, singular_noise="exact", continuation="none")
    floor = solve(p, seed=0, noise_floor=1e-7, continuation="none")
    assert exact.converged and floor.converged
    assert floor.cost == pytest.approx(exact.cost, rel=1e-4)


def test_ring_reuse_must_match(oscillator, rotor):
    from periodic_ocp.errors import InputError
    ring = build_ring(oscillator)
    with pytest.raises(InputError) as err:
        solve(rotor, ring=ring)
    assert err.value.field == "ring"
    with pytest.raises(InputError):
        solve(oscillator, ring=ring, hessian="gauss-newton")


def test_continuation_stages_schedules():
    from periodic_ocp.options import Options
    from periodic_ocp.solver.mean import continuation_stages
    T = 7.5
    floor = continuation_stages(T, Options(continuation="floor", floor_start=1e-1, noise_floor=1e-6))
    assert [t for t, _ in floor] == [T] * 6
    assert [e for _, e in floor] == pytest.approx([1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
    both = continuation_stages(T, Options(continuation="both", floor_start=1e-2))
    assert both[0] == (pytest.approx(1.6 * T), pytest.approx(1e-2)) and both[-1] == (T, 1e-6)
    assert all(e == pytest.approx(1e-2) for t, e in both if t > T)
    assert continuation_stages(T, Options(continuation="none")) == [(T, 1e-6)]


@pytest.mark.parametrize("mode", ["floor", "both"])
def test_floor_continuation_reaches_the_same_cycle(oscillator, mode):
    ref = solve(oscillator, seed=4)
    r = solve(oscillator, seed=4, continuation=mode)
    assert r.converged, r.message
    assert r.cost == pytest.approx(ref.cost, rel=1e-8)
    assert r.continuation_floors[-1] == 1e-6


def test_plan_options_apply_under_the_users_options(oscillator):
    from periodic_ocp.errors import InputError
    plan = SolvePlan(options={"continuation": "none", "max_iter": 2})
    r = solve(oscillator, seed=0, plan=plan)
    assert r.options["continuation"] == "none" and r.options["max_iter"] == 2 and not r.converged
    r = solve(oscillator, seed=0, plan=plan, max_iter=200, continuation="period")  # the user's keywords win
    assert r.converged and r.options["max_iter"] == 200
    r = solve(oscillator, seed=0, plan=plan, options={"max_iter": 200})  # a dict goes over the plan's
    assert r.options["continuation"] == "none" and r.options["max_iter"] == 200
    with pytest.raises(InputError) as err:
        SolvePlan(options={"max_iters": 3})
    assert err.value.field == "max_iters"


def test_solve_is_the_mean_stage_then_the_rest(oscillator):
    """solve = solve_mean (a frozen MeanStage) then result_from_mean, bit for bit; an unconverged
    continuation names its stage in the message."""
    from periodic_ocp.options import Options
    from periodic_ocp.solver.pipeline import result_from_mean, solve_mean
    options = Options()
    mean = solve_mean(oscillator, seed=0, options=options)
    assert mean.status is Status.CONVERGED and mean.X.shape == (oscillator.N, 2)
    assert mean.periods == tuple(T for T, _ in mean.stages) and mean.last_stage == len(mean.stages) - 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        mean.iterations = 0
    r, direct = result_from_mean(oscillator, options, mean), solve(oscillator, seed=0)
    assert r.iterations == direct.iterations and r.cost == direct.cost
    assert np.array_equal(r.cov, direct.cov) and np.array_equal(r.gains_riccati, direct.gains_riccati)
    short = solve_mean(oscillator, seed=0, options=Options(max_iter=2))
    assert short.status is Status.MAX_ITERATIONS and short.message.startswith(
        f"continuation stage {len(short.stages)} of {len(short.stages)} (period 7.5, floor 1e-06): ")


def test_solve_recipe_runs_the_stages_in_turn(oscillator):
    """Two stages: a coarse budget, then the default solve from its means; the user's final
    options reach the last stage only."""
    plan = SolvePlan(recipe=(RecipeStage("coarse", dict(max_iter=3, continuation="none"), required=False),
                             ("final", dict())))
    lines = []
    result, stages = solve_recipe(oscillator, plan, seed=0, final_options=dict(gtol=1e-8), log=lines.append)
    assert [s.label for s in stages] == ["coarse", "final"]
    assert stages[0].status is Status.MAX_ITERATIONS and stages[0].iterations == 3
    assert result.converged and result.options["gtol"] == 1e-8
    assert result.cost == pytest.approx(solve(oscillator, seed=0).cost, rel=1e-9)
    assert len(lines) == 2 and lines[0].startswith("stage 1/2 coarse")


def test_stage_reports_give_the_rows_of_todays_reports(oscillator):
    plan = SolvePlan(recipe=(RecipeStage("coarse", dict(max_iter=3, continuation="none"), required=False),
                             ("final", dict())))
    result, stages = solve_recipe(oscillator, plan, seed=0)
    rows = [s.to_dict() for s in stages]
    assert [list(row) for row in rows] == [["stage", "params", "status", "iterations", "cost", "solve_s",
                                            "build_s", "compile_s", "evaluation", "means"]] * 2
    assert rows[0]["status"] == "max_iterations" and rows[1]["status"] == "converged"
    assert rows[1]["cost"] == result.cost and rows[1]["means"] is result.means
    with pytest.raises(dataclasses.FrozenInstanceError):
        stages[0].cost = 0.0


def test_recipe_stage_with_params_solves_a_variant_then_the_problem(oscillator):
    """A homotopy stage: first the oscillator with another state cost (c_x = 3), then the
    problem itself from those means; the result is the problem's own cycle."""
    recipe = (("c_x = 3", dict(), dict(c_x=3.0)), ("c_x = 4", dict(continuation="none")))
    plan = dataclasses.replace(load_plan("oscillator"), recipe=recipe)
    result, stages = solve_recipe(oscillator, plan, seed=0)
    variant = solve(load_problem("oscillator", c_x=3.0), seed=0)
    assert stages[0].params == {"c_x": 3.0} and stages[1].params == {}
    assert stages[0].cost == pytest.approx(variant.cost, rel=1e-9)  # the first stage is the variant
    assert result.converged and result.problem_params["c_x"] == 4.0
    assert result.cost == pytest.approx(solve(oscillator, seed=0).cost, rel=1e-7)


def test_recipe_stops_at_a_warm_start_stage_that_blows_up(oscillator, monkeypatch):
    """Non-finite means in a warm-start stage end the recipe with that stage's failure as the result."""
    from periodic_ocp.solver import mean as mean_module
    from periodic_ocp.solver.outcome import MeanSolution

    def blow_up(ring, X, *args):
        return MeanSolution(Status.NUMERICAL_ERROR, np.full_like(X, np.nan), None, 1, (), "blew up")

    monkeypatch.setattr(mean_module, "solve_stage", blow_up)
    plan = SolvePlan(recipe=(("a", dict(continuation="none")), ("b", dict())))
    result, stages = solve_recipe(oscillator, plan, seed=0)
    assert len(stages) == 1 and stages[0].status is Status.NUMERICAL_ERROR
    assert result.status is Status.NUMERICAL_ERROR and not result.converged and "blew up" in result.message


def test_recipe_params_are_checked(oscillator):
    from periodic_ocp.errors import InputError
    with pytest.raises(InputError) as e:
        solve_recipe(oscillator, SolvePlan(recipe=(("a", dict(), dict(c_y=1.0)), ("b", dict())),
                                           factory=load_plan("oscillator").factory))
    assert e.value.field == "recipe" and "c_y" in str(e.value)
    with pytest.raises(InputError) as e:
        SolvePlan(recipe=(("a", dict()), ("b", dict(), dict(c_x=3.0))))
    assert e.value.field == "recipe" and "last stage" in str(e.value)
    with pytest.raises(InputError) as e:
        solve_recipe(oscillator, SolvePlan(recipe=(("a", dict(), dict(c_x=3.0)), ("b", dict()))))
    assert "factory" in str(e.value)


def test_bad_recipes_are_refused(oscillator):
    from periodic_ocp.errors import InputError
    with pytest.raises(InputError) as e:
        solve_recipe(oscillator, SolvePlan())
    assert e.value.field == "recipe"
    for bad in ((("x", dict(max_itr=3)),), (("x",),), ((3, dict()),)):
        with pytest.raises(InputError) as e:
            SolvePlan(recipe=bad)
        assert e.value.field == "recipe"


def test_a_recipe_starts_every_compile_before_its_first_stage(oscillator, tmp_path, monkeypatch):
    """On a first run the recipe's libraries compile side by side: the Ipopt ring's, the floor
    ring's and the gains' model's all begin in the background before stage 1 solves, and no
    stage compiles in the foreground."""
    import logging
    from periodic_ocp.ring.libraries import library_names
    plan = SolvePlan(recipe=(("ipopt", dict(backend="ipopt", singular_noise="exact", compile=True)),
                             ("newton", dict(continuation="none", compile=True))))
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    from periodic_ocp.ring import compiled_models as models
    monkeypatch.setattr(models, "LOADED_NODES", {})  # the gains' node libraries not loaded in this process
    events = []

    class Collect(logging.Handler):
        def emit(self, record):
            events.append(record.getMessage())

    logger, handler = logging.getLogger("periodic_ocp.codegen"), Collect(logging.INFO)
    level = logger.level
    logger.addHandler(handler), logger.setLevel(logging.INFO)
    try:
        result, stages = solve_recipe(oscillator, plan, seed=0, log=events.append)
    finally:
        logger.removeHandler(handler), logger.setLevel(level)
    assert result.converged and [s.status for s in stages] == [Status.CONVERGED, Status.CONVERGED]
    first_stage = next(i for i, e in enumerate(events) if e.startswith("stage 1/2"))
    ahead = [e.split()[1] for e in events[:first_stage] if e.startswith("compiling ") and e.endswith("background ...")]
    expected = ([name for name, _ in library_names(oscillator, oscillator.N, "exact", "exact", True)
                 + library_names(oscillator, oscillator.N, "exact", "floor", False)]
                + ["node_value", "node_first", "node_curvature", "node_cost_hessian"])  # the gains' model
    assert sorted(ahead) == sorted(expected)
    assert not [e for e in events if e.startswith("compiling ") and not e.endswith("background ...")]
    assert sum(e.startswith("compiled ") for e in events) == len(expected)


def test_a_recipe_stage_parameter_the_factory_does_not_take_is_refused_by_name():
    """A homotopy stage rebuilds the problem through the loader's check. Here the problem records
    a parameter (``note``) that its factory does not take: before, the factory's own TypeError
    escaped the API (the command line turned any "unexpected keyword" TypeError into exit 2,
    whatever raised it)."""
    import dataclasses

    from periodic_ocp.errors import InputError
    from periodic_ocp.problem.loading import load_factory
    from periodic_ocp.problem.plan import RecipeStage
    factory = load_factory("oscillator")
    problem = factory(c_x=4.0)
    problem = dataclasses.replace(problem, params={**problem.params, "note": "mine"})
    plan = SolvePlan(factory=factory, recipe=(RecipeStage("homotopy", params={"c_x": 3.0}), RecipeStage("final")))
    with pytest.raises(InputError, match="note") as err:
        solve_recipe(problem, plan, seed=0)
    assert err.value.field == "param" and "accepts: c_x, sigma2" in str(err.value)


def test_a_required_stage_at_its_iteration_limit_ends_the_recipe_and_is_named(oscillator):
    """Before, the recipe went on from the unconverged stage and its last stage's "converged" was
    the recipe's (a quadruped's first user saw a trot through the ground reported so)."""
    plan = SolvePlan(recipe=(("first", dict(max_iter=3, continuation="none")), ("final", dict())))
    lines = []
    result, stages = solve_recipe(oscillator, plan, seed=0, log=lines.append)
    assert [s.label for s in stages] == ["first"] and len(lines) == 1
    assert result.status is Status.MAX_ITERATIONS and not result.converged and result.cov is None
    assert result.message.startswith("stage 1/2 'first' ended max_iterations")
    assert "the recipe stopped there" in result.message
    # through a period continuation: the recipe's stage first, the continuation's named once inside
    plan = SolvePlan(recipe=(("first", dict(max_iter=3)), ("final", dict())))
    result, _ = solve_recipe(oscillator, plan, seed=0)
    assert result.message.startswith("stage 1/2 'first' ended max_iterations (continuation stage")
    assert result.message.count("continuation stage") == 1


def test_a_recipe_stage_says_whether_it_must_converge():
    with pytest.raises(InputError, match="required"):
        RecipeStage("first", required="yes")
