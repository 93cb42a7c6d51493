"""Shared checks for user-supplied values (scalars, ring sizes, periods, initial guesses); each
raises :class:`InputError` naming the field."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError


def finite_float(field: str, value) -> float:
    """``value`` as a finite float (a boolean is not a number, a complex number is refused)."""
    if isinstance(value, (bool, np.bool_)):
        raise InputError(field, f"must be a number, got the boolean {value!r}")
    if isinstance(value, (complex, np.complexfloating)):
        raise InputError(field, f"must be a real number, got the complex {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(field, f"must be finite, got {v}")
    return v


def positive_float(field: str, value) -> float:
    """``value`` as a finite float > 0."""
    v = finite_float(field, value)
    if v <= 0:
        raise InputError(field, f"must be finite and > 0, got {value!r}")
    return v


def integer(field: str, value, lowest: int) -> int:
    """``value`` as an int >= ``lowest`` (bools and floats are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(field, f"must be an integer >= {lowest}, got {value!r}")
    if value < lowest:
        raise InputError(field, f"must be >= {lowest}, got {value}")
    return int(value)


def finite_vector(field: str, value, length: int) -> np.ndarray:
    """``value`` as a finite float vector of ``length`` entries (a fresh copy)."""
    _refuse_complex(field, value)
    try:
        x = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a numeric vector of length {length}") from None
    if x.shape != (length,):
        raise InputError(field, f"must be a state of length {length}, got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise InputError(field, "must be finite")
    return x


def choice(field: str, value, allowed):
    """``value`` if it is one of ``allowed``."""
    if value not in allowed:
        raise InputError(field, f"must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def validate_N(N) -> int:
    """A ring size: an integer >= 3."""
    if isinstance(N, bool) or not isinstance(N, (int, np.integer)):
        raise InputError("N", f"ring size must be an integer, got {N!r}")
    if N < 3:
        raise InputError("N", f"ring size must be at least 3 (a ring needs three nodes), got {N}")
    return int(N)


def validate_period(period) -> float:
    """A period T: a finite float > 0."""
    T = finite_float("period", period)
    if T <= 0:
        raise InputError("period", f"must be > 0, got {T}")
    return T


def validate_guess(X0, N: int, n: int, field: str = "initial_guess") -> np.ndarray:
    """Check an initial guess of node states; returns a float (N, n) copy."""
    _refuse_complex(field, X0)
    try:
        X = np.array(X0, dtype=float)
    except (TypeError, ValueError):
        raise InputError(field, "must be a numeric array of shape (N, n)") from None
    if X.shape != (N, n):
        raise InputError(field, f"must have shape (N, n) = ({N}, {n}), got {X.shape}")
    bad = ~np.isfinite(X)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise InputError(field, f"has {int(bad.sum())} non-finite entries (first at node {i}, state {j}); "
                                "give finite numbers")
    return X


def validate_seed(seed) -> "int | None":
    """A seed of the initial guess's generator: None or an integer >= 0."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise InputError("seed", f"must be an integer >= 0 or None, got {seed!r}")
    if seed < 0:
        raise InputError("seed", f"must be >= 0 (numpy's generators take no negative seed), got {seed}")
    return int(seed)


def _refuse_complex(field: str, value) -> None:
    """Refuse complex entries, which a cast to float would silently drop the imaginary part of."""
    try:
        complex_ = np.iscomplexobj(value)
    except (TypeError, ValueError):  # ragged or not numeric: the cast that follows says so
        return
    if complex_:
        raise InputError(field, "has complex entries; give real numbers (e.g. X.real if the imaginary "
                                "part is meant to be zero)")
