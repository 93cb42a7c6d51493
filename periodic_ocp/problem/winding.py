"""Winding coordinates: states that live on a circle.

A pendulum kept turning, a wheel, a propeller or a flapping phase has an angle that grows by a
whole turn every period. The ring closes over it with a shift, ``x_N = P x_0 + c`` with ``c`` a
whole number of turns in that angle, and the problem declares the angle *winding*
(``Problem.winding = {"theta": 2 * pi}``: state name -> turn). Then two states whose winding
coordinates differ by whole turns are the same point of the system, and everything that compares
a state with the ring (the laws' node selection and errors, the neighbourhood of the simulator)
takes the difference modulo the turn, :func:`wrap`. The simulator keeps the unwrapped state, so
that turns can be counted.

The closure must respect the circle: ``P`` may map a winding coordinate only onto winding
coordinates of the same turn, with whole-number coefficients (a mirror swapping two winding
angles, a sign flip), and no non-winding coordinate may depend on a winding one through ``P``
(its value would depend on which representative of the angle was taken). :func:`check` says
which entry breaks this, and :func:`check_shift` which winding coordinate the shift ``c`` moves by
part of a turn.
"""

from __future__ import annotations

import numbers
from typing import Mapping, Sequence

import numpy as np

from ..errors import InputError

# A difference is taken modulo the turn with an absolute rounding error of about 1e-16 |D|. The
# solvers' tolerances are absolute at the unit scale of the states (xtol (1 + max|x|), the
# closure's 1e-12 (1 + max|c|)), so a turn below MIN_TURN leaves the angle within a turn to
# rounding and turns every difference into a huge number of turns: rescale the coordinate.
MIN_TURN = 1e-6
# a shift within this relative distance of a whole number of turns is that number (rounding)
WHOLE_TURN_RTOL = 1e-9


def turns_vector(winding: Mapping[str, float], state_names: Sequence[str]) -> np.ndarray:
    """The turn of each state coordinate, 0 where it does not wind: (n,)."""
    turns = np.zeros(len(state_names))
    for name, turn in winding.items():
        turns[list(state_names).index(name)] = turn
    return turns


def validate(winding, state_names: Sequence[str]) -> dict:
    """``winding`` as ``{name: turn}`` of floats, each name a state name and each turn finite
    and at least :data:`MIN_TURN`; InputError("winding") otherwise."""
    if winding is None:
        return {}
    if not isinstance(winding, Mapping):
        raise InputError("winding", f"must be a mapping {{state name: turn}}, e.g. {{'theta': 2 * pi}}; "
                                    f"got {type(winding).__name__}")
    out = {}
    for name, turn in winding.items():
        if name not in state_names:
            raise InputError("winding", f"{name!r} is not a state name; the states are {list(state_names)}")
        # a number, not a string or a flag that float() would turn into one
        value = float(turn) if isinstance(turn, numbers.Real) and not isinstance(turn, bool) else float("nan")
        if not (np.isfinite(value) and value > 0):
            raise InputError("winding", f"the turn of {name!r} must be a finite number > 0 (2 pi for an "
                                        f"angle in radians), got {turn!r}")
        if value < MIN_TURN:
            raise InputError("winding", f"the turn of {name!r} must be at least {MIN_TURN:g}, got {turn!r}: "
                                        "smaller, the angle within a turn is lost to rounding; rescale the "
                                        "coordinate (2 pi for an angle in radians, 1 for a phase)")
        out[str(name)] = value
    return out


def wrap(D: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """Differences D (..., n) with each winding coordinate taken modulo its turn into
    ``[-turn / 2, turn / 2)``; the other coordinates unchanged. turns (n,), 0 where not winding."""
    D = np.asarray(D, dtype=float)
    if not np.any(turns):
        return D
    t = np.where(turns > 0, turns, 1.0)
    wrapped = D - t * np.floor(D / t + 0.5)
    return np.where(turns > 0, wrapped, D)


def wrap_state(X: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """States X (..., n) with each winding coordinate in ``[0, turn)`` (for plots and grids)."""
    X = np.asarray(X, dtype=float)
    if not np.any(turns):
        return X
    t = np.where(turns > 0, turns, 1.0)
    return np.where(turns > 0, X - t * np.floor(X / t), X)


def check(P: np.ndarray, turns: np.ndarray, state_names: Sequence[str]) -> None:
    """InputError("closure_P") when P does not respect the winding coordinates (module docstring)."""
    winding = np.flatnonzero(turns > 0)
    for j in winding:
        for i in np.flatnonzero(P[:, j]):
            a, name_i, name_j = P[i, j], state_names[i], state_names[j]
            if turns[i] == 0:
                raise InputError("closure_P", f"P[{i}, {j}] = {a:g} makes {name_i!r}, which does not wind, "
                                              f"depend on the winding {name_j!r}: its value would depend on "
                                              f"the turn; declare {name_i!r} winding or zero that entry")
            if turns[i] != turns[j] or abs(a - round(a)) > 1e-12:
                raise InputError("closure_P", f"P[{i}, {j}] = {a:g} maps the winding {name_j!r} (turn "
                                              f"{turns[j]:g}) onto {name_i!r} (turn {turns[i]:g}); a winding "
                                              "coordinate may go only to one of the same turn, with a "
                                              "whole-number coefficient")


def check_shift(c: np.ndarray, turns: np.ndarray, state_names: Sequence[str]) -> None:
    """InputError("closure_c") when the shift c (n,) moves a winding coordinate (``turns`` (n,) > 0)
    by anything but a whole number of its turns (within :data:`WHOLE_TURN_RTOL`)."""
    for j in np.flatnonzero(turns > 0):
        k = float(c[j] / turns[j])
        if abs(k - round(k)) > WHOLE_TURN_RTOL * max(1.0, abs(k)):
            # part of a turn would pass as a closure of higher order (half a turn: order two), and
            # every rate, turn count and the law's copies would then be per part of a cycle
            below, above = (float(np.floor(k) * turns[j]) + 0.0, float(np.ceil(k) * turns[j]) + 0.0)
            raise InputError("closure_c", f"shifts the winding {state_names[j]!r} by {c[j]:g}, {k:.6g} turns "
                                          f"of {turns[j]:g}: a closure shifts a winding coordinate by a whole "
                                          f"number of turns; give {below!r} or {above!r}, or "
                                          "declare the turn that the shift is a whole number of")
