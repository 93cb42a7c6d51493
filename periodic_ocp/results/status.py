"""How a solve ended: the status codes shared by the back ends, the baselines and the result object."""

from __future__ import annotations

import enum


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
    COLLAPSED = "collapsed"                # converged onto a fixed point: every node at one state, no cycle
    INFEASIBLE_CYCLE = "infeasible_cycle"  # converged, but the problem's own fall test fires on the cycle

    @property
    def converged(self) -> bool:
        return self is Status.CONVERGED
