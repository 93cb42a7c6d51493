"""Rollouts cut into shards: every rollout's noise from its own seeded stream
(periodic_ocp.simulation.noise), so that shards run apart (``first_rollout``) and combined
(``combine_rollouts``) are one run of all the rollouts, to the last bit."""

import dataclasses
import json

import numpy as np
import pytest

from conftest import ou_problem, zero_policy
from periodic_ocp import load_problem
from periodic_ocp.errors import InputError
from periodic_ocp.simulation.noise import RolloutNoise, rollout_stream
from periodic_ocp.simulation.rollouts import Rollouts, combine_rollouts
from periodic_ocp.simulation.simulate import simulate, simulate_result
from periodic_ocp.solver.pipeline import solve

# more than 8 rollouts that run on: numpy's mean sums 8 or more numbers pairwise, in another order
# than a weighted mean of the shards' own means would (which the combination must not be)
R = 16
CUTS = ([(0, 3), (3, R)], [(i, i + 1) for i in range(R)])  # two ways to cut the R rollouts into shards
INTEGRATORS = (("euler", 1), ("rk4", 4))
PER_ROLLOUT = ("per_rollout", "state_per_rollout", "fate", "fate_step", "fate_stride", "fallen", "diverged",
               "diverged_why")
RATES = ("closed_loop_rate", "closed_loop_stderr", "state_cost_rate", "control_cost_rate")


@pytest.fixture(scope="module")
def oscillator_ring():
    problem = load_problem("oscillator")
    result = solve(problem, seed=0)
    assert result.converged, result.message
    # a fall test just past the cycle's largest x (2.54) and a tight neighbourhood (run with
    # neighbourhood=0.35, 3 steps): under the noise some rollouts fall, some diverge, some run on
    return dataclasses.replace(problem, fall_test=lambda X: X[:, 0] > 2.6), result


@pytest.fixture(scope="module")
def pendulum_ring():
    problem = load_problem("pendulum_rotation")
    result = solve(problem, seed=0)
    assert result.converged, result.message
    return problem, result


def bits(x) -> tuple:
    """An array's or a float's dtype and bytes: equal exactly when bitwise equal (nan included)."""
    a = np.ascontiguousarray(np.asarray(x))
    return a.dtype.str, a.shape, a.tobytes()


def assert_bitwise(one: Rollouts, combined: Rollouts) -> None:
    for field in PER_ROLLOUT:
        a, b = getattr(one, field), getattr(combined, field)
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), field
        assert bits(a) == bits(b), field
    for field in RATES:
        a, b = getattr(one, field), getattr(combined, field)
        assert a == b or (np.isnan(a) and np.isnan(b)), (field, a, b)
        assert bits(a) == bits(b), field
    assert one.rotation_rate.keys() == combined.rotation_rate.keys()
    for name in one.rotation_rate:
        assert bits(one.rotation_rate[name]) == bits(combined.rotation_rate[name]), name
        assert bits(one.rotation_per_rollout[name]) == bits(combined.rotation_per_rollout[name]), name
    assert (combined.rollouts, combined.first_rollout, combined.seed) == (one.rollouts, one.first_rollout, one.seed)
    if one.states is not None:
        assert np.array_equal(one.states, combined.states) and bits(one.states) == bits(combined.states)


def assert_reduced(one: Rollouts) -> None:
    """The one run's rates are its per-rollout quantities reduced over the ``"ok"`` rollouts."""
    ok = one.fate == "ok"
    per = one.per_rollout[ok]
    assert bits(one.closed_loop_rate) == bits(float(per.mean()))
    assert bits(one.closed_loop_stderr) == bits(float(per.std(ddof=1) / np.sqrt(ok.sum())))
    assert bits(one.state_cost_rate) == bits(float(one.state_per_rollout[ok].mean()))
    assert bits(one.control_cost_rate) == bits(one.closed_loop_rate - one.state_cost_rate)
    for name, advance in one.rotation_per_rollout.items():
        assert bits(one.rotation_rate[name]) == bits(float(advance[ok].mean()))


def check_shards(run, **kw) -> Rollouts:
    """``run(rollouts=..., first_rollout=..., **kw)`` once for all R rollouts and as the shards of
    each cut (given to combine_rollouts last shard first): each combination bitwise the one run."""
    one = run(rollouts=R, **kw)
    assert_reduced(one)
    for cut in CUTS:
        parts = [run(rollouts=b - a, first_rollout=a, **kw) for a, b in cut]
        assert_bitwise(one, combine_rollouts(parts[::-1]))
    return one


def test_a_generator_draws_the_same_numbers_in_blocks_as_at_once():
    """numpy's Generator: T then T' standard normals (into views of a block, as the simulator
    draws them) are the T + T' drawn at once, so the block size never changes a rollout's noise."""
    for seed, r in ((0, 0), (7, 3), (2 ** 100 + 5, 99_999)):
        whole = rollout_stream(seed, r).standard_normal((23, 3, 2))
        gen, block = rollout_stream(seed, r), np.empty((23, 3, 2))
        for a, b in ((0, 1), (1, 8), (8, 9), (9, 23)):
            gen.standard_normal(out=block[a:b])
        assert bits(block) == bits(whole)


def test_the_block_size_never_changes_a_rollouts_draws():
    """RolloutNoise with a block of one step and of every step, and for a shard of the rollouts:
    each rollout's draws at every step are the same numbers."""
    steps, alive = 17, np.ones(5, dtype=bool)
    small = RolloutNoise(4, 0, 5, 2, 3, steps, block_bytes=1)
    large = RolloutNoise(4, 0, 5, 2, 3, steps, block_bytes=2 ** 30)
    mid = RolloutNoise(4, 0, 5, 2, 3, steps, block_bytes=5 * 3 * 2 * 8 * 4)  # blocks of 4 steps
    shard = RolloutNoise(4, 2, 2, 2, 3, steps, block_bytes=2 * 3 * 2 * 8 * 3)  # rollouts 2 and 3, blocks of 3
    assert (small.block_steps, mid.block_steps, large.block_steps, shard.block_steps) == (1, 4, steps, 3)
    drawn = np.empty((5, steps, 3, 2))
    for k in range(steps):
        drawn[:, k] = a = small.draws(k, alive)
        assert bits(a) == bits(large.draws(k, alive)) == bits(mid.draws(k, alive))
        assert bits(a[2:4]) == bits(shard.draws(k, alive[:2]))
    for r in range(5):  # each rollout's stream, drawn at once
        assert bits(drawn[r]) == bits(rollout_stream(4, r).standard_normal((steps, 3, 2)))


def test_each_rollout_draws_from_its_own_stream_its_substeps_in_order():
    """One Euler-Maruyama step in three sub-steps on an OU process: rollout r of a shard from
    ``first_rollout`` is driven by stream ``first_rollout + r``'s first three draws, in order."""
    p, h, sigma, x0 = ou_problem(), 0.3, 0.8, 0.5
    roll = simulate(p, zero_policy, np.array([x0]), steps=1, h=h, rollouts=3, seed=11, substeps=3,
                    first_rollout=5)
    dt = h / 3
    for r in range(3):
        w = rollout_stream(11, 5 + r).standard_normal(3)
        x = x0
        for s in range(3):
            x = x + dt * (-x) + np.sqrt(dt) * sigma * w[s]
        assert roll.states[1, r, 0] == x


@pytest.mark.parametrize("integrator, substeps", INTEGRATORS)
@pytest.mark.parametrize("policy", ["nearest", "clock", "mixture"])
def test_shards_combine_to_one_run_bitwise(policy, integrator, substeps, oscillator_ring):
    problem, result = oscillator_ring

    def run(**kw):
        return simulate_result(result, problem, policy, steps=200, seed=3, integrator=integrator, substeps=substeps,
                               neighbourhood=0.35, neighbourhood_steps=3, keep_states=True, **kw)

    one = check_shards(run)
    assert (one.fate == "ok").any() and (one.fate != "ok").any(), one.fate  # finite rates, and ended rollouts


@pytest.mark.parametrize("integrator, substeps", INTEGRATORS)
def test_receding_shards_combine_to_one_run_bitwise(integrator, substeps, oscillator_ring):
    pytest.importorskip("crocoddyl")
    problem, result = oscillator_ring

    def run(**kw):  # it plans every step of every rollout: few steps, noise enough to end some
        return simulate_result(result, problem, "receding", steps=6, seed=1, integrator=integrator,
                               substeps=substeps, noise_scale=3.0, neighbourhood=0.35, neighbourhood_steps=2,
                               policy_options=dict(horizon=5, iterations=1), **kw)

    one = check_shards(run)
    assert (one.fate == "ok").any() and (one.fate != "ok").any(), one.fate


@pytest.mark.parametrize("policy", ["nearest", "clock"])
def test_winding_shards_combine_their_rotation_rates_bitwise(policy, pendulum_ring):
    problem, result = pendulum_ring

    def run(**kw):
        return simulate_result(result, problem, policy, steps=300, seed=5, neighbourhood=0.5, neighbourhood_steps=3,
                               **kw)

    one = check_shards(run)
    assert list(one.rotation_rate) == ["theta"] and np.isfinite(one.rotation_rate["theta"])
    assert (one.fate != "ok").any() and np.isnan(one.rotation_per_rollout["theta"][one.fate != "ok"]).all()


def test_a_run_without_a_seed_records_the_entropy_that_reproduces_it(oscillator_ring):
    problem, result = oscillator_ring
    a = simulate_result(result, problem, "clock", steps=50, rollouts=3, seed=None, keep_states=True)
    b = simulate_result(result, problem, "clock", steps=50, rollouts=3, seed=a.seed, keep_states=True)
    c = simulate_result(result, problem, "clock", steps=50, rollouts=3, seed=None, keep_states=True)
    assert isinstance(a.seed, int) and a.seed >= 0 and a.seed != c.seed
    assert json.loads(json.dumps(a.summary()))["seed"] == a.seed
    assert bits(a.states) == bits(b.states) and not np.array_equal(a.states, c.states)


def test_a_noise_free_run_is_the_same_whatever_the_seed():
    p = ou_problem()
    a, b = (simulate(p, zero_policy, np.array([0.5]), steps=5, h=0.1, rollouts=2, seed=s, noise_scale=0.0)
            for s in (1, 2))
    assert bits(a.states) == bits(b.states)
    assert np.array_equal(a.states[-1, :, 0], np.full(2, 0.5 * 0.9 ** 5))


def test_combining_refuses_what_is_not_one_run_cut_in_shards(oscillator_ring, tmp_path):
    problem, result = oscillator_ring

    def run(first, R=2, **kw):
        return simulate_result(result, problem, "clock", steps=20, rollouts=R, first_rollout=first,
                               **{"seed": 0, **kw})

    a, b = run(0), run(2)
    assert combine_rollouts([b, a]).rollouts == 4
    for parts in ([a, run(3)], [a, run(1)], [a, run(2, seed=1)], [a, run(2, burn_in=3)], []):
        with pytest.raises(InputError) as err:
            combine_rollouts(parts)
        assert err.value.field == "parts"
    with pytest.raises(InputError) as err:
        combine_rollouts([a, run(2, states_path=tmp_path / "b.npy")])
    assert err.value.field == "states_path"
    with pytest.raises(InputError) as err:
        combine_rollouts([a, run(2, keep_states=True)])
    assert err.value.field == "states"
    hand = Rollouts(policy="clock", steps=20, rollouts=2, h=a.h, burn_in=a.burn_in, seed=0, states=None,
                    closed_loop_rate=1.0, closed_loop_stderr=0.0, state_cost_rate=1.0, control_cost_rate=0.0,
                    per_rollout=np.ones(2), diverged=np.zeros(2, dtype=bool), first_rollout=2)
    with pytest.raises(InputError) as err:
        combine_rollouts([a, hand])
    assert err.value.field == "parts"


@pytest.mark.parametrize("first", [-1, 1.5, True])
def test_first_rollout_must_be_a_rollout_index(first):
    with pytest.raises(InputError) as err:
        simulate(ou_problem(), zero_policy, np.array([0.5]), steps=2, h=0.1, seed=0, first_rollout=first)
    assert err.value.field == "first_rollout"
