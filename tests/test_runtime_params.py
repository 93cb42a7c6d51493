"""Runtime parameters (``Problem.runtime_params``): values that change without a rebuild.

A problem's Functions may take parameters theta as a second input; the ring and the discrete
model are built (and compiled) with theta as an input, so a problem at other values shares them.
Checked here: the fields at the values equal the problem with the values written in; a ring
rebound to other values equals a ring built for them; the in-process ring cache and the compiled
discrete model serve other values without building or compiling; bad input is refused by name.
"""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from periodic_ocp.solver import pipeline as solver
from periodic_ocp.ring.build import can_rebind, compile_seconds, gains_model, rebind
from periodic_ocp.ring.compiled_models import LOADED_NODES, compiled_model
from periodic_ocp.ring.build import ring_key
from periodic_ocp.ring.euler_model import discrete_model
from periodic_ocp.errors import InputError
from periodic_ocp.solver.ipopt import ipopt_solve
from periodic_ocp.options import Options
from periodic_ocp.problem.plan import SolvePlan
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.results.file_format import metadata_digest
from periodic_ocp.problem.problem import Problem, problem_from_expressions
from periodic_ocp.ring.likelihood import Ring


def oscillator(c_x=4.0, k=1 / 6, runtime=True, sigma=0.5):
    """The paper's oscillator with its cost weight c_x and cubic damping k as runtime
    parameters (``runtime=False``: the same problem with the values written in)."""
    x = ca.SX.sym("x", 2)
    theta = ca.SX.sym("theta", 2)
    cx, kk = (theta[0], theta[1]) if runtime else (c_x, k)
    drift = ca.vertcat(x[1], -kk * (x[0] ** 3 + x[1] ** 3))
    cost = cx * (1 - ca.exp(-(x[1] - 2) ** 2) - ca.exp(-(x[1] + 2) ** 2))
    extra = dict(theta=theta, runtime_params=dict(c_x=c_x, k=k)) if runtime else {}
    return problem_from_expressions("osc", x, drift, ca.DM([[0.0], [1.0]]), cost, sigma=sigma,
                                    state_names=("x1", "x2"), N=40, period=7.5, **extra)


def _cycle(N=40, period=7.5):
    phase = 2 * np.pi * np.arange(N) / N
    w = 2 * np.pi / period
    return np.column_stack([2 / w * np.sin(phase), 2 * np.cos(phase)])


def test_fields_are_the_functions_at_the_values():
    p, baked = oscillator(3.0, 0.2), oscillator(3.0, 0.2, runtime=False)
    x = np.array([0.3, -1.2])
    for field in ("drift", "noise", "cost"):
        assert getattr(p, field).n_in() == 1
        assert p.parametric(field).n_in() == 2
        np.testing.assert_allclose(np.asarray(ca.DM(getattr(p, field)(x))), np.asarray(ca.DM(getattr(baked, field)(x))),
                                   rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(np.asarray(ca.DM(p.parametric("cost")(x, [3.0, 0.2]))),
                               np.asarray(ca.DM(baked.cost(x))), rtol=1e-15)
    np.testing.assert_array_equal(p.theta, [3.0, 0.2])
    # a problem without runtime parameters: the parametric Functions take an empty theta
    assert baked.theta.shape == (0,)
    np.testing.assert_allclose(float(baked.parametric("cost")(x, ca.DM.zeros(0, 1))), float(baked.cost(x)))


def test_with_runtime_params_and_replace_keep_the_parametric_functions():
    p = oscillator()
    q = p.with_runtime_params(c_x=2.5)
    assert q.runtime_params == {"c_x": 2.5, "k": 1 / 6}
    assert all(q.parametric(f) is p.parametric(f) for f in ("drift", "noise", "cost"))
    x = np.array([0.1, 1.7])
    assert float(q.cost(x)) == pytest.approx(float(oscillator(2.5, runtime=False).cost(x)), rel=1e-15)
    assert float(p.cost(x)) == pytest.approx(float(oscillator(4.0, runtime=False).cost(x)), rel=1e-15)
    # dataclasses.replace carries them; replacing a Function itself takes the new one
    r = dataclasses.replace(p, sigma=0.7)
    assert r.parametric("cost") is p.parametric("cost") and r.runtime_params == p.runtime_params
    y = ca.SX.sym("y", 2)
    new_cost = ca.Function("cost", [y], [y[0] ** 2])
    s = dataclasses.replace(p, cost=new_cost)
    assert float(s.cost(x)) == pytest.approx(0.01) and float(s.parametric("cost")(x, [9.0, 9.0])) == pytest.approx(0.01)
    assert s.parametric("drift") is p.parametric("drift")


def test_bad_runtime_params_are_refused_by_name():
    x, theta = ca.SX.sym("x", 2), ca.SX.sym("theta", 1)
    drift, noise, cost = ca.vertcat(x[1], -x[0]), ca.DM([[0.0], [1.0]]), theta[0] * x[1] ** 2
    with pytest.raises(InputError, match="theta"):  # symbols without values, and values without symbols
        problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"))
    with pytest.raises(InputError, match="theta"):
        problem_from_expressions("p", x, drift, noise, x[1] ** 2, sigma=1.0, state_names=("a", "b"),
                                 runtime_params=dict(w=1.0))
    with pytest.raises(InputError, match=r"theta of shape \(1, 1\).*2 entries"):  # two values, one symbol
        problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"),
                                 runtime_params=dict(w=1.0, v=2.0))
    with pytest.raises(InputError, match=r"runtime_params\['w'\]"):
        problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"),
                                 runtime_params=dict(w=float("nan")))
    with pytest.raises(InputError, match="identifiers"):
        problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"),
                                 runtime_params={"a b": 1.0})
    with pytest.raises(InputError, match="noise.*may not depend"):
        problem_from_expressions("p", x, drift, ca.vertcat(0, theta[0]), cost, theta=theta, sigma=1.0,
                                 state_names=("a", "b"), runtime_params=dict(w=1.0))
    p = problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"),
                                 runtime_params=dict(w=1.0))
    with pytest.raises(InputError, match="unknown runtime parameters.*'speed'"):
        p.with_runtime_params(speed=2.0)
    with pytest.raises(InputError, match="field"):
        p.parametric("drift_x")


def test_runtime_param_bounds_refuse_values_the_model_cannot_take():
    x, theta = ca.SX.sym("x", 2), ca.SX.sym("theta", 2)
    drift, noise, cost = ca.vertcat(x[1], -theta[1] * x[0]), ca.DM([[0.0], [1.0]]), theta[0] * x[1] ** 2

    def make(values, bounds):
        return problem_from_expressions("p", x, drift, noise, cost, theta=theta, sigma=1.0, state_names=("a", "b"),
                                        runtime_params=values, runtime_param_bounds=bounds)

    p = make(dict(w=0.0, k=2.0), dict(k=(0, None), w=(-1, 1)))
    assert p.runtime_param_bounds == {"k": (0.0, None), "w": (-1.0, 1.0)}
    assert p.with_runtime_params(k=1e-9, w=0.99).runtime_params == {"w": 0.99, "k": 1e-9}
    for values, field, match in ((dict(k=0.0), "runtime_params['k']", "must be > 0"),  # open interval
                                 (dict(k=-3.0), "runtime_params['k']", "must be > 0"),
                                 (dict(w=1.0), "runtime_params['w']", "must be > -1 and < 1")):
        with pytest.raises(InputError, match=match) as e:
            p.with_runtime_params(**values)
        assert e.value.field == field
    assert p.with_runtime_params(w=0.5).runtime_param_bounds == p.runtime_param_bounds  # carried by replace
    for bounds, field, match in ((dict(v=(0, 1)), "runtime_param_bounds", "'v', which is not a runtime parameter"),
                                 (dict(k=0.0), "runtime_param_bounds['k']", "pair"),
                                 (dict(k=(2, 1)), "runtime_param_bounds['k']", "lo < hi"),
                                 (dict(k=(0, float("inf"))), "runtime_param_bounds['k']", "finite"),
                                 ([("k", (0, 1))], "runtime_param_bounds", "mapping")):
        with pytest.raises(InputError, match=match) as e:
            make(dict(w=0.0, k=0.5), bounds)
        assert e.value.field == field


@pytest.mark.parametrize("singular_noise", ["floor", "exact"])
def test_ring_at_the_values_equals_the_ring_with_them_written_in(singular_noise):
    X = _cycle() + 0.1 * np.random.default_rng(0).standard_normal((40, 2))
    lam = np.random.default_rng(1).standard_normal((40, 1))
    for c_x, k in ((4.0, 1 / 6), (2.0, 0.3)):
        a = Ring(oscillator(c_x, k), 40, 7.5, singular_noise=singular_noise)
        b = Ring(oscillator(c_x, k, runtime=False), 40, 7.5, singular_noise=singular_noise)
        da, db = a.derivatives(X, lam if a.exact_constraints else None), b.derivatives(X, lam if b.exact_constraints else None)
        assert da.value == pytest.approx(db.value, rel=1e-13)
        for name in ("grad", "diag", "sub"):
            np.testing.assert_allclose(getattr(da, name), getattr(db, name), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.constraints(X), b.constraints(X), atol=1e-14)
        np.testing.assert_allclose(a.residuals(X), b.residuals(X), atol=1e-14)


def test_rebound_ring_evaluates_at_the_new_values_and_leaves_the_old_ring_alone():
    p1 = oscillator(4.0, 1 / 6)
    p2 = p1.with_runtime_params(c_x=2.0, k=0.3)
    X = _cycle()
    ring1 = Ring(p1, 40, 7.5)
    before = ring1.derivatives(X).grad.copy()
    ring2 = rebind(ring1, p2)
    assert ring2.problem is p2 and ring2.core is ring1.core and ring2.compile_info == []
    fresh = Ring(p2, 40, 7.5)
    assert ring2.value(X) == pytest.approx(fresh.value(X), rel=1e-13)
    np.testing.assert_allclose(ring2.derivatives(X).diag, fresh.derivatives(X).diag, rtol=1e-12)
    np.testing.assert_allclose(ring1.derivatives(X).grad, before, rtol=1e-14)  # ring1 still at p1's values
    assert abs(ring2.value(X) - ring1.value(X)) > 10  # 46252 against 46221
    assert rebind(ring1, p1) is ring1
    # a problem built again by the same code: the same parametric Functions by provenance
    assert can_rebind(ring1, oscillator(1.0, 1.0))
    # more than the values differ: refused
    for other in (oscillator(sigma=0.6), oscillator(runtime=False), dataclasses.replace(p1, closure_c=np.array([1.0, 0.0]), winding={"x1": 1.0})):
        assert not can_rebind(ring1, other)
        with pytest.raises(InputError, match="ring"):
            rebind(ring1, other)


def test_solve_with_a_rebound_ring_equals_a_fresh_solve():
    p1 = oscillator(4.0, 1 / 6)
    p2 = p1.with_runtime_params(c_x=3.5)
    opts = dict(continuation="none", max_iter=100)
    ring = solver.build_ring(p1, options=opts)
    r_reused = solver.solve(p2, ring=ring, X0=_cycle(), **opts)
    r_fresh = solver.solve(p2, X0=_cycle(), **opts)
    assert r_reused.converged and r_fresh.converged
    assert r_reused.iterations == r_fresh.iterations
    np.testing.assert_allclose(r_reused.means, r_fresh.means, atol=1e-10)
    np.testing.assert_allclose(r_reused.cov, r_fresh.cov, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(r_reused.gains_riccati, r_fresh.gains_riccati, rtol=1e-7, atol=1e-10)
    # the other values give another cycle: the ring really evaluates p2
    r1 = solver.solve(p1, ring=ring, X0=_cycle(), **opts)
    assert r1.cost != pytest.approx(r_reused.cost, rel=1e-3)


def test_compiled_ring_and_discrete_model_are_shared_across_values(tmp_path, monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    p1 = oscillator(4.0, 1 / 6)
    p2 = oscillator(2.0, 0.25)  # built anew: the cache finds it by provenance
    opts = Options(compile=True, continuation="none", max_iter=100)
    ring1 = solver.build_ring(p1, options=opts)
    assert ring1.compile_info and ring1.compile_seconds > 0
    # the riccati gains' controlled model, compiled in the same build, is counted with it
    model = gains_model(ring1, ring1.period / ring1.N, opts)
    assert any("node_first" in info["path"] and info["compile_seconds"] > 0 for info in model.compile_info)
    assert compile_seconds(ring1) > ring1.compile_seconds
    libraries = sorted(tmp_path.glob("*.so"))
    ring2 = solver.build_ring(p2, options=opts)
    assert ring2.problem is p2 and ring2.core is ring1.core and compile_seconds(ring2) == 0
    assert sorted(tmp_path.glob("*.so")) == libraries  # nothing compiled for the other values
    X = _cycle()
    fresh = Ring(oscillator(2.0, 0.25, runtime=False), 40, 7.5)
    np.testing.assert_allclose(ring2.derivatives(X).diag, fresh.derivatives(X).diag, rtol=1e-12)
    # other options: another ring
    assert solver.build_ring(p2, options=opts.replace(noise_floor=1e-3)).core is not ring1.core
    # Ipopt on the rebound ring: the same as on a ring built for p2's values
    iopts = Options(backend="ipopt", singular_noise="exact", continuation="none", compile=True)
    sol2 = ipopt_solve(solver.build_ring(p2, options=iopts), _cycle(), iopts)
    sol_fresh = ipopt_solve(Ring(oscillator(2.0, 0.25, runtime=False), 40, 7.5, singular_noise="exact"),
                            _cycle(), iopts.replace(compile=False))
    assert sol2.status.value == sol_fresh.status.value == "converged"
    np.testing.assert_allclose(sol2.X, sol_fresh.X, atol=1e-7)
    # the compiled discrete model: built once, bound to each problem's values
    m1 = compiled_model(p1, 0.1)
    count = len(LOADED_NODES)
    m2 = compiled_model(p2, 0.1)
    assert len(LOADED_NODES) == count and m2.compile_info == ()
    ref = discrete_model(oscillator(2.0, 0.25, runtime=False), 0.1)
    x, u = np.array([0.4, -0.9]), np.array([0.3])
    for got, want in zip(m2.step_derivatives(x, u), ref.step_derivatives(x, u)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=1e-14)
    lam = np.array([0.7, -1.1])
    for got, want in zip(m2.step_curvature(x, u, lam), ref.step_curvature(x, u, lam)):
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-13, atol=1e-14)
    assert float(m1.step_value(x, u)[1]) != pytest.approx(float(m2.step_value(x, u)[1]), rel=1e-3)


def test_walker_speed_is_a_runtime_parameter(walker_problem):
    from periodic_ocp.problems import walker
    p, q = walker_problem, walker.make_problem(speed=2.1)
    assert p.runtime_params == {"speed": 2.0, "contact_s": 0.3} and q.params["speed"] == 2.1
    opts = solver.resolve_options(None, walker.solve_plan())
    # one compiled ring for every speed
    assert ring_key(p, 80, 1.0, opts) == ring_key(q, 80, 1.0, opts)
    assert ring_key(p, 80, 1.0, opts) != ring_key(walker.make_problem(gain=21.0), 80, 1.0, opts)
    X = p.make_initial_guess(80, 1.0)
    r = p.with_runtime_params(speed=2.1)
    assert r.params["speed"] == 2.1
    np.testing.assert_allclose(r.eval_cost(X[:5]), q.eval_cost(X[:5]), rtol=1e-14)
    assert not np.allclose(p.eval_cost(X[:5]), q.eval_cost(X[:5]))
    assert isinstance(r, Problem)


def test_results_record_the_runtime_params_and_old_files_still_load(tmp_path):
    import json

    from periodic_ocp.errors import ResultFileError
    from periodic_ocp.results.result import RingResult
    p = oscillator(3.5, 0.2)
    r = solver.solve(p, X0=_cycle(), continuation="none", max_iter=100)
    assert r.converged and r.runtime_params == {"c_x": 3.5, "k": 0.2}
    path = r.save(tmp_path / "r.npz")
    assert RingResult.load(path).runtime_params == {"c_x": 3.5, "k": 0.2}
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata"]))
    for value, ok in ((None, True), ({"c_x": "fast"}, False), ([1.0], False)):
        m = dict(meta)
        if value is None:
            del m["runtime_params"]  # a file from before runtime parameters
        else:
            m["runtime_params"] = value
        m["metadata_sha256"] = metadata_digest(m)  # resealed: the check of the field must refuse it
        out = tmp_path / "edited.npz"
        with open(out, "wb") as fh:
            np.savez(fh, **dict(arrays, metadata=np.array(json.dumps(m))))
        if ok:
            assert RingResult.load(out).runtime_params == {}
        else:
            with pytest.raises(ResultFileError, match="runtime_params"):
                RingResult.load(out)


def test_recipe_stages_on_factory_variants_keep_the_runtime_values():
    # the factory does not record c_x in params: a stage variant must still be at the problem's value
    p = dataclasses.replace(oscillator(4.0), params=dict(sigma=0.5)).with_runtime_params(c_x=3.0)
    opts = dict(continuation="none", max_iter=100)
    plan = SolvePlan(recipe=(("sigma 0.6", opts, dict(sigma=0.6)), ("sigma 0.5", opts)), factory=oscillator)
    _, stages = solve_recipe(p, plan, X0=_cycle())
    direct = solver.solve(oscillator(3.0, sigma=0.6, runtime=False), X0=_cycle(), **opts)
    assert stages[0].cost == pytest.approx(direct.cost, rel=1e-10)
    assert stages[0].cost != pytest.approx(solver.solve(oscillator(4.0, sigma=0.6), X0=_cycle(), **opts).cost,
                                              rel=1e-4)


def test_recipe_stage_in_a_runtime_parameter_needs_no_factory():
    p = oscillator(3.0)  # no factory
    opts = dict(continuation="none", max_iter=100)
    recipe = (("c_x 2", opts, dict(c_x=2.0)), ("c_x 3", opts))
    result, stages = solve_recipe(p, SolvePlan(recipe=recipe), X0=_cycle())
    assert result.converged and result.runtime_params == {"c_x": 3.0, "k": 1 / 6}
    direct = solver.solve(oscillator(2.0, runtime=False), X0=_cycle(), **opts)
    assert stages[0].cost == pytest.approx(direct.cost, rel=1e-10)
    np.testing.assert_allclose(result.means, solver.solve(p, X0=stages[0].means, **opts).means, atol=1e-9)
    with pytest.raises(InputError, match=r"unknown problem params \['speed'\].*'c_x', 'k'"):
        SolvePlan(recipe=(("v", opts, dict(speed=1.0)), ("last", opts))).check_for(p)
    with pytest.raises(InputError, match="factory"):  # a factory parameter needs the factory
        SolvePlan(recipe=(("s", opts, dict(sigma=0.6)), ("last", opts))).check_for(
            dataclasses.replace(p, params=dict(sigma=0.5)))
