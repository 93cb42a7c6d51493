"""A multistart: one problem solved from K seeded starts, then the distinct cycles they reached.

Each start is a task (the plan's whole recipe from the problem's guess of that seed); the starts
run side by side. The converged rings are grouped into cycles after aligning their phase,
closure and winding (:func:`periodic_ocp.studies.cycles.distinct_cycles`), each cycle with how
many starts reached it, its cost rate and its closed-loop Floquet multipliers (one task a cycle,
:func:`periodic_ocp.studies.cycles.cycle_stability`). The table has a row per start (its cycle
among them) and ``cycles.parquet`` / ``cycles.csv`` a row per cycle.
"""

from __future__ import annotations

import time
from typing import Optional, Sequence

from ..cluster.engine import Graph, open_engine
from ..cluster.store import StudyDirectory
from ..errors import InputError
from ..problem.plan import SolvePlan
from ..validation import integer
from .cycles import DEFAULT_TOL, cycle_stability, distinct_cycles
from .study import COMPLETE, INCOMPLETE, Recorder, StudyResult, run_graph, source_of
from .sweep import PointOutcome, checked_seeds, cycle_measures, load_point, save_point, solve_from, solve_row, table_paths


def multistart_start(source, *, seed: int, N, period, options: dict) -> PointOutcome:
    """One start of :func:`multistart`: the plan's recipe (or one solve) from the guess of ``seed``."""
    problem, plan = source.load()
    t0 = time.perf_counter()
    result = solve_from(problem, plan, None, N=N, period=period, seed=seed, options=options)
    return PointOutcome(result, None, "", "", cycle_measures(problem, result), time.perf_counter() - t0)


def multistart_stability(outcome: PointOutcome, source) -> dict:
    """A cycle's stability record (:func:`periodic_ocp.studies.cycles.cycle_stability`), JSON-able;
    ``error`` says why when the multipliers cannot be had."""
    problem, _ = source.load()
    try:
        return cycle_stability(outcome.result, problem).to_dict()
    except InputError as exc:  # a problem the Floquet map does not apply to: said in the table
        return dict(error=str(exc))


def multistart(problem, starts: int = 16, *, seeds: Optional[Sequence[int]] = None,
               factory_params: Optional[dict] = None, plan: Optional[SolvePlan] = None, N: Optional[int] = None,
               period: Optional[float] = None, options: Optional[dict] = None, tol: float = DEFAULT_TOL,
               stability: bool = True, out=None, resume: bool = False, workers: Optional[int] = None,
               scheduler: Optional[str] = None, progress: bool = True, log=print) -> StudyResult:
    """Solve ``problem`` from ``starts`` seeded starts (seeds 0 .. K-1, or ``seeds``) and group
    the converged rings into distinct cycles (module docstring).

    ``problem``, ``factory_params``, ``plan``, ``N``, ``period``, ``options``, ``out``,
    ``resume``, ``workers``, ``scheduler``: as for :func:`periodic_ocp.studies.sweep.sweep`;
    ``tol``: the grouping's tolerance (:func:`~periodic_ocp.studies.cycles.distinct_cycles`);
    ``stability``: the cycles' Floquet multipliers too.

    Returns a :class:`~periodic_ocp.studies.study.StudyResult` (kind ``"multistart"``): a row per
    start with its ``cycle`` (its index among the cycles, cheapest first; -1 unconverged), and
    ``extra["cycles"]``: a row per cycle (its count, seeds, cost, cost rate, stability). Status
    ``"complete"`` when every start converged.
    """
    seeds = checked_seeds(list(range(integer("starts", starts, 1))) if seeds is None else seeds)
    source = source_of(problem, plan, factory_params, workers, scheduler)
    base, _ = source.load()
    settings = dict(kind="multistart", **source.to_dict(), seeds=seeds, N=N, period=period,
                    options=dict(options or {}), tol=float(tol), stability=bool(stability))
    directory = StudyDirectory(out, settings, resume) if out is not None else None
    recorder = Recorder(directory, save_point, load_point)
    with open_engine(workers, scheduler, log=log) as engine:
        if directory is not None:
            directory.open()
        shared = engine.share(source)
        graph = Graph()
        for seed in seeds:
            graph.add(f"start{seed:04d}", multistart_start, source=shared, seed=seed, N=N, period=period,
                      options=dict(options or {}))
        seed_of = {f"start{s:04d}": s for s in seeds}
        outcomes = run_graph(engine, graph, recorder, lambda k, o: solve_row(k, o, dict(seed=seed_of[k])),
                             "multistart", progress)
        keys = list(graph.tasks)
        cycles = distinct_cycles([outcomes[k].result for k in keys], base, tol=tol)
        stabilities = cycle_stabilities(engine, cycles, keys, outcomes, shared, directory) if stability else {}
    rows = [dict(recorder.rows[k], cycle=-1) for k in keys]
    cycle_rows = []
    for c, group in enumerate(cycles):
        for i in group.members:
            rows[i]["cycle"] = c
        cycle_rows.append(dict(cycle=c, count=group.count, seeds=[seeds[i] for i in group.members],
                               representative_seed=seeds[group.representative], cost=group.cost,
                               mean_cycle_rate=group.cost_rate, max_distance=max(group.distances),
                               **stability_columns(stabilities.get(c))))
    if directory is not None:
        directory.write_table(rows, recorder.computed, recorder.reused)
        directory.write_table(cycle_rows, recorder.computed, recorder.reused, stem="cycles")
    status = COMPLETE if not cycles.unconverged else INCOMPLETE
    return StudyResult("multistart", status, rows, {k: outcomes[k].result for k in keys},
                       directory.path if directory else None, table_paths(directory), recorder.computed,
                       recorder.reused, engine.kind, engine.workers, dict(cycles=cycle_rows, groups=cycles))


def cycle_stabilities(engine, cycles, keys, outcomes, shared, directory: Optional[StudyDirectory]) -> dict:
    """``{cycle index: stability record}``, one task a cycle on ``engine`` (kept in the study's
    directory as ``tasks/cycleNN.json``, so a resumed study computes none twice)."""
    graph = Graph()
    for c, group in enumerate(cycles):
        graph.add(f"cycle{c:02d}", multistart_stability, outcomes[keys[group.representative]], shared)
    recorder = Recorder(directory, lambda *_: None, lambda d, k, row, found: row)
    done = run_graph(engine, graph, recorder, lambda k, record: record, "stability", progress=False, stem=None)
    return {c: done[f"cycle{c:02d}"] for c in range(len(cycles))}


def stability_columns(record: Optional[dict]) -> dict:
    """The cycle table's stability columns from a :func:`multistart_stability` record."""
    if record is None:
        return {}
    if "error" in record:
        return dict(stable=None, largest_multiplier=None, stability_note=record["error"])
    return dict(stable=record["stable"], largest_multiplier=record["largest_modulus"],
                multiplier_moduli=record["moduli"], stability_note=record.get("note", ""))
