"""Closed-loop Euler-Maruyama rollouts."""

import casadi as ca
import numpy as np
import pytest

from conftest import ou_problem, zero_policy
from periodic_ocp import problem_from_expressions
from periodic_ocp.errors import InputError
from periodic_ocp.simulation.simulate import simulate


def test_one_step_is_euler_maruyama():
    p = ou_problem()
    roll = simulate(p, zero_policy, np.array([0.5]), steps=1, h=0.1, rollouts=3, seed=7)
    # rollout r's noise is its own stream (periodic_ocp.simulation.noise)
    w = np.array([np.random.default_rng(np.random.SeedSequence(7, spawn_key=(r,))).standard_normal() for r in range(3)])
    expect = 0.5 + 0.1 * (-0.5) + np.sqrt(0.1) * 0.8 * w
    assert np.allclose(roll.states[1, :, 0], expect)


def test_stationary_cost_of_an_ou_process():
    """Euler-discretised OU: stationary variance h sigma^2 / (1 - (1 - h)^2) = sigma^2 / (2 - h)."""
    p, h, sigma = ou_problem(), 0.05, 0.8
    roll = simulate(p, zero_policy, np.array([0.0]), steps=40000, h=h, rollouts=16, seed=1, burn_in=2000)
    expect = sigma ** 2 / (2 - h)
    assert abs(roll.closed_loop_rate - expect) < 4 * roll.closed_loop_stderr
    assert roll.control_cost_rate == pytest.approx(0.0, abs=1e-15)


def test_control_cost_is_counted():
    p = ou_problem(sigma=0.5)
    roll = simulate(p, lambda X, k: np.full((X.shape[0], 1), 0.3), np.array([0.0]), steps=10, h=0.1, seed=0)
    assert roll.control_cost_rate == pytest.approx(0.3 ** 2 / (2 * 0.25))


def test_seeded_runs_are_reproducible(oscillator, oscillator_result):
    from periodic_ocp.simulation.simulate import simulate_result
    a = simulate_result(oscillator_result, oscillator, "nearest", steps=500, rollouts=3, seed=11, keep_states=True)
    b = simulate_result(oscillator_result, oscillator, "nearest", steps=500, rollouts=3, seed=11, keep_states=True)
    c = simulate_result(oscillator_result, oscillator, "nearest", steps=500, rollouts=3, seed=12)
    assert a.closed_loop_rate == b.closed_loop_rate and np.array_equal(a.states, b.states)
    assert a.closed_loop_rate != c.closed_loop_rate
    assert a.states.shape == (501, 3, 2)


def test_diverging_rollouts_are_flagged():
    x = ca.SX.sym("x", 1)
    p = problem_from_expressions("blowup", x, x ** 3, ca.DM([[1.0]]), x ** 2, sigma=0.1, state_names=("x",))
    roll = simulate(p, zero_policy, np.array([[0.0], [50.0]]), steps=20, h=0.1, seed=0)
    assert list(roll.diverged) == [False, True]
    assert np.isfinite(roll.closed_loop_rate)
    assert np.isfinite(roll.per_rollout[0]) and roll.per_rollout[1] == np.inf
    everything = simulate(p, zero_policy, np.array([[50.0], [60.0]]), steps=20, h=0.1, seed=0)
    assert everything.diverged.all()
    assert everything.closed_loop_rate == np.inf and everything.state_cost_rate == np.inf


@pytest.mark.parametrize("kwargs,field", [
    (dict(steps=0), "steps"), (dict(steps=10, burn_in=10), "burn_in"), (dict(steps=10, h=0.0), "h"),
    (dict(steps=10, h=float("nan")), "h"), (dict(steps=10, rollouts=0), "rollouts"),
])
def test_bad_input(kwargs, field):
    p = ou_problem()
    args = dict(h=0.1, rollouts=2)
    args.update(kwargs)
    with pytest.raises(InputError) as err:
        simulate(p, zero_policy, np.array([0.0]), **args)
    assert err.value.field == field


def test_bad_start_state():
    with pytest.raises(InputError) as err:
        simulate(ou_problem(), zero_policy, np.array([0.0, 1.0, 2.0]).reshape(1, 3), steps=5, h=0.1)
    assert err.value.field == "x0"


def test_rk4_converges_at_fourth_order():
    """Noise negligible (sigma 1e-12): the harmonic oscillator dx1 = x2, dx2 = -x1 from (1, 0)
    is at (cos t, -sin t); RK4's error falls 16-fold per halved sub-step, Euler's 2-fold."""
    x = ca.SX.sym("x", 2)
    p = problem_from_expressions("rotation", x, ca.vertcat(x[1], -x[0]), ca.DM([[0.0], [1.0]]), x[0] ** 2,
                                 sigma=1e-12, state_names=("x1", "x2"))
    T, h = 2.0, 0.2
    exact = np.array([np.cos(T), -np.sin(T)])
    errs = {}
    for integrator, sub in (("rk4", 1), ("rk4", 2), ("euler", 4), ("euler", 8)):
        roll = simulate(p, zero_policy, np.array([1.0, 0.0]), steps=int(round(T / h)), h=h, seed=0,
                        integrator=integrator, substeps=sub)
        errs[integrator, sub] = np.abs(roll.states[-1, 0] - exact).max()
    assert errs["rk4", 1] / errs["rk4", 2] == pytest.approx(16, rel=0.2)
    assert errs["euler", 4] / errs["euler", 8] == pytest.approx(2, rel=0.2)
    assert errs["rk4", 1] < 1e-2 * errs["euler", 8]


def test_substeps_keep_the_stationary_statistics():
    """Finer Euler sub-steps of the OU process approach the continuous variance sigma^2 / 2."""
    p, h, sigma = ou_problem(), 0.05, 0.8
    roll = simulate(p, zero_policy, np.array([0.0]), steps=20000, h=h, rollouts=16, seed=2, burn_in=1000,
                    substeps=4)
    expect = sigma ** 2 / (2 - h / 4)
    assert abs(roll.closed_loop_rate - expect) < 4 * roll.closed_loop_stderr


def test_bad_integrator():
    with pytest.raises(InputError) as err:
        simulate(ou_problem(), zero_policy, np.array([0.0]), steps=5, h=0.1, integrator="rk45")
    assert err.value.field == "integrator"


def test_noise_scale_zero_is_deterministic(oscillator, oscillator_result):
    from periodic_ocp.control.factory import make_policy
    pol = make_policy(oscillator_result, oscillator, "nearest")
    x0 = oscillator_result.means[0] + 0.3
    runs = [simulate(oscillator, pol, x0, steps=200, h=oscillator_result.h, seed=s, noise_scale=0.0).states
            for s in (1, 2)]
    np.testing.assert_array_equal(runs[0], runs[1])
    noisy = simulate(oscillator, pol, x0, steps=200, h=oscillator_result.h, seed=1).states
    assert np.abs(noisy - runs[0]).max() > 1e-3
    with pytest.raises(InputError) as e:
        simulate(oscillator, pol, x0, steps=10, h=0.05, noise_scale=-1.0)
    assert e.value.field == "noise_scale"


# ---- bounded memory ----------------------------------------------------------------------------
def test_statistics_are_the_same_without_stored_states(oscillator, oscillator_result):
    """keep_states only decides what is stored: every statistic is bit for bit the same."""
    from periodic_ocp.control.factory import make_policy
    pol = make_policy(oscillator_result, oscillator, "nearest")
    kw = dict(steps=300, h=oscillator_result.h, rollouts=5, seed=3, burn_in=20, record_every=7)
    kept = simulate(oscillator, pol, oscillator_result.means[0], keep_states=True, **kw)
    bare = simulate(oscillator, pol, oscillator_result.means[0], keep_states=False, **kw)
    assert bare.states is None and kept.states.shape == (300 // 7 + 1, 5, 2)
    assert kept.summary() == bare.summary()
    assert np.array_equal(kept.per_rollout, bare.per_rollout)
    assert np.array_equal(kept.diverged, bare.diverged)


def test_simulate_result_stores_no_states_unless_asked(oscillator, oscillator_result):
    from periodic_ocp.simulation.simulate import simulate_result
    assert simulate_result(oscillator_result, oscillator, steps=50, rollouts=2, seed=0).states is None


def test_diverged_rollouts_freeze_the_same_without_stored_states():
    x = ca.SX.sym("x", 1)
    p = problem_from_expressions("blowup", x, x ** 3, ca.DM([[1.0]]), x ** 2, sigma=0.1, state_names=("x",))
    X0 = np.array([[0.0], [50.0], [0.3]])
    kept = simulate(p, zero_policy, X0, steps=30, h=0.1, seed=0, record_every=4)
    bare = simulate(p, zero_policy, X0, steps=30, h=0.1, seed=0, record_every=4, keep_states=False)
    assert list(bare.diverged) == [False, True, False]
    assert np.array_equal(kept.per_rollout, bare.per_rollout) and kept.closed_loop_rate == bare.closed_loop_rate


def test_stored_states_beyond_the_memory_are_refused_up_front(monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_MEMORY_LIMIT", "1M")
    p = ou_problem()
    with pytest.raises(InputError) as ei:   # 100001 x 1000 x 1 doubles = 800 MB > 1 MiB
        simulate(p, zero_policy, np.array([0.0]), steps=100000, h=0.1, rollouts=1000, seed=0)
    assert ei.value.field == "record_every"
    assert "bytes" in str(ei.value) and "keep_states=False" in str(ei.value)
    roll = simulate(p, zero_policy, np.array([0.0]), steps=100, h=0.1, rollouts=1000, seed=0, keep_states=False)
    assert roll.states is None and np.isfinite(roll.closed_loop_rate)


def test_memory_does_not_grow_with_steps():
    """Without stored states the peak allocation is the same for 10x the steps."""
    import tracemalloc
    p = ou_problem()

    def peak(steps):
        tracemalloc.start()
        simulate(p, zero_policy, np.array([0.0]), steps=steps, h=0.1, rollouts=2000, seed=0, keep_states=False)
        _, top = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        return top

    short, long = peak(100), peak(1000)
    assert long < 1.2 * short + 100_000, (short, long)


# ---- stored states in chunks: memory, disk, callback ---------------------------------------------
def seen_policy(seen):
    """The OU zero policy that also keeps every state it is given: an independent record."""
    def policy(X, k):
        seen.append(X.copy())
        return np.zeros((X.shape[0], 1))
    return policy


STORE = dict(steps=50, h=0.1, rollouts=4, seed=5, record_every=4, burn_in=3)  # K = 13 records


@pytest.mark.parametrize("chunk", [1, 3, 5, 13, 100])
def test_chunked_states_are_the_one_array_states(chunk):
    """Every chunk size gives, in memory, on disk and to a callback, the states the one (K, R, n)
    store holds, and those are the states the policy saw (record j: the state after step 4 j)."""
    p, x0 = ou_problem(), np.array([[0.4], [-0.2], [1.0], [0.0]])
    seen = []
    one = simulate(p, seen_policy(seen), x0, **STORE)
    assert one.states.shape == (13, 4, 1) and one.states_path is None
    np.testing.assert_array_equal(one.states, np.stack(seen[::4]))   # steps 0, 4, .., 48 of 50
    chunks = []
    streamed = simulate(p, zero_policy, x0, chunk_records=chunk, keep_states=False,
                        on_states=lambda first, c: chunks.append((first, c.copy())), **STORE)
    assert streamed.states is None
    assert [first for first, _ in chunks] == list(range(0, 13, min(chunk, 13)))
    assert all(0 < len(c) <= chunk for _, c in chunks)
    np.testing.assert_array_equal(np.concatenate([c for _, c in chunks]), one.states)
    windowed = simulate(p, zero_policy, x0, chunk_records=chunk, on_states=lambda first, c: None, **STORE)
    np.testing.assert_array_equal(windowed.states, one.states)
    for roll in (streamed, windowed):
        assert roll.summary() == one.summary() and np.array_equal(roll.per_rollout, one.per_rollout)


@pytest.mark.parametrize("chunk", [None, 1, 4, 13])
def test_states_on_disk_are_the_states_in_memory(tmp_path, chunk):
    p, x0 = ou_problem(), np.array([0.3])
    mem = simulate(p, zero_policy, x0, **STORE)
    path = tmp_path / "states.npy"
    disk = simulate(p, zero_policy, x0, states_path=path, chunk_records=chunk, **STORE)
    assert isinstance(disk.states, np.memmap) and not disk.states.flags.writeable
    assert disk.states_path == str(path)
    np.testing.assert_array_equal(disk.states, mem.states)
    np.testing.assert_array_equal(np.load(path), mem.states)        # an ordinary .npy file
    assert disk.summary() == mem.summary() and np.array_equal(disk.per_rollout, mem.per_rollout)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["states.npy"]   # no temporary left


def test_diverged_rollouts_are_frozen_the_same_on_disk(tmp_path):
    x = ca.SX.sym("x", 1)
    p = problem_from_expressions("blowup", x, x ** 3, ca.DM([[1.0]]), x ** 2, sigma=0.1, state_names=("x",))
    X0 = np.array([[0.0], [50.0], [0.3]])
    mem = simulate(p, zero_policy, X0, steps=30, h=0.1, seed=0, record_every=4)
    disk = simulate(p, zero_policy, X0, steps=30, h=0.1, seed=0, record_every=4, chunk_records=2,
                    states_path=tmp_path / "s.npy")
    assert list(disk.diverged) == [False, True, False]
    np.testing.assert_array_equal(disk.states, mem.states)


def test_states_on_disk_need_one_chunk_of_memory(monkeypatch, tmp_path):
    """Under a 1 MiB limit the 1.6 MB store is refused, the same states on disk are not (the default
    chunk fits an eighth of the limit), and an explicit chunk above the limit is refused."""
    p = ou_problem()
    kw = dict(steps=2000, h=0.1, rollouts=100, seed=0)       # 2001 x 100 x 1 doubles = 1.6 MB
    free = simulate(p, zero_policy, np.array([0.0]), **kw)
    monkeypatch.setenv("PERIODIC_OCP_MEMORY_LIMIT", "1M")
    with pytest.raises(InputError) as ei:
        simulate(p, zero_policy, np.array([0.0]), **kw)
    assert ei.value.field == "record_every" and "states_path" in str(ei.value)
    chunks = []
    disk = simulate(p, zero_policy, np.array([0.0]), states_path=tmp_path / "s.npy",
                    on_states=lambda first, c: chunks.append(len(c)), **kw)
    assert max(chunks) * 100 * 8 <= 2 ** 20 // 8 and sum(chunks) == 2001
    np.testing.assert_array_equal(disk.states, free.states)
    with pytest.raises(InputError) as ei:
        simulate(p, zero_policy, np.array([0.0]), states_path=tmp_path / "t.npy", chunk_records=2000, **kw)
    assert ei.value.field == "chunk_records" and "bytes" in str(ei.value)
    assert not (tmp_path / "t.npy").exists()


def test_states_file_beyond_the_disk_is_refused_up_front(monkeypatch, tmp_path):
    import shutil
    import periodic_ocp.simulation.recording as sim
    monkeypatch.setattr(sim.shutil, "disk_usage", lambda path: shutil._ntuple_diskusage(10 ** 9, 10 ** 9 - 1000, 1000))
    called = []
    with pytest.raises(InputError) as ei:    # 13 x 4 x 1 doubles = 416 bytes fit; 51 x 40 do not
        simulate(ou_problem(), seen_policy(called), np.array([0.0]), steps=50, h=0.1, rollouts=40,
                 states_path=tmp_path / "s.npy")
    assert ei.value.field == "states_path" and "16320 bytes" in str(ei.value) and "1000 bytes" in str(ei.value)
    assert not called and list(tmp_path.iterdir()) == []
    assert simulate(ou_problem(), zero_policy, np.array([0.0]), states_path=tmp_path / "s.npy", **STORE).states.shape == (13, 4, 1)


def test_a_failed_run_leaves_no_states_file(tmp_path):
    def failing(X, k):
        if k == 20:
            raise RuntimeError("policy failed")
        return np.zeros((X.shape[0], 1))
    with pytest.raises(RuntimeError, match="policy failed"):
        simulate(ou_problem(), failing, np.array([0.0]), states_path=tmp_path / "s.npy", chunk_records=2, **STORE)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kwargs,field", [
    (dict(states_path="s.txt"), "states_path"), (dict(states_path=""), "states_path"),
    (dict(states_path="no/such/dir/s.npy"), "states_path"),
    (dict(states_path="s.npy", keep_states=False), "states_path"),
    (dict(chunk_records=0, on_states=lambda f, c: None), "chunk_records"),
    (dict(on_states="print"), "on_states"),
])
def test_bad_states_arguments(tmp_path, monkeypatch, kwargs, field):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError) as ei:
        simulate(ou_problem(), zero_policy, np.array([0.0]), **STORE, **kwargs)
    assert ei.value.field == field
    assert list(tmp_path.iterdir()) == []


def test_the_callback_chunk_is_read_only():
    def write(first, chunk):
        chunk[0] = 0.0
    with pytest.raises(ValueError, match="read-only"):
        simulate(ou_problem(), zero_policy, np.array([0.0]), on_states=write, **STORE)


def test_cli_writes_the_states_to_a_file(oscillator, oscillator_result, tmp_path, capsys):
    import json
    from periodic_ocp.cli import main
    from periodic_ocp.simulation.simulate import simulate_result
    result = tmp_path / "osc.npz"
    oscillator_result.save(result)
    states = tmp_path / "states.npy"
    code = main(["simulate", str(result), "--steps", "60", "--rollouts", "3", "--seed", "2",
                 "--record-every", "5", "--states", str(states), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["states"] == str(states) and out["states_shape"] == [13, 3, 2]
    same = simulate_result(oscillator_result, oscillator, steps=60, rollouts=3, seed=2, record_every=5,
                           keep_states=True)
    np.testing.assert_array_equal(np.load(states), same.states)
    assert out["cost_rate"] == same.closed_loop_rate
    assert main(["simulate", str(result), "--steps", "60", "--record-every", "5"]) == 2
    assert "--record-every" in capsys.readouterr().err
    assert main(["simulate", str(result), "--steps", "60", "--states", str(tmp_path / "s.csv")]) == 2
    assert "--states" in capsys.readouterr().err
