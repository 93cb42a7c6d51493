"""The compiled-library cache: keys by serialisation, and the provenance shortcut with its
numeric check (a recorded key is trusted only when its library computes the Function)."""

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import codegen


def function(power: float, name: str = "f") -> ca.Function:
    x, h = ca.SX.sym("x", 3), ca.SX.sym("h")
    y = ca.vertcat(ca.sin(x[0]) * h, x[1] ** power, ca.if_else(x[2] > 0.2, x[2], -x[2]))
    return ca.Function(name, [x, h], [y, ca.jacobian(y, x)])


def outputs(f, x, h):
    return [np.asarray(o) for o in f(x, h)]


def test_provenance_finds_the_library_without_serialising(tmp_path, monkeypatch):
    f = function(3.0)
    made = codegen.provenance("test", b"source", f, 1.5, np.eye(2), None)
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
    made = codegen.provenance("same")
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


def test_provenance_digests_every_part():
    base = codegen.provenance("a", b"src", function(3.0), 1.0, np.eye(2), None)
    assert base == codegen.provenance("a", b"src", function(3.0), 1.0, np.eye(2), None)
    for other in (codegen.provenance("b", b"src", function(3.0), 1.0, np.eye(2), None),
                  codegen.provenance("a", b"src2", function(3.0), 1.0, np.eye(2), None),
                  codegen.provenance("a", b"src", function(2.0), 1.0, np.eye(2), None),
                  codegen.provenance("a", b"src", function(3.0), 1.5, np.eye(2), None),
                  codegen.provenance("a", b"src", function(3.0), 1.0, -np.eye(2), None),
                  codegen.provenance("a", b"src", function(3.0), 1.0, np.eye(2), "x")):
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
    assert codegen._agrees(f, f)
    assert not codegen._agrees(f, g)


def test_compiled_ring_records_provenance_and_reuses_it(oscillator, tmp_path, monkeypatch):
    from periodic_ocp.ring import Ring
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path))
    first = Ring(oscillator, 12, 2.0, compile=True)
    assert {i["key_from"] for i in first.compile_info} == {"serialisation"}
    second = Ring(oscillator, 12, 2.0, compile=True)
    assert {i["key_from"] for i in second.compile_info} == {"provenance"}
    X = np.random.default_rng(1).normal(size=(12, 2))
    a, b = first.derivatives(X), second.derivatives(X)
    assert np.array_equal(a.grad, b.grad) and np.array_equal(a.diag, b.diag)
    # another size maps differently: its own keys
    other = Ring(oscillator, 13, 2.0, compile=True)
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
