"""The forms of a result file's metadata entries: each scalar field's type and range, checked
after the checksums (a forger can reseal a checksum; the loader must still refuse what it cannot
use), so that a wrong type is a :class:`~periodic_ocp.errors.ResultFileError` naming the entry,
never an error from deep inside the loader or a later command."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

from ..errors import InputError, ResultFileError
from ..options import Options


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _positive(v) -> bool:
    return _number(v) and math.isfinite(v) and v > 0


def _numbers(v) -> bool:
    return isinstance(v, list) and all(_number(x) for x in v)


def _strings(v) -> bool:
    return isinstance(v, list) and all(isinstance(x, str) for x in v)


# entry -> (check, what it must be)
FORMS: dict[str, tuple[Callable, str]] = {
    "message": (lambda v: isinstance(v, str), "a string"),
    "iterations": (_count, "an integer >= 0"),
    "cost": (_number, "a number"),
    "cost_rate": (_number, "a number"),
    "N": (lambda v: _count(v) and v >= 3, "an integer >= 3"),
    "period": (_positive, "a finite number > 0"),
    "n": (lambda v: _count(v) and v >= 1, "an integer >= 1"),
    "m": (lambda v: _count(v) and v >= 1, "an integer >= 1"),
    "problem_name": (lambda v: isinstance(v, str), "a string"),
    "problem_params": (lambda v: isinstance(v, dict), "a mapping of parameter names to values"),
    "state_names": (_strings, "a list of strings"),
    "options": (lambda v: isinstance(v, dict), "a mapping of option names to values"),
    "continuation_periods": (_numbers, "a list of numbers"),
    "continuation_floors": (_numbers, "a list of numbers"),
    "problem_spec": (lambda v: isinstance(v, str), "a string"),
    "hessian_nnz": (_count, "an integer >= 0"),
    "hessian_shape": (lambda v: isinstance(v, list) and len(v) == 2 and all(_count(x) for x in v),
                      "a list of two integers >= 0"),
    "build_seconds": (_number, "a number"),
    "solve_seconds": (_number, "a number"),
    "posterior_seconds": (_number, "a number"),
    "compile_seconds": (_number, "a number"),
    "ridge_shift": (_number, "a number"),
    "history_keys": (_strings, "a list of strings"),
}


def check_forms(path, meta: dict, history_columns: int) -> None:
    """Each entry of ``meta`` that :data:`FORMS` knows has its form, ``state_names`` has one name a
    state, and ``history_keys`` one key a column of the history array; ResultFileError otherwise."""
    for key, (ok, what) in FORMS.items():
        if key in meta and not ok(meta[key]):
            raise ResultFileError(path, f"metadata {key!r} must be {what}, got {meta[key]!r:.80}")
    if len(meta["state_names"]) != meta["n"]:
        raise ResultFileError(path, f"metadata 'state_names' has {len(meta['state_names'])} names for "
                                    f"n = {meta['n']} states")
    # only the names this release knows: a file of another release may hold options it lacks
    known = {f.name for f in dataclasses.fields(Options)}
    try:  # the options' own checks: a forged chain_periods of 10**9 would hang a later riccati pass
        Options.from_mapping({k: v for k, v in meta["options"].items() if k in known})
    except (InputError, TypeError) as exc:
        raise ResultFileError(path, f"metadata 'options' are not valid options: {exc}") from None
    keys = meta.get("history_keys")
    if keys is not None and len(keys) != history_columns:
        raise ResultFileError(path, f"metadata 'history_keys' names {len(keys)} columns, the history has "
                                    f"{history_columns}")
