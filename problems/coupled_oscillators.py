"""k coupled copies of the paper's oscillator: a family that scales in the state dimension n = 2k.

Copy j (j = 1..k) has the position q_j = x[2j-2] and the velocity v_j = x[2j-1] (the copies are
interleaved, so that the first two states are the oscillator's)::

    dq_j = v_j dt
    dv_j = (-(q_j^3 + v_j^3) / 6 + kappa (q_{j-1} - 2 q_j + q_{j+1})) dt + (u_j dt + sigma dw_j)
    q(x) = sum_j c_x (1 - exp(-(v_j - 2)^2) - exp(-(v_j + 2)^2))

nearest-neighbour springs of stiffness kappa (``coupling``, 0.2 by default) on the positions, one
noise (and control) channel on each velocity (B is n x k), sigma^2 = 1/4, N = 150, T = 7.5 as the
oscillator.

Ends: ``ends="free"`` (the default) ties each end copy to its one neighbour only (the discrete
Laplacian with zero-flux ends, q_0 = q_1 and q_{k+1} = q_k); ``ends="fixed"`` ties it to a wall at
q = 0 too (q_0 = q_{k+1} = 0). We chose free ends because then the springs exert no force on copies
moving in phase: k copies of the oscillator's limit cycle form an exact limit cycle of the coupled
drift, with k times the oscillator's ring cost. A start near the single oscillator's cycle
(:func:`near_cycle_guess`) is then genuinely near a solution at every k, the solved cost is known
(``k * l_oscillator``), and only the cost of the linear algebra changes with n: the benchmark of
scaling in n (``benchmarks/bench_scaling.py``). For k = 1 the problem is the oscillator.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..errors import InputError
from ..problem.problem import Problem, problem_from_expressions
from . import oscillator
from ..solver.pipeline import solve
from ..validation import finite_float, integer, validate_N, validate_period, validate_seed

ENDS = ("free", "fixed")


def make_problem(k: int = 4, coupling: float = 0.2, ends: str = "free", c_x: float = 4.0, sigma2: float = 0.25,
                 N: int = 150, period: float = 7.5, guess: str = "random", guess_range: float = 4.0) -> Problem:
    """k coupled oscillators (n = 2k states, k noise channels).

    Args:
        k: number of copies (>= 1).
        coupling: spring stiffness kappa between neighbouring positions (finite, >= 0).
        ends: ``"free"`` (end copies have one neighbour) or ``"fixed"`` (also a spring to q = 0).
        c_x, sigma2: the oscillator's state-cost coefficient and noise variance.
        N, period: default ring size and period (h = period / N).
        guess: ``"random"`` (every state uniform on [-guess_range, guess_range], the oscillator's
            random starts) or ``"circle"`` (each copy on the oscillator's circle guess, in phase).
            A start near the limit cycle is :func:`near_cycle_guess`.
    """
    k = integer("k", k, 1)
    coupling = finite_float("coupling", coupling)
    if coupling < 0:
        raise InputError("coupling", f"spring stiffness must be >= 0, got {coupling}")
    if ends not in ENDS:
        raise InputError("ends", f"must be 'free' or 'fixed', got {ends!r}")
    if guess not in ("random", "circle"):
        raise InputError("guess", f"must be 'random' or 'circle', got {guess!r}")
    c_x = finite_float("c_x", c_x)
    sigma2 = finite_float("sigma2", sigma2)
    if sigma2 <= 0:
        raise InputError("sigma2", f"noise variance must be > 0, got {sigma2}")
    guess_range = finite_float("guess_range", guess_range)
    if guess_range <= 0:
        raise InputError("guess_range", f"must be > 0, got {guess_range}")
    N, period = validate_N(N), validate_period(period)

    n = 2 * k
    x = ca.SX.sym("x", n)
    q, v = [x[2 * j] for j in range(k)], [x[2 * j + 1] for j in range(k)]
    wall = ca.SX(0) if ends == "fixed" else None
    drift = []
    for j in range(k):
        left = q[j - 1] if j > 0 else (wall if wall is not None else q[j])
        right = q[j + 1] if j < k - 1 else (wall if wall is not None else q[j])
        spring = coupling * (left - 2 * q[j] + right)
        drift += [v[j], -(q[j] ** 3 + v[j] ** 3) / 6 + spring]
    noise = np.zeros((n, k))
    noise[1::2, :] = np.eye(k)
    cost = sum(c_x * (1 - ca.exp(-(vj - 2) ** 2) - ca.exp(-(vj + 2) ** 2)) for vj in v)

    def initial_guess(N, period, rng):
        if guess == "random":
            return rng.uniform(-guess_range, guess_range, size=(N, n))
        phase = 2 * np.pi * np.arange(N) / N
        w = 2 * np.pi / period
        return np.tile(np.column_stack([2 / w * np.sin(phase), 2 * np.cos(phase)]), (1, k))

    names = tuple(name for j in range(1, k + 1) for name in (f"q{j}", f"v{j}"))
    return problem_from_expressions(
        "coupled_oscillators", x, ca.vertcat(*drift), ca.DM(noise), cost,
        sigma=float(np.sqrt(sigma2)), state_names=names, N=N, period=period, initial_guess=initial_guess,
        params=dict(k=k, coupling=coupling, ends=ends, c_x=c_x, sigma2=sigma2, N=N, period=period,
                    guess=guess, guess_range=guess_range),
    )


@functools.lru_cache(maxsize=16)
def _oscillator_cycle(c_x: float, sigma2: float, N: int, period: float) -> np.ndarray:
    """The single oscillator's limit cycle (N, 2) at this N and period, solved once per process
    (default options, seed 0; read-only)."""
    result = solve(oscillator.make_problem(c_x=c_x, sigma2=sigma2, N=N, period=period), seed=0)
    if not result.converged:
        raise RuntimeError(f"the oscillator did not converge at N = {N}, period = {period}: {result.message}")
    cycle = np.array(result.means)
    cycle.setflags(write=False)
    return cycle


def oscillator_cycle(problem: Problem, N: int | None = None, period: float | None = None) -> np.ndarray:
    """The single oscillator's limit cycle (N, 2) for ``problem``'s c_x and sigma^2 (a copy)."""
    N = problem.N if N is None else validate_N(N)
    period = problem.period if period is None else validate_period(period)
    return _oscillator_cycle(float(problem.params["c_x"]), float(problem.params["sigma2"]), N, period).copy()


def near_cycle_guess(problem: Problem, N: int | None = None, period: float | None = None, noise: float = 0.2,
                     seed: int | None = 0) -> np.ndarray:
    """A start near the limit cycle of ``problem`` (a ``coupled_oscillators`` problem): the single
    oscillator's cycle at (N, period) tiled over the k copies (in phase: with free ends, an exact
    cycle of the coupled drift), plus independent Gaussian noise of standard deviation ``noise``
    on every state of every node. Returns (N, 2k). The oscillator is solved once per process
    (default options, seed 0)."""
    if problem.name != "coupled_oscillators":
        raise InputError("problem", f"must be a coupled_oscillators problem, got {problem.name!r}")
    noise = finite_float("noise", noise)
    if noise < 0:
        raise InputError("noise", f"must be >= 0, got {noise}")
    N = problem.N if N is None else validate_N(N)
    rng = np.random.default_rng(validate_seed(seed))
    k = problem.n // 2
    X = np.tile(oscillator_cycle(problem, N, period), (1, k))
    return X + noise * rng.standard_normal(X.shape)
