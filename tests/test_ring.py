"""The ring likelihood: value, exact derivatives (against finite differences and against CasADi's
whole-ring Hessian), Gauss-Newton, closures, sparsity."""

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

from periodic_ocp.ring.libraries import compiled_ring
from periodic_ocp.compiled import codegen
from periodic_ocp.ring.libraries import library_names, ring_provenance, start_ring_compiles
from periodic_ocp.ring.edges import EdgeFunctions
from periodic_ocp.ring.likelihood import Ring

from conftest import coupled_problem, rotor_problem


def dense_hessian(d, N, n):
    H = np.zeros((N * n, N * n))
    for i in range(N):
        j = (i + 1) % N
        H[i * n:(i + 1) * n, i * n:(i + 1) * n] += d.diag[i]
        H[j * n:(j + 1) * n, i * n:(i + 1) * n] += d.sub[i]
        H[i * n:(i + 1) * n, j * n:(j + 1) * n] += d.sub[i].T
    return H


def reference_value(problem, X, period, eps):
    """l(X) written out directly from method notes section 1, for a constant or varying B."""
    N, n = X.shape
    h = period / N
    Xn = np.roll(X, -1, axis=0)
    Xn[-1] = problem.closure_P @ X[0] + problem.closure_c
    a, B, q = problem.evaluate(X)
    total = 0.0
    for i in range(N):
        d = X[i] + h * a[i] - Xn[i]
        S = h * (problem.sigma ** 2 * B[i] @ B[i].T + eps * np.eye(n))
        total += h * q[i] + 0.5 * d @ np.linalg.solve(S, d)
        if not problem.noise_is_constant:
            # normaliser, less the X-independent floor constant (see periodic_ocp.ring.likelihood)
            total += 0.5 * np.linalg.slogdet(S)[1] - 0.5 * (n - problem.m) * np.log(eps * h)
    return total


CASES = [("oscillator", 1e-2), ("rotor", 1e-3), ("coupled", 1e-2)]


def make(name, oscillator):
    return {"oscillator": oscillator, "rotor": rotor_problem(), "coupled": coupled_problem()}[name]


@pytest.mark.parametrize("name,eps", CASES)
def test_value_matches_direct_formula(name, eps, oscillator):
    p = make(name, oscillator)
    N, T = 9, 3.0
    ring = Ring(p, N, T, noise_floor=eps)
    X = np.random.default_rng(1).normal(size=(N, p.n))
    assert ring.value(X) == pytest.approx(reference_value(p, X, T, eps), rel=1e-12)
    assert ring.value(X, period=5.0) == pytest.approx(reference_value(p, X, 5.0, eps), rel=1e-12)
    assert ring.value(X, noise_floor=3 * eps) == pytest.approx(reference_value(p, X, T, 3 * eps), rel=1e-12)


@pytest.mark.parametrize("name,eps", CASES)
def test_gradient_and_hessian_against_finite_differences(name, eps, oscillator):
    p = make(name, oscillator)
    N, T = 7, 3.0
    ring = Ring(p, N, T, noise_floor=eps)
    rng = np.random.default_rng(2)
    X = 0.8 * rng.normal(size=(N, p.n))
    d = ring.derivatives(X)
    step = 1e-6
    g_fd = central_jacobian(ring.value, X, step).reshape(X.shape)
    H_fd = central_jacobian(lambda Y: ring.derivatives(Y).grad, X, step)
    # central differences: truncation O(step^2 |l'''|), a small fraction of the gradient's scale,
    # and rounding O(eps sum|l_i| / step) from the edge terms' magnitudes
    scale_g = np.abs(g_fd).max()
    rounding = 10 * np.finfo(float).eps * np.abs(ring.edge_values(X)).sum() / step
    assert np.abs(g_fd - d.grad).max() <= 1e-6 * scale_g + rounding
    H = dense_hessian(d, N, p.n)
    assert np.abs(H - H_fd).max() <= 1e-5 * np.abs(H).max()
    assert np.allclose(H, H.T, atol=1e-12 * np.abs(H).max())


@pytest.mark.parametrize("name,eps", CASES)
def test_blocks_equal_casadi_whole_ring_hessian(name, eps, oscillator):
    p = make(name, oscillator)
    N = 6
    ring = Ring(p, N, 2.5, noise_floor=eps)
    X = np.random.default_rng(3).normal(size=(N, p.n))
    l, g, H = ring.full()["function"](X.reshape(-1))
    d = ring.derivatives(X)
    assert float(l) == pytest.approx(d.value, rel=1e-12)
    assert np.allclose(np.asarray(g).reshape(N, p.n), d.grad, rtol=1e-10, atol=1e-10 * np.abs(d.grad).max())
    Hd = np.asarray(H.full())
    assert np.abs(Hd - dense_hessian(d, N, p.n)).max() <= 1e-10 * np.abs(Hd).max()


def test_gauss_newton_drops_exactly_the_second_order_dynamics_term(oscillator):
    """GN Hessian = h q'' + J_d^T Sigma^-1 J_d; the exact one adds U = sum_k d_k (Sigma^-1 a_xx)_k."""
    N, T, eps = 8, 4.0, 1e-2
    exact = Ring(oscillator, N, T, noise_floor=eps)
    gn = Ring(oscillator, N, T, hessian="gauss-newton", noise_floor=eps)
    X = np.random.default_rng(4).normal(size=(N, 2))
    de, dg = exact.derivatives(X), gn.derivatives(X)
    assert np.allclose(de.grad, dg.grad, rtol=1e-13, atol=1e-9)  # the gradient is exact in both
    h = T / N
    W = np.linalg.inv(np.diag([eps, oscillator.sigma ** 2 + eps])) / h
    for i in range(N):
        x1, x2 = X[i]
        a_x = np.array([[0, 1], [-x1 ** 2 / 2, -x2 ** 2 / 2]])
        dvec = exact.residuals(X)[i]
        # second derivatives of a_2 = -(x1^3 + x2^3)/6: diag(-x1, -x2)
        U = (W @ dvec)[1] * h * np.diag([-x1, -x2])
        diff = de.diag[i] - dg.diag[i]
        assert np.allclose(diff, U, rtol=1e-9, atol=1e-9 * max(1, np.abs(U).max()))
        Jd = np.hstack([np.eye(2) + h * a_x, -np.eye(2)])
        assert np.allclose(dg.sub[i], (Jd.T @ W @ Jd)[2:, :2], rtol=1e-10)


def test_hessian_nonzeros_as_in_the_paper(oscillator):
    ring = Ring(oscillator, 150, 7.5)
    assert ring.hessian_shape() == (300, 300)
    assert ring.hessian_nnz() == 1800  # the paper's 300 x 300 with 1800 nonzeros


def two_oscillators(P=None):
    """n = 4: two uncoupled oscillators, so an edge's Hessian is sparse (two 4 x 4 blocks of the
    eight states) and a closure that swaps or mixes them changes the ring's pattern."""
    from periodic_ocp.problem.problem import problem_from_expressions
    x = ca.SX.sym("x", 4)
    drift = ca.vertcat(x[1], -x[0] - x[1] * (x[0] ** 2 - 1), x[3], -x[2] - 0.5 * x[3] * (x[2] ** 2 - 1))
    B = ca.DM([[0, 0], [1, 0], [0, 0], [0, 1]])
    cost = x[0] ** 4 + x[2] ** 2 * x[3] ** 2
    return problem_from_expressions("two", x, drift, B, cost, sigma=1.0, closure_P=P, state_names=("a", "da", "b", "db"),
                                    initial_guess=lambda N, T, rng: np.ones((N, 4)))


SWAP = np.eye(4)[[2, 3, 0, 1]]
MIX = np.eye(4)
MIX[:2, :2] = [[0.6, -0.8], [0.8, 0.6]]


@pytest.mark.parametrize("closure", ["identity", "swap", "mix", "oscillator", "coupled"])
def test_hessian_nonzeros_equal_casadi_whole_ring_sparsity(closure, oscillator, coupled):
    """hessian_nnz assembles the edge pattern; CasADi's whole-ring Hessian is the reference: for
    sparse edges with the identity closure, a permutation and a partial rotation (whose images of
    the last edge's pattern differ), and for dense ones."""
    problem = {"identity": two_oscillators(), "swap": two_oscillators(SWAP), "mix": two_oscillators(MIX),
               "oscillator": oscillator, "coupled": coupled}[closure]
    for N, mode in ((3, "floor"), (7, "floor"), (7, "exact")):
        if mode == "exact" and (problem.m == problem.n or (not problem.noise_is_constant and problem.noise_perp is None)):
            continue  # no exact mode for these
        ring = Ring(problem, N, 2.0, singular_noise=mode)
        ours = ring.hessian_pattern()
        ref = ring.full()["function"].sparsity_out(2)
        rows, cols = ref.get_triplet()
        assert ring.hessian_nnz() == ref.nnz() == ours.nnz
        assert ours[np.asarray(rows), np.asarray(cols)].all()
    if closure in ("identity", "swap", "mix"):
        assert ours.nnz < ours.shape[0] ** 2 // 2  # sparse edges: the check has something to miss


def test_affine_closure_is_folded_into_the_graph():
    p = rotor_problem()
    N = 10
    ring = Ring(p, N, 2 * np.pi, noise_floor=1e-3)
    X = p.make_initial_guess(N, 2 * np.pi, seed=0)
    nxt = ring.next_states(X)
    assert np.allclose(nxt[-1], X[0] + [2 * np.pi, 0])
    # shifting every angle by a full turn is a symmetry of the rotor ring: value unchanged
    assert ring.value(X + [2 * np.pi, 0]) == pytest.approx(ring.value(X), rel=1e-12)


def test_mirror_closure_half_ring_reproduces_full_cycle(oscillator):
    """The oscillator is odd: its cycle satisfies x(t + T/2) = -x(t). A half-period ring with the
    closure P = -I must then find the same cycle at half the cost."""
    from periodic_ocp.solver.pipeline import solve
    full = solve(oscillator, seed=0)
    half_problem = oscillator.with_options(closure_P=-np.eye(2))
    # started on the full cycle (no continuation, which would let the phase slide) it stays there
    half = solve(half_problem, N=75, period=3.75, X0=full.means[:75], continuation="none")
    assert full.converged and half.converged
    assert half.cost == pytest.approx(full.cost / 2, rel=1e-9)
    assert np.allclose(half.means, full.means[:75], atol=1e-6)
    assert np.allclose(half.next_means[-1], -half.means[0])


def test_exact_singular_noise_constraints(oscillator):
    ring = Ring(oscillator, 12, 3.0, singular_noise="exact")
    assert ring.r == 1
    X = np.random.default_rng(5).normal(size=(12, 2))
    c = ring.constraints(X)
    # N_perp spans the x1 direction: the constraint is the x1 residual (up to sign)
    assert np.allclose(np.abs(c[:, 0]), np.abs(ring.residuals(X)[:, 0]))
    d = ring.derivatives(X, lam=np.zeros((12, 1)))
    J = central_jacobian(ring.constraints, X, 1e-6).reshape(12, 1, 12, 2)  # (edge, r, node, n)
    for i in (0, 11):
        for j in range(2):
            assert np.isclose(J[i, 0, i, j], d.jac_self[i, 0, j], atol=1e-8)
            assert np.isclose(J[(i - 1) % 12, 0, i, j], d.jac_next[(i - 1) % 12, 0, j], atol=1e-8)


def test_state_dependent_noise_exact_mode_needs_noise_perp(coupled):
    from periodic_ocp.errors import InputError
    with pytest.raises(InputError) as err:
        Ring(coupled, 10, 1.0, singular_noise="exact")
    assert err.value.field == "noise_perp"


def test_compiled_ring_matches_and_is_cached(oscillator, tmp_path, monkeypatch):
    """A compiled ring evaluates generated C; the second build loads it from the cache."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    vm = Ring(oscillator, 20, 2.0)
    first = compiled_ring(oscillator, 20, 2.0)
    assert first.compile_info and not any(i["cached"] for i in first.compile_info)
    second = compiled_ring(oscillator, 20, 2.0)
    assert all(i["cached"] for i in second.compile_info) and second.compile_seconds == 0.0
    X = np.random.default_rng(6).normal(size=(20, 2))
    a, b = vm.derivatives(X), second.derivatives(X)
    assert a.value == b.value
    assert np.array_equal(a.grad, b.grad) and np.array_equal(a.diag, b.diag) and np.array_equal(a.sub, b.sub)
    # another problem (a different c_x) gets another library
    from periodic_ocp import load_problem
    other = compiled_ring(load_problem("oscillator", c_x=3.0), 20, 2.0)
    assert not any(i["cached"] for i in other.compile_info)


@pytest.mark.parametrize("compile_", [False, True])
def test_threaded_hessians_equal_serial(oscillator, coupled, tmp_path, monkeypatch, compile_):
    """threads > 1 maps the (compiled) edge Function over threads: the same numbers, bit for bit,
    in both singular-noise modes and for the first-order Function."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    for problem, mode in ((oscillator, "exact"), (coupled, "floor")):
        make = compiled_ring if compile_ else Ring
        serial = make(problem, 12, 2.0, singular_noise=mode, threads=1)
        threaded = make(problem, 12, 2.0, singular_noise=mode, threads=3)
        assert serial.threads == 1 and threaded.threads == 3
        rng = np.random.default_rng(7)
        X = rng.normal(size=(12, problem.n))
        lam = rng.normal(size=(12, serial.r)) if serial.r else None
        a, b = serial.derivatives(X, lam), threaded.derivatives(X, lam)
        for name in ("value", "grad", "diag", "sub", "constraints", "jac_self", "jac_next"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
        fa, fb = serial.first_derivatives(X), threaded.first_derivatives(X)
        assert fa.value == a.value and np.array_equal(fa.grad, a.grad) and fb.diag is None
        if serial.r:
            assert np.array_equal(fa.jac_self, a.jac_self) and np.array_equal(fa.jac_next, a.jac_next)


def test_threads_default_and_bad_value(oscillator):
    from periodic_ocp.errors import InputError
    assert Ring(oscillator, 12, 2.0).threads == 1  # uncompiled: serial by default
    with pytest.raises(InputError) as err:
        Ring(oscillator, 12, 2.0, threads=-1)
    assert err.value.field == "threads"


@pytest.mark.parametrize("hessian, mode", [("exact", "floor"), ("gauss-newton", "exact")])
def test_library_names_are_what_a_compiled_ring_loads(oscillator, tmp_path, monkeypatch, hessian, mode):
    """start_ring_compiles decides from library_names, with no symbolic build, whether a ring's
    libraries are all cached: the names must be those a build loads, first-order map included."""
    from pathlib import Path
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    started = start_ring_compiles(oscillator, 12, hessian=hessian, singular_noise=mode, first_derivatives=True)
    assert sorted(started) == sorted(library_names(oscillator, 12, hessian, mode, True))
    with monkeypatch.context() as m:  # still compiling: nothing to start, and no symbolic build to see it
        m.setattr(EdgeFunctions, "__init__", lambda *a: pytest.fail("built symbolically to find the compiles running"))
        assert start_ring_compiles(oscillator, 12, hessian=hessian, singular_noise=mode, first_derivatives=True) == []
    ring = compiled_ring(oscillator, 12, 2.0, hessian=hessian, singular_noise=mode)
    ring.build_first_derivatives()
    assert sorted(Path(i["path"]).name.rsplit("_", 1)[0] for i in ring.compile_info) == sorted(n for n, _ in started)
    assert all(i["background"] and i["compiler_seconds"] > 0 for i in ring.compile_info)
    monkeypatch.setattr(EdgeFunctions, "__init__", lambda *a: pytest.fail("built symbolically to find the cache full"))
    assert start_ring_compiles(oscillator, 12, hessian=hessian, singular_noise=mode, first_derivatives=True) == []


@pytest.mark.parametrize("hessian, mode", [("exact", "floor"), ("exact", "exact"), ("gauss-newton", "exact")])
def test_a_ring_from_recorded_libraries_builds_no_hessian_symbolically(oscillator, tmp_path, monkeypatch,
                                                                         hessian, mode):
    """With every library recorded, a compiled ring loads its edge derivatives without building
    their Hessians symbolically (the costly part of a build), and computes what a ring built
    symbolically does; the symbolic Function is still there on demand."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    compiled_ring(oscillator, 12, 2.0, hessian=hessian, singular_noise=mode)
    calls = []
    real = ca.hessian
    monkeypatch.setattr(ca, "hessian", lambda *a: calls.append(1) or real(*a))
    ring = compiled_ring(oscillator, 12, 2.0, hessian=hessian, singular_noise=mode)
    assert calls == [] and ring.core.functions.derivatives.cache_info().currsize == 0
    assert all(i["cached"] for i in ring.compile_info)
    monkeypatch.setattr(ca, "hessian", real)
    plain = Ring(oscillator, 12, 2.0, hessian=hessian, singular_noise=mode)
    rng = np.random.default_rng(2)
    X = rng.normal(size=(12, oscillator.n))
    lam = rng.normal(size=(12, plain.r)) if plain.r else None
    for exact in (False, True):
        a, b = ring.derivatives(X, lam, exact_hessian=exact), plain.derivatives(X, lam, exact_hessian=exact)
        assert np.allclose(a.diag, b.diag, rtol=1e-12, atol=1e-12) and np.allclose(a.sub, b.sub, rtol=1e-12, atol=1e-12)
        assert np.allclose(a.grad, b.grad, rtol=1e-12, atol=1e-12)
    assert ring.edge_derivs.name() == "edge_derivs" and ring.edge_derivs.n_out() == plain.edge_derivs.n_out()


def test_a_record_naming_another_problems_library_is_not_used(oscillator, tmp_path, monkeypatch, caplog):
    """A provenance record that names the library of another problem (a corrupted cache) fails
    the cheap check: the ring warns, builds symbolically, compiles its own library and computes
    its own derivatives."""
    import dataclasses
    import logging
    from pathlib import Path
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    other = dataclasses.replace(oscillator, sigma=2 * oscillator.sigma)
    theirs = compiled_ring(other, 12, 2.0)
    their_lib = next(i for i in theirs.compile_info if Path(i["path"]).name.startswith("edge_derivs_"))
    memo = codegen.record_path(tmp_path, "edge_derivs", ring_provenance(oscillator, "exact", "floor", 12),
                                codegen.DEFAULT_FLAGS)
    memo.parent.mkdir(exist_ok=True)
    memo.write_text(their_lib["key"])  # our record, their library
    with caplog.at_level(logging.WARNING, logger="periodic_ocp.codegen"):
        ours = compiled_ring(oscillator, 12, 2.0)
    assert "does not pass its check" in caplog.text
    mine = next(i for i in ours.compile_info if Path(i["path"]).name.startswith("edge_derivs_"))
    assert mine["path"] != their_lib["path"]
    X = np.random.default_rng(4).normal(size=(12, oscillator.n))
    want = Ring(oscillator, 12, 2.0).derivatives(X)
    got = ours.derivatives(X)
    assert np.allclose(got.diag, want.diag, rtol=1e-12, atol=1e-12) and np.allclose(got.grad, want.grad, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("ours, theirs, mode", [("exact", "gauss-newton", "floor"),
                                                ("gauss-newton", "exact", "exact")])
def test_a_record_naming_the_other_hessian_kinds_library_is_not_used(oscillator, tmp_path, monkeypatch, caplog,
                                                                     ours, theirs, mode):
    """The two Hessian kinds' libraries agree in value, gradient and constraints: only the check
    of H (against the symbolic Hessian-vector product of the ring's own kind) tells them apart.
    A record that names the other kind's library is refused, and the ring computes its own H."""
    import logging
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    other = compiled_ring(oscillator, 12, 2.0, hessian=theirs, singular_noise=mode)
    memo = codegen.record_path(tmp_path, "edge_derivs", ring_provenance(oscillator, theirs, mode, 12),
                                codegen.DEFAULT_FLAGS)
    their_key = memo.read_text()
    mine = codegen.record_path(tmp_path, "edge_derivs", ring_provenance(oscillator, ours, mode, 12),
                                codegen.DEFAULT_FLAGS)
    mine.write_text(their_key)  # our record, the other kind's library
    with caplog.at_level(logging.WARNING, logger="periodic_ocp.codegen"):
        ring = compiled_ring(oscillator, 12, 2.0, hessian=ours, singular_noise=mode)
    assert "does not pass its check" in caplog.text
    rng = np.random.default_rng(5)
    X = rng.normal(size=(12, oscillator.n))
    lam = rng.normal(size=(12, ring.r)) if ring.r else None
    want = Ring(oscillator, 12, 2.0, hessian=ours, singular_noise=mode).derivatives(X, lam)
    got, wrong = ring.derivatives(X, lam), other.derivatives(X, lam)
    assert np.allclose(got.diag, want.diag, rtol=1e-12, atol=1e-12) and np.allclose(got.sub, want.sub, rtol=1e-12, atol=1e-12)
    assert np.allclose(wrong.grad, want.grad, rtol=1e-12, atol=1e-12)  # what the cheap check saw
    assert not np.allclose(wrong.diag, want.diag, rtol=1e-6, atol=1e-8)  # and what it could not


@pytest.mark.parametrize("mode", ["floor", "exact"])
def test_gauss_newton_ring_shares_the_exact_rings_derivatives_library(oscillator, tmp_path, monkeypatch, mode):
    """A Gauss-Newton ring's exact derivatives (for the posterior) are the exact ring's
    edge_derivs: after an exact ring has compiled, the Gauss-Newton ring loads that library
    (found by the exact ring's provenance record) and compiles only its own Hessian's."""
    from pathlib import Path
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    exact = compiled_ring(oscillator, 12, 2.0, singular_noise=mode)
    shared = next(i["path"] for i in exact.compile_info if Path(i["path"]).name.startswith("edge_derivs_"))
    started = start_ring_compiles(oscillator, 12, hessian="gauss-newton", singular_noise=mode)
    assert started == [("edge_derivs", "gauss-newton")]
    gn = compiled_ring(oscillator, 12, 2.0, hessian="gauss-newton", singular_noise=mode)
    derivs = [i for i in gn.compile_info if Path(i["path"]).name.startswith("edge_derivs_")]
    assert len(derivs) == 2 and [i["path"] for i in derivs].count(shared) == 1
    reused = next(i for i in derivs if i["path"] == shared)
    assert reused["cached"] and reused["key_from"] == "provenance"
    own = next(i for i in derivs if i["path"] != shared)
    assert own["background"] and own["compiler_seconds"] > 0
    X = np.random.default_rng(0).normal(size=(12, oscillator.n))
    lam = np.random.default_rng(1).normal(size=(12, exact.r)) if exact.r else None
    want, got = exact.derivatives(X, lam), gn.derivatives(X, lam, exact_hessian=True)
    assert np.array_equal(got.diag, want.diag) and np.array_equal(got.sub, want.sub)
    assert not np.allclose(gn.derivatives(X, lam).diag, want.diag)  # its own Hessian is another
