"""A closed loop that leaves the ring is called diverged: the ring's neighbourhood, control
blow-ups, and the collapsed ring of a short period (the oscillator at T = 5, h = 0.05), whose
rollouts run away without any number overflowing."""

import casadi as ca
import numpy as np
import pytest
from conftest import bad_input, run_cli

from periodic_ocp.simulation import neighbourhood as nbmod
from periodic_ocp import problem_from_expressions
from periodic_ocp.errors import InputError
from periodic_ocp.simulation.neighbourhood import Neighbourhood
from periodic_ocp.control.law import FeedbackLaw
from periodic_ocp.simulation.simulate import simulate, simulate_result
from periodic_ocp.results.status import Status


def reference_distance(X, means, spreads):
    """min over nodes of max over coordinates of |x_j - m_ij| / s_ij, by loops."""
    out = []
    for x in X:
        best = np.inf
        for m, s in zip(means, spreads):
            best = min(best, max(abs(x[j] - m[j]) / s[j] for j in range(len(x))))
        out.append(best)
    return np.array(out)


def test_distance_is_the_worst_coordinate_at_the_nearest_node(monkeypatch):
    rng = np.random.default_rng(4)
    means, spreads = rng.normal(size=(30, 3)), rng.uniform(0.1, 2.0, size=(30, 3))
    X = rng.normal(scale=3.0, size=(25, 3))
    nb = Neighbourhood(means, spreads, radius=2.0, steps=3)
    want = reference_distance(X, means, spreads)
    assert np.allclose(nb.distance(X), want, rtol=1e-13, atol=0)
    monkeypatch.setattr(nbmod, "_CHUNK_ELEMENTS", 70)  # blocks of 2 states: the blocking is invisible
    assert np.allclose(Neighbourhood(means, spreads, 2.0, 3).distance(X), want, rtol=1e-13, atol=0)
    assert np.array_equal(nb.outside(X), want > 2.0)
    bad = X[:3].copy()
    bad[0, 1], bad[1, 2] = np.nan, np.inf
    assert list(np.isinf(nb.distance(bad))) == [True, True, False]


@pytest.mark.parametrize("kwargs, field", [
    (dict(spreads=np.zeros((4, 2))), "spreads"),
    (dict(spreads=np.ones((4, 3))), "spreads"),
    (dict(means=np.full((4, 2), np.nan)), "means"),
    (dict(radius=0.0), "radius"),
    (dict(radius=float("nan")), "radius"),
    (dict(steps=0), "steps"),
])
def test_bad_neighbourhoods_name_the_field(kwargs, field):
    args = dict(means=np.zeros((4, 2)), spreads=np.ones((4, 2)), radius=10.0, steps=5)
    args.update(kwargs)
    with pytest.raises(InputError) as err:
        Neighbourhood(**args)
    assert err.value.field == field


def test_the_spreads_are_the_laws_marginal_standard_deviations_up_to_the_cycles_size(oscillator,
                                                                                    oscillator_result):
    """Each spread is the marginal standard deviation, lowered to the cycle's size (its largest
    component's standard deviation over the nodes) where it is wider: along the oscillator's
    phase, x1's marginal (about 16) is ten times the cycle's size (1.68)."""
    law = FeedbackLaw.from_result(oscillator_result, oscillator)
    nb = Neighbourhood.of_law(law, 10.0, 7)
    size = max(np.std(law.means[:, j]) for j in range(2))
    for i in (0, 17, 149):
        want = [min(np.sqrt(law.cov[i, j, j]), size) for j in range(2)]
        assert np.allclose(nb.spreads[i], want, rtol=1e-14)
    assert np.sqrt(law.cov[0, 0, 0]) > 5 * size and np.sqrt(law.cov[0, 1, 1]) < size  # both cases met
    assert np.array_equal(nb.means, law.means) and nb.steps == 7


@pytest.fixture(scope="module")
def collapsed(oscillator):
    """The oscillator's ring at T = 5, N = 100 (h = 0.05): it converges on the fixed point, which
    a solve names ``collapsed`` and gives no law. The watch guards any law that runs away, so it
    is tested on that ring with its posterior and gains, as a solve that took it for converged
    (an older file, or a user's own pipeline) would hand it to the simulator."""
    import dataclasses

    from periodic_ocp.options import Options
    from periodic_ocp.solver.pipeline import result_from_mean, solve_mean
    mean = solve_mean(oscillator, N=100, period=5.0, seed=0, options=Options())
    assert mean.status is Status.COLLAPSED, mean.message
    taken = dataclasses.replace(mean, solution=dataclasses.replace(mean.solution, status=Status.CONVERGED,
                                                                   message="taken for converged"))
    result = result_from_mean(oscillator, Options(), taken)
    assert result.converged, result.message
    assert np.ptp(result.means, axis=0).max() < 0.5  # collapsed: the nodes nearly coincide
    return result


def test_a_collapsed_ring_is_called_diverged(oscillator, collapsed):
    """The clock law on the collapsed ring runs away without overflowing: unwatched, every rollout
    is "ok" with an absurd cost rate; watched, every one has diverged by leaving the neighbourhood,
    and from its fate step on its states really are farther than the radius for the stated steps
    (distances by loops from the law's means and marginals)."""
    blind = simulate_result(collapsed, oscillator, "clock", steps=2000, rollouts=8, seed=1, neighbourhood=None)
    assert list(blind.fate) == ["ok"] * 8 and blind.closed_loop_rate > 1e6
    roll = simulate_result(collapsed, oscillator, "clock", steps=2000, rollouts=8, seed=1, keep_states=True)
    assert list(roll.fate) == ["diverged"] * 8 and list(roll.diverged_why) == ["neighbourhood"] * 8
    assert roll.closed_loop_rate == float("inf")
    assert roll.summary()["diverged_why"] == {"state": 0, "control": 0, "neighbourhood": 8}
    law = FeedbackLaw.from_result(collapsed, oscillator)
    size = max(np.std(law.means[:, j]) for j in range(2))  # the cycle's size, which caps the spreads
    spreads = np.minimum(np.sqrt(np.einsum("nii->ni", law.cov)), size)
    for r in range(8):
        k = roll.fate_step[r]
        seen = reference_distance(roll.states[k:k + collapsed.N, r], law.means, spreads)
        assert np.all(seen > 10.0), (r, k, seen.min())
        assert reference_distance(roll.states[k - 1:k, r], law.means, spreads)[0] <= 10.0  # the first step out
        assert np.all(roll.states[k + collapsed.N:, r] == roll.states[k + collapsed.N - 1, r])  # frozen there


@pytest.mark.parametrize("policy", ["nearest", "mixture"])
def test_no_rollout_of_the_collapsed_ring_is_reported_walking_off(oscillator, collapsed, policy):
    """The nearest and mixture laws on the collapsed ring run away too (measured: every rollout,
    within 50 to 700 steps, its control past the limit or the state out of the neighbourhood):
    each is called diverged, with its way and its step, and no rate is averaged over them."""
    roll = simulate_result(collapsed, oscillator, policy, steps=3000, rollouts=8, seed=2)
    assert list(roll.fate) == ["diverged"] * 8
    assert all(why in ("control", "neighbourhood") for why in roll.diverged_why), roll.diverged_why
    assert np.all((roll.fate_step > 0) & (roll.fate_step < 3000)) and np.all(np.isinf(roll.per_rollout))
    assert roll.closed_loop_rate == float("inf") and roll.summary()["fates"]["diverged"] == 8


def test_a_cycle_that_holds_is_not_disturbed(oscillator, oscillator_result):
    """On the oscillator's cycle under the model's full noise no rollout leaves 10 spreads, and
    watching changes nothing in the run (the same seed, the same states)."""
    a = simulate_result(oscillator_result, oscillator, "nearest", steps=4000, rollouts=10, seed=5, keep_states=True)
    b = simulate_result(oscillator_result, oscillator, "nearest", steps=4000, rollouts=10, seed=5, keep_states=True,
                        neighbourhood=None)
    assert list(a.fate) == ["ok"] * 10 and np.array_equal(a.states, b.states) and a.closed_loop_rate == b.closed_loop_rate


def ou_problem():
    x = ca.SX.sym("x", 1)
    return problem_from_expressions("ou", x, -x, ca.DM([[1.0]]), x ** 2, sigma=0.5, state_names=("x",),
                                    N=10, period=1.0)


def test_a_control_that_blows_up_ends_its_rollout_at_the_state_that_made_it():
    def policy(X, k):
        U = np.zeros((X.shape[0], 1))
        if k == 5:
            # beyond the default control limit (1e8), within the looser one; the state it makes,
            # h u = 5e7, stays below the state's limit (1e8) whatever the noise draws
            U[0] = 5e8
        if k == 7:
            U[1] = np.nan
        return U

    roll = simulate(ou_problem(), policy, np.zeros(1), steps=20, h=0.1, rollouts=3, seed=0)
    assert list(roll.fate) == ["diverged", "diverged", "ok"]
    assert list(roll.diverged_why) == ["control", "control", ""]
    assert list(roll.fate_step) == [5, 7, -1]
    assert np.all(roll.states[5:, 0] == roll.states[5, 0]) and np.all(roll.states[7:, 1] == roll.states[7, 1])
    assert np.isfinite(roll.closed_loop_rate)
    looser = simulate(ou_problem(), policy, np.zeros(1), steps=20, h=0.1, rollouts=3, seed=0, control_limit=1e10)
    assert list(looser.diverged_why) == ["", "control", ""]


def test_simulate_refuses_a_bad_watch():
    p = ou_problem()
    zero = lambda X, k: np.zeros((X.shape[0], 1))  # noqa: E731
    with pytest.raises(InputError) as err:
        simulate(p, zero, np.zeros(1), steps=3, h=0.1, neighbourhood="10")
    assert err.value.field == "neighbourhood"
    with pytest.raises(InputError) as err:
        simulate(p, zero, np.zeros(1), steps=3, h=0.1, neighbourhood=Neighbourhood(np.zeros((3, 2)), np.ones((3, 2))))
    assert err.value.field == "neighbourhood"
    with pytest.raises(InputError) as err:
        simulate(p, zero, np.zeros(1), steps=3, h=0.1, control_limit=0.0)
    assert err.value.field == "control_limit"


def test_simulate_result_refuses_bad_settings(oscillator, oscillator_result):
    for kwargs, field in ((dict(neighbourhood=-1.0), "neighbourhood"), (dict(neighbourhood_steps=0), "neighbourhood_steps"),
                          (dict(neighbourhood=None, neighbourhood_steps=5), "neighbourhood_steps")):
        with pytest.raises(InputError) as err:
            simulate_result(oscillator_result, oscillator, steps=10, **kwargs)
        assert err.value.field == field


def test_the_cli_says_how_rollouts_diverged(tmp_path, collapsed):
    out = tmp_path / "osc5.npz"
    collapsed.save(out)
    proc = run_cli("simulate", out, "--policy", "clock", "--steps", "1000", "--rollouts", "4")
    assert proc.returncode == 1, proc.stderr
    assert "4 by leaving the ring's neighbourhood (farther than 10 marginal spreads for 100 steps)" in proc.stdout
    assert "every rollout diverged" in proc.stdout
    blind = run_cli("simulate", out, "--policy", "clock", "--steps", "1000", "--rollouts", "4", "--neighbourhood", "0")
    assert blind.returncode == 0 and "(0 diverged)" in blind.stdout
    bad_input(run_cli("simulate", out, "--neighbourhood", "-1"), "--neighbourhood", "0: not watched")
    bad_input(run_cli("simulate", out, "--neighbourhood-steps", "0"), "--neighbourhood-steps", ">= 1")
    bad_input(run_cli("simulate", out, "--neighbourhood", "0", "--neighbourhood-steps", "3"), "--neighbourhood-steps")


def test_a_numerical_blow_up_is_set_back_to_its_last_finite_state():
    x = ca.SX.sym("x", 1)
    p = problem_from_expressions("blowup", x, x ** 3, ca.DM([[1.0]]), x ** 2, sigma=0.1, state_names=("x",))
    zero = lambda X, k: np.zeros((X.shape[0], 1))  # noqa: E731
    roll = simulate(p, zero, np.array([[0.0], [50.0]]), steps=20, h=0.1, seed=0)
    assert list(roll.fate) == ["ok", "diverged"] and list(roll.diverged_why) == ["", "state"]
    k = roll.fate_step[1]
    assert np.all(np.isfinite(roll.states[:, 1])) and np.all(roll.states[k:, 1] == roll.states[k - 1, 1])
