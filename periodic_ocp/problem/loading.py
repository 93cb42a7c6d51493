"""Finding problems and their plans: by registered name, by entry point, or by file path.

A *registered* problem is a module of :mod:`periodic_ocp.problems` (the repository's
``problems/`` directory, installed under that name) or an entry point of the group
``periodic_ocp.problems``. A problem module exports ``make_problem(**params) -> Problem`` and
optionally ``solve_plan(**params) -> SolvePlan`` with the same parameters. A file path
(``path/to/mine.py`` or ``path/to/mine.py:factory``) runs that file: the user's own code.

A result file records where its problem came from (:func:`problem_source`): a registered name, or
a file path with the SHA-256 of the file's source; :mod:`periodic_ocp.results.provenance`
rebuilds a result's problem from that record.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import inspect
import pkgutil
import sys
from importlib.metadata import entry_points
from pathlib import Path
from types import ModuleType
from typing import Callable, Optional


from ..errors import InputError, ProblemNotFoundError
from .plan import SolvePlan
from .problem import Problem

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
    init = Path(__file__).resolve().parents[2] / "problems" / "__init__.py"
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
    sys.modules[PROBLEMS_PACKAGE.rpartition(".")[0]].problems = module  # as an import of the subpackage would bind it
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


def module_from_file(path: Path, sha256: Optional[str] = None) -> ModuleType:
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
        module = module_from_file(path, sha256)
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


def accepted_params(factory: Callable, params: dict) -> dict:
    """The entries of ``params`` that ``factory`` takes (all of them where it takes ``**kwargs``
    or its signature cannot be read). A problem's recorded ``params`` need not be its factory's
    arguments: a legged spec module's ``make_problem()`` takes none and returns a problem whose
    params are its spec's fields."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return dict(params)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values()):
        return dict(params)
    named = {name for name, p in sig.parameters.items()
             if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)}
    return {k: v for k, v in params.items() if k in named}


def build_problem(spec, factory: Callable, params: dict) -> Problem:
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
    return build_problem(spec, load_factory(spec), params)


def load_plan(spec, **params) -> SolvePlan:
    """The :class:`SolvePlan` of a problem by name or file path, from its module's
    ``solve_plan(**params)`` (the factory's parameters); an empty plan (with the factory) when the
    module has none."""
    module, factory = _resolve(spec)
    return _plan(spec, module, factory, params)


def load(spec, **params) -> tuple[Problem, SolvePlan]:
    """``(load_problem(spec, **params), load_plan(spec, **params))``, the module run once."""
    module, factory = _resolve(spec)
    return build_problem(spec, factory, params), _plan(spec, module, factory, params)


def load_with_source(spec, **params) -> tuple[Problem, SolvePlan, dict]:
    """:func:`load` and the :func:`problem_source` of ``spec``; for a file, the digest recorded
    is that of the bytes that ran."""
    source = problem_source(spec)
    module, factory = _resolve(spec, source.get("sha256"))
    return build_problem(spec, factory, params), _plan(spec, module, factory, params), source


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
