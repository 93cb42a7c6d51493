"""A staged solve: one :func:`~periodic_ocp.solver.pipeline.solve` per stage of a plan's recipe, each from
the last stage's means.

A problem that one continuation cannot carry (the walker) comes with a
:class:`~periodic_ocp.problem.plan.SolvePlan` whose ``recipe`` is a sequence of
:class:`~periodic_ocp.problem.plan.RecipeStage`: earlier stages are warm starts (other options, other
solvers, or a variant of the problem in a homotopy parameter), the last one solves the problem
itself. :func:`solve_recipe` runs them and reports each as a :class:`StageReport`.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from ..errors import InputError
from ..problem.loading import build_problem
from ..problem.plan import RecipeStage, SolvePlan
from ..problem.problem import Problem
from ..results.result import RingResult
from ..results.status import Status
from ..ring.build import compile_seconds, start_compiles
from . import pipeline
from .pipeline import require_ring_memory, resolve_options, result_from_mean, solve_mean
from ..validation import validate_N, validate_period


@dataclasses.dataclass(frozen=True)
class StageReport:
    """One stage of a staged solve.

    label: the stage's label. params: the problem params it set. status, iterations, cost: its
    outcome (cost: l at its means). solve_seconds, build_seconds, compile_seconds: its times.
    means: (N, n) its last means (the next stage's start). evaluation: how its ring's Functions
    ran (:func:`stage_evaluation`: ``"compiled"``, ``"virtual machine"``, or the libraries that
    landed during the stage and the iteration each took over from). history: its iteration
    records (the keys of :data:`periodic_ocp.results.file_format.HISTORY_KEYS`); backend: its
    mean's solver (``"newton"`` or ``"ipopt"``: what its ``grad_inf`` measures).
    """

    label: str
    params: dict
    status: Status
    iterations: int
    cost: float
    solve_seconds: float
    build_seconds: float
    compile_seconds: float
    means: np.ndarray
    evaluation: str = ""
    history: tuple = ()
    backend: str = ""

    def to_dict(self) -> dict:
        """A JSON-ready row: ``stage`` (the label), ``params``, ``status`` (its value),
        ``iterations``, ``cost``, ``solve_s``, ``build_s``, ``compile_s``, ``evaluation`` and ``means``."""
        return dict(stage=self.label, params=dict(self.params), status=self.status.value,
                    iterations=self.iterations, cost=self.cost, solve_s=self.solve_seconds,
                    build_s=self.build_seconds, compile_s=self.compile_seconds, evaluation=self.evaluation,
                    means=self.means)

    def record(self) -> dict:
        """What a result keeps of the stage (:attr:`RingResult.recipe`): :meth:`to_dict` without
        the means, with ``history``."""
        row = self.to_dict()
        del row["means"]
        return dict(row, backend=self.backend, history=tuple(dict(h) for h in self.history))

    def line(self, k: int, total: int) -> str:
        """The progress line of stage k (0-based) of ``total``."""
        return (f"stage {k + 1}/{total} {self.label}: {self.status.value} after {self.iterations} "
                f"iterations, cost {self.cost:.8g}, {self.solve_seconds:.1f} s"
                + (f" ({self.evaluation})" if self.evaluation else ""))


def stage_evaluation(mean) -> str:
    """How a stage's ring evaluated its Functions: ``"compiled"`` or ``"virtual machine"`` when
    nothing changed during the stage, else the libraries that landed in it and about which
    iteration each took over from (``compile="background"``), and any still compiling."""
    core = mean.ring.core
    first = core.evaluations - mean.iterations  # about one Hessian evaluation per iteration
    landed = [s for s in core.switches if s["evaluation"] >= first]
    if not landed:
        return core.evaluation()
    text = "virtual machine, then " + ", ".join(f"{s['name']} compiled from iteration {max(1, s['evaluation'] - first + 1)}"
                                                for s in landed)
    return text + "".join(f", compiling {name}" for name in core.compiling)


def solve_recipe(problem: Problem, plan: SolvePlan, *, N: Optional[int] = None, period: Optional[float] = None,
                 X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
                 final_options: Optional[dict] = None, every_stage: Optional[dict] = None,
                 log: Optional[Callable[[str], None]] = None) -> tuple[RingResult, list[StageReport]]:
    """Solve in stages: one :func:`~periodic_ocp.solver.pipeline.solve` per stage of ``plan.recipe``, each
    from the last stage's means (the first from X0 (N, n), default: the problem's generator with
    ``seed``).

    Earlier stages are warm starts: only their means are found (no posterior). A required stage
    (:attr:`~periodic_ocp.problem.plan.RecipeStage.required`, the default) that does not converge
    ends the recipe: its result, not converged, is the recipe's, its message naming the stage; a
    stage with ``required=False`` hands on its last iterate whatever its status. Non-finite means
    end it too. A stage's options are ``plan.stage_options(stage)``; ``final_options`` (the
    user's own, e.g. from the command line) apply on top of the *last* stage only, and
    ``every_stage`` (how the Functions are evaluated: ``compile``, ``threads``) on top of every
    stage's. Returns ``(result, reports)``: the last stage's :class:`RingResult` (its status is the recipe's) and
    a :class:`StageReport` per stage run. A stage with ``params`` is solved on
    ``plan.factory(**{**problem.params, **params})`` (at the problem's runtime parameters'
    values, less those the stage sets), or on ``problem.with_runtime_params(**params)`` when
    every name is a runtime parameter (a continuation in a swept value: the rings are rebound,
    nothing is rebuilt). ``log(line)`` is called after each stage (progress on long recipes)."""
    if not plan.recipe:
        raise InputError("recipe", f"problem {problem.name!r} has no solver recipe; use solve()")
    plan.check_for(problem)
    recipe = plan.recipe
    stages = []
    for k, stage in enumerate(recipe):
        opts = plan.stage_options(stage)
        if k == len(recipe) - 1 and final_options:
            opts.update(final_options)
        opts.update(every_stage or {})
        stages.append((stage, opts, stage_problem(problem, plan, stage.params)))
    for _, opts, variant in stages:  # the compiles and the guess below are of N nodes already
        require_ring_memory(variant, validate_N(variant.N if N is None else N), resolve_options(opts))
    compile_ahead(stages, N, period)
    X, reports, result = X0, [], None
    for k, (stage, opts, variant) in enumerate(stages):
        if X is None and variant is not problem:  # the guess is the problem's own
            X = problem.make_initial_guess(validate_N(problem.N if N is None else N),
                                           validate_period(problem.period if period is None else period), seed)
        if k == len(recipe) - 1:
            options = resolve_options(opts)
            mean = solve_mean(variant, N, period, X0=X, seed=seed, options=options)
            result = result_from_mean(variant, options, mean)
            report = StageReport(stage.label, dict(stage.params), result.status, result.iterations, result.cost,
                                 result.solve_seconds, result.build_seconds, result.compile_seconds,
                                 result.means, stage_evaluation(mean), result.history, options.backend)
        else:
            report, result = _warm_start(variant, stage, opts, N, period, X, seed, f"stage {k + 1}/{len(recipe)}")
        reports.append(report)
        if log is not None:
            log(report.line(k, len(recipe)))
        if result is not None:
            break
        X = report.means
    # the stages' own records, so that a saved result shows the whole recipe, not its last stage
    result = dataclasses.replace(result, recipe=tuple(r.record() for r in reports))
    if len(reports) == len(recipe):  # the last stage's means are the result's (replace copied them)
        reports[-1] = dataclasses.replace(reports[-1], means=result.means)
    return result, reports


def solve_planned(problem: Problem, plan: SolvePlan, *, recipe: bool = True, N: Optional[int] = None,
                  period: Optional[float] = None, X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
                  options: Optional[dict] = None, every_stage: Optional[dict] = None,
                  log: Optional[Callable[[str], None]] = None) -> tuple[RingResult, list[StageReport]]:
    """The plan's recipe (:func:`solve_recipe`) when it has one and ``recipe`` is true, else one
    solve (:func:`periodic_ocp.solver.pipeline.solve`) with the plan's options: ``(result,
    stage reports)``, no reports for one solve. ``options`` are the caller's own (over the last
    stage's), ``every_stage`` apply to every stage (how the Functions run: ``compile``,
    ``threads``); X0 (N, n) the start (default: the problem's guess of ``seed``)."""
    options, every_stage = dict(options or {}), dict(every_stage or {})
    if plan.recipe and recipe:
        return solve_recipe(problem, plan, N=N, period=period, X0=X0, seed=seed, final_options=options,
                            every_stage=every_stage, log=log)
    return pipeline.solve(problem, N, period, X0=X0, seed=seed, options={**options, **every_stage}, plan=plan), []


def _warm_start(variant: Problem, stage: RecipeStage, opts: dict, N, period, X, seed, where: str):
    """A warm-start stage: the mean only, no posterior (its check and covariance cost seconds).
    Returns its report and, when its means are not finite or a required stage did not converge,
    the failure as the recipe's result, its message naming the stage (``where``, "stage 2/8")."""
    stage_options = resolve_options(opts)
    mean = solve_mean(variant, N, period, X0=X, seed=seed, options=stage_options)
    result = None
    failed = stage.required and mean.status is not Status.CONVERGED
    if failed or not np.all(np.isfinite(mean.X)):
        why = f"{where} {stage.label!r} ended {mean.status.value} ({mean.message})"
        if failed:
            why += ("; the recipe stopped there: a later stage would start from this unconverged ring. "
                    "Try a smaller step of the stage's parameter, more iterations (max_iter), or another start")
        # the failure is the recipe's result; its message the stage's (mean.message, which already
        # names the continuation stage, inside)
        result = dataclasses.replace(result_from_mean(variant, stage_options, mean), message=why)
    report = StageReport(stage.label, dict(stage.params), mean.status, mean.iterations,
                         mean.ring.value(mean.X, mean.period), mean.solve_seconds, mean.build_seconds,
                         compile_seconds(mean.ring), mean.X, stage_evaluation(mean), tuple(mean.history),
                         stage_options.backend)
    return report, result


def stage_problem(problem: Problem, plan: SolvePlan, params: dict) -> Problem:
    """The problem a recipe stage with ``params`` solves: a variant of ``problem`` (a homotopy in
    a model parameter, built by ``plan.factory``), at the problem's runtime parameters' values
    less those the stage sets."""
    if params and set(params) <= set(problem.runtime_params):
        return problem.with_runtime_params(**params)  # no rebuild: its ring is rebound
    # through the loader's check: a stage parameter the factory does not take is refused by name
    variant = build_problem(problem.name, plan.factory, {**problem.params, **params}) if params else problem
    if variant is not problem and problem.runtime_params:  # values set on the problem itself
        rest = {k: v for k, v in problem.runtime_params.items() if k not in params}
        variant = variant.with_runtime_params(**rest)
    return variant


def compile_ahead(stages: list, N: Optional[int], period: Optional[float]) -> list[str]:
    """Start, before a recipe's first stage, every compile its stages will wait for: on a first
    run of the walker the Ipopt ring, the floor ring and the gains' model (about 250, 240 and
    230 s each) then compile side by side while the first stages solve. ``stages``: ``(stage,
    options, problem)`` per stage. Returns the names started. Stages on one ring (a homotopy in
    a runtime parameter) find its libraries compiling already: compiles already started are
    skipped by name."""
    started = []
    for _, opts, variant in stages:
        options = resolve_options(opts)
        if options.compile:
            started += start_compiles(variant, validate_N(variant.N if N is None else N),
                                      validate_period(variant.period if period is None else period), options)
    return started
