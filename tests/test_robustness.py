"""Perturbation studies (the paper's Fig. 4) on the oscillator: outcomes, pairing, bad input."""

import json

import numpy as np
import pytest

from periodic_ocp.errors import InputError
from periodic_ocp.plotting import plot_robustness
from periodic_ocp.robustness import OUTCOMES, perturbation_study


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
])
def test_bad_input(oscillator, oscillator_result, kwargs, field):
    with pytest.raises(InputError) as e:
        perturbation_study(oscillator_result, oscillator, **kwargs)
    assert e.value.field == field


def test_unconverged_result_is_refused(oscillator):
    from periodic_ocp.solver import solve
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
