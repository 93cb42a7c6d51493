"""Tests of the ``periodic-ocp`` command, run in this process (``conftest.run_cli``), and as a real
process where the case needs one (the console script, signals).

Exit codes: 0 converged / ok, 1 a solve that did not converge, 2 bad usage or bad input (a message
naming the field on stderr, no traceback). ``--json`` prints exactly one JSON object on stdout.
"""

from __future__ import annotations

import errno
import json
import math
import textwrap
from pathlib import Path

import numpy as np
import pytest
from conftest import RUNTIME_PROBLEM, bad_input, needs_permissions, one_json, read_only_dir, run_cli

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SOLVE_KEYS = {"status", "converged", "iterations", "solve_seconds", "build_seconds", "cost", "cost_rate",
              "period", "N", "n", "hessian_nnz"}


USER_PROBLEM = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    from periodic_ocp import problem_from_expressions


    def make_problem(k: float = 1.0):
        x = ca.SX.sym("x", 2)
        drift = ca.vertcat(x[1], -k * x[0] - x[1] ** 3)
        cost = 1 - ca.exp(-(x[0] ** 2 + x[1] ** 2 - 1) ** 2)

        def guess(N, period, rng):
            t = 2 * np.pi * np.arange(N) / N
            return np.column_stack([np.cos(t), -np.sin(t)])

        return problem_from_expressions("my_user_problem", x, drift, ca.DM([[0.0], [1.0]]), cost,
                                        sigma=0.5, state_names=("p", "v"), N=40, period=6.0,
                                        initial_guess=guess, params=dict(k=k))
''')


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


@pytest.fixture(scope="module")
def solved(workdir):
    """``periodic-ocp solve oscillator --json --out F`` through the console script."""
    out = workdir / "osc.npz"
    proc = run_cli("solve", "oscillator", "--json", "--out", out, script=True, cwd=workdir)
    return proc, out


@pytest.fixture(scope="module")
def unconverged(workdir):
    out = workdir / "unconverged.npz"
    proc = run_cli("solve", "oscillator", "--max-iter", "2", "--continuation", "none", "--json",
                   "--out", out, cwd=workdir)
    return proc, out


# ---- solve -----------------------------------------------------------------------------------
def test_solve_json(solved):
    proc, out = solved
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    s = one_json(proc)
    assert SOLVE_KEYS <= set(s)
    assert s["status"] == "converged" and s["converged"] is True
    assert (s["N"], s["n"], s["m"], s["period"]) == (150, 2, 1, 7.5)
    assert s["hessian_nnz"] == 1800 and s["hessian_shape"] == [300, 300]
    assert s["problem"] == "oscillator"
    assert isinstance(s["iterations"], int) and s["iterations"] >= 1
    assert s["solve_seconds"] >= 0 and s["build_seconds"] >= 0
    assert math.isfinite(s["cost"]) and s["cost_rate"] == pytest.approx(s["cost"] / 7.5, rel=1e-12)
    assert out.is_file() and s["out"] == str(out)


def test_solve_file_matches_json(solved):
    from periodic_ocp.results.result import RingResult
    proc, out = solved
    s = one_json(proc)
    r = RingResult.load(out)
    assert r.converged and r.cost == s["cost"] and r.iterations == s["iterations"]
    assert r.problem_spec == "oscillator"


def test_solve_text_output(workdir):
    proc = run_cli("solve", "oscillator", "--N", "40", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("converged")
    with pytest.raises(json.JSONDecodeError):
        json.loads(proc.stdout)


def test_solve_not_converged(unconverged):
    proc, out = unconverged
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    s = one_json(proc)
    assert s["converged"] is False and s["status"] == "max_iterations"
    assert s["iterations"] == 2 and s["continuation_periods"] == [7.5]
    assert out.is_file()  # the result is still written, with its status


def test_solve_user_problem_file(workdir):
    path = workdir / "my_problem.py"
    path.write_text(USER_PROBLEM)
    proc = run_cli("solve", path, "--json", "--param", "k=1.5", cwd=workdir)
    assert proc.returncode == 0, proc.stderr  # this problem converges (297 iterations)
    assert "Traceback" not in proc.stderr
    s = one_json(proc)
    assert s["problem"] == "my_user_problem"
    assert (s["N"], s["n"], s["m"], s["period"]) == (40, 2, 1, 6.0)
    assert s["converged"] is True and s["status"] == "converged"


def test_simulate_user_problem_from_other_directory(tmp_path):
    """The result file records the problem file's absolute path and digest; simulate from another
    working directory runs it only when the file is named again (and matches)."""
    a = tmp_path / "a"
    a.mkdir()
    (a / "mine.py").write_text(USER_PROBLEM)
    proc = run_cli("solve", "mine.py", "--out", "r.npz", "--json", cwd=a)
    assert proc.returncode == 0, proc.stderr
    refused = run_cli("simulate", a / "r.npz", "--steps", "200", "--rollouts", "2", "--json", cwd=tmp_path)
    bad_input(refused, str(a / "mine.py"), "--problem")
    proc = run_cli("simulate", a / "r.npz", "--steps", "200", "--rollouts", "2", "--json",
                   "--problem", a / "mine.py", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr


# ---- simulate --------------------------------------------------------------------------------
def test_simulate_json_reproducible(solved):
    _, out = solved
    args = ("simulate", out, "--steps", "2000", "--rollouts", "4", "--seed", "3", "--json")
    first, second = run_cli(*args), run_cli(*args)
    for proc in (first, second):
        assert proc.returncode == 0, proc.stderr
    s1, s2 = one_json(first), one_json(second)
    assert {"policy", "steps", "rollouts", "cost_rate"} <= set(s1)
    assert (s1["policy"], s1["steps"], s1["rollouts"], s1["seed"]) == ("nearest", 2000, 4, 3)
    assert math.isfinite(s1["cost_rate"]) and s1["cost_rate"] > 0
    assert s1["cost_rate"] == s2["cost_rate"]
    assert s1 == s2
    other = run_cli("simulate", out, "--steps", "2000", "--rollouts", "4", "--seed", "4", "--json")
    assert other.returncode == 0, other.stderr
    assert one_json(other)["cost_rate"] != s1["cost_rate"]


def test_simulate_mixture_policy(solved):
    _, out = solved
    proc = run_cli("simulate", out, "--steps", "2000", "--rollouts", "4", "--policy", "mixture", "--json")
    assert proc.returncode == 0, proc.stderr
    s = one_json(proc)
    assert s["policy"] == "mixture" and (s["steps"], s["rollouts"]) == (2000, 4)
    assert math.isfinite(s["cost_rate"]) and s["cost_rate"] > 0
    assert s["diverged"] == 0


def test_simulate_receding_policy(solved):
    """``--policy receding`` with its options; the options without it, or below 1, refused."""
    pytest.importorskip("crocoddyl")
    _, out = solved
    proc = run_cli("simulate", out, "--steps", "40", "--rollouts", "2", "--policy", "receding", "--horizon", "5",
                   "--plan-iterations", "2", "--gains", "riccati", "--json")
    assert proc.returncode == 0, proc.stderr
    s = one_json(proc)
    assert s["policy"] == "receding" and (s["steps"], s["rollouts"], s["diverged"]) == (40, 2, 0)
    for args, flag in ((("--horizon", "5"), "--horizon"), (("--policy", "receding", "--horizon", "0"), "--horizon"),
                       (("--policy", "receding", "--plan-iterations", "0"), "--plan-iterations")):
        proc = run_cli("simulate", out, "--steps", "40", *args)
        assert proc.returncode == 2 and flag in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


# ---- lmdp and plot ---------------------------------------------------------------------------
def test_lmdp_json(workdir):
    proc = run_cli("lmdp", "oscillator", "--grid", "41", "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    s = one_json(proc)
    assert {"grid", "dt", "cost_rate", "eig_seconds"} <= set(s)
    assert s["grid"] == 41 and s["dt"] == 0.05
    assert math.isfinite(s["cost_rate"]) and s["cost_rate"] > 0
    assert s["eig_seconds"] >= 0


def test_plot_writes_pngs(solved, workdir):
    _, out = solved
    figs = workdir / "figures"
    proc = run_cli("plot", out, "--out-dir", figs, "--json")
    assert proc.returncode == 0, proc.stderr
    listed = one_json(proc)["figures"]
    pngs = sorted(figs.glob("*.png"))
    assert len(pngs) >= 1
    assert sorted(str(p) for p in pngs) == sorted(listed)
    for p in pngs:
        assert p.read_bytes()[:8] == PNG_MAGIC, p


# ---- bad input: exit 2, the field named, no traceback ----------------------------------------
def test_unknown_problem_name(workdir):
    bad_input(run_cli("solve", "no_such_problem", cwd=workdir), "problem", "no_such_problem", "oscillator")


def test_missing_problem_file(workdir):
    bad_input(run_cli("solve", workdir / "missing.py", "--json", cwd=workdir), "problem", "missing.py")


@pytest.mark.parametrize("args, fragments", [
    (("--N", "2"), ("N:", "at least 3")),
    (("--period", "0"), ("period:", "> 0")),
    (("--period", "nan"), ("period:", "finite")),
    (("--param", "foo=1"), ("param:", "foo", "c_x")),
    (("--param", "c_x=nan"), ("c_x:", "finite")),
    (("--param", "guess=bogus"), ("guess:",)),
    (("--threads", "-1"), ("threads:", ">= 0")),
    (("--seed", "-1"), ("seed:", ">= 0")),
    (("--param", "sigma2=true"), ("sigma2:", "boolean")),
    (("--param", "sigma2=True"), ("sigma2:", "boolean")),
])
def test_solve_bad_input(workdir, args, fragments):
    bad_input(run_cli("solve", "oscillator", "--json", *args, cwd=workdir), *fragments)


@pytest.mark.parametrize("text, value", [("flag=False", False), ("flag=false", False), ("flag=True", True),
                                         ("x=None", None), ("x=null", None), ("n=1.5", 1.5), ("s=abc", "abc"),
                                         ("s=Falsely", "Falsely")])
def test_param_values_are_json_or_python_constants(text, value):
    """A factory's flag given as ``--param declare=False`` arrives as False, not as the string
    "False" (which is true)."""
    from periodic_ocp.cli.parser import param_type as _param
    key, got = _param(text)
    assert key == text.split("=")[0] and got == value and type(got) is type(value)


def test_simulate_missing_file(workdir):
    bad_input(run_cli("simulate", workdir / "missing.npz", "--json"), "missing.npz", "no such result file")


def test_simulate_corrupt_file(workdir):
    path = workdir / "corrupt.npz"
    path.write_bytes(np.random.default_rng(7).bytes(3000))
    bad_input(run_cli("simulate", path, "--json"), "corrupt.npz", "not a readable")


def test_simulate_unconverged_file(unconverged):
    proc, out = unconverged
    assert proc.returncode == 1
    bad_input(run_cli("simulate", out, "--steps", "100", "--json"), "file:", "max_iterations", "unconverged")


def test_plot_tampered_file(solved, workdir):
    _, out = solved
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["means"] = arrays["means"].copy()
    arrays["means"][0, 0] += 1.0
    path = workdir / "tampered.npz"
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)
    bad_input(run_cli("plot", path, "--out-dir", workdir / "tampered_figs"), "tampered.npz", "checksum")
    assert list((workdir / "tampered_figs").glob("*.png")) == []  # nothing drawn from a refused file


@pytest.mark.parametrize("args, fragment", [
    (("frobnicate",), "invalid choice"),
    ((), "required"),
    (("solve",), "problem"),
    (("simulate",), "file"),
    (("solve", "oscillator", "--N", "ten"), "--N"),
    (("solve", "oscillator", "--param", "novalue"), "--param"),
    (("simulate", "x.npz", "--policy", "psychic"), "--policy"),
])
def test_usage_errors(workdir, args, fragment):
    bad_input(run_cli(*args, cwd=workdir), fragment, "usage")


RECIPE_PROBLEM = textwrap.dedent('''
    import dataclasses
    from periodic_ocp import SolvePlan, load_problem
    from periodic_ocp.problem.plan import RecipeStage

    def make_problem():
        return dataclasses.replace(load_problem("oscillator"), name="staged")

    def solve_plan():  # a budgeted warm start, then the solve
        return SolvePlan(recipe=(RecipeStage("coarse", dict(max_iter=3, continuation="none"), required=False),
                                 ("final", dict())))
''')


def test_solve_runs_a_declared_recipe_unless_told_not_to(workdir):
    path = workdir / "staged.py"
    path.write_text(RECIPE_PROBLEM)
    proc = run_cli("solve", path, "--json", cwd=workdir)
    assert proc.returncode == 0, proc.stderr
    s = one_json(proc)
    assert [st["stage"] for st in s["recipe"]] == ["coarse", "final"]
    assert s["recipe"][0]["iterations"] == 3
    total = s["recipe_total"]  # a budget is the recipe's, not its last stage's
    assert total["stages"] == 2 and total["iterations"] == 3 + s["recipe"][1]["iterations"] == 3 + s["iterations"]
    assert total["solve_s"] == pytest.approx(sum(st["solve_s"] for st in s["recipe"]))
    proc = run_cli("solve", path, cwd=workdir)
    assert f"recipe: {total['iterations']} iterations over 2 stages" in proc.stdout
    # the user's options reach the last stage: one iteration there cannot converge
    proc = run_cli("solve", path, "--json", "--max-iter", "1", "--continuation", "none", cwd=workdir)
    assert proc.returncode == 1
    assert one_json(proc)["recipe"][1]["iterations"] == 1
    proc = run_cli("solve", path, "--json", "--no-recipe", cwd=workdir)
    assert proc.returncode == 0
    assert "recipe" not in one_json(proc)


def test_json_output_is_strict_json_without_nan_or_infinity():
    """A rate that does not exist (every rollout diverged: inf) or a spread of one rollout (nan)
    is written as null, so the output parses as strict JSON."""
    from periodic_ocp.results.strict_json import strict_json
    payload = {"cost_rate": float("inf"), "cost_rate_stderr": float("nan"), "n": 3, "nested": [1.5, float("-inf")]}
    out = json.loads(json.dumps(strict_json(payload), allow_nan=False))
    assert out == {"cost_rate": None, "cost_rate_stderr": None, "n": 3, "nested": [1.5, None]}


def test_simulate_uses_the_runtime_params_the_result_was_solved_at(tmp_path):
    """The factory makes w = 1; a result solved at w = 3 is simulated at w = 3, not at the
    factory's value (its params do not record w)."""
    import dataclasses

    from periodic_ocp import load_problem
    from periodic_ocp.problem.loading import problem_source
    from periodic_ocp.simulation.simulate import simulate_result
    from periodic_ocp.solver.pipeline import solve
    path = tmp_path / "runtime_problem.py"
    path.write_text(RUNTIME_PROBLEM)
    problem = load_problem(str(path)).with_runtime_params(w=3.0)
    result = solve(problem, continuation="none")
    assert result.converged and result.runtime_params == {"w": 3.0}
    out = dataclasses.replace(result, problem_spec=str(path), problem_source=problem_source(path)).save(tmp_path / "r.npz")
    proc = run_cli("simulate", out, "--steps", "500", "--rollouts", "2", "--seed", "1", "--json",
                   "--problem", path)
    assert proc.returncode == 0, proc.stderr
    kw = dict(steps=500, rollouts=2, seed=1)
    at_3 = simulate_result(result, problem, "nearest", **kw).closed_loop_rate
    at_1 = simulate_result(result, problem.with_runtime_params(w=1.0), "nearest", **kw).closed_loop_rate
    assert one_json(proc)["cost_rate"] == pytest.approx(at_3, rel=1e-12)
    assert at_1 != pytest.approx(at_3, rel=1e-3)


def test_one_time_compiles_are_announced_without_verbose(tmp_path, monkeypatch):
    """A first run that compiles says so on stderr (the walker's first run compiles for minutes);
    the second, from the cache, does not; stdout stays one JSON object."""
    monkeypatch.setenv("PERIODIC_OCP_CACHE", str(tmp_path / "cache"))
    # fresh processes: a process keeps the compiled rings it built, whatever their cache
    first = run_cli("solve", "oscillator", "--compile", "--json", "--seed", "0", cwd=tmp_path, process=True)
    assert first.returncode == 0, first.stderr
    assert "compiling " in first.stderr and "once, then cached in" in first.stderr
    assert "compiled " in first.stderr
    one_json(first)
    second = run_cli("solve", "oscillator", "--compile", "--json", "--seed", "0", cwd=tmp_path, process=True)
    assert second.returncode == 0 and "compiling " not in second.stderr
    assert one_json(second)["cost"] == one_json(first)["cost"]


def test_compare_passes_only_the_flags_given_and_the_plan(monkeypatch, capsys):
    """Unset flags are left to the problem's plan (the walker's: warm start, exact DDP) and then
    to compare()'s defaults; the plan comes with the problem."""
    from periodic_ocp import cli
    from periodic_ocp.cli import commands
    from periodic_ocp.cli.common import EXIT_NOT_CONVERGED
    from periodic_ocp.studies.compare import RingNotConverged
    calls = []

    def fake_compare(problem, methods, *, plan=None, **settings):
        calls.append((problem.name, methods, plan, settings))
        raise RingNotConverged("ring: stopped by the test")

    monkeypatch.setattr(commands, "compare", fake_compare)
    assert cli.main(["compare", "oscillator", "--periods", "3", "--ddp-starts", "on-cycle"]) == EXIT_NOT_CONVERGED
    assert cli.main(["compare", "walker", "--methods", "ring,ddp", "--periods", "7", "--warm-start"]) == 1
    (name, methods, plan, settings), (wname, _, wplan, wsettings) = calls
    assert name == "oscillator" and methods == "ring,ddp,attached,transcription"
    assert set(settings) == {"periods", "ddp_starts", "progress"} and settings["periods"] == 3
    assert plan.compare == {}
    assert wname == "walker" and wplan.compare == {"warm_start": True, "ddp_hessian": "exact"}
    assert set(wsettings) == {"periods", "warm_start", "progress"}
    assert "no report written" in capsys.readouterr().err


# ---- --out faults: refused before the solve; a write that fails after it keeps the result ------
@pytest.mark.parametrize("make, fragments", [
    pytest.param(lambda d: d / "no_such_dir" / "r.npz", ("--out:", "does not exist"), id="missing-dir"),
    pytest.param(lambda d: d, ("--out:", "is a directory"), id="a-directory"),
    pytest.param(lambda d: "", ("--out:", "empty"), id="empty"),
    # what check_out_path refuses is tested in test_result.py; here: exit 2 before any work
    pytest.param(lambda d: read_only_dir(d) / "r.npz", ("--out:", "cannot create files"), id="read-only-dir",
                 marks=needs_permissions),
])
def test_solve_out_refused_before_any_work(tmp_path, make, fragments):
    out = make(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    proc = run_cli("solve", "oscillator", "--json", "--max-iter", "1000", "--out", out, cwd=tmp_path)
    err = bad_input(proc, *fragments)
    assert "iterations" not in err and sorted(tmp_path.rglob("*")) == before


def test_solve_write_failing_after_the_solve_leaves_a_fallback(tmp_path, monkeypatch, capsys):
    from periodic_ocp import cli
    from periodic_ocp.results.result import RingResult
    target = tmp_path / "out" / "osc.npz"
    target.parent.mkdir()
    real_save = RingResult.save

    def disk_full_at_target(self, path):
        if Path(path) == target:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real_save(self, path)

    monkeypatch.setattr(RingResult, "save", disk_full_at_target)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["solve", "oscillator", "--json", "--out", str(target)]) == 2
    out, err = capsys.readouterr()
    payload = json.loads(out)
    fallback = Path(payload["out"])
    assert "No space left" in payload["out_error"] and "No space left" in err
    assert str(fallback) in err and "saved in" in err
    assert fallback.parent == tmp_path and fallback.name.startswith("osc.fallback.")
    assert RingResult.load(fallback).converged and not target.exists()


# ---- errors in a user's problem file: exit 2 with the file and line ---------------------------
@pytest.mark.parametrize("source, args, fragments", [
    ("def make_problem(:\n    pass\n", (), ("problem:", "bad_problem.py, line 1", "SyntaxError")),
    ("import no_such_module_xyz\n", (), ("problem:", "bad_problem.py, line 1", "ModuleNotFoundError")),
    ("def make_problem():\n    raise RuntimeError('boom')\n", (), ("problem:", "line 2", "RuntimeError: boom")),
    ("def make_problem(k=1):\n    raise ValueError('no good')\n", (), ("problem:", "line 2", "no good")),
    ("def make_problem(k=1):\n    raise ValueError('no good')\n", ("--param", "k=2"), ("param:", "line 2")),
])
def test_errors_in_a_problem_file_give_file_and_line(tmp_path, source, args, fragments):
    path = tmp_path / "bad_problem.py"
    path.write_text(source)
    err = bad_input(run_cli("solve", path, *args, cwd=tmp_path), *fragments)
    if not args:
        assert "param:" not in err


def test_simulate_random_bytes_is_not_a_result_file(tmp_path):
    path = tmp_path / "noise.npz"
    path.write_bytes(np.random.default_rng(11).bytes(2048))
    err = bad_input(run_cli("simulate", path), "noise.npz", "not a periodic_ocp result file")
    assert "allow_pickle" not in err


def test_simulate_refuses_a_negative_seed_before_any_work(tmp_path, oscillator_result):
    path = oscillator_result.save(tmp_path / "osc.npz")
    bad_input(run_cli("simulate", path, "--seed", "-1"), "seed:", ">= 0")


def test_solve_without_out_says_that_nothing_was_written(tmp_path):
    proc = run_cli("solve", "oscillator", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "no result file written" in proc.stdout and "--out" in proc.stdout
    assert list(tmp_path.iterdir()) == []


def test_every_flag_says_what_it_is_and_its_default():
    """Each option of each command has a help text naming its default, and ``solve``'s problem
    argument lists the registered problems."""
    from periodic_ocp import available_problems
    from periodic_ocp.cli.parser import build_parser
    sub = next(a for a in build_parser()._actions if a.__class__.__name__ == "_SubParsersAction")
    missing = [(name, a.option_strings or a.dest) for name, parser in sub.choices.items() for a in parser._actions
               if a.dest != "help" and (not a.help or (a.option_strings and "default" not in a.help.lower()))]
    assert not missing, missing
    problem = next(a for a in sub.choices["solve"]._actions if a.dest == "problem")
    assert all(name in problem.help for name in available_problems())
