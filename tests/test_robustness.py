"""Perturbation studies (the paper's Fig. 4) on the oscillator: outcomes, pairing, bad input."""

import json

import numpy as np
import pytest

from periodic_ocp.errors import InputError
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.studies.robustness import OUTCOMES, perturbation_study


@pytest.fixture(scope="module")
def study(oscillator, oscillator_result):
    return perturbation_study(oscillator_result, oscillator, magnitudes=[0.1, 1.0, 4.0], runs=8, periods=3,
                              integrators=(("euler", 1), ("rk4", 2)),
                              failure=lambda X: np.abs(X).max(axis=1) > 20)


def test_outcomes_and_shapes(study):
    assert set(study.outcome) == {"feedback/euler", "feedforward/euler", "feedback/rk4", "feedforward/rk4"}
    for key, out in study.outcome.items():
        assert out.shape == (3, 8)
        assert set(np.unique(out)) <= set(OUTCOMES)
        assert study.projections[key].shape[:2] == (3, 8)
        assert study.projections[key].shape[-1] == 2
    json.dumps(study.summary())  # JSON-ready


def test_feedback_brings_small_and_large_perturbations_back(study):
    """The oscillator's feedback law recovers every run at every size; with the Euler step the
    final distance to the cycle is far below the feed-forward one (open loop drifts in phase
    and amplitude)."""
    for integ in ("euler", "rk4"):
        assert np.all(study.fraction(f"feedback/{integ}") == 1.0)
    fb = np.median(study.final_distance["feedback/euler"])
    ff = np.median(study.final_distance["feedforward/euler"])
    assert fb < 0.5 * ff


def test_the_same_draws_serve_every_policy(oscillator, oscillator_result, study):
    """The first recorded state of every run is the same for all keys (paired comparison)."""
    starts = [study.projections[k][:, :, 0] for k in study.outcome]
    for s in starts[1:]:
        np.testing.assert_array_equal(s, starts[0])


def test_mask_restricts_the_perturbation(oscillator, oscillator_result):
    st = perturbation_study(oscillator_result, oscillator, magnitudes=[1.0], runs=4, periods=1,
                            integrators=(("euler", 1),), mask=np.array([True, False]))
    assert st.settings["perturbed"] == 1


def test_plot_robustness(study, tmp_path):
    plot_robustness(study, tmp_path / "fig4.png")
    assert (tmp_path / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("kwargs, field", [
    (dict(magnitudes=[]), "magnitudes"),
    (dict(magnitudes=[1.0, -1.0]), "magnitudes"),
    (dict(magnitudes=[np.nan]), "magnitudes"),
    (dict(magnitudes=[1.0], runs=0), "runs"),
    (dict(magnitudes=[1.0], periods=0), "periods"),
    (dict(magnitudes=[1.0], tol=0.0), "tol"),
    (dict(magnitudes=[1.0], noise=-1.0), "noise"),
    (dict(magnitudes=[1.0], mask=np.array([True])), "mask"),
    (dict(magnitudes=[1.0], mask=np.array([False, False])), "mask"),
    (dict(magnitudes=[1.0], reference="nearest"), "reference"),
])
def test_bad_input(oscillator, oscillator_result, kwargs, field):
    with pytest.raises(InputError) as e:
        perturbation_study(oscillator_result, oscillator, **kwargs)
    assert e.value.field == field


def test_unconverged_result_is_refused(oscillator):
    from periodic_ocp.solver.pipeline import solve
    r = solve(oscillator, seed=0, max_iter=2, continuation="none")
    assert not r.converged
    with pytest.raises(InputError) as e:
        perturbation_study(r, oscillator, magnitudes=[1.0])
    assert e.value.field == "result"


def test_clock_feedback_starts_at_each_runs_node(oscillator, oscillator_result):
    """Unperturbed starts (tiny m) under the clock law stay on the cycle from any start node."""
    st = perturbation_study(oscillator_result, oscillator, magnitudes=[1e-6], runs=6, periods=2,
                            feedback="clock", integrators=(("euler", 1),))
    assert np.all(st.fraction("feedback/euler") == 1.0)
    assert np.max(st.final_distance["feedback/euler"]) < 1e-3


def test_distance_mask_measures_only_those_components(oscillator, oscillator_result):
    kw = dict(magnitudes=[2.0], runs=4, periods=1, integrators=(("euler", 1),))
    full = perturbation_study(oscillator_result, oscillator, **kw)
    first = perturbation_study(oscillator_result, oscillator, distance_mask=np.array([True, False]), **kw)
    assert first.settings["distance_on"] == 1
    assert np.all(first.final_distance["feedback/euler"] <= full.final_distance["feedback/euler"] + 1e-12)
    with pytest.raises(InputError) as e:
        perturbation_study(oscillator_result, oscillator, distance_mask=np.array([False, False]), **kw)
    assert e.value.field == "distance_mask"


def test_last_period_mean_is_the_average_state(study, oscillator_result):
    """On the cycle the last-period average of each run is the cycle's own average."""
    key = "feedback/euler"
    lm = study.last_period_mean[key]
    assert lm.shape == (3, 8, 2)
    np.testing.assert_allclose(lm[0], np.broadcast_to(oscillator_result.means.mean(axis=0), (8, 2)), atol=0.05)


@pytest.fixture(scope="module")
def coarse_oscillator():
    """The oscillator on a coarse ring (N = 20, h = 0.375): the Euler cycle is far from an orbit of
    the same closed loop integrated by RK4, which settles on its own orbit instead."""
    from periodic_ocp.solver.pipeline import solve
    from periodic_ocp.problems import oscillator
    problem = oscillator.make_problem(N=20, guess="circle")
    result = solve(problem, seed=0)
    assert result.converged, result.message
    return problem, result


def test_rk4_runs_are_judged_against_the_closed_loops_own_orbit(coarse_oscillator):
    """Under RK4 the unperturbed clock loop settles 0.93 spreads from the Euler cycle (tol 0.25),
    and every perturbed run ends on that orbit: recovered against the reference, none on the
    cycle itself, both reported. Under the Euler step the reference is the cycle to rounding and
    the outcomes are those of ``reference="cycle"``."""
    problem, result = coarse_oscillator
    kw = dict(magnitudes=[0.1, 1.0], runs=6, periods=3, feedback="clock",
              failure=lambda X: np.abs(X).max(axis=1) > 20)
    st = perturbation_study(result, problem, integrators=(("euler", 1), ("rk4", 4)), **kw)
    ref = st.reference["feedback/rk4"]
    assert ref["kind"] == "orbit" and ref["offset"] > 2 * st.settings["tol"] and ref["drift"] < 1e-3
    assert np.all(st.fraction("feedback/rk4") == 1.0)
    assert np.all(st.fraction("feedback/rk4", "on_cycle") == 0.0)
    assert np.all(st.cycle_distance["feedback/rk4"] > st.settings["tol"])
    assert st.reference["feedback/euler"]["offset"] < 1e-4
    plain = perturbation_study(result, problem, integrators=(("euler", 1),), reference="cycle", **kw)
    assert plain.reference["feedback/euler"]["kind"] == "cycle"
    np.testing.assert_array_equal(plain.outcome["feedback/euler"], st.outcome["feedback/euler"])
    np.testing.assert_allclose(plain.final_distance["feedback/euler"], st.final_distance["feedback/euler"],
                               atol=1e-4)
    np.testing.assert_array_equal(st.on_cycle["feedback/euler"], st.outcome["feedback/euler"] == "recovered")
    row = st.table()[0]
    assert row["feedback/rk4 recovered"] == 1.0 and row["feedback/rk4 on cycle"] == 0.0
    assert json.loads(json.dumps(st.summary()))["reference"]["feedback/rk4"]["kind"] == "orbit"
    assert np.shape(ref["projection"]) == (result.N, 2)


def test_reference_falls_back_to_the_cycle_and_says_why(coarse_oscillator):
    """An unperturbed run that fails, or has not settled within tol, is no reference."""
    problem, result = coarse_oscillator
    kw = dict(magnitudes=[0.1], runs=3, periods=2, feedback="clock", integrators=(("rk4", 4),))
    st = perturbation_study(result, problem, failure=lambda X: np.ones(len(X), dtype=bool), **kw)
    assert st.reference["feedback/rk4"]["kind"] == "cycle"
    assert "failed" in st.reference["feedback/rk4"]["note"]
    assert np.all(st.fraction("feedback/rk4", "failed") == 1.0)
    st = perturbation_study(result, problem, tol=1e-12, **kw)
    assert st.reference["feedback/rk4"]["kind"] == "cycle"
    assert "not settled" in st.reference["feedback/rk4"]["note"]
    np.testing.assert_array_equal(st.final_distance["feedback/rk4"], st.cycle_distance["feedback/rk4"])


@pytest.mark.parametrize("policy", ["clock", "feedforward"])
def test_floquet_multipliers_predict_a_perturbed_orbit(oscillator, oscillator_result, policy):
    """The multipliers are those of the simulated loop over one whole period: small pushes from
    node 0, one per component, followed for N steps beside an unpushed run, give a monodromy with
    the same multipliers
    (this checks the product's order and the node each step's law is taken from). The
    oscillator's clock law is stable (all inside the unit circle)."""
    from periodic_ocp.control.law import FeedbackLaw
    from periodic_ocp.control.policies import ClockPolicy, FeedforwardPolicy
    from periodic_ocp.studies.robustness import floquet_multipliers
    from periodic_ocp.simulation.simulate import simulate
    mult = floquet_multipliers(oscillator_result, oscillator, policy=policy)
    assert mult.shape == (2,)
    if policy == "clock":
        assert np.all(np.abs(mult) < 1.0)
    law = FeedbackLaw.from_result(oscillator_result, oscillator)
    eps = 1e-5 * law.means.std(axis=0)
    X0 = law.means[[0, 0, 0]] + np.vstack([np.diag(eps), np.zeros(2)])  # one push per component, one none
    make = ClockPolicy if policy == "clock" else FeedforwardPolicy
    roll = simulate(oscillator, make(law, np.zeros(3, dtype=int)), X0, steps=law.N, h=law.h, noise_scale=0.0)
    # against the unperturbed run: the cycle is an orbit to the solver's tolerance only
    M = ((roll.states[-1, :2] - roll.states[-1, 2]) / eps[:, None]).T  # columns: where each push went
    np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(M))), np.sort(np.abs(mult)), rtol=1e-3, atol=1e-6)


def test_floquet_multipliers_bad_input(oscillator, oscillator_result):
    from periodic_ocp.studies.robustness import floquet_multipliers
    for kwargs, field in ((dict(policy="mixture"), "policy"), (dict(delta=0.0), "delta")):
        with pytest.raises(InputError) as e:
            floquet_multipliers(oscillator_result, oscillator, **kwargs)
        assert e.value.field == field


# ---- memory: a study too large for the machine is refused before any run (issue 18) --------------
def _no_simulation(*args, **kwargs):
    raise AssertionError("the study started simulating before refusing")


@pytest.mark.parametrize("kwargs, field", [
    (dict(magnitudes=[1.0], runs=10 ** 5), "runs"),
    (dict(magnitudes=[1.0], runs=2, periods=10 ** 7), "periods"),
    (dict(magnitudes=list(np.linspace(0.1, 1.0, 10 ** 4)), runs=2, periods=1), "magnitudes"),
])
def test_study_beyond_the_memory_is_refused_up_front(oscillator, oscillator_result, monkeypatch, kwargs, field):
    """The runs' recorded states and projections grow as magnitudes x runs x periods x keys: the
    need is checked before the first run (it used to start, and refuse only inside simulate's own
    store, key by key, naming record_every)."""
    import periodic_ocp.studies.robustness as robustness
    monkeypatch.setenv("PERIODIC_OCP_MEMORY_LIMIT", "1M")
    monkeypatch.setattr(robustness, "simulate", _no_simulation)
    with pytest.raises(InputError) as e:
        perturbation_study(oscillator_result, oscillator, **kwargs)
    msg = str(e.value)
    assert e.value.field == field
    assert "perturbation study" in msg and "bytes" in msg and "available" in msg
    assert "fewer runs, magnitudes or periods" in msg


def test_study_memory_estimate_covers_the_peak(oscillator, oscillator_result):
    """The estimate is at least the study's measured peak (tracemalloc sees numpy's arrays), and
    not wildly more (measured 1.5 x)."""
    import tracemalloc
    from periodic_ocp.studies.robustness import study_memory_need
    kw = dict(magnitudes=[0.5, 1.0], runs=40, periods=2, integrators=(("euler", 1),))
    tracemalloc.start()
    try:
        st = perturbation_study(oscillator_result, oscillator, **kw)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    need = study_memory_need(2, 40, 2, st.settings["nodes_in_orbit"], 1, 2, 2)
    assert peak <= need <= 4 * peak


def test_record_every_beyond_one_period_is_refused(oscillator, oscillator_result):
    """With record_every > N' the last period holds no record, and S[-0:] judged every state."""
    N = oscillator_result.N
    with pytest.raises(InputError) as e:
        perturbation_study(oscillator_result, oscillator, magnitudes=[1.0], runs=2, periods=2,
                           record_every=N + 1, integrators=(("euler", 1),))
    assert e.value.field == "record_every" and str(N) in str(e.value)


def test_a_winding_cycle_is_judged_modulo_the_turn(pendulum, pendulum_result):
    """pendulum_rotation: the runs go on turning, so after five periods their angles are five
    turns from where they started; measured modulo the turn they are back on the orbit (the
    unperturbed run's, itself five turns on), and the figure's projections lie in the cycle's own
    turn."""
    problem, result = pendulum, pendulum_result
    st = perturbation_study(result, problem, magnitudes=[0.1, 1.0], runs=6, periods=5, feedback="clock",
                            integrators=(("euler", 1),))
    assert st.fraction("feedback/euler").tolist() == [1.0, 1.0]
    assert st.fraction("feedback/euler", "on_cycle").tolist() == [1.0, 1.0]
    lo, hi = st.cycle_projection.min(axis=0), st.cycle_projection.max(axis=0)
    P = st.projections["feedback/euler"][:, :, -result.N:]  # the last period, back on the orbit
    assert np.all(P.min(axis=(0, 1, 2)) > lo - 0.5 * (hi - lo)) and np.all(P.max(axis=(0, 1, 2)) < hi + 0.5 * (hi - lo))
