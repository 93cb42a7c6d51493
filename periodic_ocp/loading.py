"""Finding problems and their plans: by registered name, by entry point, or by file path.

A *registered* problem is a module of :mod:`periodic_ocp.problems` (the repository's
``problems/`` directory, installed under that name) or an entry point of the group
``periodic_ocp.problems``. A problem module exports ``make_problem(**params) -> Problem`` and
optionally ``solve_plan(**params) -> SolvePlan`` with the same parameters. A file path
(``path/to/mine.py`` or ``path/to/mine.py:factory``) runs that file: the user's own code.

A result file records where its problem came from (:func:`problem_source`): a registered name, or
a file path with the SHA-256 of the file's source. :func:`problem_for_result` rebuilds a result's
problem from a registered name only, or from a file that the caller names explicitly and whose
source matches the recorded digest: opening a result never runs a module that the result names.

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

import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import pkgutil
import sys
import warnings
from importlib.metadata import entry_points
from pathlib import Path
from types import ModuleType
from typing import Any, Callable, Optional

import numpy as np

from .errors import InputError, ProblemNotFoundError
from .plan import SolvePlan
from .problem import Problem
from .result import FINGERPRINT_RTOL, fingerprint_difference, fingerprint_values, relative_difference

ENTRY_POINT_GROUP = "periodic_ocp.problems"
PROBLEMS_PACKAGE = "periodic_ocp.problems"


def problems_package() -> Optional[ModuleType]:
    """The package of the registered problem modules, ``periodic_ocp.problems``, or None.

    Installed, it is a subpackage of periodic_ocp. In a source checkout periodic_ocp is imported
    from ``./periodic_ocp`` and the problems sit beside it in ``./problems``: that directory is
    then registered under the same name, so that both layouts load the same modules.
    """
    try:
        return importlib.import_module(PROBLEMS_PACKAGE)
    except ModuleNotFoundError as exc:
        if exc.name != PROBLEMS_PACKAGE:
            raise
    init = Path(__file__).resolve().parent.parent / "problems" / "__init__.py"
    if not init.is_file():
        return None
    spec = importlib.util.spec_from_file_location(PROBLEMS_PACKAGE, init,
                                                  submodule_search_locations=[str(init.parent)])
    module = importlib.util.module_from_spec(spec)
    sys.modules[PROBLEMS_PACKAGE] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[PROBLEMS_PACKAGE]
        raise
    sys.modules[__package__].problems = module  # as an import of the subpackage would bind it
    return module


def _entry_points() -> list:
    return list(entry_points(group=ENTRY_POINT_GROUP))


def available_problems() -> list[str]:
    """Names of the registered problems: modules of ``periodic_ocp.problems`` and entry points."""
    names = set()
    pkg = problems_package()
    if pkg is not None:
        names.update(m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))
    names.update(ep.name for ep in _entry_points())
    return sorted(names)


def looks_like_path(spec: str) -> bool:
    """True when ``spec`` names a file (``.py``, ``.py:factory`` or a path) rather than a name."""
    return spec.endswith(".py") or ".py:" in spec or "/" in spec or "\\" in spec


def split_path_spec(spec: str) -> tuple[Path, str]:
    """``"dir/mine.py:factory"`` -> ``(Path("dir/mine.py"), "factory")``; the factory defaults
    to ``make_problem``."""
    path_str, _, attr = str(spec).partition(".py:")
    return Path(path_str if not attr else path_str + ".py"), attr or "make_problem"


def source_digest(path) -> str:
    """SHA-256 (hex) of the bytes of the file at ``path``."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _unknown(spec: str) -> ProblemNotFoundError:
    return ProblemNotFoundError("problem", f"unknown problem {spec!r}; available: "
                                           f"{', '.join(available_problems()) or 'none'}, "
                                           "or give a path to a .py file defining make_problem")


def _module_from_file(path: Path, sha256: Optional[str] = None) -> ModuleType:
    """Run the file at ``path`` as a fresh module. With ``sha256`` the source must have that
    digest; the bytes checked are the bytes run."""
    if not path.is_file():
        raise ProblemNotFoundError("problem", f"no such problem file {str(path)!r}")
    source = path.read_bytes()
    if sha256 is not None and hashlib.sha256(source).hexdigest() != sha256:
        raise ProblemNotFoundError("problem", f"{str(path)!r} does not match the SHA-256 recorded for its "
                                              "source: not the file the result was solved with")
    mod_name = f"periodic_ocp_user_problem_{abs(hash(str(path.resolve())))}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    if spec is None:
        raise ProblemNotFoundError("problem", f"cannot import {str(path)!r} as a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    exec(compile(source, str(path), "exec"), module.__dict__)  # noqa: S102 -- the user's named file
    return module


def _registered_module(spec: str) -> ModuleType:
    """The module of the problem ``spec`` in :mod:`periodic_ocp.problems`."""
    if not spec.isidentifier() or problems_package() is None:
        raise _unknown(spec)
    try:
        return importlib.import_module(f"{PROBLEMS_PACKAGE}.{spec}")
    except ModuleNotFoundError as exc:
        if exc.name not in (f"{PROBLEMS_PACKAGE}.{spec}", PROBLEMS_PACKAGE):
            raise
        raise _unknown(spec) from None


def _resolve(spec, sha256: Optional[str] = None) -> tuple[Optional[ModuleType], Callable[..., Problem]]:
    """The module and the factory of a problem name or ``path.py[:factory]``."""
    if isinstance(spec, Path):
        spec = str(spec)
    if not isinstance(spec, str) or not spec:
        raise ProblemNotFoundError("problem", f"give a problem name or a path to a .py file, got {spec!r}")
    if looks_like_path(spec):
        path, attr = split_path_spec(spec)
        module = _module_from_file(path, sha256)
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ProblemNotFoundError("problem", f"{str(path)!r} defines no callable {attr!r}; "
                                                  "define make_problem(**params) -> Problem")
        return module, factory
    for ep in _entry_points():
        if ep.name == spec:
            factory = ep.load()
            # the module the factory is defined in, whose solve_plan goes with it (None: no plan)
            return sys.modules.get(getattr(factory, "__module__", None) or ""), factory
    module = _registered_module(spec)
    factory = getattr(module, "make_problem", None)
    if not callable(factory):
        raise ProblemNotFoundError("problem", f"module {module.__name__} defines no make_problem")
    return module, factory


def load_factory(spec) -> Callable[..., Problem]:
    """Resolve a problem name or ``path.py[:factory]`` (str or path-like) to its factory callable."""
    return _resolve(spec)[1]


def _check_params(spec, fn: Callable, params: dict) -> None:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return
    try:
        sig.bind(**params)
    except TypeError as exc:
        accepted = ", ".join(p for p in sig.parameters if not p.startswith("_")) or "none"
        raise InputError("param", f"{exc}; the factory for {spec!r} accepts: {accepted}") from None


def _build(spec, factory: Callable, params: dict) -> Problem:
    _check_params(spec, factory, params)
    problem = factory(**params)
    if not isinstance(problem, Problem):
        raise ProblemNotFoundError("problem", f"factory for {spec!r} returned {type(problem).__name__}, "
                                              "expected a periodic_ocp.Problem")
    return problem


def _plan(spec, module: Optional[ModuleType], factory: Callable, params: dict) -> SolvePlan:
    make_plan = getattr(module, "solve_plan", None)
    if make_plan is None:
        return SolvePlan(factory=factory)
    _check_params(spec, make_plan, params)
    plan = make_plan(**params)
    if not isinstance(plan, SolvePlan):
        raise ProblemNotFoundError("problem", f"solve_plan for {spec!r} returned {type(plan).__name__}, "
                                              "expected a periodic_ocp.SolvePlan")
    return plan if plan.factory is not None else dataclasses.replace(plan, factory=factory)


def load_problem(spec, **params) -> Problem:
    """Build a problem by name (``"oscillator"``) or file path, passing ``params`` to its factory."""
    return _build(spec, load_factory(spec), params)


def load_plan(spec, **params) -> SolvePlan:
    """The :class:`SolvePlan` of a problem by name or file path, from its module's
    ``solve_plan(**params)`` (the factory's parameters); an empty plan (with the factory) when the
    module has none."""
    module, factory = _resolve(spec)
    return _plan(spec, module, factory, params)


def load(spec, **params) -> tuple[Problem, SolvePlan]:
    """``(load_problem(spec, **params), load_plan(spec, **params))``, the module run once."""
    module, factory = _resolve(spec)
    return _build(spec, factory, params), _plan(spec, module, factory, params)


def load_with_source(spec, **params) -> tuple[Problem, SolvePlan, dict]:
    """:func:`load` and the :func:`problem_source` of ``spec``; for a file, the digest recorded
    is that of the bytes that ran."""
    source = problem_source(spec)
    module, factory = _resolve(spec, source.get("sha256"))
    return _build(spec, factory, params), _plan(spec, module, factory, params), source


def problem_source(spec) -> dict:
    """Where a problem loaded by ``spec`` comes from, as result files record it:
    ``{"kind": "name", "name": ...}`` for a registered problem, or ``{"kind": "file", "path":
    absolute path, "factory": name, "sha256": digest of its source}`` for a file."""
    spec = str(spec)
    if not looks_like_path(spec):
        return {"kind": "name", "name": spec}
    path, attr = split_path_spec(spec)
    if not path.is_file():
        raise ProblemNotFoundError("problem", f"no such problem file {str(path)!r}")
    path = path.resolve()
    return {"kind": "file", "path": str(path), "factory": attr, "sha256": source_digest(path)}


def result_source(result) -> dict:
    """The problem source a result records (:func:`problem_source`'s form). Results solved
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
    relative :data:`periodic_ocp.result.FINGERPRINT_RTOL`. Raises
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
        module = _module_from_file(path, digest)
        factory = getattr(module, attr, None)
        if not callable(factory):
            raise ProblemNotFoundError("problem", f"{str(path)!r} defines no callable {attr!r}")
        problem = _build(str(path), factory, params)
        label = f"problem {result.problem_name!r} from {str(path)!r}"
    if result.runtime_params:  # the values it was solved at (its params may not record them)
        problem = problem.with_runtime_params(**result.runtime_params)
    check_problem_fingerprint(result, problem, label)
    return problem
