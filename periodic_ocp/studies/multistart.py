"""A multistart: one problem solved from K seeded starts, then the distinct cycles they reached.

Each start is a task (the plan's whole recipe from the problem's guess of that seed); the starts
run side by side. The converged rings are grouped into cycles after aligning their phase,
closure and winding (:func:`periodic_ocp.studies.cycles.distinct_cycles`), each cycle with how
many starts reached it, its cost rate and its closed-loop Floquet multipliers (one task a cycle,
:func:`periodic_ocp.studies.cycles.cycle_stability`). The table has a row per start (its cycle
among them) and ``cycles.parquet`` / ``cycles.csv`` a row per cycle.

The starts go to the workers in batches, a few a worker (:func:`batches`): a start of the
oscillator takes 0.1 s, about what Dask's scheduling and the result's transport cost a task on a
two-core machine. Batches change nothing in the results (each start is solved alone), and a
resumed study batches only the starts not yet done.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

from ..cluster.engine import Graph
from ..cluster.store import StudyDirectory
from ..errors import InputError
from ..problem.plan import SolvePlan
from ..validation import integer
from .cycles import DEFAULT_TOL, cycle_stability, distinct_cycles
from ..solver.recipe import solve_planned
from .study import (COMPLETE, INCOMPLETE, Batch, Recorder, StudyResult, run_graph, source_of, study_directory,
                    study_engine, study_result)
from .sweep import PointOutcome, checked_seeds, cycle_measures, load_point, save_point, solve_row, task_options

# batches a worker: enough that a slow start does not leave the other workers idle at the end
BATCHES_PER_WORKER = 4


def start_key(seed: int) -> str:
    return f"start{seed:04d}"


def multistart_starts(source, *, seeds: list, N, period, options: dict, every_stage: dict) -> Batch:
    """Starts of :func:`multistart`, one after another: for each seed the plan's recipe (or one
    solve) from the guess of that seed. A start's result does not depend on the others."""
    problem, plan = source.load()
    done = Batch()
    for seed in seeds:
        result, _ = solve_planned(problem, plan, N=N, period=period, seed=seed, options=options,
                                  every_stage=every_stage)
        done[start_key(seed)] = PointOutcome(result, None, "", "", cycle_measures(problem, result))
    return done


def batches(seeds: list, workers: int) -> list:
    """The seeds cut into :data:`BATCHES_PER_WORKER` batches a worker (one seed each at least),
    in order: few enough that Dask's cost a task is small beside a batch, enough to balance."""
    size = max(1, math.ceil(len(seeds) / (BATCHES_PER_WORKER * max(1, workers))))
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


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
    directory = study_directory(out, settings, resume)
    recorder = Recorder(directory, save_point, load_point)
    with study_engine(directory, workers, scheduler, log) as engine:
        shared = engine.share(source)
        keys = [start_key(s) for s in seeds]
        seed_of = dict(zip(keys, seeds))

        def build(known: dict) -> Graph:
            graph = Graph()
            for batch in batches([s for s in seeds if start_key(s) not in known], engine.workers):
                graph.add(f"batch{batch[0]:04d}", multistart_starts, source=shared, seeds=batch, N=N,
                          period=period, options=dict(options or {}), every_stage=task_options(engine, options))
            return graph

        outcomes = run_graph(engine, Graph(), recorder, lambda k, o: solve_row(k, o, dict(seed=seed_of[k])),
                             "multistart", progress, items=keys, build=build)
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
    return study_result("multistart", status, rows, {k: outcomes[k].result for k in keys}, recorder, engine,
                        dict(cycles=cycle_rows, groups=cycles))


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
