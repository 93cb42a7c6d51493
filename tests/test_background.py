"""compile="background": a ring starts in CasADi's virtual machine, compiles meanwhile, switches to
each library as it lands, and never changes the answer; small problems are never compiled; a
compile outlives the process that started it."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from periodic_ocp import Options, solve
from periodic_ocp.ring import background
from periodic_ocp.compiled import codegen
from periodic_ocp.ring.background import BackgroundEvaluators, pays_to_compile
from periodic_ocp.compiled.integrity import trusted
from periodic_ocp.problem.loading import load, load_problem
from periodic_ocp.solver.recipe import solve_recipe
from periodic_ocp.ring.likelihood import Ring

pytestmark = pytest.mark.skipif(codegen.shutil.which("gcc") is None and codegen.shutil.which("cc") is None,
                                reason="no C compiler")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty compile cache, and the oscillator counted as large enough to compile; the
    compiles still running at the end are stopped."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(background, "BACKGROUND_MIN_INSTRUCTIONS", 0)
    yield tmp_path / "cache"
    codegen.cancel_compiles()  # what a test left compiling (the gains' libraries) is not the next test's


def wait_landed(ring: Ring, timeout: float = 120.0) -> None:
    """Wait until every library the ring's core watches has finished compiling."""
    deadline = time.monotonic() + timeout
    while any(codegen.compile_state(p.name, p.provenance, flags) == "compiling"
              for _, p in ring.core._pending for flags in p.tiers):
        assert time.monotonic() < deadline, ring.core.compiling
        time.sleep(0.05)


def test_options_take_the_three_modes_and_the_booleans():
    assert Options().compile == "background"
    assert Options(compile=True).compile == "on" and Options(compile=False).compile == "off"
    with pytest.raises(Exception, match="compile"):
        Options(compile="sometimes")


def test_a_small_problem_is_never_compiled_in_the_background(tmp_path, monkeypatch):
    """The oscillator's Functions are far below the threshold: background is the virtual
    machine, with nothing compiled and the same iterates as compile="off"."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path / "cache"))
    problem = load_problem("oscillator")
    assert not pays_to_compile(problem)
    a = solve(problem, N=60, seed=2, compile="background")
    b = solve(problem, N=60, seed=2, compile="off")
    assert a.iterations == b.iterations and a.cost == b.cost
    np.testing.assert_array_equal(a.means, b.means)
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").glob("*.so"))


def test_a_ring_switches_to_each_library_between_iterations_and_agrees(cache):
    """Built on an empty cache, the ring evaluates in the virtual machine; once its libraries
    land, the next Hessian evaluation switches to them, and the derivatives agree with the
    virtual machine's to rounding."""
    problem = load_problem("oscillator")
    X = problem.make_initial_guess(40, 7.5, 3)
    ring = Ring(problem, 40, 7.5, evaluators=BackgroundEvaluators(problem))
    vm = Ring(problem, 40, 7.5)
    assert ring.evaluation().startswith("virtual machine, compiling")
    before = ring.derivatives(X)
    wait_landed(ring)
    after = ring.derivatives(X)
    assert ring.evaluation() == "compiled" and not ring.core.compiling
    assert {s["name"] for s in ring.core.switches} == {"map40_edge_value", "edge_derivs"}
    assert all(s["evaluation"] == 1 for s in ring.core.switches)  # between the first and second
    reference = vm.derivatives(X)
    for got in (before, after):
        assert got.value == pytest.approx(reference.value, rel=1e-13)
        for name in ("grad", "diag", "sub"):
            np.testing.assert_allclose(getattr(got, name), getattr(reference, name), rtol=1e-12, atol=1e-12)
    assert any(cache.glob("edge_derivs_*.so"))


def test_a_background_solve_gives_the_answer_of_the_virtual_machine(cache):
    """A whole solve on an empty cache, switching whenever its libraries land: the same
    iterations and the same cycle as compile="off", to rounding; a second solve starts compiled."""
    problem = load_problem("oscillator")
    a = solve(problem, N=80, seed=1, compile="background")
    b = solve(problem, N=80, seed=1, compile="off")
    assert a.converged and a.iterations == b.iterations
    assert a.cost == pytest.approx(b.cost, rel=1e-12)
    np.testing.assert_allclose(a.means, b.means, rtol=1e-9, atol=1e-9)
    for name in ("gains_chain", "cov"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-7, atol=1e-9)


def test_a_large_library_is_built_quickly_first_then_optimised_and_swapped_twice(cache, tmp_path, monkeypatch):
    """With every library counted as large: each is compiled at -O0 first, all quick builds
    queued ahead of the optimised ones (one compiler here, so in that order), the optimised ones
    niced; the ring leaves the virtual machine for the quick builds, then for the optimised ones,
    and its derivatives agree with the virtual machine's throughout."""
    log = tmp_path / "cc.log"
    wrapper = tmp_path / "cc.sh"
    group = "$(cut -d' ' -f3 /proc/self/autogroup 2>/dev/null || nice)"  # the scheduling group's niceness, if any
    wrapper.write_text(f'#!/bin/sh\necho "$1 $(nice) {group}" >> {log}\nexec {codegen.compiler()} "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    monkeypatch.setenv("PERIODIC_OCP_COMPILE_JOBS", "1")
    monkeypatch.setattr(codegen, "_POOL", None)
    monkeypatch.setattr(codegen, "QUICK_MIN_MB", 0.0)
    problem = load_problem("oscillator")
    X = problem.make_initial_guess(40, 7.5, 3)
    reference = Ring(problem, 40, 7.5).derivatives(X)
    ring = Ring(problem, 40, 7.5, evaluators=BackgroundEvaluators(problem))
    seen = []
    deadline = time.monotonic() + 120
    while ring.core._pending or not seen:
        assert time.monotonic() < deadline, ring.core.compiling
        got = ring.derivatives(X)  # each evaluation takes whatever has landed
        seen.append(ring.evaluation())
        assert got.value == pytest.approx(reference.value, rel=1e-13)
        np.testing.assert_allclose(got.diag, reference.diag, rtol=1e-12, atol=1e-12)
        time.sleep(0.05)
    ring.derivatives(X)
    assert ring.evaluation() == "compiled"
    assert any("quick build" in e for e in seen)
    builds = [line.split() for line in log.read_text().splitlines()]
    assert [b[0] for b in builds] == ["-O0", "-O0", "-O1", "-O1"]  # the quick builds first
    assert [int(b[1]) for b in builds] == [0, 0, codegen.OPTIMISED_NICE, codegen.OPTIMISED_NICE]
    assert [int(b[2]) for b in builds] == [0, 0, codegen.OPTIMISED_NICE, codegen.OPTIMISED_NICE]
    names = [s["name"] for s in ring.core.switches]
    assert sorted(names) == sorted(["map40_edge_value", "edge_derivs"] * 2)  # two switches each
    assert len(list(cache.glob("edge_derivs_*.so"))) == 2  # both builds stay cached


def test_a_failed_compile_leaves_the_ring_in_the_virtual_machine(cache, tmp_path, monkeypatch, caplog):
    cc = tmp_path / "badcc"
    cc.write_text("#!/bin/sh\necho 'cc: out of luck' >&2\nexit 1\n")
    cc.chmod(0o755)
    monkeypatch.setenv("CC", str(cc))
    problem = load_problem("oscillator")
    ring = Ring(problem, 30, 7.5, evaluators=BackgroundEvaluators(problem))
    wait_landed(ring)
    X = problem.make_initial_guess(30, 7.5, 0)
    got = ring.derivatives(X)
    assert ring.evaluation() == "virtual machine" and not ring.core.switches
    assert "out of luck" in caplog.text
    assert got.value == pytest.approx(Ring(problem, 30, 7.5).value(X), rel=1e-13)
    assert not any(cache.glob("*.so"))


def test_a_recipe_reports_how_each_stage_evaluated(cache):
    """A two-stage plan on the oscillator: each stage's report says how its ring ran."""
    from periodic_ocp.problem.plan import RecipeStage, SolvePlan
    problem, _ = load("oscillator")
    plan = SolvePlan(recipe=(RecipeStage("first", {"continuation": "period"}),
                                           RecipeStage("second", {"continuation": "none"})))
    result, reports = solve_recipe(problem, plan, seed=0, every_stage={"compile": "background"})
    assert result.converged
    assert all(r.evaluation for r in reports)
    assert reports[0].evaluation.startswith("virtual machine")
    assert "(" in reports[0].line(0, 2)


def test_a_compile_outlives_the_process_that_started_it(tmp_path):
    """A process that starts a background compile and exits at once: the compile's worker goes
    on and its library lands in the cache, with its digest."""
    cache = tmp_path / "cache"
    real = codegen.compiler()
    cc = tmp_path / "slowcc"
    cc.write_text(f"#!/bin/sh\nsleep 2\nexec {real} \"$@\"\n")
    cc.chmod(0o755)
    script = textwrap.dedent(f"""
        import casadi as ca, logging, time
        logging.basicConfig(level=logging.INFO)
        from periodic_ocp.compiled import codegen
        x = ca.SX.sym("x", 3)
        t0 = time.perf_counter()
        assert codegen.start_compile(ca.Function("outlives", [x], [ca.sin(x) * x]), directory={str(cache)!r})
        print(time.perf_counter() - t0)
    """)
    env = dict(os.environ, CC=str(cc))
    t0 = time.monotonic()
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    exited = time.monotonic() - t0
    assert done.returncode == 0, done.stderr
    assert "1 library still compiling in the background (outlives_" in done.stderr
    assert not any(cache.glob("outlives_*.so"))  # the compiler was still sleeping when it exited
    deadline = time.monotonic() + 120
    while not any(cache.glob("outlives_*.so")):
        assert time.monotonic() < deadline, "the library never landed"
        time.sleep(0.1)
    lib = next(cache.glob("outlives_*.so"))
    assert trusted(lib)
    assert exited < 30
