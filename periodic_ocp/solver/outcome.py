"""A mean back end's raw outcome (:class:`MeanSolution`), what the Newton and Ipopt back ends
return to the mean stage."""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..results.status import Status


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
