"""Controls from state targets: the Euler step's control that reaches a given next state.

For the Euler model ``x' = x + h (a(x) + B(x) u)`` the control that best produces a target next
state (least squares; B has full column rank) is ``u = B(x)^+ ((target - x) / h - a(x))``. The
feedback law applies it to its conditional means, the solver to the ring's own cycle (the
feed-forward controls).
"""

from __future__ import annotations

import numpy as np

from ..problem.problem import Problem


def control_from_target(problem: Problem, X: np.ndarray, target: np.ndarray, h: float) -> np.ndarray:
    """``u = B(x)^+ ((target - x)/h - a(x))`` for each row: X, target (R, n) -> (R, m)."""
    A, B, _ = problem.evaluate(X)
    return least_squares_controls(A, B, X, target, h)


def least_squares_controls(A: np.ndarray, B: np.ndarray, X: np.ndarray, target: np.ndarray, h: float) -> np.ndarray:
    """``u = B^+ ((target - x)/h - a)`` for each row, from the drift A (R, n) and the noise
    matrix B (R, n, m) at the states X (R, n): targets (R, n) -> (R, m)."""
    rhs = (target - X) / h - A
    # least squares per row: B^+ rhs (B has full column rank)
    BtB = np.einsum("rnm,rnk->rmk", B, B)
    Btr = np.einsum("rnm,rn->rm", B, rhs)
    return np.linalg.solve(BtB, Btr[..., None])[..., 0]


def feedforward_controls(problem: Problem, X: np.ndarray, X_next: np.ndarray, h: float) -> np.ndarray:
    """Open-loop controls along the cycle: ``u_i = B^+((xbar_{i+1} - xbar_i)/h - a(xbar_i))``.

    X, X_next (N, n): the means and their successors -> (N, m)."""
    return control_from_target(problem, X, X_next, h)
