"""Status codes and the mean-solver's raw outcome, shared by the back ends and the result object."""

from __future__ import annotations

import dataclasses
import enum
from typing import Optional

import numpy as np


class Status(str, enum.Enum):
    """How a solve ended. Only ``CONVERGED`` carries a posterior."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    LINE_SEARCH_FAILED = "line_search_failed"
    NUMERICAL_ERROR = "numerical_error"
    SADDLE_POINT = "saddle_point"          # stationary, but the Hessian is indefinite there
    REGULARIZATION_FAILED = "regularization_failed"
    SOLVER_FAILED = "solver_failed"        # the external solver (Ipopt) gave up; see message
    POSTERIOR_FAILED = "posterior_failed"  # a minimum, but its covariance could not be computed reliably

    @property
    def converged(self) -> bool:
        return self is Status.CONVERGED


@dataclasses.dataclass(frozen=True)
class MeanSolution:
    """What a back end returns: the last good iterate and how it got there.

    X: (N, n) node means. lam: (N, r) constraint multipliers (exact singular-noise mode) or None.
    history: one dict per iteration (keys: iter, cost, grad_inf, step_inf, alpha, reg, cons_inf,
    time).
    """

    status: Status
    X: np.ndarray
    lam: Optional[np.ndarray]
    iterations: int
    history: tuple
    message: str = ""
