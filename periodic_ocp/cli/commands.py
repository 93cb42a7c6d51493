"""``periodic-ocp lmdp``, ``plot`` and ``compare``: the grid baseline, a result's figures and the
comparison report."""

from __future__ import annotations

import sys

from ..baselines.lmdp import solve_lmdp
from .common import EXIT_NOT_CONVERGED, EXIT_OK, emit, load_problem_spec, result_problem
from ..errors import PeriodicOCPError
from ..outputs import check_out_dir, write_failure
from ..plotting import control_names, result_figure_names, save_result_figures
from ..results.provenance import check_result_source
from ..results.result import RingResult
from ..studies.compare import RingNotConverged, compare
from ..studies.compare_report import REPORT_FILES, write_report


def lmdp_command(args) -> int:
    problem, _ = load_problem_spec(args.problem, dict(args.param))
    res = solve_lmdp(problem, grid=args.grid, bounds=tuple(args.bounds), dt=args.dt)
    summary = res.to_dict()
    text = (f"grid {res.grid}x{res.grid}, dt {res.dt:g}: optimal average cost rate {res.cost_rate:.6g} "
            f"(eigenvalue {res.eigenvalue:.10g}); eigensolve {res.eig_seconds:.2f} s, "
            f"build {res.build_seconds:.2f} s, {res.nnz} nonzeros")
    emit(args, summary, text)
    return EXIT_OK


def plot_command(args) -> int:
    names = result_figure_names(args.file.stem)
    if args.out_dir is not None:  # before any work
        check_out_dir(args.out_dir, "--out-dir", names)
    result = RingResult.load(args.file)
    # a result of a file problem is refused unless its file is named and matches, as for every
    # command that reads a result
    check_result_source(result, args.problem)
    # the default, the file's own directory, once the file is found: a missing file is the error
    out_dir = args.out_dir or check_out_dir(args.file.parent, "--out-dir", names)
    problem = _figures_problem(result, args.problem)
    try:
        paths = _draw(result, problem, out_dir, args.file.stem, gif=not args.no_gif)
    except OSError as exc:
        raise write_failure("--out-dir", exc) from None
    emit(args, {"figures": [str(p) for p in paths]}, "\n".join(f"wrote {p}" for p in paths))
    return EXIT_OK


def _figures_problem(result, problem_path):
    """The result's problem for its figures' names and a robot's drawings, or None (with a
    warning) where it cannot be rebuilt: the generic figures need none."""
    try:
        return result_problem(result, problem_path, command="plot")
    except PeriodicOCPError as exc:
        print(f"periodic-ocp plot: warning: the figures are drawn without the problem ({exc})", file=sys.stderr)
        return None


def _draw(result, problem, out_dir, prefix: str, gif: bool = True) -> list:
    """A legged robot's figures for a problem the legged builder made (its GIF with ``gif``),
    else the generic ones."""
    if problem is not None and problem.metrics is not None:  # gait metrics: perhaps a legged robot
        from ..legged.figures import legged_of, save_legged_figures  # lazy: pinocchio and the legged package
        legged = legged_of(problem)
        if legged is not None:
            return save_legged_figures(legged, result, problem, out_dir, prefix, gif=gif)
    names = None if problem is None else control_names(problem, result.means[0])
    return save_result_figures(result, out_dir, prefix=prefix, names=names)


_COMPARE_FLAGS = (("periods", "periods"), ("N", "N"), ("period", "period"), ("seed", "seed"),
                  ("ddp_hessian", "ddp_hessian"), ("warm_start", "warm_start"),
                  ("ddp_iterations", "ddp_max_iter"), ("compile", "compile"), ("ddp_starts", "ddp_starts"))


def compare_command(args) -> int:
    check_out_dir(args.out, "--out", REPORT_FILES)  # before any solve: a bad place would waste them
    problem, plan = load_problem_spec(args.problem, dict(args.param))
    # only the flags the user gave: the problem's plan, then compare()'s defaults, fill in the rest
    given = {setting: getattr(args, flag) for flag, setting in _COMPARE_FLAGS if getattr(args, flag) is not None}
    try:
        cmp = compare(problem, args.methods, plan=plan, **given,
                      progress=lambda line: print(line, file=sys.stderr, flush=True))
    except RingNotConverged as exc:
        print(f"periodic-ocp compare: {exc}; no report written", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    try:
        files = write_report(cmp, args.out)
    except OSError as exc:
        raise write_failure("--out", exc) from None
    failed = [k for k, run in cmp.runs.items() if not run.converged]
    payload = dict(cmp.summary(), files=files, not_converged=failed)
    emit(args, payload, f"report: {files['report']}" + (f"; not converged: {', '.join(failed)}" if failed else ""))
    return EXIT_NOT_CONVERGED if failed else EXIT_OK
