"""A result's problem, rebuilt and checked: from a registered name only, or from a file that the
caller names explicitly and whose source matches the recorded digest, so that opening a result
never runs a module that the result names.

The rebuilt problem is then checked against the result's ``problem_fingerprint`` (its drift,
noise, cost and sigma at a few nodes of the cycle, recorded at the solve:
:func:`check_problem_fingerprint`): a registered module edited since the solve (or another
package registering the name) is refused, while edits that leave the problem's values alone (a
comment, a refactoring, an upgrade that does not change the model) are not. A result without a
fingerprint (a file written before it existed) is rebuilt unchecked, with one
:class:`UncheckedResultWarning`: refusing every such file would break results that are exactly
as trustworthy as before, and re-solving records one.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..errors import ProblemNotFoundError
from ..problem.loading import (accepted_params, build_problem, load_problem, looks_like_path, module_from_file,
                               source_digest, split_path_spec)
from ..problem.problem import Problem
from .fingerprint import FINGERPRINT_RTOL, fingerprint_difference, fingerprint_values, relative_difference


def result_source(result) -> dict:
    """The problem source a result records (:func:`periodic_ocp.problem.loading.problem_source`'s form). Results solved
    through the API record none: their problem's name is then taken as a registered name, and a
    bare path in ``problem_spec`` as a file without a digest."""
    source = dict(getattr(result, "problem_source", None) or {})
    if source:
        return source
    spec = result.problem_spec or result.problem_name
    if looks_like_path(spec):
        path, attr = split_path_spec(spec)
        return {"kind": "file", "path": str(path), "factory": attr, "sha256": ""}
    return {"kind": "name", "name": spec}


def check_result_source(result, problem_path=None) -> tuple[str, Any]:
    """Check, without running anything, that ``result``'s problem may be rebuilt: a registered
    name (then ``problem_path`` must be None), or a file problem given explicitly as
    ``problem_path`` whose source has the SHA-256 the result records. Returns ``("name", name)``
    or ``("file", (path, factory name, digest))``; raises :class:`ProblemNotFoundError` naming
    the file and why it is refused."""
    source = result_source(result)
    if source.get("kind") == "name":
        name = str(source.get("name", ""))
        if problem_path is not None:
            raise ProblemNotFoundError("problem", f"the result was solved for the registered problem {name!r}; "
                                                  "--problem PATH is only for results of problem files")
        if not name or looks_like_path(name):
            raise ProblemNotFoundError("problem", f"the result names {name!r}, not a registered problem name")
        return "name", name
    recorded, digest = source.get("path", ""), source.get("sha256", "")
    if problem_path is None:
        raise ProblemNotFoundError("problem", f"the result's problem comes from the file {recorded!r}; a result "
                                              "file never runs code that it names: pass that file explicitly "
                                              "(--problem PATH) to rebuild the problem")
    path, attr = split_path_spec(str(problem_path))
    if ".py:" not in str(problem_path):
        attr = source.get("factory") or attr
    if not digest:
        raise ProblemNotFoundError("problem", f"the result records no SHA-256 of its problem file {recorded!r}, "
                                              f"so {str(path)!r} cannot be checked against it: re-solve")
    if not path.is_file():
        raise ProblemNotFoundError("problem", f"no such problem file {str(path)!r}")
    if source_digest(path) != digest:
        raise ProblemNotFoundError("problem", f"{str(path)!r} does not match the SHA-256 of the source "
                                              f"recorded in the result (of {recorded!r}): not the file it "
                                              "was solved with")
    return "file", (path, attr, digest)


class UncheckedResultWarning(UserWarning):
    """A result's problem was rebuilt without the check against its fingerprint: the result
    records none (written before fingerprints existed)."""


def check_problem_fingerprint(result, problem: Problem, where: str = "") -> None:
    """Check that ``problem`` (rebuilt for ``result``, at its runtime parameters' values) is the
    problem the result was solved with: the same sizes, closure and, at the nodes the result's
    ``problem_fingerprint`` records, the same drift a(x), noise B(x), cost q(x) and sigma, to a
    relative :data:`periodic_ocp.results.fingerprint.FINGERPRINT_RTOL`. Raises
    :class:`ProblemNotFoundError` naming the problem (``where``: how it was rebuilt), the largest
    relative difference and the fix. A result without a fingerprint is not checked beyond its
    sizes: one :class:`UncheckedResultWarning`."""
    name = where or f"problem {result.problem_name!r}"
    fix = "re-solve with the current module, or restore the module it was solved with"
    if (problem.n, problem.m) != (result.n, result.m):
        raise ProblemNotFoundError("problem", f"the {name} as rebuilt now has n = {problem.n} states and "
                                              f"m = {problem.m} controls, the result was solved with n = "
                                              f"{result.n}, m = {result.m}: the problem changed since the "
                                              f"solve; {fix}")
    fp = dict(getattr(result, "problem_fingerprint", None) or {})
    if not fp:
        warnings.warn(f"the result records no fingerprint of its problem (written before they existed): "
                      f"the {name} is used unchecked; re-solve to record one", UncheckedResultWarning, stacklevel=3)
        return
    current = fingerprint_values(problem, np.asarray(result.means)[fp["nodes"]])
    rel, key, node = fingerprint_difference(fp, current)
    for field, got, saved in (("closure_P", problem.closure_P, result.closure_P),
                              ("closure_c", problem.closure_c, result.closure_c)):
        r, _ = relative_difference(saved, got)
        if r > rel:
            rel, key, node = r, field, None
    if rel > FINGERPRINT_RTOL:
        at = f" at node {node} of the cycle" if node is not None else ""
        raise ProblemNotFoundError("problem", f"the {name} as rebuilt now is not the one the result "
                                              f"was solved with: its {key}{at} differs by a relative {rel:.3g} "
                                              f"(largest difference; tolerance {FINGERPRINT_RTOL:g}), so the "
                                              f"result's gains do not belong to it; {fix}")


def problem_for_result(result, problem_path=None) -> Problem:
    """Rebuild the problem a result was solved for, at its parameters and runtime parameters'
    values: from its registered name, or from ``problem_path`` when the result's problem came
    from a file (checked against the recorded digest, see :func:`check_result_source`); then
    checked against the result's fingerprint (:func:`check_problem_fingerprint`)."""
    kind, where = check_result_source(result, problem_path)
    params = dict(result.problem_params)
    if kind == "name":
        problem = load_problem(where, **params)
        label = (f"registered problem {where!r}" if where == result.problem_name
                 else f"problem {result.problem_name!r} (registered name {where!r})")
    else:
        path, attr, digest = where
        module = module_from_file(path, digest)
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ProblemNotFoundError("problem", f"{str(path)!r} defines no callable {attr!r}")
        # only what the factory takes: the fingerprint below decides whether it is the problem solved
        problem = build_problem(str(path), factory, accepted_params(factory, params))
        label = f"problem {result.problem_name!r} from {str(path)!r}"
    if result.runtime_params:  # the values it was solved at (its params may not record them)
        problem = problem.with_runtime_params(**result.runtime_params)
    check_problem_fingerprint(result, problem, label)
    return problem
