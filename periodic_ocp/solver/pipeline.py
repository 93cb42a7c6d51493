"""The one-period solve: problem -> ring -> mean -> posterior -> gains -> one result object.

Each stage has its own module and a typed result:

1. the ring (:func:`build_ring`): the problem's likelihood as CasADi Functions, compiled when
   ``options.compile`` (through :mod:`periodic_ocp.compiled`);
2. the mean (:mod:`periodic_ocp.solver.mean` -> :class:`~periodic_ocp.solver.mean.MeanStage`): the
   continuation stages on the Newton or Ipopt back end;
3. the posterior (:mod:`periodic_ocp.solver.posterior` -> :class:`~periodic_ocp.solver.posterior.Posterior`),
   at a converged mean only: the ridge, the check that it is a minimum and the selected inverse;
4. the gains (:func:`periodic_ocp.solver.gains.compute_gains` -> :class:`~periodic_ocp.solver.gains.Gains`),
   from the posterior and the cycle's feed-forward controls;
5. the result (:class:`~periodic_ocp.results.result.RingResult`).

A staged solve (a problem's recipe of several solves) is :func:`periodic_ocp.solver.recipe.solve_recipe`; a
free period is :func:`periodic_ocp.studies.period_search.free_period`; :mod:`periodic_ocp.front` chooses
between the three.
"""

from __future__ import annotations

import time
from typing import Callable, Optional

import numpy as np

from ..errors import InputError
from ..memory import require_memory
from ..options import Options
from ..problem.plan import SolvePlan
from ..problem.problem import Problem
from ..results.fingerprint import problem_fingerprint
from ..results.result import RingResult
from ..results.status import Status
from ..ring.build import can_rebind, compile_seconds, gains_model, rebind, ring_for
from ..ring.controls import feedforward_controls
from ..ring.likelihood import Ring
from .gains import Gains, compute_gains
from .ipopt import prepare
from .mean import MeanStage, solve_on_ring
from .posterior import Posterior, PosteriorFailure, compute_posterior
from ..validation import validate_N, validate_period


def resolve_options(options, plan: Optional[SolvePlan] = None, **overrides) -> Options:
    """Options from ``plan.options`` (the problem's solver defaults), then ``options`` (a dict on
    top of them; an ``Options`` object as it is), then keyword overrides."""
    if isinstance(options, Options):
        return options.replace(**overrides) if overrides else options
    if options is None or isinstance(options, dict):
        merged = dict(plan.options if plan is not None else {})
        merged.update(options or {})
        return Options.from_mapping(merged, **overrides)
    raise InputError("options", f"must be an Options or a dict, got {type(options).__name__}")


def build_ring(problem: Problem, N: Optional[int] = None, period: Optional[float] = None,
               options: Optional[Options | dict] = None, plan: Optional[SolvePlan] = None) -> Ring:
    """Build the ring likelihood (CasADi Functions) once, for reuse across solves.

    ``options`` as in :func:`solve` (over ``plan.options``). A compiled ring
    (``options.compile``) is also kept in this process (:func:`periodic_ocp.compiled.ring_for`):
    building one for the same problem again, or for the problem at other values of its runtime
    parameters (a sweep in the walker's speed), rebinds the kept ring instead (no symbolic build
    and no library loads; measured on the walker, about 1 s of each ring build). Rings from the
    cache share their evaluation buffers: solve with them one at a time, not from several
    threads at once (separate processes are fine; for threads, build each ring with
    ``Ring(...)`` directly). The ring's Ipopt NLP (``backend="ipopt"``) and, without exact
    constraints, the riccati gains' controlled model at its step are built here too."""
    options = resolve_options(options, plan)
    N = problem.N if N is None else validate_N(N)
    period = problem.period if period is None else validate_period(period)
    require_ring_memory(problem, N, options)
    problem.check_derivatives()
    ring = ring_for(problem, N, period, options)
    ring.hessian_nnz()  # the whole-ring sparsity is part of the one-time build, not of a solve
    if options.backend == "ipopt":
        prepare(ring, options)
    if not ring.exact_constraints:  # the controlled model of the riccati gains, at the final step
        gains_model(ring, ring.period / ring.N, options)
    return ring


def ring_bytes(problem: Problem, N: int, options: Options) -> int:
    """The memory a ring of N nodes and its solve on ``options.backend`` need: the edge Functions
    mapped over N (CasADi's work per node), the block-cyclic Hessian (N diagonal and N
    off-diagonal n x n blocks), its factorisation (Newton) or Ipopt's KKT system, the posterior's
    blocks and the gains. With exact singular noise each node has its constraints' multipliers
    too, so it counts n + (n - m) unknowns.

    Measured (the slope of the peak resident memory over N, 3 iterations, or the whole solve where
    it converged; ``/usr/bin/time -v``): Newton 1470 bytes a node on the oscillator (n = 2,
    N = 10^4 to 3 x 10^5), 2700 with its posterior (N = 10^4), 2215 with exact singular noise
    (n + r = 3); 15.3 kB on four coupled oscillators (n = 8, N = 10^4 to 4 x 10^4), 24.3 kB with
    the posterior (N = 10^3 to 4 x 10^3); 53.5 kB on eight (n = 16); 104 kB on the walker
    (n = 23, N = 80 to 320). Ipopt 7.5 kB a node on the oscillator (N = 10^4 to 10^5), 45 kB and
    118 kB on four and eight coupled oscillators (N = 2 x 10^3 to 2 x 10^4), 32.8 kB on the double
    pendulum with exact noise (n + r = 6, N = 2 x 10^3 to 8 x 10^3), 225 kB on the walker with
    exact noise (n + r = 40, N = 80 to 320). The figures below are 1.5 to 3 times those where
    the Hessian's blocks are dense (the coupled oscillators; up to 6 times on the sparse blocks of
    the walker and with exact noise): a check that passes a ring that then does not fit is
    worse than none, and the shipped problems at their own N need at most 115 MB by them."""
    n = problem.n + (max(problem.n - problem.m, 0) if options.singular_noise == "exact" else 0)
    per_node = 5000 * n + 800 * n * n if options.backend == "ipopt" else 3000 * n + 400 * n * n
    return int(N) * per_node


def require_ring_memory(problem: Problem, N: int, options: Options) -> None:
    """InputError("N") when a ring of N nodes and its solve (:func:`ring_bytes`) do not fit in the
    available memory: before anything of N nodes is built, compiled or guessed."""
    require_memory("N", ring_bytes(problem, N, options), f"a ring of {N} nodes and its solve ({options.backend})",
                   "choose a smaller N")


def solve(problem: Problem, N: Optional[int] = None, period: Optional[float] = None, *,
          X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
          options: Optional[Options | dict] = None, plan: Optional[SolvePlan] = None,
          ring: Optional[Ring] = None, callback: Optional[Callable[[dict], None]] = None,
          **option_overrides) -> RingResult:
    """The ring at one period: its limit cycle, posterior covariance and feedback gains.

    Args:
        problem: the :class:`~periodic_ocp.problem.problem.Problem`.
        N, period: ring size and period (default: the problem's); ``h = period / N``. A free
            period is a strategy built on this solve: :func:`periodic_ocp.solve` with
            ``period="free"`` (:mod:`periodic_ocp.front`).
        X0: initial node states (N, n); default: the problem's generator with ``seed``.
        options: :class:`~periodic_ocp.options.Options` (used as it is) or a dict, applied over
            ``plan.options``; ``option_overrides`` on top.
        plan: the problem's :class:`~periodic_ocp.problem.plan.SolvePlan` (its solver defaults; a
            staged recipe is run by :func:`periodic_ocp.solver.recipe.solve_recipe`).
        ring: a ring from :func:`build_ring` to reuse (its N and ring options must match).
        callback: called every iteration with the history entry plus ``X`` and ``stage``.

    Returns:
        A :class:`~periodic_ocp.results.result.RingResult`; check ``result.status`` / ``result.converged``.
    """
    if isinstance(period, str):
        raise InputError("period", f"must be a number here, got {period!r}; a free period is "
                                   "periodic_ocp.solve(problem, period='free')")
    options = resolve_options(options, plan, **option_overrides)
    mean = solve_mean(problem, N, period, X0=X0, seed=seed, options=options, ring=ring, callback=callback)
    return result_from_mean(problem, options, mean)


def solve_mean(problem: Problem, N: Optional[int] = None, period: Optional[float] = None, *,
               X0: Optional[np.ndarray] = None, seed: Optional[int] = None, options: Options,
               ring: Optional[Ring] = None, callback: Optional[Callable[[dict], None]] = None) -> MeanStage:
    """The ring (built, or ``ring`` checked and rebound to the problem) and the mean stage on it."""
    N = validate_N(problem.N if N is None else N)
    period = validate_period(problem.period if period is None else period)
    build_seconds = 0.0
    if ring is None:
        t0 = time.perf_counter()
        ring = build_ring(problem, N, period, options)
        build_seconds = time.perf_counter() - t0
    else:
        ring = _check_ring(ring, problem, N, options)
    return solve_on_ring(problem, ring, period, X0=X0, seed=seed, options=options, callback=callback,
                         build_seconds=build_seconds)


def result_from_mean(problem: Problem, options: Options, mean: MeanStage) -> RingResult:
    """The stages after the mean -- the posterior and the gains, at a converged mean only -- and
    the one result object."""
    ring, X = mean.ring, mean.X
    status, message = mean.status, mean.message
    h = mean.period / mean.N
    controls = feedforward_controls(problem, X, ring.next_states(X), h)
    t0 = time.perf_counter()
    post, gains = None, None
    if status is Status.CONVERGED:
        status, message = _checked_against_falls(problem, X, message)
    if status is Status.CONVERGED:
        post = compute_posterior(ring, X, mean.solution.lam, mean.period, options)
        if isinstance(post, PosteriorFailure):
            status, message, post = post.status, post.message, None
        else:
            model = None if ring.exact_constraints else gains_model(ring, h, options)
            gains = compute_gains(problem=ring.problem, means=X, controls=controls, cov=post.cov,
                                  cov_next=post.cov_next, blocks=post.blocks, P=ring.P, h=h,
                                  chain_periods=options.chain_periods, model=model)
            bad = [name for name in ("ring", "chain", "riccati")
                   if getattr(gains, name) is not None and not np.all(np.isfinite(getattr(gains, name)))]
            if bad:  # a usable result has usable gains (a singular Riccati pass gives NaN)
                status, post, gains = Status.NUMERICAL_ERROR, None, None
                message = (f"{message}; the {', '.join(bad)} gains are not finite (a singular pass at "
                           "this mean): no feedback law")
    posterior_seconds = time.perf_counter() - t0
    return _result(problem, options, mean, status, message, controls, post, gains, posterior_seconds)


def _checked_against_falls(problem: Problem, X: np.ndarray, message: str) -> tuple[Status, str]:
    """``(CONVERGED, message)``, or ``INFEASIBLE_CYCLE`` with why when the problem's own fall test
    (:attr:`~periodic_ocp.problem.problem.Problem.fall_test`) fires at a node of the cycle X (N, n):
    a minimum of the ring that the robot could not run (its base below its floor, a foot deep in
    the ground), which a soft contact model makes cheap enough to be optimal from a bad start."""
    if problem.fall_test is None:
        return Status.CONVERGED, message
    fallen = np.flatnonzero(np.asarray(problem.fall_test(X), dtype=bool).reshape(-1))
    if not fallen.size:
        return Status.CONVERGED, message
    return Status.INFEASIBLE_CYCLE, (
        f"{message}; but the cycle fails the problem's own fall test at {fallen.size} of {len(X)} nodes "
        f"(the first: node {int(fallen[0])}): a minimum the robot cannot run (its base below its floor, "
        "or a contact point deep in the ground). Start nearer a gait (the problem's initial_guess), or "
        "try another speed or period")


def _result(problem: Problem, options: Options, mean: MeanStage, status: Status, message: str,
            controls: np.ndarray, post: Optional[Posterior], gains: Optional[Gains],
            posterior_seconds: float) -> RingResult:
    """The :class:`RingResult` of the stages' results (post and gains None: no posterior)."""
    ring, X, period = mean.ring, mean.X, mean.period
    value = ring.value(X, period)
    fields = dict(
        status=status, message=message, iterations=mean.iterations, history=mean.history,
        means=X, multipliers=mean.solution.lam, cost=value, mean_cycle_rate=value / period,
        N=mean.N, period=period, problem_name=problem.name, problem_params=dict(problem.params),
        runtime_params=dict(problem.runtime_params), winding=dict(problem.winding),
        state_names=problem.state_names, n=problem.n, m=problem.m,
        closure_P=np.asarray(problem.closure_P), closure_c=np.asarray(problem.closure_c),
        options=options.to_dict(), continuation_periods=mean.periods,
        continuation_floors=tuple(e for _, e in mean.stages),
        hessian_nnz=ring.hessian_nnz(), hessian_shape=ring.hessian_shape(),
        build_seconds=mean.build_seconds, solve_seconds=mean.solve_seconds,
        posterior_seconds=posterior_seconds,
        compile_seconds=compile_seconds(ring) if mean.build_seconds else 0.0,
        controls=controls,
        problem_fingerprint=problem_fingerprint(problem, X),  # checked when a result is reused
    )
    if post is not None:
        fields.update(cov=post.cov, cov_next=post.cov_next, gains_ring=gains.ring, gains_chain=gains.chain,
                      gains_riccati=gains.riccati, ridge_shift=post.shift)
    return RingResult(**fields)


def _check_ring(ring: Ring, problem: Problem, N: int, options: Options) -> Ring:
    """The ring for this problem (rebound to its runtime parameters' values if need be), or
    ``InputError`` if it cannot serve these options."""
    if ring.problem is not problem:
        if not can_rebind(ring, problem):
            raise InputError("ring", "was built for another problem; build it with build_ring(problem, ...)")
        ring = rebind(ring, problem)  # the same problem at other runtime parameters' values
    if ring.N != N:
        raise InputError("ring", f"was built for N = {ring.N}, not N = {N}")
    for name in ("hessian", "singular_noise", "noise_floor"):
        if getattr(ring, name) != getattr(options, name):
            raise InputError("ring", f"was built with {name} = {getattr(ring, name)!r}, options say "
                                     f"{getattr(options, name)!r}; rebuild it or match the options")
    return ring
