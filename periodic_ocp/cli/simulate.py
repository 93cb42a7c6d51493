"""``periodic-ocp simulate``: closed-loop rollouts of a result's feedback policy."""

from __future__ import annotations

import math
import sys

import numpy as np

from .common import EXIT_NOT_CONVERGED, EXIT_OK, emit, result_problem
from .solve import gait_lines
from ..errors import InputError
from ..results.file_format import check_out_path
from ..results.provenance import check_result_source
from ..results.result import RingResult
from ..simulation.simulate import simulate_result
from ..studies.rollout_batches import simulate_rollouts
from ..validation import validate_seed


def simulate_command(args) -> int:
    validate_seed(args.seed)  # before any work, as solve and compare do
    if args.states is not None:  # the states file's target, before any work
        if args.states.suffix != ".npy":
            raise InputError("--states", f"must be a file path ending in .npy, got {str(args.states)!r}")
        args.states = check_out_path(args.states, "--states")
    elif args.record_every is not None:
        raise InputError("--record-every", "only applies with --states (without it no states are kept)")
    record_every = 1 if args.record_every is None else args.record_every
    result = RingResult.load(args.file)
    check_result_source(result, args.problem)  # refuse before any other work
    search = result.period_search
    if search and search.get("found") is False:  # its ring is the search's last try, not an answer (first: the
        # status of that try, collapsed say, would hide why)
        bounds = search.get("bounds")
        where = (f" in [{bounds[0]:g}, {bounds[1]:g}]" if isinstance(bounds, list) and len(bounds) == 2
                 and all(isinstance(b, (int, float)) for b in bounds) else "")
        raise InputError("file", f"{args.file} holds a free period whose search found no period{where} (no "
                                 f"ring there had a finite {search.get('criterion', 'criterion')}): "
                                 "its ring is no cycle to simulate; search another range (solve --period free "
                                 "--period-bounds LO HI) or solve at a fixed --period")
    if not result.converged:
        raise InputError("file", f"{args.file} holds an unconverged solve (status {result.status.value}): "
                                 "no feedback law to simulate; re-solve first")
    if not (math.isfinite(args.neighbourhood) and args.neighbourhood >= 0):
        raise InputError("--neighbourhood", f"must be a finite number of spreads >= 0 (0: not watched), "
                                            f"got {args.neighbourhood!r}")
    if not (math.isfinite(args.noise_scale) and args.noise_scale >= 0):
        raise InputError("--noise-scale", f"must be a finite number >= 0 (1: the model's noise, 0: none), "
                                          f"got {args.noise_scale!r}")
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
    problem = result_problem(result, args.problem)
    roll, study = _rollouts(args, result, problem, options, record_every)
    summary = roll.summary()
    if study is not None:
        summary.update(study=dict(directory=str(study.directory) if study.directory else None, files=list(study.table),
                                  shards=len(study.rows), computed=study.computed, reused=study.reused,
                                  engine=study.engine, workers=study.workers))
    summary.pop("h")
    summary.update(gains=args.gains, integrator=args.integrator, substeps=args.substeps,
                   neighbourhood=args.neighbourhood or None,
                   neighbourhood_steps=(args.neighbourhood_steps or result.N) if args.neighbourhood else None)
    text = _report(args, result, problem, roll, summary, record_every)
    gait = gait_lines(problem, result, summary, heading="gait of the ring's mean cycle, not of the rollouts")
    emit(args, summary, text + ("\n" + gait.rstrip("\n") if gait else ""))
    return EXIT_NOT_CONVERGED if np.all(roll.fate != "ok") else EXIT_OK


def _rollouts(args, result, problem, options: dict, record_every: int):
    """``(Rollouts, None)`` of one run in this process, or with ``--workers``, ``--scheduler`` or
    ``--out`` ``(Rollouts, StudyResult)`` of the rollouts sharded over workers
    (:func:`periodic_ocp.studies.rollout_batches.simulate_rollouts`: the same numbers)."""
    settings = dict(steps=args.steps, seed=args.seed, gains=args.gains, burn_in=args.burn_in,
                    integrator=args.integrator, substeps=args.substeps, neighbourhood=args.neighbourhood or None,
                    neighbourhood_steps=args.neighbourhood_steps, policy_options=options, noise_scale=args.noise_scale)
    sharded = args.workers is not None or args.scheduler is not None or args.out is not None
    if not sharded:
        if args.resume or args.shard is not None:
            raise InputError("--resume" if args.resume else "--shard", "applies to a sharded simulation: give --out "
                                                                       "DIR (and --workers or --scheduler)")
        return simulate_result(result, problem, args.policy, rollouts=args.rollouts, progress=args.progress,
                               record_every=record_every, states_path=args.states, **settings), None
    if args.states is not None:
        raise InputError("--states", "is not gathered across workers: simulate in one process (no --workers, "
                                     "--scheduler or --out) to write the states")
    study = simulate_rollouts(result, problem, args.policy, rollouts=args.rollouts, shard=args.shard,
                              problem_path=args.problem, out=args.out, resume=args.resume,
                              workers=args.workers, scheduler=args.scheduler, progress=args.progress,
                              log=lambda line: print(line, file=sys.stderr, flush=True), **settings)
    return study.extra["rollouts"], study


def _report(args, result, problem, roll, summary: dict, record_every: int) -> str:
    """The text of a run (and the summary's states and noise entries): the rate, the winding
    rates, how rollouts diverged or fell, the noise in the controls' own units."""
    # the noise sigma S dW enters as B (u dt + ...): per step of h it is a control-channel
    # disturbance of standard deviation S sigma / sqrt(h), in the controls' own units
    control_sd = args.noise_scale * problem.sigma / math.sqrt(result.h)
    summary.update(noise_scale=args.noise_scale, noise_control_sd=control_sd)
    text = (f"{args.policy} policy ({args.gains} gains), {roll.rollouts} rollouts x {roll.steps} steps: "
            f"average cost rate {roll.closed_loop_rate:.5g} +- {roll.closed_loop_stderr:.2g}"
            + (f" ({int(roll.fallen.sum())} fallen, {int(roll.diverged.sum())} diverged)" if roll.fallen.any()
               else f" ({int(roll.diverged.sum())} diverged)"))
    text += (f"\n  noise: {args.noise_scale:g} x the model's (sigma {problem.sigma:.4g}), a disturbance of "
             f"standard deviation {control_sd:.4g} per control channel and step of {result.h:.4g} (in the "
             "controls' own units: newton-metres for a torque)")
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
    return text
