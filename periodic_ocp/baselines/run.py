"""The result of a finite-horizon or transcription baseline run (one object, with a status)."""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

import numpy as np

from ..results.status import Status


@dataclasses.dataclass(frozen=True)
class TrajectoryRun:
    """One baseline solve.

    method: e.g. ``"ddp"``, ``"attached-final-cost"``, ``"attached-constraint"``, ``"transcription"``.
    status: :class:`Status`; only ``CONVERGED`` means the solver's own stopping test was met.
    X: (T + 1, n) states, ``X[0]`` the start. U: (T, m) controls.
    control_gains: (T, m, n) ``L_t`` of the local law ``u = U_t + L_t (x - X_t)`` (DDP's
    feedback; Crocoddyl's ``K`` with the sign flipped), or None (open-loop methods).
    iterations: solver iterations. cost: the objective at the solution (sum of stage costs and
    any terminal cost). history: one dict per iteration with ``iter``, ``cost``, ``time``
    (seconds since the solve started) and, where the solver has one, ``infeasibility``.
    h: the step. settings: what the run was asked to do (JSON-able).
    """

    method: str
    status: Status
    message: str
    X: np.ndarray
    U: np.ndarray
    control_gains: Optional[np.ndarray]
    iterations: int
    cost: float
    history: tuple
    solve_seconds: float
    build_seconds: float
    h: float
    settings: dict = dataclasses.field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status.converged

    def summary(self) -> dict[str, Any]:
        """JSON-able scalars of the run."""
        return dict(method=self.method, status=self.status.value, message=self.message,
                    iterations=self.iterations, cost=float(self.cost), steps=int(self.U.shape[0]),
                    solve_seconds=self.solve_seconds, build_seconds=self.build_seconds, h=self.h,
                    settings=self.settings)
