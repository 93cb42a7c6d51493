"""Shared fixtures, helpers and small test problems."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import periodic_ocp
from periodic_ocp import load_problem, problem_from_expressions

# root ignores file modes: for it a read-only directory is writable (tests of real permissions)
needs_permissions = pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory")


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


def cli(*args, cwd=None, pythonpath=None):
    """``periodic-ocp ARGS`` in a fresh process (``pythonpath`` first on PYTHONPATH: a package of
    problems registered there)."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1")
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), *filter(None, [env.get("PYTHONPATH")])])
    return subprocess.run([sys.executable, "-m", "periodic_ocp.cli", *map(str, args)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def refused(proc, *fragments):
    """The command was refused as bad input: exit 2, no traceback, each fragment in its message."""
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    for f in fragments:
        assert f in proc.stderr, proc.stderr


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
    from periodic_ocp.solver import solve
    result = solve(problem, seed=0)
    assert result.converged, result.message
    return result


@pytest.fixture(scope="session")
def oscillator_result(oscillator):
    return _solved(oscillator)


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
