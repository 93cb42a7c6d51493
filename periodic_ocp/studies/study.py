"""What every study of many solves or rollouts shares: where its problem comes from on a worker,
how its graph is run and recorded, and the object it returns.

A worker builds the problem itself, from its source (:class:`ProblemSource`: a registered name
or a file path, and the factory's parameters), once per process: a problem holds CasADi
expressions that do not pickle, and building it where it runs also finds the compiled
libraries in that machine's cache. A problem made in a notebook, which has no source, goes to the
workers pickled (:class:`ProblemObject`) when it pickles.

:func:`run_graph` runs a study's :class:`~periodic_ocp.cluster.engine.Graph` on an engine with a
progress bar, writing each finished task to the study's directory as it lands and taking the
tasks an earlier run finished from there (``resume``), and :class:`StudyResult` is what a study
returns: its rows (the table), its status, and how many tasks it computed and reused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from ..cluster.engine import Engine, Graph, open_engine
from ..cluster.store import StudyDirectory
from ..errors import InputError
from ..problem.loading import load, problem_source
from ..problem.plan import SolvePlan
from ..problem.problem import Problem
from ..results.provenance import problem_for_result

COMPLETE, INCOMPLETE = "complete", "incomplete"


@dataclasses.dataclass(frozen=True)
class ProblemSource:
    """A problem by name or file (``spec``) and its factory's parameters, built where it is used."""

    spec: str
    params: tuple = ()  # sorted (name, value) pairs: hashable, so a worker builds each once

    def load(self) -> tuple[Problem, SolvePlan]:
        return _built(self.spec, json.dumps(dict(self.params), sort_keys=True))

    def to_dict(self) -> dict:
        return dict(problem=self.spec, factory_params=dict(self.params))


@dataclasses.dataclass(frozen=True)
class ProblemObject:
    """A problem object (with its plan) sent to the workers as it is (pickled)."""

    problem: Problem
    plan: SolvePlan

    def load(self) -> tuple[Problem, SolvePlan]:
        return self.problem, self.plan

    def to_dict(self) -> dict:
        return dict(problem=self.problem.name, factory_params=dict(self.problem.params))


@dataclasses.dataclass(frozen=True)
class ResultProblem:
    """The problem a ring result was solved for, rebuilt where it is used
    (:func:`periodic_ocp.results.provenance.problem_for_result`: by registered name, or from the
    file at ``problem_path``, checked against the result's digest and fingerprint)."""

    spec: str
    params_json: str
    runtime_json: str
    problem_path: Optional[str]
    result: Any = dataclasses.field(compare=False, hash=False, repr=False)

    @classmethod
    def of(cls, result, problem_path=None) -> "ResultProblem":
        text = lambda value: json.dumps(value, sort_keys=True, default=str)  # noqa: E731
        return cls(str(result.problem_spec or result.problem_name), text(dict(result.problem_params)),
                   text(dict(result.runtime_params)), None if problem_path is None else str(problem_path), result)

    def load(self) -> tuple[Problem, SolvePlan]:
        return _for_result(self), SolvePlan()


@functools.lru_cache(maxsize=8)
def _for_result(source: ResultProblem) -> Problem:
    """A result's problem, once per process and problem (its spec, parameters and file)."""
    return problem_for_result(source.result, source.problem_path)


@functools.lru_cache(maxsize=8)
def _built(spec: str, params_json: str) -> tuple[Problem, SolvePlan]:
    """The problem and plan of ``spec``, once per process and parameters."""
    return load(spec, **json.loads(params_json))


def source_of(problem, plan: Optional[SolvePlan], params: Optional[dict], workers, scheduler):
    """The source a study sends to its tasks: ``problem`` a name or path (with the factory's
    ``params``), or a :class:`Problem` (with ``plan``); a Problem that does not pickle cannot go
    to Dask workers (InputError ``problem``)."""
    if isinstance(problem, (str, Path)):
        if plan is not None:
            raise InputError("plan", "goes with a Problem object; a problem given by name uses its module's "
                                     "solve_plan")
        spec = str(problem)
        if problem_source(spec)["kind"] == "file":  # the workers may run elsewhere than here
            path, sep, factory = spec.partition(":")
            spec = str(Path(path).resolve()) + sep + factory
        source = ProblemSource(spec, tuple(sorted((params or {}).items())))
        source.load()  # a bad name, file or parameter fails here, before any work
        return source
    if not isinstance(problem, Problem):
        raise InputError("problem", f"must be a problem name, a path to a problem file or a Problem, "
                                    f"got {type(problem).__name__}")
    if params:
        raise InputError("params", "factory parameters go with a problem given by name or file, not with a Problem")
    source = ProblemObject(problem, plan if plan is not None else SolvePlan())
    if not (workers == 1 and scheduler is None):
        _check_pickles(source)
    return source


def _check_pickles(source: ProblemObject) -> None:
    import cloudpickle  # Dask's own serialiser of task arguments

    try:
        cloudpickle.dumps(source)
    except Exception as exc:  # what Dask would raise at the first task, said before any work
        raise InputError("problem", f"this Problem does not pickle ({type(exc).__name__}: {exc}), so it cannot go to "
                                    "Dask workers: give the problem by name or by the path of its file (the "
                                    "workers build it themselves), or run with workers=1") from None


@dataclasses.dataclass(frozen=True)
class StudyResult:
    """A finished (or stopped) study.

    kind: ``"sweep"``, ``"multistart"`` or ``"simulate"``; status: ``"complete"`` when every
    task succeeded (every point or start converged), else ``"incomplete"`` (the rows say which);
    rows: the table, one dict per task in the graph's order; results: ``{key: RingResult}`` of
    the solves (empty for rollouts); directory: the study's directory, or None (kept in memory);
    table: its Parquet and CSV paths; computed, reused: tasks this run computed and found done;
    engine, workers: what ran it; extra: the kind's own results (a multistart's cycles, a
    simulation's Rollouts)."""

    kind: str
    status: str
    rows: list
    results: dict
    directory: Optional[Path]
    table: tuple
    computed: int
    reused: int
    engine: str
    workers: int
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def complete(self) -> bool:
        return self.status == COMPLETE

    def frame(self):
        """The rows as a pandas DataFrame."""
        import pandas as pd

        return pd.DataFrame(self.rows)


def study_directory(out, settings: dict, resume: bool) -> Optional[StudyDirectory]:
    """The study's directory at ``out`` (checked, not yet created), None without one."""
    return StudyDirectory(out, settings, resume) if out is not None else None


@contextlib.contextmanager
def study_engine(directory: Optional[StudyDirectory], workers, scheduler, log) -> Iterator[Engine]:
    """The study's engine (:func:`periodic_ocp.cluster.engine.open_engine`), and only once it is
    up the directory created: a scheduler that does not answer leaves nothing behind."""
    with open_engine(workers, scheduler, log=log) as engine:
        if directory is not None:
            directory.open()
        yield engine


def study_result(kind: str, status: str, rows: list, results: dict, recorder: "Recorder", engine: Engine,
                 extra: Optional[dict] = None) -> StudyResult:
    """The :class:`StudyResult` of a study recorded by ``recorder`` and run on ``engine``."""
    directory = recorder.directory
    return StudyResult(kind, status, rows, results, directory.path if directory else None,
                       tuple(str(p) for p in directory.table_paths()) if directory else (), recorder.computed,
                       recorder.reused, engine.kind, engine.workers, dict(extra or {}))


class Recorder:
    """A study's records: in its directory when it has one, else in memory only."""

    def __init__(self, directory: Optional[StudyDirectory], save: Callable, load: Callable):
        self.directory, self.save_files, self.load_files = directory, save, load
        self.rows: dict[str, dict] = {}
        self.computed = self.reused = 0

    def known(self, keys) -> dict:
        """The results of the items an earlier run finished (``{key: result}``, in ``keys``'
        order, each loader given those before it), their rows kept."""
        if self.directory is None:
            return {}
        found = {}
        for key in keys:
            if self.directory.done(key):
                self.rows[key] = self.directory.row(key)
                found[key] = self.load_files(self.directory, key, self.rows[key], found)
                self.reused += 1
        return found

    def done(self, key: str, value: Any, row: dict) -> None:
        """A task finished: its files, then its row (the row marks it done)."""
        if self.directory is not None:
            self.save_files(self.directory, key, value)
            self.directory.record(key, row)
        self.rows[key] = row
        self.computed += 1


class Batch(dict):
    """What a task returns for several items of a study at once (``{item key: result}``): each
    recorded as its own task. A study batches items whose results do not depend on the batch (a
    multistart's starts), so that a task is worth its cost of scheduling and transport."""


def run_graph(engine: Engine, graph: Graph, recorder: Recorder, row: Callable[[str, Any], dict],
              label: str, progress: bool = True, stem: Optional[str] = "study",
              order: Optional[Callable[[dict], Any]] = None, items: Optional[list] = None,
              build: Optional[Callable[[dict], Graph]] = None) -> dict:
    """Run a study's tasks on ``engine``: the items an earlier run finished taken from the
    recorder, each new one recorded (its row ``row(key, result)``) as it lands; a tqdm bar over
    the items when ``progress``. The items are the graph's tasks, or ``items`` (keys) whose tasks
    ``build(known)`` makes once the finished ones are known (tasks that return a :class:`Batch`
    of items). Returns ``{item key: result}``. The table ``STEM.parquet`` / ``.csv`` is written
    even when the run stops (Ctrl-C, a task's error), so the directory always shows what was done
    (``stem`` None: no table), its rows in item order or sorted by ``order(row)``."""
    items = list(graph.tasks) if items is None else list(items)
    known = recorder.known(items)
    if build is not None:
        graph = build(known)
    results = dict(known)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(items), initial=len(known), desc=label, unit="task", leave=False)

    def finished(key, value):
        for k, v in (value.items() if isinstance(value, Batch) else ((key, value),)):
            recorder.done(k, v, row(k, v))
            results[k] = v
            if bar is not None:
                bar.update()

    try:
        engine.run(graph, known, finished)
        return {k: results[k] for k in items}
    finally:
        if bar is not None:
            bar.close()
        if recorder.directory is not None and recorder.rows and stem is not None:
            rows = [recorder.rows[k] for k in items if k in recorder.rows]
            recorder.directory.write_table(rows if order is None else sorted(rows, key=order), recorder.computed,
                                           recorder.reused, stem)
