"""A sweep: one problem solved over a grid of its runtime parameters (and seeds), as a task graph
of chains.

Along the ``chain`` parameter each point starts from its neighbour's converged cycle (the plan's
``warm_recipe``: on the walker, Ipopt on the problem then Newton, 16 iterations where the cold
recipe takes 240), so a sweep is a set of chains, not a flat map. A chain starts cold (the plan's
whole recipe from the problem's guess) at each of its ``anchors`` and grows out from there in
both directions, each point from the next point toward its anchor; the default anchor is the
grid value nearest the problem's own value, where its recipe was made. Chains of different
anchors, other parameters' values and seeds are independent tasks that run side by side.

A point that fails (its solve ends unconverged) is recorded as failed with its status; it does
not stop the sweep, and the next point of its chain starts from the last converged point
before it (or cold, when there is none). The graph is fixed by the grid and the anchors alone,
never by the number of workers, so every engine gives the same results.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Mapping, Optional, Sequence

import numpy as np

from ..cluster.engine import Graph
from ..cluster.store import StudyDirectory
from ..errors import InputError
from ..problem.plan import SolvePlan
from ..results.result import RingResult
from ..solver.recipe import solve_planned
from ..validation import finite_float, integer
from .study import (COMPLETE, INCOMPLETE, Recorder, StudyResult, run_graph, source_of, study_directory, study_engine,
                    study_result)


@dataclasses.dataclass(frozen=True)
class PointOutcome:
    """One solved point: its ``result``; ``carry`` (N, n), the means its chain's next point starts
    from (its own when it converged, else those it was given; None: nothing converged yet), and
    ``carry_from``, the key of the point those means are from; ``start``, the key of the point
    it started from ("" when cold); ``measures``, the problem's physical measures of the cycle
    (``problem.metrics``, a legged robot's speed and slides), {} without."""

    result: RingResult
    carry: Optional[np.ndarray]
    carry_from: str
    start: str
    measures: dict


def sweep_point(*start: PointOutcome, source, point: str, values: dict, seed: int, N, period,
                options: dict, every_stage: dict) -> PointOutcome:
    """Solve the point ``values`` (runtime parameters) of the problem from ``source``: cold (the
    plan's recipe, the guess of ``seed``) without ``start``, else from ``start``'s carried means
    (the plan's :meth:`~periodic_ocp.problem.plan.SolvePlan.warm_plan`). A task of :func:`sweep`."""
    problem, plan = source.load()
    problem = problem.with_runtime_params(**values) if values else problem
    carry = start[0].carry if start else None
    result, _ = solve_planned(problem, plan if carry is None else plan.warm_plan(), N=N, period=period, X0=carry,
                              seed=seed, options=options, every_stage=every_stage)
    if result.converged:
        carried, carried_from = result.means, point
    else:
        carried, carried_from = carry, (start[0].carry_from if start else "")
    return PointOutcome(result, carried, carried_from, start[0].carry_from if carry is not None else "",
                        cycle_measures(problem, result))


def cycle_measures(problem, result: RingResult) -> dict:
    """The problem's measures of a converged cycle as flat JSON-able scalars (``problem.metrics``;
    nested records joined by dots), {} when it has none or the result did not converge."""
    if problem.metrics is None or not result.converged:
        return {}
    return flat_scalars(problem.metrics(problem, result.means, result.period))


def flat_scalars(record: Mapping, prefix: str = "") -> dict:
    """The numbers, text and booleans of a nested record, keys joined by dots."""
    out = {}
    for name, value in record.items():
        if isinstance(value, Mapping):
            out.update(flat_scalars(value, f"{prefix}{name}."))
        elif isinstance(value, (bool, str, int, float, np.generic)):
            out[f"{prefix}{name}"] = value.item() if isinstance(value, np.generic) else value
    return out


def solve_row(key: str, outcome, point: dict) -> dict:
    """The table row of a solved task: its point (parameters, seed), outcome and result file."""
    r = outcome.result
    iterations = sum(int(s.get("iterations", 0)) for s in r.recipe) if r.recipe else int(r.iterations)
    return dict(key=key, **point, start=outcome.start or "cold", status=r.status.value, converged=r.converged,
                iterations=iterations, cost=float(r.cost), mean_cycle_rate=float(r.mean_cycle_rate),
                period=float(r.period), result_file=f"tasks/{key}.npz", **outcome.measures,
                carry_from=outcome.carry_from)


def save_point(directory: StudyDirectory, key: str, outcome: PointOutcome) -> None:
    outcome.result.save(directory.file_path(key, ".npz"))


def load_point(directory: StudyDirectory, key: str, row: dict, found: dict) -> PointOutcome:
    """A finished point from its directory, its carry rebuilt from the point it names."""
    result = RingResult.load(directory.file_path(key, ".npz"))
    origin = row.get("carry_from", "")
    carry = result.means if origin == key else (found[origin].result.means if origin else None)
    start = "" if row.get("start", "cold") == "cold" else row["start"]
    return PointOutcome(result, carry, origin, start, {})


def sweep(problem, params: Mapping[str, Sequence[float]], *, seeds: Sequence[int] = (0,),
          chain: Optional[str] = None, anchors: Optional[Sequence[float]] = None,
          factory_params: Optional[dict] = None, plan: Optional[SolvePlan] = None, N: Optional[int] = None,
          period: Optional[float] = None, options: Optional[dict] = None, out=None, resume: bool = False,
          workers: Optional[int] = None, scheduler: Optional[str] = None, progress: bool = True,
          log=print) -> StudyResult:
    """Solve ``problem`` at every point of a grid of its runtime parameters (module docstring).

    Args:
        problem: a registered name or a problem file's path (each worker builds it, with
            ``factory_params``), or a Problem (with its ``plan``; pickled to the workers).
        params: ``{name: values}``, each name a runtime parameter of the problem
            (``Problem.runtime_params``), each list of values non-empty; the grid is their product.
        seeds: the guess's seeds: every point is solved for each (a chain per seed).
        chain: the parameter along which each point starts from its converged neighbour (None:
            every point cold, a flat map); anchors: the chain's values where chains start cold
            (default: the value nearest the problem's own).
        N, period, options: as for :func:`periodic_ocp.solve` (options over the last stage's).
        out: the study's directory (:mod:`periodic_ocp.cluster.store`; None: kept in memory);
            resume: complete the study in ``out``, recomputing no finished point.
        workers, scheduler: where the points run (:func:`periodic_ocp.cluster.engine.open_engine`:
            None a local cluster of one worker a core, 1 this process, an address a running cluster).

    Returns a :class:`~periodic_ocp.studies.study.StudyResult` (kind ``"sweep"``): a row per
    point in grid order, ``results`` ``{key: RingResult}``; status ``"complete"`` when every
    point converged.
    """
    source = source_of(problem, plan, factory_params, workers, scheduler)
    base, _ = source.load()
    grid, names = checked_grid(base, params, chain)
    seeds = checked_seeds(seeds)
    starts = chain_starts(grid[chain] if chain else [], chain, base, anchors)
    settings = dict(kind="sweep", **source.to_dict(), params={k: list(v) for k, v in grid.items()}, chain=chain,
                    anchors=[grid[chain][j] for j in sorted(starts) if starts[j] is None] if chain else [],
                    seeds=seeds, N=N, period=period, options=dict(options or {}))
    points, graph = [], Graph()
    directory = study_directory(out, settings, resume)
    with study_engine(directory, workers, scheduler, log) as engine:
        shared = engine.share(source)
        for point, needs in sweep_points(grid, names, chain, seeds, starts):
            key = f"point{len(points):04d}"
            points.append(point)
            graph.add(key, sweep_point, needs=tuple(f"point{j:04d}" for j in needs), source=shared, point=key,
                      values={k: point[k] for k in names}, seed=point["seed"], N=N, period=period,
                      options=dict(options or {}), every_stage=task_options(engine, options))
        recorder = Recorder(directory, save_point, load_point)
        rows = dict(zip(graph.tasks, points))
        outcomes = run_graph(engine, graph, recorder, lambda k, o: solve_row(k, o, rows[k]), "sweep", progress,
                             order=grid_order)
    results = {k: o.result for k, o in outcomes.items()}
    ordered = sorted((recorder.rows[k] for k in graph.tasks), key=grid_order)
    status = COMPLETE if all(r.converged for r in results.values()) else INCOMPLETE
    return study_result("sweep", status, ordered, results, recorder, engine, dict(swept=names, chain=chain))


def task_options(engine, options: Optional[dict]) -> dict:
    """Options every stage of a task's solve takes on ``engine``: one evaluation thread on a
    Dask worker (a worker is one core; the ring's automatic threads would take every core of
    the machine in every worker), unless the user set ``threads``. The numbers do not change."""
    if engine.task_threads and "threads" not in (options or {}):
        return dict(threads=engine.task_threads)
    return {}


def grid_order(row: dict) -> int:
    """A row's place in the grid's own order (the table's), whatever order the tasks ran in."""
    return row["grid_index"]


def checked_grid(problem, params, chain) -> tuple[dict, list]:
    """``({name: [values]}, names)`` of a sweep's parameters, checked before any work: runtime
    parameters of the problem, non-empty lists of finite values the problem accepts, the chain
    one of them."""
    if not isinstance(params, Mapping) or not params:
        raise InputError("params", "must map one or more runtime parameters to their values, e.g. {'speed': "
                                   "[1.8, 2.0, 2.2]}")
    known = sorted(problem.runtime_params)
    grid = {}
    for name, values in params.items():
        if name not in problem.runtime_params:
            raise InputError("params", f"{name!r} is not a runtime parameter of {problem.name}; its runtime "
                                       f"parameters are {known or 'none'} (other parameters need the factory: "
                                       "factory_params, or --param NAME=VALUE)")
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) and not isinstance(values, np.ndarray):
            raise InputError(f"params[{name!r}]", f"must be a list of values, got {values!r}")
        values = [finite_float(f"params[{name!r}]", v) for v in values]
        if not values:
            raise InputError(f"params[{name!r}]", "is empty: give at least one value (from the command line "
                                                  "NAME=LO:HI:K with K >= 1, or NAME=V1,V2,...)")
        if len(set(values)) != len(values):
            raise InputError(f"params[{name!r}]", f"repeats a value: {values}")
        for v in values:  # the problem's own bounds (a contact smoothing must stay positive)
            problem.with_runtime_params(**{name: v})
        grid[name] = values
    if chain is not None and chain not in grid:
        raise InputError("chain", f"{chain!r} is not one of the swept parameters {sorted(grid)}")
    return grid, list(grid)


def checked_seeds(seeds) -> list:
    if isinstance(seeds, (int, np.integer)):
        seeds = [seeds]
    try:
        seeds = [integer("seeds", s, 0) for s in seeds]
    except TypeError:
        raise InputError("seeds", f"must be a list of whole numbers >= 0, got {seeds!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise InputError("seeds", f"must be a non-empty list of distinct whole numbers, got {seeds!r}")
    return seeds


def chain_starts(values: list, chain, problem, anchors) -> dict:
    """``{j: i}``: the index i of the chain's value that point j starts from (None: an anchor,
    cold). Each point belongs to its nearest anchor (the lower one on a tie) and starts from its
    neighbour toward it."""
    if chain is None:
        if anchors is not None:
            raise InputError("anchors", "applies only with a chain (chain=NAME, --chain NAME)")
        return {}
    if anchors is None:
        own = problem.runtime_params[chain]
        anchor_idx = [int(np.argmin([abs(v - own) for v in values]))]
    else:
        anchor_idx = []
        for a in anchors:
            a = finite_float("anchors", a)
            match = [j for j, v in enumerate(values) if math.isclose(v, a, rel_tol=1e-12, abs_tol=1e-12)]
            if not match:
                raise InputError("anchors", f"{a} is not one of the chain's values {values}")
            anchor_idx.append(match[0])
        if not anchor_idx:
            raise InputError("anchors", "is empty: give at least one value of the chain, or leave it out")
    anchor_idx = sorted(set(anchor_idx))
    starts = {}
    for j in range(len(values)):
        a = min(anchor_idx, key=lambda i: (abs(i - j), i))
        starts[j] = None if a == j else (j + 1 if j < a else j - 1)
    return starts


def sweep_points(grid: dict, names: list, chain, seeds: list, starts: dict):
    """``(point, needs)`` in graph order: every combination of the other parameters and the seeds,
    each a chain over the chain's values, a point after the one it starts from. ``point``: the
    parameters' values, the seed and ``grid_index`` (its place in the grid's own order, the table's);
    ``needs``: the graph index of the point it starts from (empty: cold)."""
    others = [n for n in names if n != chain]
    order = _chain_order(starts) if chain is not None else [None]
    done = 0
    for combo in itertools.product(*(grid[n] for n in others), seeds):
        position = {j: done + k for k, j in enumerate(order)}
        for j in order:
            point = dict(zip(others, combo[:-1]))
            if chain is not None:
                point[chain] = grid[chain][j]
            point = {n: point[n] for n in names}
            point.update(seed=combo[-1], grid_index=done + (j if chain is not None else 0))
            yield point, (() if chain is None or starts[j] is None else (position[starts[j]],))
        done += len(order)


def _chain_order(starts: dict) -> list:
    """The chain's value indices in an order where each comes after the one it starts from:
    anchors first, then outward, one step at a time."""
    order, placed = [], set()
    while len(order) < len(starts):
        for j in sorted(starts):
            if j not in placed and (starts[j] is None or starts[j] in placed):
                order.append(j)
                placed.add(j)
    return order
