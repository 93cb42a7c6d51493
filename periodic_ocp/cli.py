"""The ``periodic-ocp`` command.

Exit status: 0 when the work converged, 1 when a solve did not converge (the result file is still
written, with its status), 2 for bad usage or bad input (a message naming the field, no traceback).
``--json`` prints exactly one JSON object on stdout; logs and progress go to stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import logging
import sys
from pathlib import Path

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2


def _param(text: str):
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"--param must be NAME=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="periodic-ocp", description=(
        "Optimal limit-cycle control as Gaussian inference on a ring (Tassa, Erez and Todorov)."))
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("solve", help="find the limit cycle, covariance and feedback gains")
    s.add_argument("problem", help="problem name (e.g. oscillator) or path/to/problem.py[:factory]")
    s.add_argument("--N", type=int, default=None, help="ring size (default: the problem's)")
    s.add_argument("--period", type=float, default=None, help="period T (default: the problem's)")
    s.add_argument("--seed", type=int, default=0, help="seed of the initial guess (default 0)")
    s.add_argument("--backend", choices=("newton", "ipopt"), default=None, help="default newton")
    s.add_argument("--hessian", choices=("exact", "gauss-newton"), default=None, help="default exact")
    s.add_argument("--singular-noise", choices=("floor", "exact"), default=None, help="default floor")
    s.add_argument("--noise-floor", type=float, default=None)
    s.add_argument("--max-iter", type=int, default=None)
    s.add_argument("--continuation", choices=("period", "floor", "both", "none"), default=None)
    s.add_argument("--compile", action="store_true", help="generate and compile C (cached on disk)")
    s.add_argument("--threads", type=int, default=None,
                   help="threads for the edge Hessians (default 0: one per core when compiled)")
    s.add_argument("--no-recipe", action="store_true",
                   help="one solve with the options, even if the problem declares a staged recipe "
                        "(by default its stages run in turn and the options apply to the last)")
    s.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable)")
    s.add_argument("--out", type=Path, default=None, help="result file (.npz) to write")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("-v", "--verbose", action="store_true", help="iteration table on stderr")

    m = sub.add_parser("simulate", help="closed-loop rollouts of a result's feedback policy")
    m.add_argument("file", type=Path)
    m.add_argument("--policy", choices=("nearest", "nearest-mahalanobis", "mixture", "clock"), default="nearest")
    m.add_argument("--gains", choices=("default", "ring", "chain", "riccati"), default="default")
    m.add_argument("--steps", type=int, default=20000)
    m.add_argument("--rollouts", type=int, default=20)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--burn-in", type=int, default=None, help="steps left out of the average (default N)")
    m.add_argument("--integrator", choices=("euler", "rk4"), default="euler")
    m.add_argument("--substeps", type=int, default=1, help="sub-steps per control step (e.g. 4 with rk4)")
    m.add_argument("--json", action="store_true")
    m.add_argument("--progress", action="store_true", help="progress bar on stderr")

    g = sub.add_parser("lmdp", help="grid LMDP baseline of a 2-D problem (paper Fig. 2a-d)")
    g.add_argument("problem")
    g.add_argument("--grid", type=int, default=201)
    g.add_argument("--dt", type=float, default=0.05)
    g.add_argument("--bounds", type=float, nargs=2, default=(-4.0, 4.0), metavar=("LO", "HI"))
    g.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    g.add_argument("--json", action="store_true")

    c = sub.add_parser("compare", help="the ring against long-horizon DDP, attached-ends DDP and "
                                       "periodic direct transcription: a markdown report, figures, JSON")
    c.add_argument("problem")
    c.add_argument("--methods", default="ring,ddp,attached,transcription",
                   help="comma-separated: ring, ddp, attached, transcription (default: all)")
    c.add_argument("--periods", type=int, default=5, help="K, periods of the long horizon (default 5)")
    c.add_argument("--N", type=int, default=None)
    c.add_argument("--period", type=float, default=None)
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--ddp-hessian", choices=("exact", "gauss-newton"), default="exact",
                   help="DDP backward pass: exact (with the dynamics' second derivatives, default) "
                        "or gauss-newton (Crocoddyl's own)")
    c.add_argument("--warm-start", action="store_true",
                   help="start DDP from the ring's cycle and controls instead of a rollout of zero controls")
    c.add_argument("--ddp-starts", default="on-cycle,far",
                   help="long-horizon starts: on-cycle, far (comma-separated; default both)")
    c.add_argument("--ddp-iterations", type=int, default=2000, help="DDP iteration budget per run (default 2000)")
    c.add_argument("--compile", action="store_true", help="compile the DDP model's Functions to C (cached)")
    c.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    c.add_argument("--out", type=Path, default=Path("compare"), help="report directory (default ./compare)")
    c.add_argument("--json", action="store_true")

    f = sub.add_parser("plot", help="write a result's figures as PNG files")
    f.add_argument("file", type=Path)
    f.add_argument("--out-dir", type=Path, default=None, help="default: next to the file")
    f.add_argument("--json", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(message)s", stream=sys.stderr)
    logging.getLogger("periodic_ocp.codegen").setLevel(logging.INFO)  # one-time compiles: progress
    from .errors import PeriodicOCPError
    try:
        return {"solve": _solve, "simulate": _simulate, "lmdp": _lmdp, "plot": _plot,
                "compare": _compare}[args.command](args)
    except PeriodicOCPError as exc:
        print(f"periodic-ocp {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except TypeError as exc:  # a problem factory called with a parameter it does not take
        if "make_problem" in str(exc) or "unexpected keyword" in str(exc):
            print(f"periodic-ocp {args.command}: error: param: {exc}", file=sys.stderr)
            return EXIT_BAD_INPUT
        raise


def _finite_json(value):
    """``value`` with every non-finite float replaced by None: strict JSON has no NaN or
    Infinity (an average cost rate is inf when every rollout diverged)."""
    import numpy as np
    if isinstance(value, np.ndarray):
        return _finite_json(value.tolist())
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_json(v) for v in value]
    return value


def _emit(args, payload: dict, text: str):
    if args.json:
        print(json.dumps(_finite_json(payload), allow_nan=False))
    else:
        print(text)


def _load(spec, params):
    from .problem import load_problem
    try:
        return load_problem(spec, **params)
    except ValueError as exc:
        from .errors import InputError, PeriodicOCPError
        if isinstance(exc, PeriodicOCPError):
            raise
        raise InputError("param", str(exc)) from None


def _portable_spec(spec: str) -> str:
    """A problem file path made absolute (keeping any ``:factory``), so that ``simulate`` finds
    the problem again from another working directory; names are kept as they are."""
    from .problem import _looks_like_path
    if not _looks_like_path(spec):
        return spec
    path, sep, factory = spec.partition(".py:")
    resolved = str(Path(path + (".py" if sep else "")).resolve())
    return resolved + (":" + factory if sep else "")


def _solve(args) -> int:
    from .solver import solve

    problem = _load(args.problem, dict(args.param))
    # only what the user set: the problem's solver_defaults fill in the rest
    overrides = {k: v for k, v in (("backend", args.backend), ("hessian", args.hessian),
                                   ("singular_noise", args.singular_noise)) if v is not None}
    if args.noise_floor is not None:
        overrides["noise_floor"] = args.noise_floor
    if args.max_iter is not None:
        overrides["max_iter"] = args.max_iter
    if args.continuation is not None:
        overrides["continuation"] = args.continuation
    if args.compile:
        overrides["compile"] = True
    if args.threads is not None:
        overrides["threads"] = args.threads
    stages = None
    if problem.solver_recipe and not args.no_recipe:
        from .solver import solve_recipe
        log = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.json else None
        result, stages = solve_recipe(problem, N=args.N, period=args.period, seed=args.seed,
                                      final_options=overrides, log=log)
    else:
        result = solve(problem, args.N, args.period, seed=args.seed, options=overrides)
    result = dataclasses.replace(result, problem_spec=_portable_spec(args.problem))
    summary = result.summary()
    recipe_line = ""
    if stages is not None:
        summary["recipe"] = [{k: v for k, v in st.items() if k != "means"} for st in stages]
        # the figures above are the last stage's: a budget is the recipe's
        totals = {k: sum(st[k] for st in stages) for k in ("iterations", "solve_s", "build_s", "compile_s")}
        summary["recipe_total"] = dict(stages=len(stages), **totals)
        recipe_line = (f"  recipe: {totals['iterations']} iterations over {len(stages)} stages, solve "
                       f"{totals['solve_s']:.1f} s, builds {totals['build_s']:.1f} s (compile "
                       f"{totals['compile_s']:.1f} s); the last stage's below\n")
    if args.out is not None:
        summary["out"] = str(result.save(args.out))
    text = (f"{result.status.value}: {result.message}\n" + recipe_line +
            f"  iterations {result.iterations}, solve {result.solve_seconds * 1e3:.1f} ms, "
            f"build {result.build_seconds * 1e3:.1f} ms (compile {result.compile_seconds * 1e3:.1f} ms), "
            f"posterior {result.posterior_seconds * 1e3:.1f} ms\n"
            f"  cost {result.cost:.10g}, mean-cycle cost rate {result.cost_rate:.6g}, "
            f"Hessian {result.hessian_shape[0]}x{result.hessian_shape[1]} with {result.hessian_nnz} nonzeros"
            + (f"\n  wrote {args.out}" if args.out is not None else ""))
    _emit(args, summary, text)
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


def _simulate(args) -> int:
    from .errors import InputError
    from .result import RingResult
    from .simulate import simulate_result

    result = RingResult.load(args.file)
    if not result.converged:
        raise InputError("file", f"{args.file} holds an unconverged solve (status {result.status.value}): "
                                 "no feedback law to simulate; re-solve first")
    problem = _load(result.problem_spec or result.problem_name, result.problem_params)
    if result.runtime_params:  # the values it was solved at (its params may not record them)
        problem = problem.with_runtime_params(**result.runtime_params)
    roll = simulate_result(result, problem, args.policy, steps=args.steps, rollouts=args.rollouts,
                           seed=args.seed, gains=args.gains, burn_in=args.burn_in, progress=args.progress,
                           integrator=args.integrator, substeps=args.substeps)
    summary = roll.summary()
    summary.pop("h")
    summary.update(gains=args.gains, integrator=args.integrator, substeps=args.substeps)
    text = (f"{args.policy} policy ({args.gains} gains), {roll.rollouts} rollouts x {roll.steps} steps: "
            f"average cost rate {roll.cost_rate:.5g} +- {roll.cost_rate_stderr:.2g}"
            f" ({int(roll.diverged.sum())} diverged)")
    if roll.diverged.all():
        text += "\n  every rollout diverged: no average cost rate (exit status 1)"
    _emit(args, summary, text)
    return EXIT_NOT_CONVERGED if roll.diverged.all() else EXIT_OK


def _lmdp(args) -> int:
    from .baselines.lmdp import solve_lmdp

    problem = _load(args.problem, dict(args.param))
    res = solve_lmdp(problem, grid=args.grid, bounds=tuple(args.bounds), dt=args.dt)
    summary = res.to_dict()
    text = (f"grid {res.grid}x{res.grid}, dt {res.dt:g}: optimal average cost rate {res.cost_rate:.6g} "
            f"(eigenvalue {res.eigenvalue:.10g}); eigensolve {res.eig_seconds:.2f} s, "
            f"build {res.build_seconds:.2f} s, {res.nnz} nonzeros")
    _emit(args, summary, text)
    return EXIT_OK


def _plot(args) -> int:
    from .plotting import save_result_figures
    from .result import RingResult

    result = RingResult.load(args.file)
    out_dir = args.out_dir or args.file.parent
    paths = save_result_figures(result, out_dir, prefix=args.file.stem)
    _emit(args, {"figures": [str(p) for p in paths]}, "\n".join(f"wrote {p}" for p in paths))
    return EXIT_OK




def _compare(args) -> int:
    from .compare import compare
    from .compare_report import write_report
    from .compare import RingNotConverged
    problem = _load(args.problem, dict(args.param))
    try:
        cmp = compare(problem, args.methods, periods=args.periods, N=args.N, period=args.period, seed=args.seed,
                      ddp_hessian=args.ddp_hessian, warm_start=args.warm_start,
                      ddp_max_iter=args.ddp_iterations, compile=args.compile, ddp_starts=args.ddp_starts,
                      progress=lambda line: print(line, file=sys.stderr, flush=True))
    except RingNotConverged as exc:
        print(f"periodic-ocp compare: {exc}; no report written", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    files = write_report(cmp, args.out)
    failed = [k for k, run in cmp.runs.items() if not run.converged]
    payload = dict(cmp.summary(), files=files, not_converged=failed)
    _emit(args, payload, f"report: {files['report']}" + (f"; not converged: {', '.join(failed)}" if failed else ""))
    return EXIT_NOT_CONVERGED if failed else EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
