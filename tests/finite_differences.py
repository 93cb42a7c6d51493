"""The one finite-difference helper of the tests: central differences of any array function.

``central_jacobian(f, x, step)`` differences ``f`` (an array of any shape in, an array of any
shape out) at ``x`` along each coordinate of ``x``: J[i, j] = (f(x + s e_j) - f(x - s e_j))_i / (2 s),
with both arrays flattened in C order, so J has shape (f(x).size, x.size). Its truncation error is
O(s^2 |f'''|), its rounding error O(eps |f| / s): a test's tolerance says which it allows for.
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def central_jacobian(f: Callable[[np.ndarray], np.ndarray], x, step: float) -> np.ndarray:
    """Central differences of ``f`` at ``x`` (any shape): (f(x).size, x.size)."""
    x = np.asarray(x, dtype=float)
    cols = []
    for j in range(x.size):
        e = np.zeros(x.size)
        e[j] = step
        e = e.reshape(x.shape)
        cols.append((np.asarray(f(x + e), dtype=float) - np.asarray(f(x - e), dtype=float)).reshape(-1) / (2 * step))
    return np.column_stack(cols)
