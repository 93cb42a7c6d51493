"""The compiled-code layer's ring cache, rebinding, the gains' models and the Ring's core."""

import numpy as np
import pytest

from periodic_ocp.ring.build import compile_seconds, gains_model, rebind, ring_for, start_compiles
from periodic_ocp.ring import compiled_models as models, build as rings
from periodic_ocp.errors import InputError
from periodic_ocp.options import Options
from periodic_ocp.ring.mapped_edges import Evaluators, MappedEdges
from periodic_ocp.ring.likelihood import Ring


def test_a_ring_on_anothers_core_evaluates_as_its_own_build(oscillator):
    """Ring(core=...) is the rebinding constructor: the same core (no build), the new problem's
    values; a core of another size or mode is refused by name."""
    q = oscillator.with_options(sigma=oscillator.sigma)  # a distinct but equal problem
    built = Ring(oscillator, 12, 2.0, noise_floor=1e-3)
    on_core = Ring(q, 12, 3.0, noise_floor=1e-3, core=built.core)
    assert on_core.core is built.core and on_core.compile_info == [] and not on_core.compile
    X = np.random.default_rng(0).normal(size=(12, 2))
    a, b = on_core.derivatives(X), Ring(q, 12, 3.0, noise_floor=1e-3).derivatives(X)
    assert a.value == b.value and np.array_equal(a.diag, b.diag) and np.array_equal(a.grad, b.grad)
    for kwargs in (dict(N=13), dict(hessian="gauss-newton"), dict(singular_noise="exact")):
        args = {**dict(N=12, hessian="exact", singular_noise="floor"), **kwargs}
        with pytest.raises(InputError) as err:
            Ring(q, args.pop("N"), 2.0, core=built.core, **args)
        assert err.value.field == "core"
    assert isinstance(built.core, MappedEdges) and isinstance(built.core.evaluators, Evaluators)


def test_ring_for_keeps_compiled_rings_and_rebinds_them(oscillator, tmp_path, monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(rings, "_RINGS", type(rings._RINGS)())
    opts = Options(compile=True)
    first = ring_for(oscillator, 12, 2.0, opts)
    assert first.compile and first.compile_info
    again = ring_for(oscillator, 12, 2.0, opts)
    assert again is first  # the same problem: the kept ring itself
    other = oscillator.with_options(sigma=oscillator.sigma)
    rebound = ring_for(other, 12, 2.0, opts)
    assert rebound is not first and rebound.core is first.core and rebound.problem is other
    assert rebound.compile_info == [] and compile_seconds(rebound) == 0.0
    assert rebind(first, oscillator) is first
    # uncompiled rings are not kept
    plain = Options()
    assert ring_for(oscillator, 12, 2.0, plain) is not ring_for(oscillator, 12, 2.0, plain)
    # the cache is bounded
    for N in range(13, 13 + rings.RING_CACHE_SIZE):
        ring_for(oscillator, N, 2.0, opts)
    assert len(rings._RINGS) == rings.RING_CACHE_SIZE
    assert ring_for(oscillator, 12, 2.0, opts).core is not first.core


def test_gains_model_is_kept_per_ring_without_touching_the_ring(oscillator, tmp_path, monkeypatch):
    """The riccati gains' model is made once per ring and step, held by the layer (no attribute
    on the ring), and its compiles count in compile_seconds(ring)."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(models, "LOADED_MODELS", {})  # none loaded in this process yet: they compile here
    monkeypatch.setattr(models, "LOADED_NODES", {})
    opts = Options(compile=True)
    ring = Ring(oscillator, 12, 2.0)
    attributes = set(vars(ring))
    model = gains_model(ring, 0.25, opts)
    assert gains_model(ring, 0.25, opts) is model and gains_model(ring, 0.5, opts) is not model
    assert set(vars(ring)) == attributes
    assert model.compile_info and compile_seconds(ring) == pytest.approx(
        sum(i["compile_seconds"] for m in (model, gains_model(ring, 0.5, opts)) for i in m.compile_info))
    other = Ring(oscillator, 12, 2.0)
    plain = gains_model(other, 0.25, Options())
    assert plain is not model and plain.compile_info == () and compile_seconds(other) == 0.0
    x, u = np.array([0.3, -0.2]), np.array([0.1])
    for a, b in zip(model.step_derivatives(x, u), plain.step_derivatives(x, u)):
        assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)


def test_start_compiles_starts_the_ring_and_the_gains_model_then_nothing(oscillator, tmp_path, monkeypatch):
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(models, "LOADED_NODES", {})  # none loaded in this process yet
    opts = Options(compile=True)
    started = start_compiles(oscillator, 12, 2.0, opts)
    # the oscillator's B is constant: its gains' model is assembled from its node libraries
    assert sorted(started) == sorted(["map12_edge_value", "edge_derivs", "node_value", "node_first",
                                      "node_curvature", "node_cost_hessian"])
    assert start_compiles(oscillator, 12, 2.0, opts) == []  # compiling already
    exact = opts.replace(singular_noise="exact", backend="ipopt")  # no gains model, the first-order map
    assert sorted(start_compiles(oscillator, 12, 2.0, exact)) == sorted(
        ["map12_edge_value", "edge_derivs", "map12_edge_constraint", "map12_edge_first"])
    ring = ring_for(oscillator, 12, 2.0, opts)  # waits for its compiles
    assert all(i["background"] for i in ring.compile_info)
