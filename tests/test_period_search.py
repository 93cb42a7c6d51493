"""A free period (periodic_ocp.studies.period_search): the search over T at fixed N, its refusals, the
CLI's --period free, and the record the result keeps."""

import json
import math

import numpy as np
import pytest
from conftest import bad_input, one_json, run_cli

from periodic_ocp import load_problem
from periodic_ocp.errors import InputError
from periodic_ocp.ring.measures import collapsed, rms_spread
from periodic_ocp.studies.period_search import coverings, free_period, validate_bounds
from periodic_ocp.results.result import RingResult
from periodic_ocp.simulation.simulate import simulate_result
from periodic_ocp import solve


@pytest.mark.parametrize("bounds", [(9.0, 6.0), (0.0, 9.0), (-1.0, 2.0), (6.0, float("inf")), (float("nan"), 9.0),
                                    (6.0,), "ab", None])
def test_bounds_must_be_0_lo_hi(bounds):
    with pytest.raises(InputError) as err:
        validate_bounds(bounds)
    assert err.value.field == "period_bounds"


def test_a_ring_that_goes_round_twice_and_one_that_collapsed_are_recognised():
    t = 2 * np.pi * np.arange(120) / 120
    once = np.column_stack([np.cos(t), 2 * np.sin(t)])
    twice = np.column_stack([np.cos(2 * t), 2 * np.sin(2 * t)])
    assert coverings(once) == 1 and coverings(twice) == 2 and coverings(np.column_stack([np.cos(3 * t), np.sin(3 * t)])) == 3
    assert not collapsed(once, rms_spread(once)) and collapsed(np.full((50, 2), 0.3))
    assert collapsed(0.3 + 1e-9 * once, rms_spread(once)) and not collapsed(0.3 + 1e-5 * once, rms_spread(once))


@pytest.fixture(scope="module")
def search():
    return free_period(load_problem("oscillator"), (6.0, 9.0), N=150, max_solves=9, coarse=4, rollouts=4, periods=10)


def test_the_search_finds_the_valley_within_its_budget(search):
    """The oscillator's closed-loop valley is at T = 7.5-7.75 (issue 21's scan at N = 150): the
    search lands there in at most 9 ring solves, and the period found beats both ends of the
    bracket in an independent closed-loop run (more rollouts, another seed)."""
    assert search.found and 7.2 <= search.period <= 8.2, search.to_dict()
    assert len(search.evaluations) <= 9
    best = min(e.criterion for e in search.evaluations)
    assert search.period == next(e.period for e in search.evaluations if e.criterion == best)
    assert search.result.converged and search.result.period == pytest.approx(search.period)
    problem = load_problem("oscillator")
    rates = {}
    for T in (6.3, search.period, 8.8):
        r = search.result if T == search.period else solve(problem, 150, T, X0=search.result.means)
        rates[T] = simulate_result(r, problem, "nearest", steps=3000, rollouts=8, seed=77, integrator="rk4",
                                   substeps=4).closed_loop_rate
    assert rates[search.period] < min(rates[6.3], rates[8.8]), rates
    # the criterion is what the docstring says: the nearest law's rate under RK4 at h / 4, the
    # common seed, 10 periods, the first left out
    again = simulate_result(search.result, problem, "nearest", steps=10 * 150, rollouts=4, seed=2024, burn_in=150,
                            integrator="rk4", substeps=4)
    assert again.closed_loop_rate == pytest.approx(best, rel=1e-12)
    record = search.to_dict()
    json.dumps(record)  # JSON-able (inf as Infinity, the file's metadata allows it)
    assert [e["period"] for e in record["evaluations"]] == [e.period for e in search.evaluations]


def test_a_search_with_no_cycle_says_so():
    """At T = 3.5-5.2 the oscillator's ring collapses onto the fixed point or does not converge:
    no period qualifies, and the search does not pretend one did."""
    s = free_period(load_problem("oscillator"), (3.5, 5.2), N=150, max_solves=4, coarse=4, rollouts=4, periods=5)
    assert not s.found and all(not np.isfinite(e.criterion) for e in s.evaluations)


def test_the_cli_chooses_the_period_and_the_file_keeps_the_search(tmp_path):
    out = tmp_path / "free.npz"
    # N = 100 (not the problem's 150): the command's path through the search, in two thirds of the time
    proc = run_cli("solve", "oscillator", "--period", "free", "--period-bounds", "6.5", "9", "--N", "100", "--json",
                   "--out", out, timeout=600)
    assert proc.returncode == 0, proc.stderr
    summary = one_json(proc)
    record = summary["period_search"]
    assert record["found"] and 7.0 < record["period"] < 8.5 and len(record["evaluations"]) <= 15
    loaded = RingResult.load(out)
    assert loaded.period == pytest.approx(record["period"]) and loaded.period_search["period"] == record["period"]
    assert len(loaded.period_search["evaluations"]) == len(record["evaluations"])
    assert all("criterion" in e and "closed_loop_rate" in e for e in loaded.period_search["evaluations"])


def test_simulate_refuses_a_file_whose_search_found_no_period(tmp_path):
    """At T = 3.5-5.2 no ring is a cycle (the search exits 1 and keeps its last ring, collapsed
    onto the fixed point): simulating that ring would report the fixed point's rate as the
    policy's; refused, saying that the search found nothing and where to search instead."""
    out = tmp_path / "none.npz"
    proc = run_cli("solve", "oscillator", "--period", "free", "--period-bounds", "3.5", "5.2", "--N", "40",
                   "--out", out)
    assert proc.returncode == 1 and out.exists(), proc.stderr
    loaded = RingResult.load(out)
    assert loaded.period_search["found"] is False
    bad_input(run_cli("simulate", out, "--steps", "200", "--rollouts", "2"), "file:", "found no period",
              "[3.5, 5.2]", "--period-bounds")


@pytest.mark.parametrize("args, fragments", [
    (["--period", "free", "--period-bounds", "9", "6"], ["--period-bounds", "0 < lo < hi"]),
    (["--period", "free", "--period-bounds", "0", "6"], ["--period-bounds", "0 < lo < hi"]),
    (["--period-bounds", "6", "9"], ["--period-bounds", "only with --period free"]),
    (["--period", "free", "--compile", "on"], ["--period", "not a runtime input"]),
    (["--period-criterion", "mean-cycle"], ["--period-criterion", "only with --period free"]),
])
def test_bad_free_period_requests_exit_2(tmp_path, args, fragments):
    bad_input(run_cli("solve", "oscillator", *args, "--out", tmp_path / "x.npz"), *fragments)
    assert not (tmp_path / "x.npz").exists()


def test_a_recipe_problem_refuses_a_free_period(tmp_path):
    bad_input(run_cli("solve", "walker", "--period", "free", "--out", tmp_path / "w.npz"), "--period", "staged recipe")


def test_solve_takes_period_free():
    problem = load_problem("oscillator")
    r = solve(problem, 100, "free", period_bounds=(7.0, 8.5))
    assert r.converged and r.period_search["found"] and r.period == pytest.approx(r.period_search["period"])
    assert 7.0 <= r.period <= 8.5 and len(r.period_search["evaluations"]) <= 15
    for kwargs, field in ((dict(period="fixed"), "period"), (dict(period=7.5, period_bounds=(6, 9)), "period_bounds"),
                          (dict(period="free", X0=np.zeros((150, 2))), "X0"),
                          (dict(period="free", period_bounds=(9, 6)), "period_bounds")):
        with pytest.raises(InputError) as err:
            solve(problem, 150, **kwargs)
        assert err.value.field == field


def test_the_search_is_drawn_with_a_scan_beside_it(search, tmp_path):
    from periodic_ocp.plotting import plot_period_search
    path = tmp_path / "search.png"
    fig = plot_period_search(search, path, scan=[(6.5, 2.4, 2.1), (8.5, float("inf"), 3.8)])
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("fixed periods" in t for t in labels) and any("T found" in t for t in labels)
    assert any("no cycle" in t for t in labels)  # the scan's period without a rate


def test_the_mean_cycle_criterion_finds_the_best_deterministic_period():
    """criterion="mean-cycle": the period whose ring's mean cycle has the least rate l / T, no
    simulation; on the rotating pendulum it beats fixed periods on both sides of it, solved
    independently, and the criterion of each period tried is l / T of that period's ring solved
    on its own from the generator (the cost over the period, not a field the search copied)."""
    problem = load_problem("pendulum_rotation")
    s = free_period(problem, (2.5, 6.0), criterion="mean-cycle")
    assert s.found and len(s.evaluations) <= 15
    assert s.criterion == "the mean cycle's cost rate l / T"
    for e in s.evaluations:
        assert e.fates == {} and e.closed_loop_rate == float("inf")  # nothing simulated
        if e.criterion == float("inf"):
            continue
        alone = solve(problem, period=e.period, seed=0)
        assert alone.converged and e.criterion == pytest.approx(alone.cost / e.period, rel=1e-8)
    picked = min(s.evaluations, key=lambda e: e.criterion)
    assert s.period == picked.period and picked.criterion == pytest.approx(s.result.cost / s.result.period, rel=1e-12)
    rates = {T: solve(problem, period=T, seed=0).mean_cycle_rate for T in (3.3, 3.5, 3.7, 4.0)}
    assert s.result.mean_cycle_rate < min(rates.values()), (s.period, rates)
    assert 3.5 < s.period < 3.7


def test_an_unknown_criterion_is_refused():
    with pytest.raises(InputError) as e:
        free_period(load_problem("oscillator"), (6.0, 9.0), criterion="evidence")
    assert e.value.field == "criterion" and "mean-cycle" in str(e.value)


def test_the_mean_cycle_criterion_disqualifies_rings_that_are_no_cycle():
    """On the oscillator in [4, 20] the ring goes round its cycle twice at T = 14.5, at a mean
    rate (1.82) below the single cycle's best (1.89), and collapses at 5.5: neither may win."""
    s = free_period(load_problem("oscillator"), (4.0, 20.0), N=150, criterion="mean-cycle")
    twice = [e for e in s.evaluations if "twice" in e.stage or "2 times" in e.stage]
    assert twice and all(e.criterion == np.inf for e in twice)
    assert s.found and 7.0 < s.period < 8.3, s.to_dict()


def test_the_cli_chooses_the_best_deterministic_period(tmp_path):
    proc = run_cli("solve", "pendulum_rotation", "--period", "free", "--period-criterion", "mean-cycle",
                   "--period-bounds", "2.5", "6", "--json", "--out", tmp_path / "p.npz", timeout=600)
    assert proc.returncode == 0, proc.stderr
    record = one_json(proc)["period_search"]
    assert record["criterion"] == "the mean cycle's cost rate l / T" and 3.5 < record["period"] < 3.7
    bad_input(run_cli("solve", "pendulum_rotation", "--period", "free", "--period-criterion", "evidence"),
              "--period-criterion", "closed-loop", "mean-cycle")


def test_the_api_refuses_a_free_period_with_compile_on():
    with pytest.raises(InputError) as e:
        free_period(load_problem("oscillator"), (6.0, 9.0), compile="on")
    assert e.value.field == "compile" and "runtime input" in str(e.value)


@pytest.mark.parametrize("budget", [1, 2, 3, 9])
def test_the_golden_section_closes_on_the_minimum_in_its_budget(budget):
    """On (x - 0.3)^2 over [0, 1]: exactly ``budget`` calls, the bracket shrinking by the golden
    ratio a call, so that the best point found is within 0.618^(budget - 1) of the minimum (a
    search that kept the wrong half would leave the bracket)."""
    from periodic_ocp.studies.search import GOLDEN, golden_section
    seen = []
    calls = golden_section(lambda x: seen.append(x) or (x - 0.3) ** 2, 0.0, 1.0, budget)
    assert [x for x, _ in calls] == seen and len(seen) == budget
    best = min(calls, key=lambda c: c[1])[0]
    assert abs(best - 0.3) <= GOLDEN ** (budget - 1) * 0.5 + 1e-12
    if budget == 9:
        assert abs(best - 0.3) < 0.01


def test_a_period_where_a_rollout_fell_does_not_qualify(oscillator):
    """A fall test that one or two of the eight seeded rollouts meet at every period tried (|v|
    above 2.39; each rollout's largest |v| lies 0.01 or more from it): those periods are rated
    inf, not on their survivors, and the search says it found none."""
    import dataclasses
    falls = dataclasses.replace(oscillator, fall_test=lambda X: np.abs(X[:, 1]) > 2.39)
    s = free_period(falls, (7.3, 7.7), N=150, max_solves=3, coarse=3, rollouts=8, periods=10)
    fell = [e for e in s.evaluations if e.fates.get("fallen", 0) > 0]
    assert fell and all(0 < e.fates["fallen"] < 8 and e.fates["diverged"] == 0 for e in fell)
    assert all(e.criterion == float("inf") and e.closed_loop_rate == float("inf") for e in fell)
    assert not s.found


def test_a_period_whose_law_runs_away_is_disqualified_and_says_so(search):
    """T = 6.0, the bracket's low end: a small cycle whose nearest law, under the model's noise,
    drove the states some 20 cycle sizes away with controls in the hundreds (the cycle's own are
    about 1): rated 661,206 with every rollout "ok" (a finite criterion). Now its rollouts leave
    the neighbourhood (spreads capped at the cycle's size) and it does not qualify, visibly."""
    (low,) = [e for e in search.evaluations if e.period == 6.0]
    assert low.status == "converged" and low.criterion == float("inf")
    assert low.fates["diverged"] > 0 and low.fates["ok"] < 4, low.fates
    assert all(math.isfinite(e.criterion) and e.criterion < 3.0 for e in search.evaluations if e.period > 6.5)
