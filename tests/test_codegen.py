"""The compiled-library cache: keys by serialisation, and the provenance shortcut with its
numeric check (a recorded key is trusted only when its library computes the Function)."""

import casadi as ca
import numpy as np
import pytest

from periodic_ocp.compiled import checks, codegen, keys
from periodic_ocp.ring import compiled_models as models


def function(power: float, name: str = "f") -> ca.Function:
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    y = ca.vertcat(ca.sin(x[0]) * h, x[1] ** power, ca.if_else(x[2] > 0.2, x[2], -x[2]))
    return ca.Function(name, [x, h], [y, ca.jacobian(y, x)])


def outputs(f, x, h):
    return [np.asarray(o) for o in f(x, h)]


def test_provenance_finds_the_library_without_serialising(tmp_path, monkeypatch):
    f = function(3.0)
    made = keys.provenance("test", b"source", f, 1.5, np.eye(2), None)
    first, info1 = codegen.compiled(f, directory=tmp_path, provenance=made)
    assert info1["key_from"] == "serialisation" and not info1["cached"]

    def no_serialising(*args, **kwargs):
        raise AssertionError("serialised although the provenance was recorded")

    monkeypatch.setattr(codegen, "function_key", no_serialising)
    second, info2 = codegen.compiled(f, directory=tmp_path, provenance=made)
    assert info2["key_from"] == "provenance" and info2["cached"] and info2["key"] == info1["key"]
    x, h = np.array([0.3, -1.2, 0.7]), 0.4
    for a, b in zip(outputs(f, x, h), outputs(second, x, h)):
        assert np.allclose(a, b, rtol=1e-14, atol=0)


def test_a_recorded_key_that_does_not_compute_the_function_is_not_used(tmp_path):
    """Same name, shapes and provenance, another function (as after an edit the provenance missed):
    the check catches it and the full key gives the right library."""
    made = keys.provenance("same")
    old, _ = codegen.compiled(function(3.0), directory=tmp_path, provenance=made)
    new_f = function(2.0)
    new, info = codegen.compiled(new_f, directory=tmp_path, provenance=made)
    assert info["key_from"] == "serialisation"
    x, h = np.array([0.3, -1.2, 0.7]), 0.4
    assert not np.allclose(outputs(old, x, h)[0], outputs(new_f, x, h)[0])
    for a, b in zip(outputs(new_f, x, h), outputs(new, x, h)):
        assert np.allclose(a, b, rtol=1e-14, atol=0)
    # and the record now points at the new library
    again, info = codegen.compiled(new_f, directory=tmp_path, provenance=made)
    assert info["key_from"] == "provenance"


def test_load_recorded_checks_a_library_against_part_of_its_outputs(tmp_path, caplog):
    """load_recorded loads a recorded library without its symbolic Function, checked against a
    cheaper Function of some of its outputs; a library that fails the check, or no record, gives
    (None, None) and the caller builds symbolically."""
    import logging
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    made = keys.provenance("partial")
    f = function(3.0)
    y = f(x, h)[0]
    first_part = ca.Function("first", [x, h], [y])  # f's output 0 alone
    check = lambda g: checks.agrees(first_part, g, outputs=(0,))  # noqa: E731
    assert codegen.load_recorded("f", made, check, directory=tmp_path) == (None, None)  # no record
    codegen.compiled(f, directory=tmp_path, provenance=made)
    g, info = codegen.load_recorded("f", made, check, directory=tmp_path)
    assert info["cached"] and info["key_from"] == "provenance"
    xv, hv = np.array([0.3, -1.2, 0.7]), 0.4
    for a, b in zip(outputs(f, xv, hv), outputs(g, xv, hv)):
        assert np.allclose(a, b, rtol=1e-14, atol=0)
    other = ca.Function("first", [x, h], [y * (1 + 1e-6)])
    with caplog.at_level(logging.WARNING, logger="periodic_ocp.codegen"):
        assert codegen.load_recorded("f", made, lambda g: checks.agrees(other, g, outputs=(0,)),
                                     directory=tmp_path) == (None, None)
    assert "does not pass its check" in caplog.text
    assert not checks.agrees(first_part, g, outputs=(1,))  # the Jacobian is not y


def test_product_agrees_checks_a_matrix_output_against_its_product_with_a_vector():
    """_product_agrees: output k of g (a square matrix) times a random v against f(inputs, v):
    the right product passes; a perturbed one, the wrong output or mismatched inputs fail."""
    x, h, v = ca.SX.sym("x", 3), ca.SX.sym("h"), ca.SX.sym("v", 3)
    e = h * ca.sumsqr(ca.sin(x)) * x[0]
    H = ca.hessian(e, x)[0]
    g = ca.Function("g", [x, h], [e, ca.densify(H)])
    hv = ca.Function("hv", [x, h, v], [ca.jtimes(ca.gradient(e, x), x, v)])
    assert checks.product_agrees(hv, g, 1)
    assert not checks.product_agrees(ca.Function("hv", [x, h, v], [(1 + 1e-6) * hv(x, h, v)]), g, 1)
    assert not checks.product_agrees(hv, g, 0)  # the value is no matrix of the right shape
    assert not checks.product_agrees(hv, g, 2)  # no such output
    assert not checks.product_agrees(ca.Function("hv", [x, v], [v]), g, 1)  # inputs differ


def test_provenance_digests_every_part():
    base = keys.provenance("a", b"src", function(3.0), 1.0, np.eye(2), None)
    assert base == keys.provenance("a", b"src", function(3.0), 1.0, np.eye(2), None)
    for other in (keys.provenance("b", b"src", function(3.0), 1.0, np.eye(2), None),
                  keys.provenance("a", b"src2", function(3.0), 1.0, np.eye(2), None),
                  keys.provenance("a", b"src", function(2.0), 1.0, np.eye(2), None),
                  keys.provenance("a", b"src", function(3.0), 1.5, np.eye(2), None),
                  keys.provenance("a", b"src", function(3.0), 1.0, -np.eye(2), None),
                  keys.provenance("a", b"src", function(3.0), 1.0, np.eye(2), "x")):
        assert other != base


@pytest.mark.parametrize("change", ["value", "nan", "shape"])
def test_agrees_detects_a_different_function(change):
    f = function(3.0)
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    y = ca.vertcat(ca.sin(x[0]) * h, x[1] ** 3, ca.fabs(x[2]))
    if change == "value":
        y[1] = y[1] * (1 + 1e-6)
    elif change == "nan":
        y[1] = ca.sqrt(-x[1])
    else:
        y = ca.vertcat(y, 0)
    g = ca.Function("f", [x, h], [y, ca.jacobian(y, x)])
    assert checks.agrees(f, f)
    assert not checks.agrees(f, g)


def test_compiled_ring_records_provenance_and_reuses_it(oscillator, tmp_path, monkeypatch):
    from periodic_ocp.ring.libraries import compiled_ring
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    first = compiled_ring(oscillator, 12, 2.0)
    assert {i["key_from"] for i in first.compile_info} == {"serialisation"}
    second = compiled_ring(oscillator, 12, 2.0)
    assert {i["key_from"] for i in second.compile_info} == {"provenance"}
    X = np.random.default_rng(1).normal(size=(12, 2))
    a, b = first.derivatives(X), second.derivatives(X)
    assert np.array_equal(a.grad, b.grad) and np.array_equal(a.diag, b.diag)
    # another size maps differently: its own keys
    other = compiled_ring(oscillator, 13, 2.0)
    assert any(i["key_from"] == "serialisation" for i in other.compile_info)


def test_a_compile_is_announced_and_a_cached_load_is_not(tmp_path, caplog):
    """A one-time compile takes minutes on a large model: it says so on the codegen logger (which
    the command line shows without -v); loading from the cache is silent."""
    import logging
    f = function(2.5, name="announced")
    with caplog.at_level(logging.INFO, logger="periodic_ocp.codegen"):
        codegen.compiled(f, directory=tmp_path)
    lines = [r.getMessage() for r in caplog.records if r.name == "periodic_ocp.codegen"]
    assert any(line.startswith("compiling announced (") and "once, then cached in" in line for line in lines)
    assert any(line.startswith("compiled announced in ") for line in lines)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="periodic_ocp.codegen"):
        _, info = codegen.compiled(f, directory=tmp_path)
    assert info["cached"] and not [r for r in caplog.records if r.name == "periodic_ocp.codegen"]


def wrapper_compiler(tmp_path, body: str) -> str:
    """A compiler command that logs its start and end to ``tmp_path/cc.log`` around ``body``."""
    script = tmp_path / "cc_wrapper.sh"
    log = tmp_path / "cc.log"
    script.write_text(f'#!/bin/sh\necho "start $(date +%s.%N)" >> {log}\n{body}\nrc=$?\n'
                      f'echo "end $(date +%s.%N)" >> {log}\nexit $rc\n')
    script.chmod(0o755)
    return str(script)


def test_background_compiles_run_side_by_side_and_are_waited_for(tmp_path, monkeypatch):
    """start_compile hands each library to its own compiler thread (two here): both compilers run
    at once, a second start of the same Function starts nothing, and compiled() waits for the
    library, which then computes the Function and is cached by its provenance."""
    import shutil
    cache = tmp_path / "cache"
    monkeypatch.setenv("CC", wrapper_compiler(tmp_path, f'sleep 1\n{shutil.which("gcc")} "$@"'))
    monkeypatch.setenv("PERIODIC_OCP_COMPILE_JOBS", "2")
    monkeypatch.setattr(codegen, "_POOL", None)
    fs = [function(2.0, name="first"), function(3.0, name="second")]
    made = keys.provenance("side by side")
    assert [codegen.start_compile(f, directory=cache, provenance=made) for f in fs] == [True, True]
    assert not codegen.start_compile(fs[0], directory=cache, provenance=made)  # already compiling
    loaded = [codegen.compiled(f, directory=cache, provenance=made) for f in fs]
    events = (tmp_path / "cc.log").read_text().split()
    assert events[0::2] == ["start", "start", "end", "end"]  # both started before either ended
    x, h = np.array([0.3, -1.2, 0.7]), 0.4
    # each compiler took over 1 s (the wrapper's sleep); the waits, the build's lost time, overlap
    assert all(info["compiler_seconds"] >= 1.0 for _, info in loaded)
    assert sum(info["compile_seconds"] for _, info in loaded) < sum(info["compiler_seconds"] for _, info in loaded)
    for f, (g, info) in zip(fs, loaded):
        assert info["background"] and not info["cached"]
        assert info["key_from"] == "provenance"  # the key came with the pending compile: no serialising
        for a, b in zip(outputs(f, x, h), outputs(g, x, h)):
            assert np.allclose(a, b, rtol=1e-14, atol=0)
        assert codegen.is_cached(f.name(), made, directory=cache)
        assert not codegen.start_compile(f, directory=cache, provenance=made)
    assert not list(cache.glob("*.tmp")) and not [lib for lib in codegen._PENDING if lib.parent == cache]


def test_a_failed_background_compile_raises_where_it_is_waited_for_and_leaves_nothing(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("CC", wrapper_compiler(tmp_path, 'echo "cc: out of luck" >&2\nfalse'))
    monkeypatch.setattr(codegen, "_POOL", None)
    f = function(2.0, name="doomed")
    made = keys.provenance("doomed")
    assert codegen.start_compile(f, directory=cache, provenance=made)
    with pytest.raises(RuntimeError, match="compiling doomed failed:\n.*out of luck"):
        codegen.compiled(f, directory=cache, provenance=made)
    assert not list(cache.glob("doomed*")) and not list(cache.glob(".*")) and not list(cache.glob("keys/*"))
    # nothing of its own pending (other tests' background compiles may still run in this process)
    assert not codegen.is_cached("doomed", made, directory=cache)
    assert not [lib for lib in codegen._PENDING if lib.parent == cache]
    monkeypatch.delenv("CC")  # with a working compiler the next call compiles it in place
    g, info = codegen.compiled(f, directory=cache, provenance=made)
    assert not info["background"] and info["compile_seconds"] == info["compiler_seconds"] > 0
    assert np.allclose(outputs(f, np.ones(3), 0.4)[0], outputs(g, np.ones(3), 0.4)[0], rtol=1e-14, atol=0)


@pytest.mark.parametrize("value", ["0", "two", "-1"])
def test_compile_jobs_refuses_a_bad_setting_by_name(monkeypatch, value):
    from periodic_ocp.errors import InputError
    monkeypatch.setenv("PERIODIC_OCP_COMPILE_JOBS", value)
    with pytest.raises(InputError) as err:
        codegen.compile_jobs()
    assert err.value.field == "PERIODIC_OCP_COMPILE_JOBS" and "unset it" in str(err.value)


def test_a_recorded_discrete_model_loads_without_its_symbolic_derivatives(tmp_path, monkeypatch):
    """With its three libraries recorded, the gains' compiled model of a problem with a
    state-dependent B loads them without building their derivatives symbolically, and computes
    what the symbolic model does; the curvature's check (central differences of the derivatives
    library) refuses the curvature of another step."""
    from periodic_ocp.ring.euler_model import discrete_model
    from conftest import rotor_problem
    problem = rotor_problem(state_dependent_noise=True)
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(models, "LOADED_MODELS", {})
    models.compiled_model(problem, 0.05)
    other_step = models.compiled_model(problem, 0.1)
    loaded = dict(models.LOADED_MODELS)
    models.LOADED_MODELS.clear()  # a fresh process: only the disk cache
    calls = []
    real = ca.hessian
    monkeypatch.setattr(ca, "hessian", lambda *a: calls.append(1) or real(*a))
    model = models.compiled_model(problem, 0.05)
    assert calls == [] and [i["key_from"] for i in model.compile_info] == ["provenance"] * 3
    monkeypatch.setattr(ca, "hessian", real)
    plain = discrete_model(problem, 0.05)
    rng = np.random.default_rng(3)
    x, u, lam = rng.normal(size=problem.n), rng.normal(size=problem.m), rng.normal(size=problem.n)
    for a, b in zip(model.step_derivatives(x, u), plain.step_derivatives(x, u)):
        assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    for a, b in zip(model.step_curvature(x, u, lam), plain.step_curvature(x, u, lam)):
        assert np.allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
    deriv_05, curv_05 = loaded[models.model_provenance(problem, 0.05)][1:]
    curv_10 = loaded[models.model_provenance(problem, other_step.h)][2]
    n, m, theta = problem.n, problem.m, problem.theta
    assert checks.curvature_agrees(deriv_05, curv_05, n, m, theta)
    assert not checks.curvature_agrees(deriv_05, curv_10, n, m, theta)


def test_a_constant_noise_model_is_its_node_libraries_for_every_step(tmp_path, monkeypatch):
    """A problem with a constant B compiles no step libraries: its model at any step is algebra
    in its node libraries, equal to the symbolic model's derivatives and curvature, and loaded
    from their records (no symbolic Hessian) in a fresh process."""
    from periodic_ocp.ring.euler_model import discrete_model
    from periodic_ocp.problem.loading import load_problem
    from periodic_ocp.ring import node_derivatives
    coupled = load_problem("coupled_oscillators", k=2)  # n = 4, m = 2, B constant
    monkeypatch.setattr(node_derivatives, "SPLIT_MIN_INSTRUCTIONS", 0)  # the curvature in two parts, as the walker's
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    monkeypatch.setattr(models, "LOADED_NODES", {})
    first = models.compiled_model(coupled, 0.05)
    names = sorted(i["path"].rsplit("/", 1)[1].rsplit("_", 1)[0] for i in first.compile_info)
    assert names == sorted(models.node_model_names(models.NodeFunctions(coupled))) and "node_curvature_1" in names
    assert not list(tmp_path.glob("step_*"))
    assert models.compiled_model(coupled, 0.1).compile_info == ()  # another step: nothing loaded anew
    models.LOADED_NODES.clear()  # a fresh process: only the disk cache
    calls = []
    real = ca.jacobian
    monkeypatch.setattr(ca, "jacobian", lambda *a, **k: calls.append(1) or real(*a, **k))
    model = models.compiled_model(coupled, 0.1)
    assert calls == [] and {i["key_from"] for i in model.compile_info} == {"provenance"}
    monkeypatch.setattr(ca, "jacobian", real)
    plain = discrete_model(coupled, 0.1)
    from periodic_ocp.compiled.fastcall import BufferedFunction
    for name in ("step_value", "step_derivatives", "step_curvature"):  # DDP's evaluation: dense outputs
        f, g = getattr(model, name), getattr(plain, name)
        assert [f.sparsity_out(i).is_dense() for i in range(f.n_out())] == [True] * g.n_out()
        BufferedFunction(f)
    rng = np.random.default_rng(5)
    for _ in range(3):
        x, u, lam = rng.normal(size=coupled.n), rng.normal(size=coupled.m), rng.normal(size=coupled.n)
        for a, b in zip(model.step_value(x, u), plain.step_value(x, u)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-14)
        for a, b in zip(model.step_derivatives(x, u), plain.step_derivatives(x, u)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-14)
        for a, b in zip(model.step_curvature(x, u, lam), plain.step_curvature(x, u, lam)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-13, atol=1e-14)
