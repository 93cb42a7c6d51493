"""The floor-mode Newton globalisations: the trust-region subproblem against a dense solution,
the Gershgorin bound, and both globalisations reaching the same cycle."""

import numpy as np
import pytest

from periodic_ocp.linalg.banded import cyclic_banded
from periodic_ocp.errors import InputError
from periodic_ocp.solver.newton import _row_sum_bound, _tr_step
from periodic_ocp.options import Options
from periodic_ocp.linalg.blocks import dense_from_blocks
from periodic_ocp.results.status import Status
from periodic_ocp.solver.pipeline import build_ring, solve


def _indefinite_blocks(N=9, k=3, seed=0, shift=0.0):
    rng = np.random.default_rng(seed)
    diag = rng.standard_normal((N, k, k))
    diag = diag + diag.transpose(0, 2, 1) + shift * np.eye(k)
    sub = 0.5 * rng.standard_normal((N, k, k))
    return diag, sub


def test_row_sum_bound_matches_the_dense_matrix():
    diag, sub = _indefinite_blocks()
    ab = cyclic_banded(9, 3).assemble(diag, sub)
    H = dense_from_blocks(diag, sub)
    assert _row_sum_bound(ab) == pytest.approx(np.abs(H).sum(axis=1).max(), rel=1e-12)


@pytest.mark.parametrize("radius", [0.05, 0.3, 1.0, 5.0])
def test_trust_region_step_solves_the_shifted_system_on_the_boundary(radius):
    """Indefinite H: the step is -(H + mu I)^-1 g with H + mu I definite and |s| within
    [0.8, 1.25] radius (the accuracy the subproblem is solved to), and its model decrease is
    at least that of the Cauchy point (the steepest-descent minimiser in the ball)."""
    diag, sub = _indefinite_blocks()
    H = dense_from_blocks(diag, sub)
    g = np.random.default_rng(1).standard_normal((9, 3))
    band = cyclic_banded(9, 3)
    step, mu, corrected = _tr_step(band, band.assemble(diag, sub), g, 0.0, radius, 0.0, Options())
    assert corrected and mu > -np.linalg.eigvalsh(H)[0]
    s = step.reshape(-1)
    np.testing.assert_allclose((H + mu * np.eye(27)) @ s, -g.reshape(-1), atol=1e-9 * (1 + mu))
    assert 0.8 * radius <= np.linalg.norm(s) <= 1.25 * radius
    gv = g.reshape(-1)
    model = gv @ s + 0.5 * s @ H @ s
    t = radius / np.linalg.norm(gv)  # Cauchy point: along -g to the boundary or the minimum
    curv = gv @ H @ gv
    if curv > 0:
        t = min(t, (gv @ gv) / curv)
    cauchy = -t * (gv @ gv) + 0.5 * t * t * curv
    assert model <= cauchy + 1e-12


def test_trust_region_takes_the_newton_step_when_it_fits():
    diag, sub = _indefinite_blocks(shift=20.0)  # definite
    H = dense_from_blocks(diag, sub)
    assert np.linalg.eigvalsh(H)[0] > 0
    g = np.random.default_rng(2).standard_normal((9, 3))
    band = cyclic_banded(9, 3)
    step, mu, corrected = _tr_step(band, band.assemble(diag, sub), g, 0.0, 10.0, 0.0, Options())
    assert mu == 0.0 and not corrected
    np.testing.assert_allclose(step.reshape(-1), -np.linalg.solve(H, g.reshape(-1)), rtol=1e-10, atol=1e-12)


def test_both_globalisations_reach_the_same_cycle(oscillator):
    ring = build_ring(oscillator)
    for seed in range(4):
        ls = solve(oscillator, seed=seed, ring=ring)
        tr = solve(oscillator, seed=seed, ring=ring, globalization="trust-region")
        assert tr.status is Status.CONVERGED, tr.message
        assert tr.cost == pytest.approx(ls.cost, rel=1e-9)
        assert "radius" in tr.history[-1]


@pytest.mark.parametrize("kwargs, field", [
    (dict(globalization="dogleg"), "globalization"),
    (dict(tr_radius=0.0), "tr_radius"),
    (dict(tr_radius=10.0, tr_radius_max=1.0), "tr_radius"),
    (dict(tr_accept=0.5), "tr_accept"),
    (dict(tr_subproblem_iter=0), "tr_subproblem_iter"),
])
def test_bad_trust_region_options(kwargs, field):
    with pytest.raises(InputError) as e:
        Options(**kwargs)
    assert e.value.field == field
