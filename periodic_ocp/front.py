"""The front: one call that solves a problem by the strategy its arguments and plan call for.

Three strategies are built on the one-period solve of :mod:`periodic_ocp.solver.pipeline`:

- **one period** (:func:`periodic_ocp.solver.pipeline.solve`): the ring at the given (or the
  problem's) period;
- **a staged recipe** (:func:`periodic_ocp.solver.recipe.solve_recipe`): the plan's stages, each
  from the last one's means, when the plan has a recipe and the caller asks for it;
- **a free period** (:func:`periodic_ocp.studies.period_search.free_period`): ``period="free"``,
  the period in ``period_bounds`` whose closed loop (or mean cycle) costs least.

:func:`solve` is the package's ``periodic_ocp.solve`` (one period or a free period, a
:class:`~periodic_ocp.results.result.RingResult`); :func:`run` is what the command line calls,
with the recipe chosen by default, and returns the strategy's whole record (:class:`Solved`).
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from .errors import InputError
from .options import Options
from .problem.plan import SolvePlan
from .problem.problem import Problem
from .results.result import RingResult
from .ring.likelihood import Ring
from .solver import pipeline
from .solver.recipe import StageReport, solve_planned
from .studies.period_search import PeriodSearch, free_period, require_runtime_step

FREE = "free"


@dataclasses.dataclass(frozen=True)
class Solved:
    """What :func:`run` did: ``result`` (the answer; its status is the strategy's), ``strategy``
    (``"one period"``, ``"recipe"`` or ``"free period"``), ``stages`` (a recipe's
    :class:`~periodic_ocp.solver.recipe.StageReport` per stage run, else empty) and ``search``
    (a free period's :class:`~periodic_ocp.studies.period_search.PeriodSearch`, else None)."""

    result: RingResult
    strategy: str
    stages: tuple[StageReport, ...] = ()
    search: Optional[PeriodSearch] = None

    @property
    def solved(self) -> bool:
        """Whether the answer stands: the result converged and, for a free period, some period
        qualified (a search that found none returns its last ring, which is no answer)."""
        return self.result.converged and (self.search is None or self.search.found)


def _is_free(period) -> bool:
    if isinstance(period, str):
        if period != FREE:
            raise InputError("period", f"must be a number or 'free', got {period!r}")
        return True
    return False


def solve(problem: Problem, N: Optional[int] = None, period=None, *,
          X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
          options: Optional[Options | dict] = None, plan: Optional[SolvePlan] = None,
          ring: Optional[Ring] = None, callback: Optional[Callable[[dict], None]] = None,
          period_bounds=None, **option_overrides) -> RingResult:
    """Find the limit cycle, its posterior covariance and feedback gains.

    Args:
        problem: the :class:`~periodic_ocp.problem.problem.Problem`.
        N, period: ring size and period (default: the problem's); ``h = period / N``.
            ``period="free"`` chooses the period in ``period_bounds`` = (lo, hi) (default: half
            and twice the problem's) that minimises the closed-loop average cost rate, at most 15
            ring solves (:func:`periodic_ocp.studies.period_search.free_period`); the result is
            the ring at that period, with the search in ``result.period_search`` (``found``
            False: no period qualified).
        X0: initial node states (N, n); default: the problem's generator with ``seed``.
        options: :class:`~periodic_ocp.options.Options` (used as it is) or a dict, applied over
            ``plan.options``; ``option_overrides`` on top.
        plan: the problem's :class:`~periodic_ocp.problem.plan.SolvePlan` (its solver defaults;
            a staged recipe is run by :func:`periodic_ocp.solver.recipe.solve_recipe`, or by
            :func:`run`).
        ring: a ring from :func:`~periodic_ocp.solver.pipeline.build_ring` to reuse (its N and
            ring options must match).
        callback: called every iteration with the history entry plus ``X`` and ``stage``.

    Returns:
        A :class:`~periodic_ocp.results.result.RingResult`; check ``result.status`` /
        ``result.converged``.
    """
    if _is_free(period):
        for name, value in (("X0", X0), ("ring", ring), ("callback", callback)):
            if value is not None:
                raise InputError(name, "does not combine with period='free' (the search chooses its own "
                                       "starts and ring); solve at the period found to use it")
        return free_period(problem, period_bounds, N=N, seed=seed if seed is not None else 0, options=options,
                           plan=plan, **option_overrides).result
    if period_bounds is not None:
        raise InputError("period_bounds", "applies only with period='free'")
    return pipeline.solve(problem, N, period, X0=X0, seed=seed, options=options, plan=plan, ring=ring,
                          callback=callback, **option_overrides)


def run(problem: Problem, plan: Optional[SolvePlan] = None, *, N: Optional[int] = None, period=None,
        seed: Optional[int] = None, options: Optional[dict] = None, every_stage: Optional[dict] = None,
        recipe: bool = True, period_bounds=None, period_criterion: str = "closed-loop",
        log: Optional[Callable[[str], None]] = None, field: str = "period") -> Solved:
    """Solve ``problem`` by the strategy the arguments call for, as the command line does.

    ``period="free"``: a free period (refused for a plan with a recipe unless ``recipe=False``:
    a recipe's stages and compiled libraries belong to its period). Else the plan's recipe when
    it has one and ``recipe`` is true, else one period. ``options``: the caller's own options
    (over the plan's; on a recipe, over its last stage's); ``every_stage``: options for every
    stage of a recipe as well (how the Functions are evaluated: ``compile``, ``threads``).
    ``log`` gets a line per recipe stage or period tried. ``field`` names the period in errors
    (the command line's ``--period``)."""
    plan = SolvePlan() if plan is None else plan
    options, every_stage = dict(options or {}), dict(every_stage or {})
    use_recipe = bool(plan.recipe) and recipe
    if _is_free(period):
        if use_recipe:
            raise InputError(field, f"free: {problem.name} is solved by a staged recipe, whose stages and "
                                    "compiled libraries belong to its period; give a period, or solve "
                                    "without the recipe (--no-recipe) to search over plain solves")
        resolved = pipeline.resolve_options({**options, **every_stage}, plan)
        require_runtime_step(problem, resolved, field=field)  # named for the caller, before the search
        search = free_period(problem, period_bounds, N=N, seed=seed, options=resolved, log=log,
                             criterion=period_criterion)
        return Solved(search.result, "free period", search=search)
    if period_bounds is not None:
        raise InputError("period_bounds", "applies only with a free period")
    result, reports = solve_planned(problem, plan, recipe=use_recipe, N=N, period=period, seed=seed,
                                    options=options, every_stage=every_stage, log=log)
    return Solved(result, "recipe" if use_recipe else "one period", stages=tuple(reports))
