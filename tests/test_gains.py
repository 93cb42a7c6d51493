"""The gains stage: compute_gains reproduces the three sources the solve stored."""

from __future__ import annotations

import numpy as np

from periodic_ocp.ring.euler_model import discrete_model
from periodic_ocp.solver.gains import Gains, compute_gains
from periodic_ocp.solver.pipeline import build_ring


def test_compute_gains_reproduces_the_solved_gains(oscillator, oscillator_result):
    r = oscillator_result
    ring = build_ring(oscillator)
    d = ring.derivatives(r.means, exact_hessian=True)
    blocks = (d.diag + r.ridge_shift * np.eye(2), d.sub)
    args = dict(problem=oscillator, means=r.means, controls=r.controls, cov=r.cov, cov_next=r.cov_next,
                blocks=blocks, P=np.asarray(r.closure_P), h=r.h, chain_periods=r.options["chain_periods"])
    g = compute_gains(**args, model=discrete_model(oscillator, r.h))
    assert isinstance(g, Gains)
    for got, stored in ((g.ring, r.gains_ring), (g.chain, r.gains_chain), (g.riccati, r.gains_riccati)):
        assert got.shape == (r.N, 2, 2)
        np.testing.assert_allclose(got, stored, rtol=1e-9, atol=1e-9 * np.abs(stored).max())
    # the ring's own conditional by hand: K_i = C_i S_i^-1
    np.testing.assert_allclose(g.ring[3], r.cov_next[3] @ np.linalg.inv(r.cov[3]), rtol=1e-8)
    # no discrete model (the exact singular-noise mode): no riccati gains
    assert compute_gains(**args, model=None).riccati is None
