"""A result is not used with a problem edited since its solve (issue 18, item 11).

A problem from a file is checked by the SHA-256 of its source (tests/test_security.py). A problem
rebuilt by registered name is checked semantically: the result records the problem's drift,
noise, cost and sigma at a few nodes of its cycle (``problem_fingerprint``), and
``problem_for_result`` refuses a rebuilt problem whose values there differ, while an edit that
leaves the values alone (a comment) is accepted. A result written before fingerprints existed is
used with a one-line warning."""

from __future__ import annotations

import dataclasses
import json
import sys
import textwrap
import warnings

import casadi as ca
import numpy as np
import pytest

from periodic_ocp import load_problem, problem_from_expressions
from periodic_ocp.errors import ProblemNotFoundError, ResultFileError
from periodic_ocp.results.provenance import (UncheckedResultWarning, check_problem_fingerprint,
                                             problem_for_result)
from periodic_ocp.problem.loading import problem_source
from periodic_ocp.results.fingerprint import (FINGERPRINT_NODES, FINGERPRINT_RTOL, fingerprint_nodes,
                                              problem_fingerprint)
from periodic_ocp.results.result import RingResult
from periodic_ocp.results.file_format import metadata_digest
from periodic_ocp.solver.pipeline import solve

from conftest import RUNTIME_PROBLEM, bad_input, run_cli

FIX = "re-solve with the current module, or restore the module it was solved with"

# the paper's oscillator, small and started near its cycle: a solve of a fraction of a second;
# {DRIFT} is the second component of the drift, what the tests edit
MODULE = '''
import casadi as ca
import numpy as np
from periodic_ocp import problem_from_expressions


def make_problem(N=40, period=7.5):
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1], {DRIFT})
    cost = 4.0 * (1 - ca.exp(-(x[1] - 2) ** 2) - ca.exp(-(x[1] + 2) ** 2))

    def guess(N, period, rng):
        phase = 2 * np.pi * np.arange(N) / N
        w = 2 * np.pi / period
        return np.column_stack([2 / w * np.sin(phase), 2 * np.cos(phase)])

    return problem_from_expressions("{NAME}", x, drift, ca.DM([[0.0], [1.0]]), cost, sigma=0.5,
                                    state_names=("x1", "x2"), N=N, period=period, initial_guess=guess,
                                    params=dict(N=N, period=period))
'''
DRIFT = "-(x[0] ** 3 + x[1] ** 3) / 6"
EDITED = "-(x[0] ** 3 + x[1] ** 3) / 5.5"


def module_source(name, drift=DRIFT):
    return textwrap.dedent(MODULE).replace("{DRIFT}", drift).replace("{NAME}", name)


def register(tmp_path, name, drift=DRIFT):
    """A package ``name`` in ``tmp_path`` that registers its problem under the name ``name`` in the
    ``periodic_ocp.problems`` entry-point group (a .dist-info beside it, as pip installs one)."""
    (tmp_path / f"{name}.py").write_text(module_source(name, drift))
    info = tmp_path / f"{name}-0.1.dist-info"
    info.mkdir(exist_ok=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[periodic_ocp.problems]\n{name} = {name}:make_problem\n")


def edit(tmp_path, name, drift, extra=""):
    """Edit the registered module, as a user edits their checkout: the next load runs the new source."""
    (tmp_path / f"{name}.py").write_text(module_source(name, drift) + extra)
    sys.modules.pop(name, None)


@pytest.fixture
def registered(tmp_path, monkeypatch):
    """The registered problem ``stale_osc`` (from a package in tmp_path), solved and saved."""
    name = "stale_osc"
    monkeypatch.setattr(sys, "dont_write_bytecode", True)  # an edit in the same second runs anew
    register(tmp_path, name)
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop(name, None)
    try:
        result = solve(load_problem(name), continuation="none")
        assert result.converged, result.message
        out = dataclasses.replace(result, problem_spec=name, problem_source=problem_source(name)).save(
            tmp_path / "r.npz")
        yield name, result, out
    finally:
        sys.modules.pop(name, None)  # the module of a package that is gone after the test


def _reseal(path, out, **changes):
    """Copy the result file with metadata entries changed (None deletes one) and its metadata
    checksum recomputed: a file written before the fingerprint existed, or a deliberate forgery."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = {k: v for k, v in json.loads(str(arrays["metadata"])).items() if k != "metadata_sha256"}
    for k, v in changes.items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    meta["metadata_sha256"] = metadata_digest(meta)
    with open(out, "wb") as fh:
        np.savez(fh, **dict(arrays, metadata=np.array(json.dumps(meta))))
    return out


# ---- (1) the API: a registered problem edited since the solve -----------------------------------
def test_an_edited_registered_module_is_refused(registered, tmp_path):
    name, result, out = registered
    loaded = RingResult.load(out)
    assert problem_for_result(loaded).name == name  # unedited: accepted, no warning
    edit(tmp_path, name, EDITED)
    with pytest.raises(ProblemNotFoundError) as info:
        problem_for_result(loaded)
    msg = str(info.value)
    assert f"registered problem {name!r}" in msg and "drift at node" in msg and FIX in msg, msg
    assert "relative" in msg and "tolerance 1e-09" in msg, msg
    # restored, or edited without changing the model (what a digest of the source would refuse)
    edit(tmp_path, name, DRIFT, extra="\n# a comment, and a helper\ndef unrelated():\n    pass\n")
    problem = problem_for_result(loaded)
    X = loaded.means[:5]
    assert np.array_equal(problem.eval_drift(X), load_problem(name).eval_drift(X))


def test_an_edited_problem_under_a_builtin_name_is_refused(oscillator_result, oscillator, monkeypatch):
    """The repository's own ``problems/oscillator.py`` edited (stood in for by its module)."""
    import types

    from periodic_ocp.problem.loading import problems_package
    problems_package()
    original = sys.modules["periodic_ocp.problems.oscillator"]
    saved = dataclasses.replace(oscillator_result, problem_source=problem_source("oscillator"))
    assert problem_for_result(saved).params == oscillator.params

    def edited_factory(**params):
        p = original.make_problem(**params)
        x = ca.SX.sym("x", 2)
        return p.with_options(drift=ca.Function("drift", [x], [ca.vertcat(x[1], -(x[0] ** 3 + x[1] ** 3) / 6
                                                                            - 1e-6 * x[0])]))

    module = types.ModuleType("periodic_ocp.problems.oscillator")
    module.make_problem = edited_factory
    monkeypatch.setitem(sys.modules, "periodic_ocp.problems.oscillator", module)
    with pytest.raises(ProblemNotFoundError, match="registered problem 'oscillator'.*drift.*re-solve"):
        problem_for_result(saved)
    # the same edit, undone: the Functions are new objects, their values the recorded ones
    module.make_problem = lambda **params: original.make_problem(**params)
    assert problem_for_result(saved).name == "oscillator"


def test_the_runtime_params_are_applied_before_comparing(tmp_path):
    """Solved at w = 3 (the factory makes w = 1): rebuilt at w = 3 it is accepted; the factory's
    problem itself, at w = 1, differs in its cost and is refused."""
    path = tmp_path / "runtime_problem.py"
    path.write_text(RUNTIME_PROBLEM)
    problem = load_problem(str(path)).with_runtime_params(w=3.0)
    result = dataclasses.replace(solve(problem, continuation="none"), problem_source=problem_source(path))
    assert result.converged and result.runtime_params == {"w": 3.0}
    assert problem_for_result(result, path).runtime_params == {"w": 3.0}
    with pytest.raises(ProblemNotFoundError, match="its cost at node .* differs"):
        check_problem_fingerprint(result, load_problem(str(path)))


def test_the_tolerance_and_what_is_compared(oscillator_result, oscillator):
    fp = oscillator_result.problem_fingerprint
    assert fp["nodes"] == fingerprint_nodes(oscillator_result.N) and len(fp["nodes"]) == FINGERPRINT_NODES
    assert fp["sigma"] == oscillator.sigma
    check_problem_fingerprint(oscillator_result, oscillator)  # its own problem: accepted
    # rounding far below the tolerance (values perturbed by 1e-13 relative) is accepted
    noisy = {k: (np.asarray(v) * (1 + 1e-13)).tolist() if k != "nodes" else v for k, v in fp.items()}
    check_problem_fingerprint(dataclasses.replace(oscillator_result, problem_fingerprint=noisy), oscillator)
    # sigma, the noise matrix and the closure are part of it too
    x = ca.SX.sym("x", 2)
    for changed, what in ((oscillator.with_options(sigma=oscillator.sigma * (1 + 1e-6)), "sigma"),
                          (oscillator.with_options(noise=ca.Function("noise", [x], [ca.DM([[0.0], [1.001]])])),
                           "noise at node"),
                          (oscillator.with_options(closure_c=np.array([1e-3, 0.0]), winding={"x1": 1e-3}), "closure_c")):
        with pytest.raises(ProblemNotFoundError, match=what):
            check_problem_fingerprint(oscillator_result, changed)
    # another state dimension is refused before anything is evaluated
    x = ca.SX.sym("x", 3)
    bigger = problem_from_expressions("oscillator", x, ca.vertcat(x[1], -x[0], -x[2]), ca.DM([[0], [1], [0]]),
                                      x[1] ** 2, sigma=0.5, state_names=("a", "b", "c"))
    with pytest.raises(ProblemNotFoundError, match="n = 3 states"):
        check_problem_fingerprint(oscillator_result, bigger)
    assert FINGERPRINT_RTOL == 1e-9


def test_a_solve_is_unchanged_by_the_fingerprint(oscillator, oscillator_result, monkeypatch):
    """The fingerprint only reads the problem's values: a solve without it gives the same numbers."""
    import periodic_ocp.solver.pipeline as solver
    again = problem_fingerprint(oscillator, oscillator_result.means)
    assert again == oscillator_result.problem_fingerprint
    A, B, q = oscillator.evaluate(oscillator_result.means[again["nodes"]])
    assert np.array_equal(again["drift"], A) and np.array_equal(again["noise"], B)
    assert np.array_equal(again["cost"], q)
    monkeypatch.setattr(solver, "problem_fingerprint", lambda problem, means: {})
    without = solve(oscillator, seed=0)
    assert without.problem_fingerprint == {} and without.iterations == oscillator_result.iterations
    for k in ("means", "controls", "cov", "cov_next", "gains_ring", "gains_chain"):
        assert np.array_equal(getattr(without, k), getattr(oscillator_result, k)), k
    assert without.cost == oscillator_result.cost
    assert fingerprint_nodes(3) == [0, 1, 2] and fingerprint_nodes(16) == [0, 2, 4, 6, 8, 10, 12, 14]


# ---- (2) the command line ---------------------------------------------------------------------
def test_cli_a_problem_file_edited_after_the_solve_is_refused(tmp_path):
    """The file case: the SHA-256 of the source refuses it, before the file runs."""
    path = tmp_path / "mine.py"
    path.write_text(module_source("mine"))
    out = tmp_path / "mine.npz"
    proc = run_cli("solve", path, "--continuation", "none", "--out", out, "--json")
    assert proc.returncode == 0, proc.stderr
    assert RingResult.load(out).problem_fingerprint["nodes"]
    ok = run_cli("simulate", out, "--problem", path, "--steps", "100", "--rollouts", "1", "--json")
    assert ok.returncode == 0, ok.stderr
    path.write_text(module_source("mine", EDITED))
    bad_input(run_cli("simulate", out, "--problem", path, "--steps", "100", "--rollouts", "1"),
            str(path), "SHA-256", "not the file it was solved with")


def test_cli_a_registered_module_edited_after_the_solve_is_refused(tmp_path):
    """The issue's case, by registered name: solve, edit the drift, simulate -> exit 2."""
    name = "stale_osc_cli"
    register(tmp_path, name)
    out = tmp_path / "r.npz"
    proc = run_cli("solve", name, "--continuation", "none", "--out", out, "--json", pythonpath=tmp_path)
    assert proc.returncode == 0, proc.stderr
    (tmp_path / f"{name}.py").write_text(module_source(name, EDITED))
    bad_input(run_cli("simulate", out, "--steps", "100", "--rollouts", "1", pythonpath=tmp_path),
            "periodic-ocp simulate: error: problem:", f"registered problem {name!r}", "drift", FIX)
    (tmp_path / f"{name}.py").write_text(module_source(name) + "\n# edited, the model unchanged\n")
    proc = run_cli("simulate", out, "--steps", "100", "--rollouts", "1", "--json", pythonpath=tmp_path)
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr


def test_cli_a_result_without_a_fingerprint_is_used_with_one_warning(registered, tmp_path):
    """A version-2 file from before fingerprints: loaded, used unchecked, one line on stderr."""
    name, _, out = registered
    old = _reseal(out, tmp_path / "old.npz", problem_fingerprint=None)
    assert RingResult.load(old).problem_fingerprint == {}
    proc = run_cli("simulate", old, "--steps", "100", "--rollouts", "1", "--json", pythonpath=tmp_path)
    assert proc.returncode == 0, proc.stderr
    json.loads(proc.stdout)
    lines = [ln for ln in proc.stderr.splitlines() if "fingerprint" in ln]
    assert len(lines) == 1 and lines[0].startswith("periodic-ocp simulate: warning:"), proc.stderr
    with pytest.warns(UncheckedResultWarning, match="no fingerprint"):
        problem_for_result(RingResult.load(old))


# ---- (3) the file format ------------------------------------------------------------------------
def test_the_fingerprint_survives_a_round_trip_and_is_sealed(registered, tmp_path):
    name, result, out = registered
    loaded = RingResult.load(out)
    assert loaded.problem_fingerprint == result.problem_fingerprint
    assert json.loads(json.dumps(loaded.problem_fingerprint)) == result.problem_fingerprint
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        problem_for_result(loaded)
    # edited without resealing: the metadata digest refuses the file
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["metadata"]))
    meta["problem_fingerprint"]["drift"][0][1] += 1.0
    tampered = tmp_path / "tampered.npz"
    with open(tampered, "wb") as fh:
        np.savez(fh, **dict(arrays, metadata=np.array(json.dumps(meta))))
    with pytest.raises(ResultFileError, match="metadata fails its checksum"):
        RingResult.load(tampered)
    bad_input(run_cli("simulate", tampered, "--steps", "100", "--rollouts", "1"), "metadata fails its checksum")
    # resealed (a deliberate forger): a drift that the feed-forward controls were not computed
    # under is refused at load; a cost, which they do not depend on, loads and fails the check
    forged = _reseal(out, tmp_path / "forged.npz", problem_fingerprint=meta["problem_fingerprint"])
    with pytest.raises(ResultFileError, match=r"feed-forward controls \(at node 0"):
        RingResult.load(forged)
    meta["problem_fingerprint"]["drift"][0][1] -= 1.0
    meta["problem_fingerprint"]["cost"][0] += 1.0
    forged = _reseal(out, tmp_path / "forged.npz", problem_fingerprint=meta["problem_fingerprint"])
    with pytest.raises(ProblemNotFoundError, match=r"cost at node 0 of the cycle differs"):
        problem_for_result(RingResult.load(forged))


def test_a_period_changed_and_resealed_is_refused(registered, tmp_path):
    """The red-team's forgery: the period (7.5) rewritten and the metadata resealed, its rate too.
    The feed-forward controls were computed at the solve's step h = T / N, under the drift and
    noise the fingerprint records: they give the period away. A period other than the problem's
    own (a free period's, --period's) is the ring's, and loads; so does rounding of the period."""
    name, result, out = registered
    T = 2.11
    forged = _reseal(out, tmp_path / "forged.npz", period=T, cost_rate=result.cost / T)
    with pytest.raises(ResultFileError, match=r"period 2\.11 .* step h = 0\.1875, a period of 7\.5"):
        RingResult.load(forged)
    bad_input(run_cli("simulate", forged, "--steps", "100", "--rollouts", "1", pythonpath=tmp_path),
              "forged.npz", "period 2.11", "re-solve")
    RingResult.load(_reseal(out, tmp_path / "rounded.npz", period=result.period * (1 + 1e-12)))
    other = solve(load_problem(name), period=6.5, continuation="none")
    search = {"period": 6.5, "bounds": [6.0, 9.0], "criterion": "closed-loop", "found": True, "evaluations": []}
    loaded = RingResult.load(dataclasses.replace(other, period_search=search).save(tmp_path / "free.npz"))
    assert loaded.period == 6.5 and loaded.period_search["found"]


@pytest.mark.parametrize("fingerprint, why", [
    ("abc", "must be an object"),
    ({"nodes": [0]}, "must have the entries"),
    ({"nodes": [0, 0], "drift": [[0, 0]], "noise": [[[0], [1]]], "cost": [0], "sigma": 0.5}, "nodes must be"),
    ({"nodes": [99], "drift": [[0, 0]], "noise": [[[0], [1]]], "cost": [0], "sigma": 0.5}, "nodes must be"),
    ({"nodes": [0], "drift": [[0, 0, 0]], "noise": [[[0], [1]]], "cost": [0], "sigma": 0.5}, "drift must be"),
    ({"nodes": [0], "drift": [[0, 0]], "noise": [[[0], [1]]], "cost": ["x"], "sigma": 0.5}, "cost must be"),
    ({"nodes": [0], "drift": [[0, 0]], "noise": [[[0], [1]]], "cost": [0], "sigma": True}, "sigma must be"),
])
def test_a_malformed_fingerprint_is_a_result_file_error(registered, tmp_path, fingerprint, why):
    _, _, out = registered
    path = _reseal(out, tmp_path / "bad.npz", problem_fingerprint=fingerprint)
    with pytest.raises(ResultFileError, match=f"problem_fingerprint.*{why}"):
        RingResult.load(path)
