"""A result says when its cycle is not one the system can run (issue 31, a recipe that knows when
it failed): a converged ring that the problem's own fall test calls fallen is
``infeasible_cycle``, not converged, and the command line exits 1."""

import numpy as np
import pytest

from conftest import one_json, problem_file, run_cli, user_oscillator_module

from periodic_ocp import load_problem, solve
from periodic_ocp.results.status import Status

# the paper's oscillator with a "fall test" that its cycle (x2 swinging to about +-2.3) fails:
# a stand-in for a gait through the ground, at the cost of a one-second solve
GUARDED = user_oscillator_module(
    "limit: float = 1.5", ", params=dict(limit=limit), fall_test=lambda X: np.abs(np.atleast_2d(X)[:, 1]) > limit")


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    return problem_file(tmp_path_factory, "guarded", GUARDED)


def test_a_cycle_its_own_fall_test_calls_fallen_is_not_converged(guarded):
    """Before: status converged, with a posterior and gains, on a cycle that falls at 40 nodes."""
    result = solve(load_problem(str(guarded)), seed=0)
    assert result.status is Status.INFEASIBLE_CYCLE and not result.converged
    assert result.cov is None and result.gains_riccati is None
    fallen = int(np.sum(np.abs(result.means[:, 1]) > 1.5))
    assert 0 < fallen < 150
    assert f"fails the problem's own fall test at {fallen} of 150 nodes" in result.message


def test_the_cli_exits_1_on_an_infeasible_cycle_and_0_when_the_cycle_passes(guarded, tmp_path):
    proc = run_cli("solve", guarded, "--out", tmp_path / "g.npz", "--json")
    assert proc.returncode == 1, proc.stderr
    assert one_json(proc)["status"] == "infeasible_cycle"
    ok = run_cli("solve", guarded, "--param", "limit=3.0", "--json")  # the same cycle passes a looser test
    assert ok.returncode == 0 and one_json(ok)["status"] == "converged", ok.stderr


# no arguments, and params that describe the model, as a legged spec module's build() gives
SPEC_LIKE = user_oscillator_module("", ", params=dict(name='my_robot', speed=0.4)")


def test_a_factory_without_arguments_round_trips_through_simulate_and_plot(tmp_path):
    """A spec module's ``make_problem()`` takes no arguments, while its problem records the spec's
    fields as params. Before, ``simulate --problem`` called it with them: "param: got an
    unexpected keyword argument 'name'; the factory ... accepts: none"."""
    path = tmp_path / "my_robot.py"
    path.write_text(SPEC_LIKE)
    out = tmp_path / "r.npz"
    assert run_cli("solve", path, "--out", out).returncode == 0
    sim = run_cli("simulate", out, "--problem", path, "--steps", 300, "--rollouts", 2)
    assert sim.returncode == 0, sim.stderr
    figs = run_cli("plot", out, "--problem", path, "--out-dir", tmp_path / "figs")
    assert figs.returncode == 0, figs.stderr
    assert sorted(p.name for p in (tmp_path / "figs").iterdir())


def test_simulate_scales_the_noise_and_states_it_in_the_controls_units(tmp_path, oscillator_result):
    """``--noise-scale`` (issue 31: the Python API had it, the command line did not): 0 is the
    deterministic closed loop, every rollout the same; the output gives the noise as a standard
    deviation per control channel and step, S sigma / sqrt(h) (oscillator: sigma 0.5, h 0.05)."""
    from conftest import bad_input
    out = tmp_path / "o.npz"
    oscillator_result.save(out)
    quiet = one_json(run_cli("simulate", out, "--steps", 400, "--rollouts", 3, "--noise-scale", 0, "--json"))
    assert quiet["noise_scale"] == 0 and quiet["noise_control_sd"] == 0
    assert quiet["closed_loop_stderr"] == 0  # three identical rollouts
    half = run_cli("simulate", out, "--steps", 400, "--rollouts", 3, "--noise-scale", 0.5)
    assert half.returncode == 0, half.stderr
    assert "noise: 0.5 x the model's (sigma 0.5), a disturbance of standard deviation 1.118" in half.stdout
    assert one_json(run_cli("simulate", out, "--steps", 400, "--rollouts", 3, "--noise-scale", 0.5, "--json"))[
        "noise_control_sd"] == pytest.approx(0.5 * 0.5 / np.sqrt(0.05), rel=1e-12)
    for bad in ("-1", "nan", "inf"):
        bad_input(run_cli("simulate", out, "--noise-scale", bad), "--noise-scale", ">= 0")


def test_the_walkers_gait_sunk_through_the_ground_is_an_infeasible_cycle(walker_problem):
    """The walker's converged gait (``notebooks/data/walker_kkt_means.npz``) passes its own fall
    test; the same cycle with the base 0.4 deep (10 % of the leg) fails it at every node, and a
    mean stage that converged there is ``infeasible_cycle`` with no posterior (a soft contact
    makes such a ring a cheap minimum from a bad start)."""
    import time
    from pathlib import Path

    from periodic_ocp.options import Options
    from periodic_ocp.solver.mean import MeanStage
    from periodic_ocp.solver.outcome import MeanSolution
    from periodic_ocp.solver.pipeline import build_ring, result_from_mean
    path = Path(__file__).resolve().parent.parent / "notebooks" / "data" / "walker_kkt_means.npz"
    with np.load(path) as data:
        gait = data["means"]
    assert not walker_problem.fall_test(gait).any()
    sunk = gait.copy()
    sunk[:, 0] -= 0.4  # the base height
    options = Options(compile="off")
    t0 = time.perf_counter()
    ring = build_ring(walker_problem, options=options)
    mean = MeanStage(ring=ring, solution=MeanSolution(Status.CONVERGED, sunk, None, 0, (), "converged"),
                     N=ring.N, period=ring.period, stages=((ring.period, 1e-6),), last_stage=0, iterations=0,
                     history=(), build_seconds=time.perf_counter() - t0, solve_seconds=0.0)
    result = result_from_mean(walker_problem, options, mean)
    assert result.status is Status.INFEASIBLE_CYCLE and result.cov is None
    assert "fall test at 80 of 80 nodes" in result.message


def test_solve_prints_a_problems_own_measures_of_its_cycle(tmp_path_factory):
    """``Problem.metrics`` reaches the command line: its record in the JSON as ``gait``, its
    summary in the text (here a stand-in whose record has the speed only)."""
    from periodic_ocp import InputError
    path = problem_file(tmp_path_factory, "measured", user_oscillator_module(
        "", ", metrics=lambda problem, X, T: dict(com_speed_mean=float(np.ptp(X[:, 0]) / T))"))
    payload = one_json(run_cli("solve", path, "--json"))
    assert payload["status"] == "converged" and payload["gait"]["com_speed_mean"] > 0
    text = run_cli("solve", path).stdout
    assert f"speed {payload['gait']['com_speed_mean']:.4g}" in text and "gait (" in text
    with pytest.raises(InputError, match="metrics"):
        import dataclasses
        dataclasses.replace(load_problem(str(path)), metrics=3)
