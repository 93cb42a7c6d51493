"""Shared fixtures, helpers and small test problems."""

import contextlib
import io
import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
import traceback
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import periodic_ocp
from periodic_ocp import load_problem, problem_from_expressions

# root ignores file modes: for it a read-only directory is writable (tests of real permissions)
needs_permissions = pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory")


def ou_problem(sigma=0.8):
    """The scalar Ornstein-Uhlenbeck problem dx = -x dt + sigma dw, q = x^2 (N 10, period 1)."""
    x = ca.SX.sym("x", 1)
    return problem_from_expressions("ou", x, -x, ca.DM([[1.0]]), x ** 2, sigma=sigma, state_names=("x",),
                                    N=10, period=1.0)


def zero_policy(X, k):
    """No control: (R, 1) zeros."""
    return np.zeros((X.shape[0], 1))


def read_only_dir(parent: Path) -> Path:
    """A new empty directory ``parent / "ro"`` no file can be created in (mode 500; for anyone
    but root: mark the test ``needs_permissions``). Left so: empty, it is removed with ``parent``."""
    ro = Path(parent) / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    return ro


def source_env(env=None, **extra) -> dict:
    """``env`` (default ``os.environ``) with ``extra`` and the directory of the periodic_ocp
    under test first on PYTHONPATH: a subprocess started in another directory runs this code,
    not an older installed copy."""
    env = dict(os.environ if env is None else env, **extra)
    root = str(Path(periodic_ocp.__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


def run_cli(*args, cwd=None, process=False, script=False, env=None, pythonpath=None, timeout=300):
    """``periodic-ocp ARGS``: by default in this process (``main([...])`` with stdout and stderr
    captured, logging and warnings on that stderr, ``cwd`` the working directory), which costs
    no interpreter start. A fresh process where the case needs one, and only there:
    ``process=True`` (signals, module caches that must be empty, several processes at once),
    ``script=True`` (the installed console script's exit codes), or an ``env`` or a
    ``pythonpath`` (a package of problems registered there) of its own. Returns a
    ``subprocess.CompletedProcess``; an exception that escapes ``main`` is a returncode 1 and
    its traceback on stderr, as a process would show it."""
    args = [str(a) for a in args]
    if process or script or env is not None or pythonpath is not None:
        return _cli_process(args, cwd=cwd, script=script, env=env, pythonpath=pythonpath, timeout=timeout)
    return _cli_in_process(args, cwd=cwd)


def _cli_process(args, *, cwd, script, env, pythonpath, timeout):
    env = source_env(env, PYTHONDONTWRITEBYTECODE="1")
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), env["PYTHONPATH"]])
    if script:
        exe = shutil.which("periodic-ocp")
        assert exe is not None, "the periodic-ocp console script is not on PATH"
        cmd = [exe]
    else:
        cmd = [sys.executable, "-m", "periodic_ocp.cli"]
    return subprocess.run(cmd + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def _cli_in_process(args, *, cwd):
    from periodic_ocp.cli import main
    out, err = io.StringIO(), io.StringIO()
    root, compile_log = logging.getLogger(), logging.getLogger("periodic_ocp.codegen")
    saved = root.handlers[:], root.level, compile_log.level
    here = os.getcwd()
    try:
        root.handlers = []  # main's logging.basicConfig then logs to this run's stderr, as a process would
        if cwd is not None:
            os.chdir(cwd)
        with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            warnings.simplefilter("default")
            warnings.showwarning = lambda message, category, filename, lineno, file=None, line=None: err.write(
                warnings.formatwarning(message, category, filename, lineno, line))
            try:
                code = main(args)
            except SystemExit as exc:  # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
            except Exception:  # noqa: BLE001 -- what a process would print and exit 1 with
                traceback.print_exc(file=err)
                code = 1
    finally:
        os.chdir(here)
        root.handlers, _, _ = saved
        root.setLevel(saved[1])
        compile_log.setLevel(saved[2])
    return subprocess.CompletedProcess(["periodic-ocp", *args], code, out.getvalue(), err.getvalue())


def one_json(proc) -> dict:
    """The one JSON object a ``--json`` run printed: exactly one line on stdout."""
    out = proc.stdout.strip()
    assert out, f"no stdout; stderr: {proc.stderr}"
    assert len(out.splitlines()) == 1, f"stdout is not one line: {proc.stdout!r}"
    payload = json.loads(out)
    assert isinstance(payload, dict)
    return payload


def bad_input(proc, *fragments):
    """The command was refused as bad input: exit 2, no traceback, nothing on stdout, and each
    fragment in its message on stderr. Returns stderr."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stdout == "", proc.stdout
    for f in fragments:
        assert f in proc.stderr, proc.stderr
    return proc.stderr


def user_oscillator_module(signature: str = "", fields: str = "", before: str = "") -> str:
    """A problem file with the paper's oscillator written as a user would (drift, noise, cost,
    sigma, N = 150, T = 7.5; no start of its own): ``def make_problem(SIGNATURE)``, the line
    ``before`` first in its body, and ``fields`` (``", name=value, ..."``) added to the problem."""
    body = [f"    {before}"] if before else []
    return "\n".join([
        "import casadi as ca",
        "import numpy as np",
        "from periodic_ocp import problem_from_expressions",
        "",
        f"def make_problem({signature}):",
        *body,
        "    x = ca.SX.sym('x', 2)",
        "    drift = ca.vertcat(x[1], -(x[0] ** 3 + x[1] ** 3) / 6)",
        "    cost = 4 * (1 - ca.exp(-(x[1] - 2) ** 2) - ca.exp(-(x[1] + 2) ** 2))",
        "    return problem_from_expressions('my_oscillator', x, drift, ca.DM([[0.0], [1.0]]), cost, sigma=0.5,",
        f"                                    state_names=('x1', 'x2'), N=150, period=7.5{fields})",
        "",
    ])


def problem_file(tmp_path_factory, name: str, source: str) -> Path:
    """``source`` written as the problem file ``NAME.py`` in a new temporary directory."""
    path = tmp_path_factory.mktemp(name) / f"{name}.py"
    path.write_text(source)
    return path


# a user's problem file with a runtime parameter w (the cost's weight), loaded by path
RUNTIME_PROBLEM = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    from periodic_ocp import problem_from_expressions


    def make_problem():
        x, theta = ca.SX.sym("x", 2), ca.SX.sym("theta", 1)
        drift = ca.vertcat(x[1], -x[0] - x[1] ** 3)
        cost = theta[0] * (1 - ca.exp(-(x[0] ** 2 + x[1] ** 2 - 1) ** 2))

        def guess(N, period, rng):
            t = 2 * np.pi * np.arange(N) / N
            return np.column_stack([np.cos(t), -np.sin(t)])

        return problem_from_expressions("runtime_user_problem", x, drift, ca.DM([[0.0], [1.0]]), cost,
                                        theta=theta, runtime_params=dict(w=1.0), sigma=0.5,
                                        state_names=("p", "v"), N=40, period=6.0, initial_guess=guess)
''')


@pytest.fixture(scope="session")
def oscillator():
    return load_problem("oscillator")


def _solved(problem):
    from periodic_ocp.solver.pipeline import solve
    result = solve(problem, seed=0)
    assert result.converged, result.message
    return result


@pytest.fixture(scope="session")
def oscillator_result(oscillator):
    return _solved(oscillator)


@pytest.fixture(scope="session")
def walker_problem():
    """The walker at its defaults, built once for the session (a build takes about half a second)."""
    return load_problem("walker")


@pytest.fixture(scope="session")
def solo8_problem():
    """Solo-8 at its defaults, built once for the session (about a second a build)."""
    return load_problem("solo8")


@pytest.fixture(scope="session")
def half_ring(oscillator):
    """The oscillator's cycle is point-symmetric, x(t + T/2) = -x(t): a ring of half the period
    closed by P = -I holds it (the walker's mirror closure in miniature). (problem, result)."""
    import dataclasses

    from periodic_ocp.solver.pipeline import solve
    half = dataclasses.replace(oscillator, closure_P=-np.eye(2), name="half-oscillator")
    r = solve(half, N=75, period=3.75, seed=0)
    assert r.converged, r.message
    return half, r


@pytest.fixture(scope="session")
def pendulum():
    """The rotating pendulum, a winding angle (problems/pendulum_rotation.py)."""
    return load_problem("pendulum_rotation")


@pytest.fixture(scope="session")
def pendulum_result(pendulum):
    return _solved(pendulum)


def rotor_problem(state_dependent_noise: bool = False):
    """A damped rotor driven around one full turn per period: closure c = (2 pi, 0).

    dtheta = omega dt, domega = (-0.5 omega + sin(theta)) dt + b(x) (u dt + sigma dw),
    q = (omega - 1)^2 + 0.1 cos(theta).
    """
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1], -0.5 * x[1] + ca.sin(x[0]))
    b = ca.vertcat(0, 1 + 0.3 * ca.sin(x[0]) ** 2) if state_dependent_noise else ca.DM([[0], [1]])
    cost = (x[1] - 1) ** 2 + 0.1 * ca.cos(x[0])
    noise_perp = None
    if state_dependent_noise:
        noise_perp = ca.Function("noise_perp", [x], [ca.DM([[1], [0]])])

    def guess(N, period, rng):
        th = 2 * np.pi * np.arange(N) / N
        return np.column_stack([th, np.full(N, 2 * np.pi / period)]) + 0.05 * rng.standard_normal((N, 2))

    return problem_from_expressions("rotor", x, drift, b, cost, sigma=0.7, state_names=("theta", "omega"),
                                    N=40, period=2 * np.pi, initial_guess=guess,
                                    closure_c=np.array([2 * np.pi, 0.0]), noise_perp=noise_perp,
                                    winding={"theta": 2 * np.pi})


def coupled_problem():
    """n = 3, m = 2, state-dependent B: exercises the log-determinant and dense blocks."""
    x = ca.SX.sym("x", 3)
    drift = ca.vertcat(x[1] - 0.1 * x[0] ** 3, -x[0] + 0.2 * x[2] * x[1], -0.5 * x[2] + x[0] * x[1])
    B = ca.horzcat(ca.vertcat(0, 1 + 0.2 * x[0] ** 2, 0.1), ca.vertcat(0.2, 0, 1 + 0.1 * ca.cos(x[1])))
    cost = (x[0] ** 2 + x[1] ** 2 - 1) ** 2 + 0.1 * x[2] ** 2

    def guess(N, period, rng):
        t = 2 * np.pi * np.arange(N) / N
        return np.column_stack([np.cos(t), -np.sin(t), 0.1 * np.ones(N)]) + 0.05 * rng.standard_normal((N, 3))

    return problem_from_expressions("coupled", x, drift, B, cost, sigma=0.8, state_names=("a", "b", "c"),
                                    N=30, period=2 * np.pi, initial_guess=guess)


@pytest.fixture(scope="session")
def rotor():
    return rotor_problem()


@pytest.fixture(scope="session")
def coupled():
    return coupled_problem()
