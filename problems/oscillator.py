"""The paper's 2-D nonlinear spring-damper (section 5.1, Fig. 2).

    dx1 = x2 dt
    dx2 = -(x1^3 + x2^3) / 6 dt + (u dt + sigma dw)
    q(x) = c_x (1 - exp(-(x2 - 2)^2) - exp(-(x2 + 2)^2))

with c_x = 4, sigma^2 = 1/4 and N = 150 ring nodes. The paper does not state the step; the default
period 7.5 (h = 0.05) is our choice, documented here, and both are parameters.
"""

import casadi as ca
import numpy as np

from ..errors import InputError
from ..problem.problem import Problem, problem_from_expressions
from ..validation import finite_float


def make_problem(c_x: float = 4.0, sigma2: float = 0.25, N: int = 150, period: float = 7.5,
                 guess: str = "random", guess_range: float = 4.0) -> Problem:
    """The oscillator problem.

    Args:
        c_x: state-cost coefficient.
        sigma2: noise variance sigma^2.
        N, period: default ring size and period (h = period / N).
        guess: initial guess of the node states: ``"random"`` (uniform on
            [-guess_range, guess_range]^2, the paper's random starts) or ``"circle"`` (an ellipse
            through the two cost wells, a start near the cycle).
    """
    if guess not in ("random", "circle"):
        raise InputError("guess", f"must be 'random' or 'circle', got {guess!r}")
    c_x = finite_float("c_x", c_x)
    sigma2 = finite_float("sigma2", sigma2)
    guess_range = finite_float("guess_range", guess_range)
    if sigma2 <= 0:
        raise InputError("sigma2", f"noise variance must be > 0, got {sigma2}")
    if guess_range <= 0:
        raise InputError("guess_range", f"must be > 0, got {guess_range}")
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1], -(x[0] ** 3 + x[1] ** 3) / 6)
    noise = ca.DM([[0.0], [1.0]])
    cost = c_x * (1 - ca.exp(-(x[1] - 2) ** 2) - ca.exp(-(x[1] + 2) ** 2))

    def initial_guess(N, period, rng):
        if guess == "random":
            return rng.uniform(-guess_range, guess_range, size=(N, 2))
        phase = 2 * np.pi * np.arange(N) / N
        w = 2 * np.pi / period
        return np.column_stack([2 / w * np.sin(phase), 2 * np.cos(phase)])

    return problem_from_expressions(
        "oscillator", x, drift, noise, cost,
        sigma=float(np.sqrt(sigma2)), state_names=("x1", "x2"), N=N, period=period,
        initial_guess=initial_guess,
        params=dict(c_x=c_x, sigma2=sigma2, N=N, period=period, guess=guess, guess_range=guess_range),
    )
