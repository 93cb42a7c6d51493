"""``periodic-ocp solve``: a problem solved by the strategy its plan and flags call for
(:func:`periodic_ocp.front.run`), the result written and summarised."""

from __future__ import annotations

import dataclasses
import sys
from typing import Optional

from .common import EXIT_BAD_INPUT, EXIT_NOT_CONVERGED, EXIT_OK, emit, load_problem_spec, portable_spec
from ..errors import InputError
from ..front import Solved, run
from ..problem.loading import load_with_source
from ..results.file_format import check_out_path, save_with_fallback
from ..studies.period_search import validate_bounds as validate_period_bounds
from ..validation import validate_seed


def _given(args, names: tuple) -> dict:
    """The options among ``names`` that the user set on the command line (None: not given)."""
    return {name: getattr(args, name) for name in names if getattr(args, name) is not None}


def _solve_overrides(args) -> dict:
    """The options the user set: the plan's options fill in the rest."""
    return _given(args, ("backend", "hessian", "singular_noise", "noise_floor", "continuation"))


def _every_stage_overrides(args) -> dict:
    """The options the user set that apply to every stage of a recipe: how its Functions are
    evaluated (compiled or not, threads) is the user's machine's choice, not a stage's, and
    ``--max-iter`` is the user's budget for each stage's solver."""
    return _given(args, ("compile", "threads", "max_iter"))


def _check_flags(args) -> None:
    """The flags that need no problem, refused before any work."""
    validate_seed(args.seed)
    if args.period_bounds is not None and args.period != "free":
        raise InputError("--period-bounds", "applies only with --period free")
    if args.period_criterion is not None and args.period != "free":
        raise InputError("--period-criterion", "applies only with --period free")
    if args.period == "free" and args.period_bounds is not None:
        validate_period_bounds(args.period_bounds, field="--period-bounds")
    if args.out is not None:
        args.out = check_out_path(args.out, "--out")


def solve_command(args) -> int:
    _check_flags(args)
    problem, plan, source = load_problem_spec(args.problem, dict(args.param), load_with_source)
    log = (lambda line: print(line, file=sys.stderr, flush=True)) if not args.json else None
    solved = run(problem, plan, N=args.N, period=args.period, seed=args.seed, options=_solve_overrides(args),
                 every_stage=_every_stage_overrides(args), recipe=not args.no_recipe,
                 period_bounds=args.period_bounds, period_criterion=args.period_criterion or "closed-loop",
                 log=log, field="--period")
    result = dataclasses.replace(solved.result, problem_spec=portable_spec(args.problem, source),
                                 problem_source=source)
    summary = result.summary()
    lines = _strategy_lines(solved, summary) + gait_lines(problem, result, summary)
    written, out_error = (None, None) if args.out is None else save_with_fallback(result, args.out)
    if written is not None:
        summary["out"] = str(written)
    if out_error is not None:
        summary["out_error"] = f"could not write {args.out}: {out_error}"
        print(f"periodic-ocp solve: error: --out: could not write {args.out} after the solve ({out_error}); "
              f"the result is saved in {written} instead", file=sys.stderr)
    text = (f"{result.status.value}: {result.message}\n" + lines +
            f"  iterations {result.iterations}, solve {result.solve_seconds * 1e3:.1f} ms, "
            f"build {result.build_seconds * 1e3:.1f} ms (compile {result.compile_seconds * 1e3:.1f} ms), "
            f"posterior {result.posterior_seconds * 1e3:.1f} ms\n"
            f"  cost {result.cost:.10g}, mean-cycle cost rate {result.mean_cycle_rate:.6g}, "
            f"Hessian {result.hessian_shape[0]}x{result.hessian_shape[1]} with {result.hessian_nnz} nonzeros"
            + (f"\n  wrote {written}" if written is not None else
               "\n  no result file written (--out FILE.npz keeps it for simulate and plot)"))
    emit(args, summary, text)
    if out_error is not None:
        return EXIT_BAD_INPUT
    return EXIT_OK if solved.solved else EXIT_NOT_CONVERGED


def _strategy_lines(solved: Solved, summary: dict) -> str:
    """The recipe's or the free period's lines of the text output; their records added to ``summary``."""
    search, text = solved.search, ""
    if solved.stages:
        stages = [st.to_dict() for st in solved.stages]
        summary["recipe"] = [{k: v for k, v in st.items() if k != "means"} for st in stages]
        # the figures of the result are the last stage's: a budget is the recipe's
        totals = {k: sum(st[k] for st in stages) for k in ("iterations", "solve_s", "build_s", "compile_s")}
        summary["recipe_total"] = dict(stages=len(stages), **totals)
        text += (f"  recipe: {totals['iterations']} iterations over {len(stages)} stages, solve "
                 f"{totals['solve_s']:.1f} s, builds {totals['build_s']:.1f} s (compile "
                 f"{totals['compile_s']:.1f} s); the last stage's below\n")
    if search is not None:
        summary["period_search"] = search.to_dict()
        text += (f"  free period: T = {search.period:.6g} of {len(search.evaluations)} ring solves in "
                 f"[{search.bounds[0]:g}, {search.bounds[1]:g}]"
                 + ("" if search.found else f" -- NO period had a finite criterion ({search.criterion}): "
                                            "not a solution")
                 + "\n")
    return text


def gait_lines(problem, result, summary: dict, heading: str = "gait") -> str:
    """A converged cycle's physical measures (``problem.metrics``: a legged robot's) as text
    (:func:`gait_text`, under ``heading``), their record added to ``summary`` as ``gait``;
    nothing for a problem without them or an unconverged result."""
    if problem.metrics is None or not result.converged:
        return ""
    gait = problem.metrics(problem, result.means, result.period)
    summary["gait"] = gait
    return gait_text(gait, problem.runtime_params.get("speed"), heading)


def gait_text(gait: dict, target_speed: Optional[float] = None, heading: str = "gait") -> str:
    """The lines ``solve`` prints of a gait record ``gait`` (:func:`periodic_ocp.legged.metrics.gait_metrics`'s):
    speed against ``target_speed``, the worst loaded slide over the step, the penetration over the
    leg, the peak force in body weights, the airborne share, and per foot its duty factor (the
    share of a stride it carries load) and swing clearance (its highest lift); measures the
    record lacks are left out. It lives here because
    importing the legged package would add some 50 ms to every command's start-up."""
    parts = []
    if "com_speed_mean" in gait:
        parts.append(f"speed {gait['com_speed_mean']:.4g}" + (f" (target {target_speed:g})" if target_speed is not None
                                                               else ""))
    for key, text in (("worst_loaded_slide_over_step", "worst loaded slide {:.2%} of the step"),
                      ("max_penetration_over_leg_length", "penetration {:.2%} of the leg"),
                      ("peak_normal_force_over_weight", "peak force {:.3g} body weights"),
                      ("airborne_fraction", "airborne {:.0%}")):
        if key in gait:
            parts.append(text.format(gait[key]))
    lines = [f"  {heading} (lengths in the model's units: metres for a URDF robot; one ring, one step of a mirror):",
             "    " + ", ".join(parts)]
    if "duty_factor" in gait and "swing_clearance" in gait:
        lines.append("    feet (over a stride: duty factor, the share loaded; swing clearance, the highest lift): "
                     + ", ".join(f"{name} duty {share:.0%}, clearance {gait['swing_clearance'][name]:.3g}"
                                 for name, share in gait["duty_factor"].items()))
    return "\n".join(lines) + "\n"
