"""Tests of periodic_ocp.options.Options and the continuation schedule of the solver."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from periodic_ocp import load_problem
from periodic_ocp.errors import InputError
from periodic_ocp.solver.mean import continuation_periods
from periodic_ocp.options import Options
from periodic_ocp.solver.pipeline import solve


def raises_field(expected, fn, *args, **kwargs):
    with pytest.raises(InputError) as info:
        fn(*args, **kwargs)
    assert info.value.field == expected, f"field {info.value.field!r} != {expected!r}: {info.value}"
    return info.value


@pytest.fixture(scope="module")
def osc():
    return load_problem("oscillator")


# ---- defaults --------------------------------------------------------------------------------
def test_defaults_valid():
    o = Options()
    assert (o.backend, o.hessian, o.singular_noise, o.gains, o.continuation) == (
        "newton", "exact", "floor", "chain", "auto")
    assert o.max_iter == 200 and o.chain_periods == 5
    assert o.continuation_start == 1.6 and o.continuation_ratio == 1.3 and o.collapse_tol == 1e-3
    assert o.ipopt == {}
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.max_iter = 3


def test_to_dict_round_trip():
    o = Options(max_iter=17, gtol=1e-5, backend="ipopt", ipopt={"print_level": 0, "linear_solver": "mumps"})
    d = o.to_dict()
    assert d["max_iter"] == 17 and d["ipopt"] == {"print_level": 0, "linear_solver": "mumps"}
    assert Options.from_mapping(d) == o
    assert set(d) == {f.name for f in dataclasses.fields(Options)}


def test_replace_revalidates():
    o = Options()
    assert o.replace(max_iter=3).max_iter == 3
    assert o.max_iter == 200
    raises_field("max_iter", o.replace, max_iter=0)
    raises_field("max_iters", o.replace, max_iters=3)


def test_valid_alternatives_accepted():
    o = Options(backend="ipopt", singular_noise="exact", gains="ring", continuation="none",
                max_iter=np.int64(7), chain_periods=7, continuation_start=1.0, continuation_ratio=1.01,
                ipopt={"tol": 1e-8})
    assert o.max_iter == 7 and type(o.max_iter) is int
    assert Options(hessian="gauss-newton").hessian == "gauss-newton"


# ---- invalid values --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["backend", "hessian", "singular_noise", "gains", "continuation"])
@pytest.mark.parametrize("value", ["bogus", "", None, "Newton "])
def test_unknown_choice(name, value):
    err = raises_field(name, Options, **{name: value})
    assert "must be one of" in str(err)


@pytest.mark.parametrize("name", ["noise_floor", "gtol", "xtol", "ridge", "min_step", "reg_min"])
@pytest.mark.parametrize("value", [0, 0.0, -1e-8, float("nan"), float("inf"), "abc"])
def test_positive_floats(name, value):
    raises_field(name, Options, **{name: value})


@pytest.mark.parametrize("value", [0.5, 0.7, 1.0, 0.0, -0.1, float("nan")])
def test_armijo(value):
    raises_field("armijo", Options, armijo=value)


def test_armijo_valid_below_half():
    assert Options(armijo=0.49).armijo == 0.49


@pytest.mark.parametrize("reg_min, reg_max", [(1.0, 1.0), (2.0, 1.0), (1e10, 1e-8)])
def test_reg_min_below_reg_max(reg_min, reg_max):
    err = raises_field("reg_min", Options, reg_min=reg_min, reg_max=reg_max)
    assert "reg_max" in str(err)


@pytest.mark.parametrize("value", [0, -3, 2.0, 5.5, "10", True, None])
def test_max_iter(value):
    raises_field("max_iter", Options, max_iter=value)


@pytest.mark.parametrize("value", [4, 6, 1, 2, -1, 3.0, True, 1003, 10 ** 9 + 1])
def test_chain_periods(value):
    raises_field("chain_periods", Options, chain_periods=value)


@pytest.mark.parametrize("value", [0.99, 0.5, 0, -1, float("nan")])
def test_continuation_start(value):
    raises_field("continuation_start", Options, continuation_start=value)


@pytest.mark.parametrize("value", [1.0, 0.9, 0, float("inf")])
def test_continuation_ratio(value):
    raises_field("continuation_ratio", Options, continuation_ratio=value)


@pytest.mark.parametrize("value", [[("tol", 1e-8)], "tol=1e-8", 3])
def test_ipopt_not_mapping(value):
    raises_field("ipopt", Options, ipopt=value)


@pytest.mark.parametrize("value", [{"print_level": True}, {"tol": None}, {"tol": [1e-8]}, {1: 2}])
def test_ipopt_bad_entry(value):
    raises_field("ipopt", Options, ipopt=value)


def test_ipopt_with_gauss_newton_is_an_option():
    """Ipopt takes the ring's Gauss-Newton Hessian (tests/test_ipopt.py checks it reaches Ipopt)."""
    assert Options(backend="ipopt", hessian="gauss-newton").hessian == "gauss-newton"


# ---- unknown names ---------------------------------------------------------------------------
def test_from_mapping_misspelled_suggests():
    err = raises_field("max_iters", Options.from_mapping, {"max_iters": 5})
    assert "did you mean 'max_iter'" in str(err)
    err = raises_field("zzqqxx", Options.from_mapping, {"zzqqxx": 5})
    assert "valid options" in str(err) and "max_iter" in str(err)


def test_from_mapping_overrides_win():
    o = Options.from_mapping({"max_iter": 5, "gtol": 1e-3}, max_iter=9)
    assert (o.max_iter, o.gtol) == (9, 1e-3)


def test_solve_misspelled_keyword(osc):
    err = raises_field("maxiter", solve, osc, N=30, maxiter=3)
    assert "max_iter" in str(err)
    err = raises_field("max_iters", solve, osc, N=30, options={"max_iters": 3})
    assert "max_iter" in str(err)
    raises_field("maxiter", solve, osc, N=30, options=Options(), maxiter=3)
    raises_field("options", solve, osc, N=30, options=42)
    raises_field("max_iter", solve, osc, N=30, max_iter=0)


def test_solve_options_reach_result(osc):
    r = solve(osc, N=30, seed=0, max_iter=2, continuation="none", gtol=1e-3)
    assert r.options["max_iter"] == 2 and r.options["gtol"] == 1e-3 and r.options["continuation"] == "none"
    assert r.iterations <= 2
    assert r.continuation_periods == (7.5,)
    assert all(h["stage"] == 0 and h["period"] == 7.5 for h in r.history)


# ---- continuation schedule -------------------------------------------------------------------
@pytest.mark.parametrize("period", [7.5, 1.0, 0.3, 123.0])
@pytest.mark.parametrize("start, ratio", [(1.6, 1.3), (2.0, 1.5), (1.3, 1.3), (1.69, 1.3), (3.0, 1.1),
                                          (1.05, 2.0), (10.0, 1.2)])
def test_continuation_periods_schedule(period, start, ratio):
    ps = continuation_periods(period, Options(continuation="period", continuation_start=start, continuation_ratio=ratio))
    assert all(isinstance(t, float) for t in ps)
    assert ps[-1] == period
    assert ps[0] == pytest.approx(start * period, rel=1e-12)
    assert len(ps) >= 2
    steps = [a / b for a, b in zip(ps, ps[1:])]
    assert all(s > 1 for s in steps)  # strictly decreasing towards the target
    assert max(steps) <= ratio * (1 + 1e-12)
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)  # geometric
    # and not more stages than the ratio bound needs
    assert len(ps) - 1 == math.ceil(math.log(start) / math.log(ratio) - 1e-9)


def test_continuation_default_schedule():
    """The default ("auto") first runs the plain solve; its fallback is the "period" schedule."""
    assert continuation_periods(7.5, Options()) == [7.5]
    assert continuation_periods(7.5, Options(continuation="period")) == pytest.approx(
        [12.0, 12.0 / 1.6 ** 0.5, 7.5], rel=1e-12)


@pytest.mark.parametrize("value", [0, -1e-3, 1.0, 2.0, float("nan"), "x", True])
def test_collapse_tol(value):
    raises_field("collapse_tol", Options, collapse_tol=value)


def test_continuation_none_and_start_one_give_one_stage():
    assert continuation_periods(7.5, Options(continuation="none")) == [7.5]
    assert continuation_periods(7.5, Options(continuation="none", continuation_start=3.0)) == [7.5]
    assert continuation_periods(2.0, Options(continuation="period", continuation_start=1.0)) == [2.0]


def test_keyword_constructor_suggests_the_closest_name():
    err = raises_field("backnd", Options, backnd="ipopt")
    assert "did you mean 'backend'?" in str(err)
    err = raises_field("foo", Options, foo=1)
    assert "unknown option" in str(err) and "max_iter" in str(err)
    assert Options(max_iter=7).max_iter == 7 and dataclasses.replace(Options(), gtol=1e-5).gtol == 1e-5
