"""``periodic-ocp sweep`` and ``periodic-ocp multistart``: studies of many solves, on Dask.

Both write a study directory (``--out``, default ``PROBLEM-sweep`` / ``PROBLEM-multistart``; see
:mod:`periodic_ocp.cluster.store`) with a result file per solve and the table as Parquet and CSV,
and its figure. ``--resume`` completes a stopped study, recomputing no finished task. Exit 0
when every solve converged, 1 when some did not (their rows say so), 2 for bad input (before any
work), 130 when interrupted (the directory then holds every finished task: ``--resume``).
"""

from __future__ import annotations

import sys
from pathlib import Path


from ..cluster.engine import checked_workers
from ..errors import InputError
from ..outputs import check_out_dir
from ..studies.multistart import multistart
from ..studies.study_figures import save_cycles_figure, save_sweep_figure
from ..studies.sweep import sweep
from .common import EXIT_NOT_CONVERGED, EXIT_OK, emit


def _out_dir(args, kind: str) -> Path:
    out = args.out if args.out is not None else Path(f"{Path(args.problem.partition(':')[0]).stem}-{kind}")
    return check_out_dir(out, "--out")


def _split_params(pairs) -> tuple[dict, dict]:
    """``(swept {name: values}, factory {name: value})`` from the ``--param`` flags."""
    swept, factory = {}, {}
    for name, value in pairs:
        target = swept if isinstance(value, list) and value and all(isinstance(v, float) for v in value) else factory
        if name in swept or name in factory:
            raise InputError("--param", f"{name} is given twice")
        target[name] = value
    return swept, factory


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def sweep_command(args) -> int:
    checked_workers(args.workers, args.scheduler)
    out = _out_dir(args, "sweep")
    swept, factory = _split_params(args.param)
    if not swept:
        raise InputError("--param", "give at least one swept runtime parameter, NAME=LO:HI:K or NAME=V1,V2,...")
    study = sweep(args.problem, swept, seeds=args.seeds, chain=args.chain, anchors=args.anchor,
                  factory_params=factory, N=args.N, period=args.period, out=out, resume=args.resume,
                  workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress, log=_log)
    figure = None if args.no_figure else save_sweep_figure(study, out / "sweep.png", chain=args.chain)
    lines = [f"{_point_text(row, swept)}: {row['status']}, {row['iterations']} iterations, cost {row['cost']:.10g}"
             f" ({row['start']})" for row in study.rows]
    return _report(args, study, lines, figure)


def _point_text(row: dict, names) -> str:
    return ", ".join(f"{n}={row[n]:g}" for n in names) + f", seed {row['seed']}"


def multistart_command(args) -> int:
    checked_workers(args.workers, args.scheduler)
    out = _out_dir(args, "multistart")
    _, factory = _split_params(args.param)
    study = multistart(args.problem, args.starts, factory_params=factory, N=args.N, period=args.period,
                       out=out, resume=args.resume, workers=args.workers, scheduler=args.scheduler,
                       progress=not args.no_progress, log=_log)
    figure = None if args.no_figure else save_cycles_figure(study, out / "cycles.png")
    lines = [f"cycle {c['cycle']}: {c['count']} of {len(study.rows)} starts (seeds {c['seeds']}), cost "
             f"{c['cost']:.10g}, rate {c['mean_cycle_rate']:.6g}" + _stability_text(c) for c in study.extra["cycles"]]
    failed = [row["seed"] for row in study.rows if row["cycle"] < 0]
    if failed:
        lines.append(f"not converged: seeds {failed}")
    return _report(args, study, lines, figure)


def _stability_text(cycle: dict) -> str:
    if cycle.get("largest_multiplier") is None:
        return ""
    return f", largest Floquet multiplier {cycle['largest_multiplier']:.4g} ({'stable' if cycle['stable'] else 'unstable'})"


def _report(args, study, lines: list, figure) -> int:
    files = [*study.table, *([str(figure)] if figure else [])]
    lines += [f"{study.computed} tasks computed, {study.reused} found done; {study.engine}, {study.workers} "
              f"worker(s)", *(f"wrote {f}" for f in files)]
    payload = dict(kind=study.kind, status=study.status, directory=str(study.directory), files=files,
                   computed=study.computed, reused=study.reused, engine=study.engine, workers=study.workers,
                   rows=study.rows, **({"cycles": study.extra["cycles"]} if "cycles" in study.extra else {}))
    emit(args, payload, "\n".join(lines))
    return EXIT_OK if study.complete else EXIT_NOT_CONVERGED
