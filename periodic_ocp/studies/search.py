"""One-dimensional searches the studies share."""

from __future__ import annotations

import math
from typing import Callable

GOLDEN = (math.sqrt(5) - 1) / 2


def golden_section(f: Callable[[float], float], lo: float, hi: float, budget: int) -> list[tuple[float, float]]:
    """Minimise ``f`` on ``[lo, hi]`` by golden-section search in at most ``budget`` calls of
    ``f``: the two inner points first, then one new point a call inside the bracket that holds
    the smaller value (a tie keeps the lower half). Returns every ``(x, f(x))`` evaluated, in
    order; for a unimodal ``f`` the smallest is the last bracket's best."""
    calls = []

    def call(x: float) -> float:
        value = f(x)
        calls.append((x, value))
        return value

    if budget < 1:
        return calls
    a, b = lo, hi
    c, d = b - GOLDEN * (b - a), a + GOLDEN * (b - a)
    fc = call(c)
    fd = call(d) if budget >= 2 else math.inf
    for _ in range(budget - 2):
        if fc <= fd:  # the minimum is in [a, d]
            b, d, fd = d, c, fc
            c = b - GOLDEN * (b - a)
            fc = call(c)
        else:         # in [c, b]
            a, c, fc = c, d, fd
            d = a + GOLDEN * (b - a)
            fd = call(d)
    return calls
