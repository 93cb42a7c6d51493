"""The ``periodic-ocp`` command.

Exit status: 0 when the work converged, 1 when a solve did not converge (the result file is still
written, with its status), 2 for bad usage or bad input (a message naming the field, no traceback).
``solve --out`` is validated before any work (exit 2 at once). If the write still fails after the
solve (the directory removed or made read-only meanwhile, the disk full), the result is saved to a
fallback file with a unique name in the current directory (else the temporary directory), stderr
says where, and the exit status is 2: the output the user asked for does not exist, so a script
must not take the run as a success, and 2 (a fault of the given path) keeps 1 meaning "did not
converge"; the fallback file holds the solve, so nothing is lost.
``--json`` prints exactly one JSON object on stdout; logs and progress go to stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import sys
import sysconfig
import traceback
import warnings
from pathlib import Path

from .baselines.lmdp import solve_lmdp
from .compare import RingNotConverged, compare
from .compare_report import write_report
from .compiled import cancel_compiles
from .errors import InputError, PeriodicOCPError
from .jsonout import finite_json
from .loading import UncheckedResultWarning, check_result_source, load, load_with_source, problem_for_result
from .plotting import save_result_figures
from .policy import POLICIES
from .recipe import solve_recipe
from .result import RingResult, check_out_path, save_with_fallback
from .simulate import simulate_result
from .period_search import CRITERIA as PERIOD_CRITERIA
from .period_search import free_period, require_runtime_step
from .period_search import validate_bounds as validate_period_bounds
from .solver import resolve_options, solve
from .validation import validate_seed

EXIT_OK, EXIT_NOT_CONVERGED, EXIT_BAD_INPUT = 0, 1, 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports an interrupted command


# Python's spellings of the JSON constants: a factory's flag given as declare=False must not
# arrive as the string "False", which is true
PYTHON_CONSTANTS = {"True": True, "False": False, "None": None}


def _param(text: str):
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"--param must be NAME=VALUE, got {text!r}")
    if value in PYTHON_CONSTANTS:
        return key, PYTHON_CONSTANTS[value]
    try:  # JSON: numbers, true/false (refused where a number is due: validation.finite_float), ...
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def _period(text: str):
    """``--period``: a number, or ``free`` (the period chosen by :mod:`periodic_ocp.period_search`)."""
    if text == "free":
        return "free"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--period must be a number or 'free', got {text!r}") from None


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="periodic-ocp", description=(
        "Optimal limit-cycle control as Gaussian inference on a ring (Tassa, Erez and Todorov)."))
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("solve", help="find the limit cycle, covariance and feedback gains")
    s.add_argument("problem", help="problem name (e.g. oscillator) or path/to/problem.py[:factory]")
    s.add_argument("--N", type=int, default=None, help="ring size (default: the problem's)")
    s.add_argument("--period", type=_period, default=None,
                   help="period T (default: the problem's), or 'free': the period in --period-bounds "
                        "that minimises the closed-loop average cost rate (at most 15 ring solves)")
    s.add_argument("--period-bounds", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="with --period free: the search interval, 0 < LO < HI (default: half and "
                        "twice the problem's period)")
    s.add_argument("--period-criterion", choices=tuple(PERIOD_CRITERIA), default=None,
                   help="with --period free: what the period minimises, closed-loop (the default: the "
                        "closed loop's average cost rate, simulated) or mean-cycle (the mean cycle's "
                        "rate l / T, no simulation)")
    s.add_argument("--seed", type=int, default=0, help="seed of the initial guess (default 0)")
    s.add_argument("--backend", choices=("newton", "ipopt"), default=None, help="default newton")
    s.add_argument("--hessian", choices=("exact", "gauss-newton"), default=None, help="default exact")
    s.add_argument("--singular-noise", choices=("floor", "exact"), default=None, help="default floor")
    s.add_argument("--noise-floor", type=float, default=None)
    s.add_argument("--max-iter", type=int, default=None)
    s.add_argument("--continuation", choices=("auto", "period", "floor", "both", "none"), default=None,
                   help="default auto: the plain solve first from a given start, the period continuation at once "
                        "from the generator's")
    s.add_argument("--compile", nargs="?", const="on", choices=("off", "on", "background"), default=None,
                   help="generate and compile C, cached on disk: background (the default) starts at once in "
                        "CasADi's virtual machine and switches to each library as it lands; on waits for "
                        "them; off never compiles (--compile alone: on)")
    s.add_argument("--threads", type=int, default=None,
                   help="threads for the edge Hessians (default 0: one per core when compiled)")
    s.add_argument("--no-recipe", action="store_true",
                   help="one solve with the options, even if the problem declares a staged recipe "
                        "(by default its stages run in turn and the options apply to the last)")
    s.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable)")
    s.add_argument("--out", default=None, help="result file (.npz) to write (checked before the solve)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    s.add_argument("-v", "--verbose", action="store_true", help="iteration table on stderr")

    m = sub.add_parser("simulate", help="closed-loop rollouts of a result's feedback policy")
    m.add_argument("file", type=Path)
    m.add_argument("--policy", choices=POLICIES, default="nearest",
                   help="the feedback policy (default nearest); receding re-plans a finite horizon "
                        "ending in the ring's cost-to-go at every step (needs Crocoddyl)")
    m.add_argument("--horizon", type=int, default=None, metavar="STEPS",
                   help="with --policy receding: the steps each plan looks ahead (default 20)")
    m.add_argument("--plan-iterations", type=int, default=None, metavar="K",
                   help="with --policy receding: FDDP iterations per plan (default 3)")
    m.add_argument("--gains", choices=("default", "ring", "chain", "riccati"), default="default")
    m.add_argument("--steps", type=int, default=20000)
    m.add_argument("--rollouts", type=int, default=20)
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--burn-in", type=int, default=None, help="steps left out of the average (default N)")
    m.add_argument("--integrator", choices=("euler", "rk4"), default="euler")
    m.add_argument("--substeps", type=int, default=1, help="sub-steps per control step (e.g. 4 with rk4)")
    m.add_argument("--states", type=Path, default=None, metavar="PATH.npy",
                   help="write the recorded states, (K, rollouts, n) with K = steps // record-every + 1, "
                        "to this .npy file as the run goes, chunk by chunk (memory: one chunk; the "
                        "disk's free space is checked first). Default: no states, only the statistics")
    m.add_argument("--record-every", type=int, default=None, metavar="K",
                   help="with --states: record every K-th state (default 1)")
    m.add_argument("--neighbourhood", type=float, default=10.0, metavar="SPREADS",
                   help="a rollout farther than this many marginal spreads from every node of the ring "
                        "for --neighbourhood-steps consecutive steps has diverged (default 10; 0: not "
                        "watched, only numerical blow-ups count)")
    m.add_argument("--neighbourhood-steps", type=int, default=None, metavar="STEPS",
                   help="see --neighbourhood (default the ring's N, one period)")
    m.add_argument("--json", action="store_true")
    m.add_argument("--progress", action="store_true", help="progress bar on stderr")
    m.add_argument("--problem", type=Path, default=None, metavar="PATH",
                   help="the problem file that a result of a file problem was solved with (checked "
                        "against the SHA-256 the result records); results of registered problems need none")

    g = sub.add_parser("lmdp", help="grid LMDP baseline of a 2-D problem (paper Fig. 2a-d)")
    g.add_argument("problem")
    g.add_argument("--grid", type=int, default=201)
    g.add_argument("--dt", type=float, default=0.05)
    g.add_argument("--bounds", type=float, nargs=2, default=(-4.0, 4.0), metavar=("LO", "HI"))
    g.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    g.add_argument("--json", action="store_true")

    _add_compare(sub)

    f = sub.add_parser("plot", help="write a result's figures as PNG files")
    f.add_argument("file", type=Path)
    f.add_argument("--out-dir", type=Path, default=None, help="default: next to the file")
    f.add_argument("--problem", type=Path, default=None, metavar="PATH",
                   help="as for simulate: the problem file of a result of a file problem")
    f.add_argument("--json", action="store_true")
    return p


def _add_compare(sub) -> None:
    """The ``compare`` subcommand; its settings default to None: unset ones come from the plan."""
    c = sub.add_parser("compare", help="the ring against long-horizon DDP, attached-ends DDP and "
                                       "periodic direct transcription: a markdown report, figures, JSON")
    c.add_argument("problem")
    c.add_argument("--methods", default="ring,ddp,attached,transcription",
                   help="comma-separated: ring, ddp, attached, transcription (default: all)")
    c.add_argument("--periods", type=int, default=None, help="K, periods of the long horizon (default 5)")
    c.add_argument("--N", type=int, default=None)
    c.add_argument("--period", type=float, default=None)
    c.add_argument("--seed", type=int, default=None, help="default 0")
    c.add_argument("--ddp-hessian", choices=("exact", "gauss-newton"), default=None,
                   help="DDP backward pass: exact (with the dynamics' second derivatives, default) "
                        "or gauss-newton (Crocoddyl's own)")
    c.add_argument("--warm-start", action="store_true", default=None,
                   help="start DDP from the ring's cycle and controls instead of a rollout of zero "
                        "controls (default: as the problem's plan says, else off)")
    c.add_argument("--ddp-starts", default=None,
                   help="long-horizon starts: on-cycle, far (comma-separated; default both)")
    c.add_argument("--ddp-iterations", type=int, default=None, help="DDP iteration budget per run (default 2000)")
    c.add_argument("--compile", action="store_true", default=None,
                   help="compile the DDP model's Functions to C (cached)")
    c.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE")
    c.add_argument("--out", type=Path, default=Path("compare"), help="report directory (default ./compare)")
    c.add_argument("--json", action="store_true")


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if getattr(args, "verbose", False) else logging.WARNING,
                        format="%(message)s", stream=sys.stderr)
    logging.getLogger("periodic_ocp.codegen").setLevel(logging.INFO)  # one-time compiles: progress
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
    except KeyboardInterrupt:
        cancel_compiles()  # background compilers would otherwise hold the exit until they finish
        print(f"periodic-ocp {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _emit(args, payload: dict, text: str):
    if args.json:
        print(json.dumps(finite_json(payload), allow_nan=False))
    else:
        print(text)


def _load(spec, params, loader=load):
    """``loader(spec, **params)``: the problem and its plan (and source) for a problem name or
    file; an error in the problem's own code is bad input (:func:`_user_code_error`)."""
    try:
        return loader(spec, **params)
    except PeriodicOCPError:
        raise
    except TypeError as exc:
        if "make_problem" in str(exc) or "unexpected keyword" in str(exc):
            raise InputError("param", str(exc)) from None
        raise _user_code_error(exc, params) from None
    except Exception as exc:  # noqa: BLE001 -- the user's module or factory: any error it raises
        raise _user_code_error(exc, params) from None


_LIBRARY_DIRS = tuple(str(Path(d).resolve()) + os.sep for d in {
    Path(__file__).resolve().parent, *(sysconfig.get_paths()[k] for k in ("stdlib", "purelib", "platlib"))})


def _library_file(filename: str) -> bool:
    """True for a file of periodic_ocp, the standard library, installed packages or the import
    machinery: not the user's code."""
    return filename.startswith("<frozen") or str(Path(filename).resolve()).startswith(_LIBRARY_DIRS)


def _user_code_error(exc: BaseException, params: dict) -> InputError:
    """An error raised while running a problem module or its factory, as bad input naming the file
    and line where it was raised (the innermost frame outside periodic_ocp; for a SyntaxError, the
    line that does not parse). Labelled ``param`` when parameters were given (a factory refusing
    their values), else ``problem``."""
    if isinstance(exc, SyntaxError):
        where, exc = f"{exc.filename}, line {exc.lineno}", SyntaxError(exc.msg)
    else:
        frames = traceback.extract_tb(exc.__traceback__)
        own = [f for f in frames if not _library_file(f.filename)]
        frame = (own or frames)[-1] if frames else None
        where = f"{frame.filename}, line {frame.lineno}, in {frame.name}" if frame else "unknown place"
    field = "param" if params else "problem"
    return InputError(field, f"{where}: {exc.__class__.__name__}: {exc}; fix the problem's code"
                             + (" or the --param values" if params else ""))


def _portable_spec(spec: str, source: dict) -> str:
    """A problem file path made absolute (keeping any ``:factory``), so that the result names the
    file wherever it is read; names are kept as they are."""
    if source["kind"] == "name":
        return spec
    return source["path"] + (":" + source["factory"] if ".py:" in str(spec) else "")


def _solve_overrides(args) -> dict:
    """The options the user set: the plan's options fill in the rest."""
    overrides = {k: v for k, v in (("backend", args.backend), ("hessian", args.hessian),
                                   ("singular_noise", args.singular_noise)) if v is not None}
    if args.noise_floor is not None:
        overrides["noise_floor"] = args.noise_floor
    if args.max_iter is not None:
        overrides["max_iter"] = args.max_iter
    if args.continuation is not None:
        overrides["continuation"] = args.continuation
    return overrides


def _every_stage_overrides(args) -> dict:
    """The options the user set that apply to every stage of a recipe: how its Functions are
    evaluated (compiled or not, threads) is the user's machine's choice, not a stage's."""
    overrides = {}
    if args.compile is not None:
        overrides["compile"] = args.compile
    if args.threads is not None:
        overrides["threads"] = args.threads
    return overrides


def _solve(args) -> int:
    validate_seed(args.seed)  # both before any work
    if args.period_bounds is not None and args.period != "free":
        raise InputError("--period-bounds", "applies only with --period free")
    if args.period_criterion is not None and args.period != "free":
        raise InputError("--period-criterion", "applies only with --period free")
    if args.period == "free" and args.period_bounds is not None:
        validate_period_bounds(args.period_bounds, field="--period-bounds")
    if args.out is not None:
        args.out = check_out_path(args.out, "--out")
    problem, plan, source = _load(args.problem, dict(args.param), load_with_source)
    overrides = _solve_overrides(args)
    stages = None
    search = None
    if args.period == "free":
        result, search = _free_period(args, problem, plan, overrides)
    elif plan.recipe and not args.no_recipe:
        plan.check_for(problem)
        log = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.json else None
        result, reports = solve_recipe(problem, plan, N=args.N, period=args.period, seed=args.seed,
                                       final_options=overrides, every_stage=_every_stage_overrides(args),
                                       log=log)
        stages = [st.to_dict() for st in reports]
    else:
        result = solve(problem, args.N, args.period, seed=args.seed,
                       options={**overrides, **_every_stage_overrides(args)}, plan=plan)
    result = dataclasses.replace(result, problem_spec=_portable_spec(args.problem, source),
                                 problem_source=source)
    summary = result.summary()
    search_line = ""
    if search is not None:
        summary["period_search"] = search.to_dict()
        search_line = (f"  free period: T = {search.period:.6g} of {len(search.evaluations)} ring solves in "
                       f"[{search.bounds[0]:g}, {search.bounds[1]:g}]"
                       + ("" if search.found else f" -- NO period had a finite criterion ({search.criterion}): "
                                                  "not a solution")
                       + "\n")
    recipe_line = ""
    if stages is not None:
        summary["recipe"] = [{k: v for k, v in st.items() if k != "means"} for st in stages]
        # the figures above are the last stage's: a budget is the recipe's
        totals = {k: sum(st[k] for st in stages) for k in ("iterations", "solve_s", "build_s", "compile_s")}
        summary["recipe_total"] = dict(stages=len(stages), **totals)
        recipe_line = (f"  recipe: {totals['iterations']} iterations over {len(stages)} stages, solve "
                       f"{totals['solve_s']:.1f} s, builds {totals['build_s']:.1f} s (compile "
                       f"{totals['compile_s']:.1f} s); the last stage's below\n")
    written, out_error = (None, None) if args.out is None else save_with_fallback(result, args.out)
    if written is not None:
        summary["out"] = str(written)
    if out_error is not None:
        summary["out_error"] = f"could not write {args.out}: {out_error}"
        print(f"periodic-ocp solve: error: --out: could not write {args.out} after the solve ({out_error}); "
              f"the result is saved in {written} instead", file=sys.stderr)
    text = (f"{result.status.value}: {result.message}\n" + recipe_line + search_line +
            f"  iterations {result.iterations}, solve {result.solve_seconds * 1e3:.1f} ms, "
            f"build {result.build_seconds * 1e3:.1f} ms (compile {result.compile_seconds * 1e3:.1f} ms), "
            f"posterior {result.posterior_seconds * 1e3:.1f} ms\n"
            f"  cost {result.cost:.10g}, mean-cycle cost rate {result.cost_rate:.6g}, "
            f"Hessian {result.hessian_shape[0]}x{result.hessian_shape[1]} with {result.hessian_nnz} nonzeros"
            + (f"\n  wrote {written}" if written is not None else ""))
    _emit(args, summary, text)
    if out_error is not None:
        return EXIT_BAD_INPUT
    if search is not None and not search.found:
        return EXIT_NOT_CONVERGED
    return EXIT_OK if result.converged else EXIT_NOT_CONVERGED


def _free_period(args, problem, plan, overrides):
    """``solve --period free``: the search, its record attached to the best period's result."""
    if plan.recipe and not args.no_recipe:
        raise InputError("--period", f"free: {args.problem} is solved by a staged recipe, whose stages and "
                                     "compiled libraries belong to its period; give a period, or pass "
                                     "--no-recipe to search over plain solves")
    options = resolve_options({**overrides, **_every_stage_overrides(args)}, plan)
    require_runtime_step(problem, options, field="--period")  # named for the flag, before the search
    log = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.json else None
    search = free_period(problem, args.period_bounds, N=args.N, seed=args.seed, options=options, log=log,
                         criterion=args.period_criterion or "closed-loop")
    return search.result, search


def _result_problem(result: RingResult, problem_path, command: str = "simulate"):
    """The problem of a result, rebuilt by registered name, or from the file the user named, and
    checked against the result's fingerprint; a result too old to have one is used with a
    one-line warning on stderr."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UncheckedResultWarning)
            problem = problem_for_result(result, problem_path)
        for w in caught:
            if issubclass(w.category, UncheckedResultWarning):
                print(f"periodic-ocp {command}: warning: {w.message}", file=sys.stderr)
            else:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return problem
    except PeriodicOCPError:
        raise
    except Exception as exc:  # noqa: BLE001 -- the problem's own code, as in _load
        raise _user_code_error(exc, dict(result.problem_params)) from None


def _simulate(args) -> int:
    if args.states is not None:  # the states file's target, before any work
        if args.states.suffix != ".npy":
            raise InputError("--states", f"must be a file path ending in .npy, got {str(args.states)!r}")
        args.states = check_out_path(args.states, "--states")
    elif args.record_every is not None:
        raise InputError("--record-every", "only applies with --states (without it no states are kept)")
    record_every = 1 if args.record_every is None else args.record_every
    result = RingResult.load(args.file)
    check_result_source(result, args.problem)  # refuse before any other work
    if not result.converged:
        raise InputError("file", f"{args.file} holds an unconverged solve (status {result.status.value}): "
                                 "no feedback law to simulate; re-solve first")
    if not (math.isfinite(args.neighbourhood) and args.neighbourhood >= 0):
        raise InputError("--neighbourhood", f"must be a finite number of spreads >= 0 (0: not watched), "
                                            f"got {args.neighbourhood!r}")
    if args.neighbourhood_steps is not None and args.neighbourhood_steps < 1:
        raise InputError("--neighbourhood-steps", f"must be an integer >= 1, got {args.neighbourhood_steps}")
    if args.neighbourhood == 0 and args.neighbourhood_steps is not None:
        raise InputError("--neighbourhood-steps", "was given with --neighbourhood 0 (not watched); drop one")
    for flag, value in (("--horizon", args.horizon), ("--plan-iterations", args.plan_iterations)):
        if value is not None and value < 1:
            raise InputError(flag, f"must be an integer >= 1, got {value}")
    options = {k: v for k, v in (("horizon", args.horizon), ("iterations", args.plan_iterations)) if v is not None}
    if options and args.policy != "receding":
        flag = "--horizon" if args.horizon is not None else "--plan-iterations"
        raise InputError(flag, f"only applies with --policy receding (the {args.policy} policy does not plan)")
    problem = _result_problem(result, args.problem)
    roll = simulate_result(result, problem, args.policy, steps=args.steps, rollouts=args.rollouts,
                           seed=args.seed, gains=args.gains, burn_in=args.burn_in, progress=args.progress,
                           integrator=args.integrator, substeps=args.substeps, record_every=record_every,
                           states_path=args.states, neighbourhood=args.neighbourhood or None,
                           neighbourhood_steps=args.neighbourhood_steps, policy_options=options)
    summary = roll.summary()
    summary.pop("h")
    summary.update(gains=args.gains, integrator=args.integrator, substeps=args.substeps,
                   neighbourhood=args.neighbourhood or None,
                   neighbourhood_steps=(args.neighbourhood_steps or result.N) if args.neighbourhood else None)
    text = (f"{args.policy} policy ({args.gains} gains), {roll.rollouts} rollouts x {roll.steps} steps: "
            f"average cost rate {roll.cost_rate:.5g} +- {roll.cost_rate_stderr:.2g}"
            + (f" ({int(roll.fallen.sum())} fallen, {int(roll.diverged.sum())} diverged)" if roll.fallen.any()
               else f" ({int(roll.diverged.sum())} diverged)"))
    for name, rate in roll.rotation_rate.items():
        turn = problem.winding[name]
        text += f"\n  {name} winds at {rate:.5g} per unit time ({rate / turn:.5g} turns)"
    if roll.diverged.any():
        how = summary["diverged_why"]
        words = {"state": "by a numerical blow-up of the state", "control": "by a blow-up of the control",
                 "neighbourhood": f"by leaving the ring's neighbourhood (farther than {args.neighbourhood:g} "
                                  f"marginal spreads for {args.neighbourhood_steps or result.N} steps)"}
        text += "\n  diverged: " + "; ".join(f"{how[w]} {words[w]}" for w in words if how[w])
    if roll.states_path is not None:
        shape = list(roll.states.shape)
        summary.update(states=roll.states_path, states_shape=shape, record_every=record_every)
        text += (f"\n  states {' x '.join(map(str, shape))} (record_every {record_every}) written to "
                 f"{roll.states_path}")
    if roll.fallen.any():
        when = roll.fate_stride[roll.fallen]
        text += (f"\n  {int(roll.fallen.sum())} of {roll.rollouts} rollouts fell (the problem's fall test) "
                 f"after {when.min():.3g} to {when.max():.3g} periods")
    lost = roll.fate != "ok"  # fallen or diverged: no rollout is left to average
    if lost.all():
        what = "diverged" if roll.diverged.all() else "fell or diverged"
        text += f"\n  every rollout {what}: no average cost rate (exit status 1)"
    _emit(args, summary, text)
    return EXIT_NOT_CONVERGED if lost.all() else EXIT_OK


def _lmdp(args) -> int:
    problem, _ = _load(args.problem, dict(args.param))
    res = solve_lmdp(problem, grid=args.grid, bounds=tuple(args.bounds), dt=args.dt)
    summary = res.to_dict()
    text = (f"grid {res.grid}x{res.grid}, dt {res.dt:g}: optimal average cost rate {res.cost_rate:.6g} "
            f"(eigenvalue {res.eigenvalue:.10g}); eigensolve {res.eig_seconds:.2f} s, "
            f"build {res.build_seconds:.2f} s, {res.nnz} nonzeros")
    _emit(args, summary, text)
    return EXIT_OK


def _plot(args) -> int:
    result = RingResult.load(args.file)
    # the figures need no problem; a result of a file problem is still refused unless its file
    # is named and matches, as for every command that reads a result
    check_result_source(result, args.problem)
    out_dir = args.out_dir or args.file.parent
    paths = save_result_figures(result, out_dir, prefix=args.file.stem)
    _emit(args, {"figures": [str(p) for p in paths]}, "\n".join(f"wrote {p}" for p in paths))
    return EXIT_OK


_COMPARE_FLAGS = (("periods", "periods"), ("N", "N"), ("period", "period"), ("seed", "seed"),
                  ("ddp_hessian", "ddp_hessian"), ("warm_start", "warm_start"),
                  ("ddp_iterations", "ddp_max_iter"), ("compile", "compile"), ("ddp_starts", "ddp_starts"))


def _compare(args) -> int:
    problem, plan = _load(args.problem, dict(args.param))
    # only the flags the user gave: the problem's plan, then compare()'s defaults, fill in the rest
    given = {setting: getattr(args, flag) for flag, setting in _COMPARE_FLAGS if getattr(args, flag) is not None}
    try:
        cmp = compare(problem, args.methods, plan=plan, **given,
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
