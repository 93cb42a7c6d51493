"""A damped, torque-driven pendulum kept turning: the simplest rotation as a ring.

    dtheta = omega dt
    domega = (-(g / l) sin(theta) - b omega) dt + (u dt + sigma dw)
    q(x)   = w (omega - omega_target)^2

The angle winds (``winding={"theta": 2 pi}``): the ring closes with one whole turn per period,
``x_N = x_0 + (2 pi, 0)``, and the noise enters the velocity only, as on the paper's
oscillator. Defaults and their reasons:

- ``g_over_l = 1``, ``damping = 0.3``: gravity slows the pendulum over the top and speeds it at
  the bottom by about ``2 sqrt(g / l)`` in rate at these speeds, so the law has real work to do;
  the damping makes turning cost a torque of about ``b omega`` on average.
- ``target_rate = 2`` rad/s; ``period = 3.5`` and ``N = 100`` (h = 0.035). The period is one
  turn of the cycle, so it sets the ring's mean rate, and one turn at the target rate (pi) is not
  the best: the grid optimum on the cylinder turns at 1.78 rad/s (the rate error costs less than
  the torque against gravity and damping), and the ring at a period of one turn at that rate
  is where its law comes closest to the grid (measured, nearest law with the riccati gains, 20 x
  20,000 steps, against the 201-node cylinder at the same step, with the former single noise
  stream of all rollouts: T = 3.3: +2.3 %, 3.53: +0.8 %, 3.8: +3.5 %; at pi, +5.9 % against the
  301-node grid). ``docs/rotation.md`` has the table.
- ``sigma2 = 0.25`` (sigma 0.5) and ``weight = 1``: the oscillator's noise, and a rate error of
  1 rad/s costing as much as a control of ``sigma sqrt(2)``.
"""

import casadi as ca
import numpy as np

from ..errors import InputError
from ..problem.plan import SolvePlan
from ..problem.problem import Problem, problem_from_expressions
from ..validation import finite_float, positive_float

TURN = 2 * np.pi


def make_problem(g_over_l: float = 1.0, damping: float = 0.3, target_rate: float = 2.0,
                 weight: float = 1.0, sigma2: float = 0.25, N: int = 100, period: float = 3.5) -> Problem:
    """The rotating pendulum. State (theta, omega), one control and noise channel on omega.

    Args:
        g_over_l: gravity over length, >= 0 (0: a free rotor).
        damping: viscous damping b, >= 0.
        target_rate: the rate the cost asks for, rad per unit time, != 0 (its sign: the direction).
        weight: the rate error's cost weight w, > 0.
        sigma2: noise variance sigma^2 on the velocity, > 0.
        N, period: ring size and period (one turn; h = period / N).
    """
    g_over_l = finite_float("g_over_l", g_over_l)
    damping = finite_float("damping", damping)
    target_rate = finite_float("target_rate", target_rate)
    if g_over_l < 0:
        raise InputError("g_over_l", f"must be >= 0, got {g_over_l}")
    if damping < 0:
        raise InputError("damping", f"must be >= 0, got {damping}")
    if target_rate == 0:
        raise InputError("target_rate", "must not be 0: the cost asks the pendulum to turn (its sign is the direction)")
    weight = positive_float("weight", weight)
    sigma2 = positive_float("sigma2", sigma2)
    x = ca.SX.sym("x", 2)
    drift = ca.vertcat(x[1], -g_over_l * ca.sin(x[0]) - damping * x[1])
    noise = ca.DM([[0.0], [1.0]])
    cost = weight * (x[1] - target_rate) ** 2
    direction = 1.0 if target_rate > 0 else -1.0

    def initial_guess(N, period, rng):
        theta = direction * TURN * np.arange(N) / N
        return np.column_stack([theta, np.full(N, direction * TURN / period)])

    return problem_from_expressions(
        "pendulum_rotation", x, drift, noise, cost,
        sigma=float(np.sqrt(sigma2)), state_names=("theta", "omega"), N=N, period=period,
        initial_guess=initial_guess, closure_c=np.array([direction * TURN, 0.0]),
        winding={"theta": TURN},
        params=dict(g_over_l=g_over_l, damping=damping, target_rate=target_rate, weight=weight,
                    sigma2=sigma2, N=N, period=period),
    )


# compare()'s defaults for this problem (docs/rotation.md, the ring against long-horizon DDP):
# from zero controls DDP converges on a swing about the bottom and never turns, so it starts from
# the ring's cycle; and the free ends leave a phase spread over the horizon, the middle period
# 19.6 % from the cycle at K = 5 and 4.6 % at K = 25 (2.5 s of DDP), so K = 25
COMPARE_SETTINGS = {"warm_start": True, "periods": 25}


def solve_plan(g_over_l: float = 1.0, damping: float = 0.3, target_rate: float = 2.0, weight: float = 1.0,
               sigma2: float = 0.25, N: int = 100, period: float = 3.5) -> SolvePlan:
    """The solver's defaults serve; the plan carries :data:`COMPARE_SETTINGS` for ``compare``."""
    return SolvePlan(compare=COMPARE_SETTINGS)
