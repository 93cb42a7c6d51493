"""Shared checks for user-supplied scalars; each raises :class:`InputError` naming the field."""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError


def finite_float(field: str, value) -> float:
    """``value`` as a finite float."""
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
