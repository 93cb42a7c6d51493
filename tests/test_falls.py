"""Falls are falls (issue 20): the problem's own fall test stops a rollout at the step it fires,
and ``Rollouts`` tells each rollout's fate (ok, fallen, diverged) and when it happened."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import problem_from_expressions
from periodic_ocp.errors import InputError
from periodic_ocp.simulation.simulate import Rollouts, simulate

H = 0.05
PUSH = np.array([0.0, 0.3, 1.0, 2.0])  # per rollout: a constant force on the velocity


def crossed(X):
    """The small problem's fall test: the position beyond 1."""
    return X[:, 0] > 1.0


def spring(fall_test=crossed, period=1.0):
    """dp = v, dv = -p + u: a unit spring pushed by u, cost p^2 + v^2."""
    x = ca.SX.sym("x", 2)
    return problem_from_expressions("spring", x, ca.vertcat(x[1], -x[0]), ca.DM([[0.0], [1.0]]),
                                    x[0] ** 2 + x[1] ** 2, sigma=0.5, state_names=("p", "v"),
                                    period=period, fall_test=fall_test)


def push(X, k):
    return PUSH[:X.shape[0], None].copy()


def reference(x0, steps):
    """The same Euler steps in numpy, without noise: states (steps + 1, R, 2), each rollout run
    to the end, and each step's cost (steps, R)."""
    X = np.tile(np.asarray(x0, dtype=float), (len(PUSH), 1))
    states, costs = [X.copy()], []
    for _ in range(steps):
        p, v = X[:, 0].copy(), X[:, 1].copy()
        costs.append(p ** 2 + v ** 2 + PUSH ** 2 / (2 * 0.5 ** 2))
        X = X + H * np.column_stack([v, -p + PUSH])
        states.append(X.copy())
    return np.array(states), np.array(costs)


def test_fallen_rollouts_stop_at_the_step_they_fall():
    steps, burn_in = 80, 5
    problem = spring(period=0.8)
    roll = simulate(problem, push, np.zeros(2), steps=steps, h=H, rollouts=4, seed=3, burn_in=burn_in,
                    noise_scale=0.0)
    S, C = reference(np.zeros(2), steps)
    over = S[:, :, 0] > 1.0                      # (steps + 1, R)
    first = np.where(over.any(axis=0), over.argmax(axis=0), -1)
    # the pushes 0 and 0.3 never pass 1 (the spring holds them near 2 u at most); 1 and 2 do
    assert first[0] == -1 and first[1] == -1 and first[2] > first[3] > 0
    assert roll.fate.tolist() == ["ok", "ok", "fallen", "fallen"]
    assert roll.fallen.tolist() == [False, False, True, True]
    assert roll.diverged.tolist() == [False] * 4
    np.testing.assert_array_equal(roll.fate_step, first)
    np.testing.assert_array_equal(roll.fate_stride[2:], first[2:] * H / 0.8)
    assert np.isnan(roll.fate_stride[:2]).all()
    for r in (2, 3):  # frozen at the state where the fall was detected, from that step on
        k = first[r]
        np.testing.assert_allclose(roll.states[:k + 1, r], S[:k + 1, r], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(roll.states[k:, r], np.broadcast_to(roll.states[k, r], (steps + 1 - k, 2)))
        assert roll.states[k, r, 0] > 1.0 >= roll.states[k - 1, r, 0]
    np.testing.assert_allclose(roll.states[:, :2], S[:, :2], rtol=0, atol=1e-12)
    # the rates are the ok rollouts' alone; the fallen have no rate of their own
    per = C[burn_in:, :2].sum(axis=0) / (steps - burn_in)
    np.testing.assert_allclose(roll.per_rollout[:2], per, rtol=1e-12)
    assert roll.per_rollout[2] == np.inf and roll.per_rollout[3] == np.inf
    assert roll.closed_loop_rate == pytest.approx(per.mean(), rel=1e-12)
    s = roll.summary()
    assert (s["fallen"], s["diverged"]) == (2, 0)
    assert s["fates"] == {"ok": 2, "fallen": 2, "diverged": 0}


def test_the_fall_test_sees_only_running_rollouts_and_the_stride_counts_in_the_given_period():
    seen = []

    def counted(X):
        seen.append(len(X))
        return crossed(X)

    roll = simulate(spring(counted), push, np.zeros(2), steps=80, h=H, rollouts=4, seed=0, noise_scale=0.0,
                    period=2.0, record_every=7, keep_states=False)
    assert len(seen) == 81 and seen[0] == 4 and seen[-1] == 2     # the start, then after every step
    assert sorted(set(seen)) == [2, 3, 4]
    np.testing.assert_array_equal(roll.fate_stride[2:], roll.fate_step[2:] * H / 2.0)
    kept = simulate(spring(), push, np.zeros(2), steps=80, h=H, rollouts=4, seed=0, noise_scale=0.0,
                    record_every=7)
    np.testing.assert_array_equal(kept.fate_step, roll.fate_step)
    assert kept.summary()["fates"] == roll.summary()["fates"]
    k = kept.fate_step[3] // 7 + 1   # the first record after the fall holds the fallen state
    assert kept.states[k, 3, 0] > 1.0 and (kept.states[k:, 3] == kept.states[k, 3]).all()


def test_a_start_that_has_fallen_is_fallen_at_step_zero():
    roll = simulate(spring(), push, np.array([[0.0, 0.0], [1.5, 0.0], [0.0, 0.0], [0.0, 0.0]]),
                    steps=3, h=H, seed=0, noise_scale=0.0)
    assert roll.fate[1] == "fallen" and roll.fate_step[1] == 0 and roll.fate_stride[1] == 0.0
    assert (roll.states[:, 1] == [1.5, 0.0]).all()


def test_every_rollout_fallen_leaves_no_rate():
    roll = simulate(spring(lambda X: np.ones(len(X), dtype=bool)), push, np.zeros(2), steps=5, h=H,
                    rollouts=4, seed=0)
    assert roll.fallen.all() and not roll.diverged.any() and (roll.fate_step == 0).all()
    assert roll.closed_loop_rate == np.inf and roll.state_cost_rate == np.inf and roll.control_cost_rate == np.inf


def test_a_run_whose_rollouts_have_all_ended_stops_there():
    """Once every rollout has fallen the run stops stepping (the policy is not called again), and
    the records to the end are the states they fell at, as a full run would record them."""
    calls = []

    def counting_push(X, k):
        calls.append(k)
        return push(X, k)
    steps = 200
    roll = simulate(spring(lambda X: X[:, 0] > 0.05), counting_push, np.array([0.0, 1.0]), steps=steps, h=H,
                    rollouts=4, seed=3, noise_scale=0.0)
    assert roll.fallen.all() and (roll.fate_step > 0).all()
    last = int(roll.fate_step.max())
    assert len(calls) == last < steps
    assert roll.states.shape == (steps + 1, 4, 2)
    for r in range(4):
        k = roll.fate_step[r]
        np.testing.assert_array_equal(roll.states[k:, r], np.broadcast_to(roll.states[k, r], (steps + 1 - k, 2)))


def blowup(fall_test):
    x = ca.SX.sym("x", 1)
    return problem_from_expressions("blowup", x, x ** 3, ca.DM([[1.0]]), x ** 2, sigma=0.1, state_names=("x",),
                                    fall_test=fall_test)


def zero(X, k):
    return np.zeros((X.shape[0], 1))


@pytest.mark.parametrize("test", [
    lambda X: X[:, 0] < -1.0,                                          # the other way
    lambda X: ~np.isfinite(X).all(axis=1) | (np.abs(X[:, 0]) > 1e9),   # would call the blow-up a fall
])
def test_a_numerical_blow_up_is_diverged_not_fallen(test):
    roll = simulate(blowup(test), zero, np.array([[0.0], [50.0], [-3.0]]), steps=20, h=0.1, seed=0,
                    noise_scale=0.0)
    assert roll.diverged[1] and not roll.fallen[1] and roll.fate[1] == "diverged"
    assert roll.fate_step[1] > 0 and roll.fate_stride[1] == pytest.approx(roll.fate_step[1] * 0.1 / 1.0)
    assert roll.fate[0] == "ok" and roll.fate_step[0] == -1
    s = roll.summary()
    assert s["diverged"] == int(roll.diverged.sum()) and s["fates"]["diverged"] == s["diverged"]
    assert s["fates"]["ok"] + s["fates"]["fallen"] + s["fates"]["diverged"] == 3


def test_without_a_fall_test_nothing_falls():
    roll = simulate(blowup(None), zero, np.array([[0.0], [50.0]]), steps=20, h=0.1, seed=0)
    assert roll.fate.tolist() == ["ok", "diverged"] and not roll.fallen.any()
    assert roll.summary()["fates"] == {"ok": 1, "fallen": 0, "diverged": 1}


def test_rollouts_built_without_fates_read_as_ok_or_diverged():
    r = Rollouts(policy="p", steps=1, rollouts=2, h=0.1, burn_in=0, seed=None, states=None, closed_loop_rate=1.0,
                 closed_loop_stderr=0.0, state_cost_rate=1.0, control_cost_rate=0.0,
                 per_rollout=np.array([1.0, np.inf]), diverged=np.array([False, True]))
    assert r.fate.tolist() == ["ok", "diverged"] and r.summary()["fallen"] == 0


def raising(X):
    raise ValueError("no such joint")


@pytest.mark.parametrize("fall_test,words", [
    (raising, "ValueError: no such joint"),
    (lambda X: X[:, 0] > 1.0 + np.zeros((2, 1)), "shape"),        # (2, R)
    (lambda X: np.array([False]), "shape"),                        # one flag for all
    (lambda X: X[:, 0] * 0.0, "dtype"),                            # floats, not flags
])
def test_a_bad_fall_test_is_refused_by_name(fall_test, words):
    with pytest.raises(InputError) as ei:
        simulate(spring(fall_test), push, np.zeros(2), steps=5, h=H, rollouts=4, seed=0)
    assert ei.value.field == "fall_test" and words in str(ei.value)


def test_a_fall_test_that_fails_later_in_the_run_is_refused_by_name():
    def late(X):
        if X[:, 0].max() > 0.5:
            raise RuntimeError("out of table")
        return np.zeros(len(X), dtype=bool)
    with pytest.raises(InputError) as ei:
        simulate(spring(late), push, np.zeros(2), steps=80, h=H, rollouts=4, seed=0)
    assert ei.value.field == "fall_test" and "after step" in str(ei.value)


def test_a_fall_test_that_is_not_callable_is_refused():
    with pytest.raises(InputError) as ei:
        spring("x > 3")
    assert ei.value.field == "fall_test"


def test_the_fall_test_is_carried_and_not_part_of_equality(oscillator):
    import periodic_ocp.problem.problem as pp
    with_test = dataclasses.replace(oscillator, fall_test=crossed)
    assert with_test.fall_test is crossed and oscillator.fall_test is None
    field = {f.name: f for f in dataclasses.fields(pp.Problem)}["fall_test"]
    assert field.default is None and not field.compare
    from periodic_ocp.compiled.keys import provenance
    assert provenance(*with_test.compiled_from()) == provenance(*oscillator.compiled_from())
    assert with_test.with_options(N=20).fall_test is crossed
    x, theta = ca.SX.sym("x", 1), ca.SX.sym("theta", 1)
    p = pp.problem_from_expressions("k", x, -theta[0] * x, ca.DM([[1.0]]), x ** 2, theta=theta,
                                    runtime_params=dict(k=1.0), sigma=1.0, state_names=("x",), fall_test=crossed)
    assert p.with_runtime_params(k=2.0).fall_test is crossed


def test_the_cli_reports_fallen_rollouts(oscillator, oscillator_result, tmp_path, capsys, monkeypatch):
    import json

    from periodic_ocp import cli
    from periodic_ocp.cli import simulate as simulate_command
    path = tmp_path / "osc.npz"
    oscillator_result.save(path)
    start = oscillator_result.means[0]
    # a fall test that fires once a rollout leaves a box around the start: every one does
    box = np.abs(oscillator_result.means - start).max(axis=0) * 0.5
    falls = dataclasses.replace(oscillator, fall_test=lambda X: (np.abs(X - start) > box).any(axis=1))
    monkeypatch.setattr(simulate_command, "result_problem", lambda result, problem_path, command="simulate": falls)
    assert cli.main(["simulate", str(path), "--steps", "400", "--rollouts", "4", "--seed", "1", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["fallen"] == 4 and out["fates"] == {"ok": 0, "fallen": 4, "diverged": 0}
    assert out["cost_rate"] is None
    assert cli.main(["simulate", str(path), "--steps", "400", "--rollouts", "4", "--seed", "1"]) == 1
    text = capsys.readouterr().out
    assert "(4 fallen, 0 diverged)" in text and "4 of 4 rollouts fell" in text
    assert "every rollout fell or diverged" in text
    keep = dataclasses.replace(oscillator, fall_test=lambda X: np.zeros(len(X), dtype=bool))
    monkeypatch.setattr(simulate_command, "result_problem", lambda result, problem_path, command="simulate": keep)
    assert cli.main(["simulate", str(path), "--steps", "400", "--rollouts", "4", "--seed", "1"]) == 0
    assert "fell" not in capsys.readouterr().out


# ---- the walker's fall test ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def walker_parts(walker_problem):
    pytest.importorskip("pinocchio")
    from periodic_ocp.problems.walker import metrics
    from periodic_ocp.problems.walker import model as wm
    standing = np.zeros(23)
    standing[:8] = wm.standing_configuration()[1:]
    return walker_problem, metrics, standing


def toe_down(standing, depth, ankle=4):
    """Standing, the left ankle (``ankle=7``: the right one) turned so that its toe (0.75 before
    the ankle) is ``depth`` below the ground and its heel above it."""
    x = standing.copy()
    x[ankle] = np.arcsin(depth / 0.75)
    return x


def test_the_walker_has_a_fall_test(walker_parts):
    problem, metrics, standing = walker_parts
    # the builder's fall test, at the walker's bounds: trunk tip below half of 6, a point 0.2 deep
    assert (problem.fall_test.floor, problem.fall_test.penetration) == pytest.approx((3.0, 0.2))
    assert metrics.FALL_PENETRATION == pytest.approx(0.05 * 4.0)   # 5 % of thigh + shin
    assert problem.with_runtime_params(speed=2.1).fall_test is problem.fall_test
    assert problem.fall_test(standing[None]).tolist() == [False]


def test_the_walker_falls_with_its_trunk_low(walker_parts):
    problem, metrics, standing = walker_parts
    # a deep squat: the feet flat on the ground, the trunk upright with its tip at 40 % of 6
    phi = np.arccos((0.4 - 2 * np.cos(1.4)) / 2)   # thigh at 1.4 rad, shin at phi: hip height 0.4
    squat = standing.copy()
    squat[0] = 0.4
    squat[[2, 5]], squat[[3, 6]], squat[[4, 7]] = 1.4, phi - 1.4, -phi
    assert metrics.trunk_tip_height(squat[None])[0] == pytest.approx(0.4 * metrics.STANDING_TIP)
    np.testing.assert_allclose(metrics.contact_point_heights(squat[None]), 0.0, atol=1e-12)
    half = squat.copy()  # the same squat with the hips at 2.2: tip at 70 %
    half[0] = 2.2
    half[[3, 6]] = np.arccos((2.2 - 2 * np.cos(1.4)) / 2) - 1.4
    half[[4, 7]] = -np.arccos((2.2 - 2 * np.cos(1.4)) / 2)
    assert problem.fall_test(np.vstack([squat, half, standing])).tolist() == [True, False, False]


def test_the_walker_falls_through_the_ground(walker_parts):
    problem, metrics, standing = walker_parts
    deep, shallow = toe_down(standing, 0.4), toe_down(standing, 0.12)   # 10 % and 3 % of the leg
    heights = metrics.contact_point_heights(np.vstack([deep, shallow]))
    np.testing.assert_allclose(heights[:, 1], [-0.4, -0.12], atol=1e-9)   # left toe
    assert (heights[:, 0] > 0).all() and np.allclose(heights[:, 2:], 0.0)
    assert metrics.trunk_tip_height(deep[None])[0] == pytest.approx(6.0)  # the trunk is up
    sunk = standing.copy()
    sunk[0] -= 0.4                                                        # both soles 0.4 deep
    assert problem.fall_test(np.vstack([deep, shallow, sunk])).tolist() == [True, False, True]
    bad = standing.copy()
    bad[3] = np.nan
    assert problem.fall_test(bad[None]).tolist() == [True]               # as metrics.fallen says
    # the last contact point, the right toe, counts too
    right = toe_down(standing, 0.4, ankle=7)
    heights = metrics.contact_point_heights(right[None])[0]
    np.testing.assert_allclose(heights[3], -0.4, atol=1e-9)
    assert (heights[:3] >= -1e-12).all()
    assert problem.fall_test(np.vstack([right, toe_down(standing, 0.12, ankle=7)])).tolist() == [True, False]


def test_the_converged_gait_has_not_fallen(walker_parts):
    from pathlib import Path
    problem, metrics, _ = walker_parts
    path = Path(__file__).resolve().parent.parent / "notebooks" / "data" / "walker_kkt_means.npz"
    with np.load(path) as data:
        means = data["means"]
    assert means.shape == (80, 23)
    stride = metrics.unfold(means)
    assert not problem.fall_test(stride).any()
    # its deepest point (0.41 % of the leg) is far inside the bound
    deepest = -metrics.contact_point_heights(stride).min()
    assert 0 < deepest < metrics.FALL_PENETRATION / 5
    assert deepest / 4.0 == pytest.approx(metrics.gait_metrics(means, 1.0)["max_penetration_over_leg_length"])


def test_an_unpowered_walker_falls_and_stops_there(walker_parts):
    """No torques: the walker folds up. With its fall test each run stops, fallen, at the first
    state its trunk tip is below 3, which the same run without the test passes through."""
    problem, metrics, standing = walker_parts
    X0 = np.tile(standing, (3, 1))
    X0[1, 1] = 0.3      # the trunk pitched forward
    X0[2, 8] = 2.0      # moving at the target speed

    def limp(X, k):
        return np.zeros((len(X), 6))

    kw = dict(steps=160, h=problem.period / problem.N, seed=0, noise_scale=0.0)
    roll = simulate(problem, limp, X0, **kw)
    free = simulate(dataclasses.replace(problem, fall_test=None), limp, X0, **kw)
    assert roll.fate.tolist() == ["fallen"] * 3 and not roll.diverged.any()
    assert free.fate.tolist() == ["ok"] * 3
    tips = np.stack([metrics.trunk_tip_height(S) for S in free.states])   # (K, 3)
    first = (tips < 0.5 * metrics.STANDING_TIP).argmax(axis=0)
    assert (tips < 0.5 * metrics.STANDING_TIP).any(axis=0).all()
    np.testing.assert_array_equal(roll.fate_step, first)
    np.testing.assert_allclose(roll.fate_stride, first / problem.N)
    for r, k in enumerate(first):
        np.testing.assert_array_equal(roll.states[:k + 1, r], free.states[:k + 1, r])
        assert (roll.states[k:, r] == free.states[k, r]).all()
    assert roll.summary()["fates"] == {"ok": 0, "fallen": 3, "diverged": 0}
