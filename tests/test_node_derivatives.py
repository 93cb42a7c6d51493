"""The nodes form of a ring's edges (issue 19): each edge's value, gradient, Hessian, constraints
and constraint Jacobian assembled in numpy from per-node derivatives of the drift and the state
cost (:mod:`periodic_ocp.ring.node_derivatives`), against the symbolic edge Functions
(``edge_form="symbolic"``, :mod:`periodic_ocp.ring.edges`), at random states, in both singular-noise
modes and both Hessian kinds, with identity and non-symmetric closures; against central
differences of the value (an independent reference); through a whole Newton solve; and the
compiled node libraries: one set shared by every ring of a problem, loaded from their records
without a symbolic Hessian, checked, and swapped in by a background compile.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from finite_differences import central_jacobian

from periodic_ocp import load_problem, problem_from_expressions
from periodic_ocp.ring import node_derivatives
from periodic_ocp.ring import background
from periodic_ocp.compiled import codegen
from periodic_ocp.ring.background import BackgroundEvaluators
from periodic_ocp.ring.libraries import (compiled_ring, library_names, node_check, node_provenance,
                                         start_ring_compiles)
from periodic_ocp.errors import InputError
from periodic_ocp.ring.node_derivatives import NodeFunctions, curvature_columns
from periodic_ocp.ring.likelihood import Ring
from periodic_ocp.ring.mapped_edges import MappedEdges, resolve_edge_form
from periodic_ocp.solver.pipeline import solve

from conftest import coupled_problem
from test_mutations_core import CLOSURES, closed_problem

TOL = 1e-10  # relative to the largest entry of the symbolic path's array

P4 = np.array([[0.6, 0.8, 0.0, 0.1], [-0.8, 0.6, 0.2, 0.0], [0.0, 0.0, 0.0, 1.0], [0.3, 0.0, 1.0, 0.0]])
C4 = np.array([0.1, -0.2, 0.0, 0.3])


def four_state_problem(k: float = 1.0):
    """n = 4, a constant tall B (m = 2, so r = 2 in the exact mode), a nonlinear coupled drift
    (``k`` scales its nonlinear part) and cost, and a dense non-symmetric closure P with an offset."""
    x = ca.SX.sym("x", 4)
    drift = ca.vertcat(x[1] + 0.2 * k * ca.sin(x[2]), -x[0] - 0.3 * x[1] + 0.1 * k * x[0] * x[3],
                       x[3] - 0.2 * k * x[2] ** 2 * x[0], -x[2] - 0.4 * x[3] + 0.3 * k * ca.cos(x[1]))
    B = ca.DM([[0.3, 0.0], [1.0, 0.2], [0.0, 0.0], [0.1, 1.0]])
    cost = x[0] ** 2 + 0.5 * x[1] ** 2 + 0.2 * x[2] ** 2 * x[3] + 0.1 * x[3] ** 4 + 0.1 * x[0] * x[1] * x[2]
    return problem_from_expressions("four", x, drift, B, cost, sigma=0.5, state_names=("a", "b", "c", "d"),
                                    N=7, period=1.4, closure_P=P4, closure_c=C4)


@pytest.fixture(scope="module")
def problems():
    out = {"oscillator": load_problem("oscillator"), "four": four_state_problem()}
    out.update({f"closed-{name}": closed_problem(P, c, tall=True) for name, (P, c) in CLOSURES.items()})
    return out


@pytest.fixture(scope="module")
def walker(walker_problem):
    return walker_problem


def rel(got, want) -> float:
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape
    return float(np.abs(got - want).max() / max(np.abs(want).max(), 1e-300)) if want.size else 0.0


def states(problem, N: int, seed: int, scale: float = 0.5, around=None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.zeros((N, problem.n)) if around is None else around
    return base + scale * rng.normal(size=(N, problem.n))


def assert_same(sym: Ring, nod: Ring, X: np.ndarray, lam, kinds=(False, True), **at):
    """Every output of the nodes ring equal to the symbolic one's at X to TOL relative."""
    assert nod.edge_form == "nodes" and sym.edge_form == "symbolic"
    errors = {}
    assert abs(nod.value(X, **at) - sym.value(X, **at)) <= TOL * abs(sym.value(X, **at))
    errors["edge_values"] = rel(nod.edge_values(X, **at), sym.edge_values(X, **at))
    errors["constraints"] = rel(nod.constraints(X, **at), sym.constraints(X, **at))
    a, b = sym.first_derivatives(X, **at), nod.first_derivatives(X, **at)
    assert b.diag is None and b.sub is None
    errors["first value"] = abs(b.value - a.value) / abs(a.value)
    errors["first grad"] = rel(b.grad, a.grad)
    for name in ("constraints", "jac_self", "jac_next"):
        assert (getattr(a, name) is None) == (getattr(b, name) is None)
        if getattr(a, name) is not None:
            errors[f"first {name}"] = rel(getattr(b, name), getattr(a, name))
    for exact in kinds:
        a = sym.derivatives(X, lam, exact_hessian=exact, **at)
        b = nod.derivatives(X, lam, exact_hessian=exact, **at)
        errors[f"value {exact}"] = abs(b.value - a.value) / abs(a.value)
        errors[f"value_abs {exact}"] = abs(b.value_abs - a.value_abs) / a.value_abs
        for name in ("grad", "diag", "sub", "constraints", "jac_self", "jac_next"):
            assert (getattr(a, name) is None) == (getattr(b, name) is None), name
            if getattr(a, name) is not None:
                errors[f"{name} {exact}"] = rel(getattr(b, name), getattr(a, name))
    bad = {k: v for k, v in errors.items() if not v <= TOL}
    assert not bad, bad


# ---- the nodes form against the symbolic edge Functions --------------------------------------------
@pytest.mark.parametrize("name", ["oscillator", "four", "closed-swap", "closed-mix", "closed-shear"])
@pytest.mark.parametrize("mode", ["floor", "exact"])
@pytest.mark.parametrize("hessian", ["exact", "gauss-newton"])
def test_nodes_form_matches_the_symbolic_edges(problems, name, mode, hessian):
    """Value, edge values, constraints, first derivatives and both Hessians (the ring's kind and
    the exact one), gradients, Jacobian blocks: equal to 1e-10 at random X and multipliers,
    also at another period and noise floor than the ring's (W depends on both)."""
    p = problems[name]
    N, T = 7, 1.3
    sym = Ring(p, N, T, hessian=hessian, singular_noise=mode, edge_form="symbolic")
    nod = Ring(p, N, T, hessian=hessian, singular_noise=mode, edge_form="nodes")
    assert nod.exact_constraints == sym.exact_constraints and nod.r == sym.r
    assert nod.exact_constraints == (mode == "exact")  # every problem here has B tall
    for seed in (0, 1):
        X = states(p, N, seed)
        lam = np.random.default_rng(seed + 10).normal(size=(N, sym.r)) if sym.r else None
        assert_same(sym, nod, X, lam)
    assert_same(sym, nod, states(p, N, 2), None, period=2.1, noise_floor=1e-3)


def test_nodes_form_matches_the_symbolic_edges_on_the_walker(walker):
    """The walker (23 states, 6 noise channels, the mirror closure), built only, at a perturbed
    slice of its initial guess: both modes, with a Gauss-Newton ring (its iteration Hessian and
    the exact one both compared)."""
    N = 6
    h = walker.period / walker.N
    X = states(walker, N, 0, scale=0.02, around=walker.make_initial_guess(walker.N, walker.period, 0)[::13][:N])
    for mode in ("floor", "exact"):
        sym = Ring(walker, N, N * h, hessian="gauss-newton", singular_noise=mode, edge_form="symbolic")
        nod = Ring(walker, N, N * h, hessian="gauss-newton", singular_noise=mode, edge_form="nodes")
        assert nod.core.nodes.curvature_names == ("node_curvature_0", "node_curvature_1")  # split
        lam = np.random.default_rng(3).normal(size=(N, sym.r)) if sym.r else None
        assert_same(sym, nod, X, lam)


def test_the_split_curvature_matches_the_whole(problems, monkeypatch):
    """d2(mu^T a) computed in two Functions (the split for two compilers) or in one: the same ring."""
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 0)
    p = problems["four"]
    split = Ring(p, 7, 1.3, singular_noise="exact", edge_form="nodes")
    assert split.core.nodes.curvature_names == ("node_curvature_0", "node_curvature_1")
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 10 ** 9)
    whole = Ring(p, 7, 1.3, singular_noise="exact", edge_form="nodes")
    assert whole.core.nodes.curvature_names == ("node_curvature",)
    sym = Ring(p, 7, 1.3, singular_noise="exact")
    X = states(p, 7, 4)
    lam = np.random.default_rng(5).normal(size=(7, sym.r))
    assert_same(sym, split, X, lam, kinds=(False,))
    assert_same(sym, whole, X, lam, kinds=(False,))


@pytest.mark.parametrize("n, parts", [(1, 2), (2, 2), (3, 2), (23, 2), (23, 1)])
def test_curvature_columns_partition_the_lower_triangle(n, parts):
    cols = curvature_columns(n, parts)
    assert cols[0][0] == 0 and cols[-1][1] == n and all(a[1] == b[0] for a, b in zip(cols, cols[1:]))
    assert len(cols) == min(parts, n)
    sizes = [sum(n - j for j in range(j0, j1)) for j0, j1 in cols]
    assert max(sizes) - min(sizes) <= n  # balanced to one column


# ---- independent references --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["four", "closed-mix", "closed-swap", "oscillator"])
@pytest.mark.parametrize("mode", ["floor", "exact"])
def test_nodes_gradient_and_hessian_against_finite_differences(problems, name, mode):
    """The nodes ring's gradient against central differences of its own value, and its exact
    Hessian against central differences of that gradient (multipliers zero: the Hessian of l);
    the closure enters through ``next_states``, not through the assembly checked. A floor of
    1e-2 keeps l well scaled for differences."""
    p = problems[name]
    N, T = 6, 1.5
    ring = Ring(p, N, T, singular_noise=mode, noise_floor=1e-2, edge_form="nodes")
    X = states(p, N, 7, scale=0.3)
    d = ring.derivatives(X)
    x0 = X.ravel()

    def val(x):
        return ring.value(x.reshape(X.shape))

    def grad(x):
        return ring.derivatives(x.reshape(X.shape)).grad.ravel()

    step = 1e-5
    g_fd = central_jacobian(val, x0, step)[0]
    assert np.abs(d.grad.ravel() - g_fd).max() <= 1e-7 * np.abs(g_fd).max() + 1e-9
    H_fd = central_jacobian(grad, x0, step)
    H_fd = 0.5 * (H_fd + H_fd.T)
    n = p.n
    for i in range(N):
        j = (i + 1) % N
        assert np.abs(d.diag[i] - H_fd[i * n:(i + 1) * n, i * n:(i + 1) * n]).max() <= 1e-6 * np.abs(H_fd).max()
        assert np.abs(d.sub[i] - H_fd[j * n:(j + 1) * n, i * n:(i + 1) * n]).max() <= 1e-6 * np.abs(H_fd).max()
    if ring.exact_constraints:  # the constraint Jacobian blocks against differences of the constraints
        J_fd = central_jacobian(lambda x: ring.constraints(x.reshape(X.shape)), x0, step)
        r = ring.r
        for i in range(N):
            j = (i + 1) % N
            assert np.allclose(d.jac_self[i], J_fd[i * r:(i + 1) * r, i * n:(i + 1) * n], atol=1e-7)
            assert np.allclose(d.jac_next[i], J_fd[i * r:(i + 1) * r, j * n:(j + 1) * n], atol=1e-7)


@pytest.mark.parametrize("mode", ["floor", "exact"])
def test_a_newton_solve_in_the_nodes_form_reaches_the_symbolic_cost(problems, mode):
    """The oscillator solved by Newton from a random start (continuation included) on a ring in
    each form: the same cost to 1e-9, the same cycle (to its phase, a flat direction)."""
    p = problems["oscillator"]
    opts = dict(singular_noise=mode, compile=False)
    results = {form: solve(p, seed=0, ring=Ring(p, p.N, p.period, singular_noise=mode, edge_form=form), **opts)
               for form in ("symbolic", "nodes")}
    a, b = results["symbolic"], results["nodes"]
    assert a.converged and b.converged, (a.message, b.message)
    assert abs(b.cost - a.cost) <= 1e-9 * abs(a.cost)
    # the same cycle; its phase is pinned only to the gradient tolerance (1e-5 along the orbit)
    assert np.abs(b.means - a.means).max() <= 1e-3 * np.abs(a.means).max()


# ---- choosing the form -----------------------------------------------------------------------------
def test_the_edge_form_is_chosen_by_the_noise(problems):
    """auto: nodes for a constant B, symbolic for a B that depends on x, which the nodes form
    refuses; a ring on a given core takes the core's form and refuses another."""
    osc, coupled = problems["oscillator"], coupled_problem()
    assert resolve_edge_form(osc, "auto") == "nodes" and resolve_edge_form(coupled, "auto") == "symbolic"
    assert resolve_edge_form(osc, "symbolic") == "symbolic"
    with pytest.raises(InputError, match="edge_form"):
        resolve_edge_form(coupled, "nodes")
    with pytest.raises(InputError, match="edge_form"):
        Ring(osc, 6, 1.0, edge_form="edges")
    assert Ring(osc, 6, 1.0).edge_form == "symbolic"  # the default, until the option is wired
    assert Ring(coupled, 6, 1.0, edge_form="auto").edge_form == "symbolic"
    ring = Ring(osc, 6, 1.0, edge_form="auto")
    assert ring.edge_form == "nodes" and ring.core.derivs_fast is None
    again = Ring(osc, 6, 1.0, core=ring.core)
    assert again.edge_form == "nodes" and again.core is ring.core
    with pytest.raises(InputError, match="core"):
        Ring(osc, 6, 1.0, core=ring.core, edge_form="symbolic")
    assert MappedEdges(osc, 6, hessian="exact", singular_noise="floor").edge_form == "symbolic"


# ---- compiled node libraries -------------------------------------------------------------------------
def _names(ring) -> list:
    return sorted(Path(i["path"]).name.rsplit("_", 1)[0] for i in ring.compile_info)


def test_one_set_of_node_libraries_serves_every_ring(problems, tmp_path, monkeypatch):
    """The node libraries compiled for one ring (exact mode, N = 12) are the libraries of a
    ring in the other mode, at another N, floor and Hessian kind: loaded from their records
    (provenance: the problem's Functions alone) without building the curvature symbolically,
    and computing what the symbolic ring does. A Gauss-Newton ring adds only its cost Hessian."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 0)  # the split, two parts
    p = problems["four"]
    assert library_names(p, 12, "exact", "exact", True, edge_form="nodes") == [
        ("node_value", "nodes"), ("node_first", "nodes"), ("node_curvature_0", "nodes"), ("node_curvature_1", "nodes")]
    first = compiled_ring(p, 12, 2.0, singular_noise="exact", edge_form="nodes")
    assert _names(first) == ["node_curvature_0", "node_curvature_1", "node_first", "node_value"]
    assert first.evaluation() == "compiled"
    built = []
    real = NodeFunctions._build
    monkeypatch.setattr(NodeFunctions, "_build", lambda self, name: built.append(name) or real(self, name))
    other = compiled_ring(p, 20, 3.0, hessian="gauss-newton", singular_noise="floor", noise_floor=1e-3,
                          edge_form="nodes")
    assert "node_curvature_0" not in built and "node_curvature_1" not in built and "node_first" not in built
    reused = {Path(i["path"]).name.rsplit("_", 1)[0]: i for i in other.compile_info}
    for name in ("node_value", "node_first", "node_curvature_0", "node_curvature_1"):
        assert reused[name]["cached"] and reused[name]["key_from"] == "provenance"
        assert reused[name]["path"] == next(i["path"] for i in first.compile_info if f"/{name}_" in i["path"])
    assert not reused["node_cost_hessian"]["cached"]
    assert start_ring_compiles(p, 40, hessian="gauss-newton", singular_noise="exact", edge_form="nodes") == []
    for ring, mode, hessian, N, T, eps in ((first, "exact", "exact", 12, 2.0, 1e-6),
                                           (other, "floor", "gauss-newton", 20, 3.0, 1e-3)):
        sym = Ring(p, N, T, hessian=hessian, singular_noise=mode, noise_floor=eps)
        X = states(p, N, 1)
        lam = np.random.default_rng(2).normal(size=(N, sym.r)) if sym.r else None
        assert_same(sym, ring, X, lam)


def test_a_record_naming_another_problems_curvature_library_is_refused(tmp_path, monkeypatch, caplog):
    """Our provenance record of each curvature part names the library of a problem whose drift
    differs (its cost is the same, so only d2(mu^T a) tells them apart): the check by
    directional derivatives refuses it, the ring compiles its own and computes its own Hessian."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 0)
    ours_p, theirs_p = four_state_problem(1.0), four_state_problem(2.0)
    theirs = compiled_ring(theirs_p, 7, 1.4, edge_form="nodes")
    functions = NodeFunctions(ours_p)
    for name in functions.curvature_names:
        their_key = Path(next(i["path"] for i in theirs.compile_info if f"/{name}_" in i["path"])).stem.rsplit("_", 1)[1]
        memo = codegen.record_path(tmp_path, name, node_provenance(ours_p), codegen.DEFAULT_FLAGS)
        memo.parent.mkdir(exist_ok=True)
        memo.write_text(their_key)
        lib = ca.external(name, str(tmp_path / f"{name}_{their_key}.so"))
        assert not node_check(functions, name)(lib)
        assert node_check(NodeFunctions(theirs_p), name)(lib)  # it is right for its own problem
    with caplog.at_level(logging.WARNING, logger="periodic_ocp.codegen"):
        ours = compiled_ring(ours_p, 7, 1.4, edge_form="nodes")
    assert "does not pass its check" in caplog.text
    sym = Ring(ours_p, 7, 1.4)
    X = states(ours_p, 7, 3)
    assert_same(sym, ours, X, None, kinds=(False,))
    assert rel(theirs.derivatives(X).diag, sym.derivatives(X).diag) > 1e-3  # what was refused


def test_background_compiles_of_the_node_libraries_swap_in(problems, tmp_path, monkeypatch):
    """compile="background" in the nodes form: the node Functions run in the virtual machine
    while their libraries compile, each landed library replaces its stand-in between two Hessian
    evaluations (mapped over the nodes as at build), and the numbers never change."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(background, "BACKGROUND_MIN_INSTRUCTIONS", 0)  # the oscillator pays
    p = problems["oscillator"]
    ring = Ring(p, 20, 2.0, edge_form="nodes", evaluators=BackgroundEvaluators(p))
    assert ring.evaluation().startswith("virtual machine, compiling")
    assert set(ring.core.compiling) == {"node_value", "node_first", "node_curvature"}
    sym = Ring(p, 20, 2.0)
    X = states(p, 20, 0)
    assert_same(sym, ring, X, None)
    t0 = time.perf_counter()
    while ring.core.compiling and time.perf_counter() - t0 < 300:
        ring.derivatives(X)
        time.sleep(0.2)
    ring.derivatives(X)
    assert ring.evaluation() == "compiled"
    assert sorted(s["name"] for s in ring.core.switches) == ["node_curvature", "node_first", "node_value"]
    assert all(ring.core.node_fast[name].function.name() == f"map20_{name}"
               for name in ("node_value", "node_first", "node_curvature"))
    assert_same(sym, ring, X, None)
