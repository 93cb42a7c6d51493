"""Rollouts sharded over Dask workers (:mod:`periodic_ocp.studies.rollout_batches`) on a real
two-worker LocalCluster: the same numbers, to the last digit, as one run of every rollout in
one process, however the shards are cut; a resumed simulation recomputes no finished shard; the
command line's ``--workers`` prints the one run's numbers and refuses what shards cannot do.
"""

import json

import numpy as np
import pytest
from distributed import Client, LocalCluster

from conftest import run_cli
from periodic_ocp import load_plan, load_problem, simulate_result, solve
from periodic_ocp.cluster.store import study_progress
from periodic_ocp.studies.rollout_batches import simulate_rollouts


@pytest.fixture(scope="module")
def oscillator():
    problem = load_problem("oscillator")
    return problem, solve(problem, seed=0, plan=load_plan("oscillator"))


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as c, Client(c):
        yield c.scheduler_address


def _same(a, b) -> None:
    """Two Rollouts agree to the last digit in every per-rollout number and every rate."""
    for field in ("per_rollout", "state_per_rollout", "fate", "fate_step", "diverged_why"):
        assert np.array_equal(getattr(a, field), getattr(b, field)), field
    assert np.array_equal(a.fate_stride, b.fate_stride, equal_nan=True)
    for field in ("closed_loop_rate", "closed_loop_stderr", "state_cost_rate", "control_cost_rate"):
        assert getattr(a, field) == getattr(b, field), field
    assert a.rotation_rate == b.rotation_rate


@pytest.mark.parametrize("policy, steps, settings", [
    ("nearest", 300, dict(integrator="rk4", substeps=4)),
    # a tight neighbourhood: some rollouts leave it and are "diverged" at their own steps
    ("clock", 800, dict(neighbourhood=0.5, neighbourhood_steps=3)),
    ("receding", 12, dict(policy_options=dict(horizon=8, iterations=2))),
])
def test_sharded_rollouts_are_one_runs_numbers_to_the_last_digit(oscillator, cluster, policy, steps, settings):
    problem, result = oscillator
    one = simulate_result(result, problem, policy, steps=steps, rollouts=12, seed=5, **settings)
    for shard in (5, 1):
        study = simulate_rollouts(result, problem, policy, rollouts=12, shard=shard, steps=steps, seed=5,
                                  scheduler=cluster, progress=False, **settings)
        assert study.engine == "cluster" and len(study.rows) == -(-12 // shard)
        _same(study.extra["rollouts"], one)
    if "neighbourhood" in settings:
        assert 0 < np.sum(one.fate == "diverged") < 12  # the case that breaks: ends at different steps


def test_a_resumed_simulation_recomputes_no_finished_shard(oscillator, tmp_path):
    problem, result = oscillator
    out = tmp_path / "sim"
    whole = simulate_rollouts(result, problem, "nearest", rollouts=20, shard=5, steps=800, seed=1, out=out,
                              progress=False)
    assert study_progress(out) == dict(tasks=4, computed=4, reused=0)
    for key in ("rollouts0000005", "rollouts0000015"):  # as a stop would leave it: those shards not done
        (out / "tasks" / f"{key}.json").unlink()
    again = simulate_rollouts(result, problem, "nearest", rollouts=20, shard=5, steps=800, seed=1, out=out,
                              resume=True, progress=False)
    assert (again.computed, again.reused) == (2, 2)
    _same(again.extra["rollouts"], whole.extra["rollouts"])
    other = pytest.raises(Exception, simulate_rollouts, result, problem, "nearest", rollouts=20, shard=4, steps=800,
                          seed=1, out=out, resume=True, progress=False)
    assert "shard" in str(other.value)


def test_the_command_lines_workers_print_the_one_runs_numbers(oscillator, tmp_path):
    _, result = oscillator
    path = result.save(tmp_path / "osc.npz")
    plain = run_cli("simulate", path, "--steps", "1000", "--rollouts", "8", "--json")
    sharded = run_cli("simulate", path, "--steps", "1000", "--rollouts", "8", "--workers", "2", "--json",
                      "--out", tmp_path / "study")
    assert plain.returncode == 0 and sharded.returncode == 0, sharded.stderr
    a, b = json.loads(plain.stdout), json.loads(sharded.stdout)
    assert a["closed_loop_rate"] == b["closed_loop_rate"] and a["fates"] == b["fates"]
    assert b["study"]["shards"] == 2 and b["study"]["workers"] == 2
    refused = run_cli("simulate", path, "--workers", "2", "--states", tmp_path / "s.npy")
    assert refused.returncode == 2 and "--states" in refused.stderr
    lonely = run_cli("simulate", path, "--resume")
    assert lonely.returncode == 2 and "--resume" in lonely.stderr
