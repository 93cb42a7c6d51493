"""A closed-loop simulation of many rollouts sharded over workers by rollout.

Rollout r draws its noise from its own seeded stream (the run's seed and r,
:mod:`periodic_ocp.simulation.noise`), so a shard of rollouts ``a .. b-1`` gives exactly what
those rollouts give in one run of all of them; :func:`periodic_ocp.simulation.rollouts.combine_rollouts`
then reduces the shards to the numbers of that one run, to the last digit, whatever the number
of workers and wherever the shards were cut. Each shard is a task
(:func:`simulate_shard`: the policy built on the worker, which also plans there: a receding
policy's Crocoddyl problem does not pickle), and its per-rollout record is written to the study's
directory as it lands (``tasks/rolloutsNNNNNNN.npz``, a row per shard in the table), so a
100,000-rollout study keeps in memory only the per-rollout numbers, never states.
"""

from __future__ import annotations

import json
import math
import os
from typing import Optional

import numpy as np

from ..cluster.engine import Graph, checked_workers
from ..cluster.store import StudyDirectory
from ..errors import InputError
from ..outputs import write_atomically
from ..problem.plan import SolvePlan
from ..results.result import RingResult
from ..simulation.rollouts import Rollouts, combine_rollouts, rollouts_from
from ..simulation.simulate import simulate_result
from ..validation import integer
from .study import (COMPLETE, INCOMPLETE, ProblemObject, Recorder, ResultProblem, StudyResult, run_graph,
                    study_directory, study_engine, study_result)

# shards a study on a running cluster, whose size is not known before it connects
CLUSTER_SHARDS = 8
# rollouts a shard at most: its working memory (the policy's and the integrator's (R, n) arrays)
# stays in megabytes whatever the study's size
MAX_SHARD = 5000
# settings of simulate_result a sharded simulation takes (states are not gathered across workers)
SETTINGS = ("steps", "seed", "gains", "burn_in", "integrator", "substeps", "neighbourhood",
            "neighbourhood_steps", "policy_options", "noise_scale")
ARRAYS = ("per_rollout", "state_per_rollout", "fate", "fate_step", "fate_stride", "diverged_why")


def simulate_shard(source, result: RingResult, policy: str, *, first: int, count: int, settings: dict) -> Rollouts:
    """Rollouts ``first .. first + count - 1`` of the simulation (a task of :func:`simulate_rollouts`)."""
    problem, _ = source.load()
    return simulate_result(result, problem, policy, rollouts=count, first_rollout=first, **settings)


def shard_size(rollouts: int, size: Optional[int], workers: Optional[int], scheduler: Optional[str]) -> int:
    """Rollouts a shard: ``size``, or by default one shard a worker (a worker count of W, one a
    core for a local cluster, :data:`CLUSTER_SHARDS` on a running cluster), at most
    :data:`MAX_SHARD`. One a worker, not more: a shard steps all its rollouts together, so its
    cost per step hardly grows with its rollouts, and cutting a batch finer repeats that cost."""
    if size is not None:
        return size
    count = CLUSTER_SHARDS if scheduler is not None else (workers or os.cpu_count() or 1)
    return min(MAX_SHARD, max(1, math.ceil(rollouts / count)))


def shards(rollouts: int, size: int) -> list:
    """``[(first, count)]`` covering rollouts 0 .. R-1, ``size`` each (the last the rest)."""
    return [(a, min(size, rollouts - a)) for a in range(0, rollouts, size)]


def shard_key(first: int) -> str:
    return f"rollouts{first:07d}"


def save_shard(directory: StudyDirectory, key: str, part: Rollouts) -> None:
    """A shard's per-rollout record as ``.npz`` (no pickle: strings as unicode arrays, the
    scalars as JSON text)."""
    arrays = {name: np.asarray(getattr(part, name)) for name in ARRAYS}
    arrays.update({f"rotation:{k}": np.asarray(v) for k, v in (part.rotation_per_rollout or {}).items()})
    meta = dict(policy=part.policy, steps=part.steps, h=part.h, burn_in=part.burn_in, seed=part.seed,
                first_rollout=part.first_rollout)
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **arrays)

    write_atomically(directory.file_path(key, ".npz"), write, "out")


def load_shard(directory: StudyDirectory, key: str, row: dict, found: dict) -> Rollouts:
    with np.load(directory.file_path(key, ".npz"), allow_pickle=False) as data:
        meta = json.loads(str(data["meta"]))
        rotation = {k.split(":", 1)[1]: data[k] for k in data.files if k.startswith("rotation:")}
        arrays = {name: data[name] for name in ARRAYS}
    return rollouts_from(**meta, states=None, states_path=None, rotation_per_rollout=rotation, **arrays)


def shard_row(key: str, part: Rollouts) -> dict:
    """The table row of a shard: its rollouts, their fates counted, its own rates."""
    fates = {f: int(np.sum(part.fate == f)) for f in ("ok", "fallen", "diverged")}
    return dict(key=key, first_rollout=part.first_rollout, rollouts=part.rollouts, **fates,
                closed_loop_rate=part.closed_loop_rate, state_cost_rate=part.state_cost_rate,
                result_file=f"tasks/{key}.npz")


def simulate_rollouts(result: RingResult, problem=None, policy: str = "nearest", *, rollouts: int = 20,
                      shard: Optional[int] = None, problem_path=None, out=None, resume: bool = False,
                      workers: Optional[int] = None, scheduler: Optional[str] = None, progress: bool = True,
                      log=print, **settings) -> StudyResult:
    """:func:`periodic_ocp.simulation.simulate.simulate_result` of ``rollouts`` rollouts, sharded
    over workers (module docstring). ``problem``: the result's problem, used as it is in this
    process (None: rebuilt from the result); Dask workers rebuild it from the result (by
    registered name, or from ``problem_path`` for a file problem); ``shard``: rollouts a task (default: one shard a worker,
    at most 5,000 rollouts; the study's directory records it, and a resumed study must have the
    same); ``settings``: simulate_result's (steps, seed, gains, burn_in, integrator,
    substeps, neighbourhood, neighbourhood_steps, policy_options, noise_scale). Without
    ``workers`` or ``scheduler`` it runs in this process: most simulations take seconds, less
    than a local cluster's start.

    Returns a :class:`~periodic_ocp.studies.study.StudyResult` (kind ``"simulate"``): a row per
    shard, ``extra["rollouts"]`` the combined :class:`~periodic_ocp.simulation.rollouts.Rollouts`
    (the same numbers as one run of all rollouts), status ``"complete"`` when some rollout ran to
    the end."""
    unknown = sorted(set(settings) - set(SETTINGS))
    if unknown:
        raise InputError(unknown[0], f"is not a setting of a sharded simulation (it takes {', '.join(SETTINGS)}); "
                                     "states are not gathered across workers: simulate in one process to keep them")
    rollouts = integer("rollouts", rollouts, 1)
    workers, scheduler = checked_workers(1 if workers is None and scheduler is None else workers, scheduler)
    shard = shard_size(rollouts, None if shard is None else integer("shard", shard, 1), workers, scheduler)
    if problem is not None and workers == 1 and scheduler is None:
        source = ProblemObject(problem, SolvePlan())  # this process: the caller's problem itself
    else:  # each worker rebuilds it (a problem's CasADi expressions do not pickle)
        source = ResultProblem.of(result, problem_path)
    local = problem if problem is not None else source.load()[0]
    simulate_result(result, local, policy, rollouts=1, **{**settings, "steps": 1})  # bad settings fail here
    settings_json = json.loads(json.dumps(settings, default=str))
    study = dict(kind="simulate", problem=result.problem_name, policy=policy, rollouts=rollouts, shard=shard,
                 settings=settings_json, result_cost=float(result.cost))
    directory = study_directory(out, study, resume)
    recorder = Recorder(directory, save_shard, load_shard)
    with study_engine(directory, workers, scheduler, log) as engine:
        shared, shared_result = engine.share(source), engine.share(result)
        graph = Graph()
        for first, count in shards(rollouts, shard):
            graph.add(shard_key(first), simulate_shard, source=shared, result=shared_result, policy=policy,
                      first=first, count=count, settings=dict(settings))
        parts = run_graph(engine, graph, recorder, shard_row, "simulate", progress)
    combined = combine_rollouts(list(parts.values()))
    rows = [recorder.rows[k] for k in graph.tasks]
    status = COMPLETE if np.any(combined.fate == "ok") else INCOMPLETE
    return study_result("simulate", status, rows, {}, recorder, engine, dict(rollouts=combined))
