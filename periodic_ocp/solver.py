"""``solve``: problem -> ring -> mean (Newton or Ipopt) -> posterior -> gains -> one result object.

Globalisation by period continuation (method notes 6). The collapsed fixed point (all nodes at
one equilibrium) is a stationary point of every ring. On the oscillator it is a *strict local
minimum* at the default period: linearised at the origin the drift is a double integrator and
the cost curvature ``q''(0) = -2.05``, so a Fourier mode of frequency w = 2 pi / T lowers l only if
``w^2 < -q''(0) sigma^2``, i.e. T > 8.8 (7.5 is below). Newton from random starts then collapses
onto it for most seeds (we measured 3 of 15 reaching the cycle without continuation). At a longer
period the fixed point is a saddle, which the inertia-corrected Newton leaves. So by default the
ring is first solved at ``continuation_start * T`` and the period is then brought down to T in
geometric stages of ratio at most ``continuation_ratio``, each warm-started from the last, with
the same N (one build: the step h is an input of the ring's Functions). ``continuation="none"``
solves at T directly.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from typing import Callable, Optional

import numpy as np
from ._threads import single_blas_thread

from . import posterior
from .errors import InputError
from .newton import kkt_blocks, newton_solve, ridge_shift
from .options import Options
from .policy import chain_gains, conditional_gains, feedforward_controls, riccati_gains
from .problem import Problem, validate_N, validate_guess, validate_period
from .result import RingResult
from .result_types import MeanSolution, Status
from .ring import Ring


# compiled rings built in this process, by what they are built from (ring_key); a problem that
# differs only in its runtime parameters' values gets one of them rebound (Ring.rebound)
_RINGS: "collections.OrderedDict[tuple, Ring]" = collections.OrderedDict()
RING_CACHE_SIZE = 8


def ring_key(problem: Problem, N: int, period: float, options: Options) -> tuple:
    """What a compiled ring is built from, runtime parameters' values excluded: the parametric
    Functions, sigma, closure, ring size, period and the options that shape the build."""
    from .codegen import provenance, source_of
    from . import ring as ring_module
    return (provenance("ring", source_of(ring_module.__file__), *problem.compiled_from(), problem.closure_P,
                       problem.closure_c, list(problem.runtime_params)),
            N, float(period), options.hessian, options.singular_noise, options.noise_floor, options.threads)


def build_ring(problem: Problem, N: Optional[int] = None, period: Optional[float] = None,
               options: Optional[Options] = None) -> Ring:
    """Build the ring likelihood (CasADi Functions) once, for reuse across solves.

    A compiled ring (``options.compile``) is also kept in this process (the last
    :data:`RING_CACHE_SIZE`): building one for the same problem again, or for the problem at
    other values of its runtime parameters (a sweep in the walker's speed), rebinds the kept
    ring instead (:meth:`Ring.rebound`: no symbolic build and no library loads; measured on the
    walker, about 1 s of each ring build). Rings from the cache share their evaluation buffers:
    solve with them one at a time, not from several threads at once (separate processes are
    fine; for threads, build each ring with ``Ring(...)`` directly)."""
    options = _options(options, problem.solver_defaults)
    problem.check_derivatives()
    N = problem.N if N is None else validate_N(N)
    period = problem.period if period is None else validate_period(period)
    key = ring_key(problem, N, period, options) if options.compile else None
    if key is not None and key in _RINGS:  # the key holds everything can_rebind checks
        _RINGS.move_to_end(key)
        ring = _RINGS[key].rebound(problem)
    else:
        if options.compile:  # the ring's libraries and the gains' model compile side by side
            start_compiles(problem, N, period, options)
        ring = Ring(problem, N, period, hessian=options.hessian, singular_noise=options.singular_noise,
                    noise_floor=options.noise_floor, compile=options.compile, threads=options.threads)
        if key is not None:
            _RINGS[key] = ring
            while len(_RINGS) > RING_CACHE_SIZE:
                _RINGS.popitem(last=False)
    ring.hessian_nnz()  # the whole-ring sparsity is part of the one-time build, not of a solve
    if options.backend == "ipopt":
        from .ipopt import prepare
        prepare(ring, options)
    if not ring.exact_constraints:  # the controlled model of the riccati gains, at the final step
        _discrete(ring, ring.period / ring.N, options)
    return ring


def start_compiles(problem: Problem, N: int, period: float, options: Options) -> list[str]:
    """Start compiling in the background what :func:`build_ring` will load for this problem and
    these options and the cache lacks: the ring's libraries (with the first-order map for
    Ipopt), and the gains' controlled model when the ring has no exact constraints. Returns
    the names started (nothing when all are cached: a few milliseconds)."""
    from .discrete import start_compiles as start_model
    from .ring import has_exact_constraints, start_compiles as start_ring
    started = [name for name, _ in start_ring(problem, N, hessian=options.hessian,
                                              singular_noise=options.singular_noise,
                                              first_derivatives=options.backend == "ipopt")]
    if not has_exact_constraints(problem, options.singular_noise):
        started += start_model(problem, period / N)
    return started


def _geometric(start: float, end: float, ratio: float) -> list[float]:
    if start == end:
        return [float(end)]
    stages = 1 + math.ceil(abs(math.log(start / end)) / math.log(ratio) - 1e-12)
    return [float(t) for t in np.geomspace(start, end, stages)]


def continuation_periods(period: float, options: Options) -> list[float]:
    """The periods of the continuation stages, ending at ``period``."""
    if options.continuation not in ("period", "both"):
        return [period]
    return _geometric(period * options.continuation_start, period, options.continuation_ratio)


def continuation_stages(period: float, options: Options) -> list[tuple[float, float]]:
    """``(period, noise_floor)`` of every continuation stage; the last is ``(period, noise_floor)``.

    ``"period"``: the period comes down from ``continuation_start * T`` at the final floor.
    ``"floor"``: the noise floor comes down from ``floor_start`` by at most ``floor_ratio`` per
    stage at the final period (a penalty continuation: a large floor makes the noiseless
    dynamics soft, so early iterates may violate them cheaply). ``"both"``: the period stages at
    ``floor_start``, then the floor stages. ``"none"``: one stage.
    """
    eps = options.noise_floor
    mode = options.continuation
    floors = _geometric(max(options.floor_start, eps), eps, options.floor_ratio)
    if mode == "none":
        return [(period, eps)]
    if mode == "period":
        return [(T, eps) for T in continuation_periods(period, options)]
    if mode == "floor":
        return [(period, e) for e in floors]
    return [(T, floors[0]) for T in continuation_periods(period, options)[:-1]] + [(period, e) for e in floors]


def solve(problem: Problem, N: Optional[int] = None, period: Optional[float] = None, *,
          X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
          options: Optional[Options | dict] = None, ring: Optional[Ring] = None,
          callback: Optional[Callable[[dict], None]] = None, **option_overrides) -> RingResult:
    """Find the limit cycle, its posterior covariance and feedback gains.

    Args:
        problem: the :class:`~periodic_ocp.problem.Problem`.
        N, period: ring size and period (default: the problem's); ``h = period / N``.
        X0: initial node states (N, n); default: the problem's generator with ``seed``.
        options: :class:`~periodic_ocp.options.Options` (used as it is) or a dict, applied over
            the problem's ``solver_defaults``; ``option_overrides`` on top.
        ring: a ring from :func:`build_ring` to reuse (its N and ring options must match).
        callback: called every iteration with the history entry plus ``X`` and ``stage``.

    Returns:
        A :class:`~periodic_ocp.result.RingResult`; check ``result.status`` / ``result.converged``.
    """
    options = _options(options, problem.solver_defaults, **option_overrides)
    return _result(problem, options, _solve_mean(problem, N, period, X0, seed, options, ring, callback))


def _result(problem: Problem, options: Options, m: dict) -> RingResult:
    """The posterior (at a converged mean) and the one result object, from :func:`_solve_mean`'s dict."""
    ring, sol, X, N, period = m["ring"], m["sol"], m["X"], m["N"], m["period"]
    stages, periods, stage = m["stages"], m["periods"], m["last_stage"]
    T, eps = stages[stage]
    total_iters, history = m["iterations"], m["history"]
    build_seconds, solve_seconds = m["build_seconds"], m["solve_seconds"]

    status, message = sol.status, sol.message
    if len(periods) > 1 and sol.status is not Status.CONVERGED:
        message = f"continuation stage {stage + 1} of {len(stages)} (period {T:g}, floor {eps:g}): {message}"
    controls = feedforward_controls(problem, X, ring.next_states(X), period / N)
    t0 = time.perf_counter()
    post = None
    if status is Status.CONVERGED:
        post = _posterior(ring, X, sol.lam, period, options, controls)
        if post["status"] is not Status.CONVERGED:
            status, message = post["status"], post["message"]
            post = None
    posterior_seconds = time.perf_counter() - t0

    value = ring.value(X, period)
    fields = dict(
        status=status, message=message, iterations=total_iters, history=tuple(history),
        means=X, multipliers=sol.lam, cost=value, cost_rate=value / period,
        N=N, period=period, problem_name=problem.name, problem_params=dict(problem.params),
        runtime_params=dict(problem.runtime_params),
        state_names=problem.state_names, n=problem.n, m=problem.m,
        closure_P=np.asarray(problem.closure_P), closure_c=np.asarray(problem.closure_c),
        options=options.to_dict(), continuation_periods=tuple(periods),
        continuation_floors=tuple(e for _, e in stages),
        hessian_nnz=ring.hessian_nnz(), hessian_shape=ring.hessian_shape(),
        build_seconds=build_seconds, solve_seconds=solve_seconds, posterior_seconds=posterior_seconds,
        compile_seconds=ring.compile_seconds if build_seconds else 0.0,
        controls=controls,
    )
    if post is not None:
        fields.update(cov=post["cov"], cov_next=post["cov_next"], gains_ring=post["gains_ring"],
                      gains_chain=post["gains_chain"], gains_riccati=post["gains_riccati"],
                      ridge_shift=post["shift"])
    return RingResult(**fields)


def _solve_mean(problem: Problem, N, period, X0, seed, options: Options, ring: Optional[Ring],
                callback) -> dict:
    """The mean alone: build (or check) the ring, run the continuation stages. A dict with the
    ring, the last MeanSolution ``sol``, the means ``X``, N, period, the continuation ``stages``,
    ``periods``, ``last_stage`` (index), ``iterations``, ``history``, build and solve seconds."""
    N = validate_N(problem.N if N is None else N)
    period = validate_period(problem.period if period is None else period)
    build_seconds = 0.0
    if ring is None:
        t0 = time.perf_counter()
        ring = build_ring(problem, N, period, options)
        build_seconds = time.perf_counter() - t0
    else:
        ring = _check_ring(ring, problem, N, options)
    stages = continuation_stages(period, options)
    periods = [T for T, _ in stages]
    if X0 is None:
        X0 = problem.make_initial_guess(N, periods[0], seed)
    X = validate_guess(X0, N, problem.n)

    history: list[dict] = []
    total_iters = 0
    sol: Optional[MeanSolution] = None
    t0 = time.perf_counter()
    stage = 0
    for stage, (T, eps) in enumerate(stages):
        def stage_callback(info, stage=stage, T=T, eps=eps):
            if callback is not None:
                callback(dict(info, stage=stage, period=T, noise_floor=eps))
        sol = _mean(ring, X, options, stage_callback, T, eps)
        history.extend(dict(h, stage=stage, period=T) for h in sol.history)
        total_iters += sol.iterations
        X = sol.X
        if sol.status is Status.NUMERICAL_ERROR:
            break  # an unconverged earlier stage is only a warm start; a NaN is final
    solve_seconds = time.perf_counter() - t0
    return dict(ring=ring, sol=sol, X=X, N=N, period=period, stages=stages,
                periods=periods, last_stage=stage, iterations=total_iters, history=history,
                build_seconds=build_seconds, solve_seconds=solve_seconds)


def solve_recipe(problem: Problem, recipe=None, *, N: Optional[int] = None, period: Optional[float] = None,
                 X0: Optional[np.ndarray] = None, seed: Optional[int] = None,
                 final_options: Optional[dict] = None, log: Optional[Callable[[str], None]] = None):
    """Solve in stages: one :func:`solve` per ``(label, options)`` of ``recipe`` (default: the
    problem's ``solver_recipe``), each from the last stage's means.

    Earlier stages are warm starts: only their means are found (no posterior), and their status
    does not stop the recipe (an unconverged stage hands on its last iterate) unless their means
    are non-finite. ``final_options`` (the user's
    own, e.g. from the command line) apply on top of the *last* stage only. Returns ``(result,
    stages)``: the last stage's :class:`RingResult` (its status is the recipe's) and a JSON-ready
    dict per stage (label, problem params, status, iterations, cost, solve, build and compile
    seconds). A stage ``(label, options, params)`` is solved on ``problem.factory(**{**problem.params,
    **params})`` (at the problem's runtime parameters' values, less those the stage sets), or on
    ``problem.with_runtime_params(**params)`` when every name is a runtime parameter (a
    continuation in a swept value: the rings are rebound, nothing is rebuilt).
    ``log(line)`` is called after each stage (progress on long recipes)."""
    if recipe is not None:  # validated like the problem's own
        problem = dataclasses.replace(problem, solver_recipe=tuple(recipe))
    recipe = problem.solver_recipe
    if not recipe:
        raise InputError("solver_recipe", f"problem {problem.name!r} has no solver recipe; use solve()")
    plan = []
    for k, (label, opts, params) in enumerate(recipe):
        opts = dict(opts)
        if k == len(recipe) - 1 and final_options:
            opts.update(final_options)
        plan.append((label, opts, params, _stage_problem(problem, params)))
    _compile_ahead(plan, N, period)
    X, stages, result = X0, [], None
    for k, (label, opts, params, stage_problem) in enumerate(plan):
        if X is None and stage_problem is not problem:  # the guess is the problem's own
            X = problem.make_initial_guess(validate_N(problem.N if N is None else N),
                                           validate_period(problem.period if period is None else period), seed)
        if k == len(recipe) - 1:
            result = solve(stage_problem, N, period, X0=X, seed=seed, options=opts)
            row = dict(status=result.status.value, iterations=result.iterations, cost=result.cost,
                       solve_s=result.solve_seconds, build_s=result.build_seconds,
                       compile_s=result.compile_seconds, means=result.means)
        else:  # a warm start: the mean only, no posterior (its check and covariance cost seconds)
            stage_options = _options(opts, stage_problem.solver_defaults)
            m = _solve_mean(stage_problem, N, period, X, seed, stage_options, None, None)
            if not np.all(np.isfinite(m["X"])):
                result = _result(stage_problem, stage_options, m)  # the failure is the recipe's result
            row = dict(status=m["sol"].status.value, iterations=m["iterations"],
                       cost=m["ring"].value(m["X"], m["period"]), solve_s=m["solve_seconds"],
                       build_s=m["build_seconds"], compile_s=m["ring"].compile_seconds, means=m["X"])
        stages.append(dict(stage=label, params=dict(params), **row))
        if log is not None:
            log(f"stage {k + 1}/{len(recipe)} {label}: {row['status']} after {row['iterations']} "
                f"iterations, cost {row['cost']:.8g}, {row['solve_s']:.1f} s")
        if result is not None:
            break
        X = row["means"]
    return result, stages


def _stage_problem(problem: Problem, params: dict) -> Problem:
    """The problem a recipe stage with ``params`` solves: a variant of ``problem`` (a homotopy in
    a model parameter), at the problem's runtime parameters' values less those the stage sets."""
    if params and set(params) <= set(problem.runtime_params):
        return problem.with_runtime_params(**params)  # no rebuild: its ring is rebound
    stage_problem = problem.factory(**{**problem.params, **params}) if params else problem
    if stage_problem is not problem and problem.runtime_params:  # values set on the problem itself
        rest = {k: v for k, v in problem.runtime_params.items() if k not in params}
        stage_problem = stage_problem.with_runtime_params(**rest)
    return stage_problem


def _compile_ahead(plan: list, N: Optional[int], period: Optional[float]) -> list[str]:
    """Start, before a recipe's first stage, every compile its stages will wait for: on a first
    run of the walker the Ipopt ring, the floor ring and the gains' model (about 250, 240 and
    230 s each, one after the other before) then compile side by side while the first stages
    solve. Returns the names started. Stages on one ring (a homotopy in a runtime parameter) find
    its libraries compiling already: :func:`start_compiles` skips them by name."""
    started = []
    for label, opts, params, stage_problem in plan:
        options = _options(opts, stage_problem.solver_defaults)
        if options.compile:
            started += start_compiles(stage_problem, validate_N(stage_problem.N if N is None else N),
                                      validate_period(stage_problem.period if period is None else period), options)
    return started


def _options(options, defaults=None, **overrides) -> Options:
    """Options from the problem's ``solver_defaults``, then ``options`` (a dict on top of the
    defaults; an ``Options`` object as it is), then keyword overrides."""
    if isinstance(options, Options):
        return options.replace(**overrides) if overrides else options
    if options is None or isinstance(options, dict):
        merged = dict(defaults or {})
        merged.update(options or {})
        return Options.from_mapping(merged, **overrides)
    raise InputError("options", f"must be an Options or a dict, got {type(options).__name__}")


def _check_ring(ring: Ring, problem: Problem, N: int, options: Options) -> Ring:
    """The ring for this problem (rebound to its runtime parameters' values if need be), or
    ``InputError`` if it cannot serve these options."""
    if ring.problem is not problem:
        if not ring.can_rebind(problem):
            raise InputError("ring", "was built for another problem; build it with build_ring(problem, ...)")
        ring = ring.rebound(problem)  # the same problem at other runtime parameters' values
    if ring.N != N:
        raise InputError("ring", f"was built for N = {ring.N}, not N = {N}")
    for name in ("hessian", "singular_noise", "noise_floor"):
        if getattr(ring, name) != getattr(options, name):
            raise InputError("ring", f"was built with {name} = {getattr(ring, name)!r}, options say "
                                     f"{getattr(options, name)!r}; rebuild it or match the options")
    return ring


def _mean(ring, X, options, callback, period, noise_floor) -> MeanSolution:
    if options.backend == "newton":
        return newton_solve(ring, X, options, callback, period, noise_floor)
    from .ipopt import ipopt_solve
    return ipopt_solve(ring, X, options, callback, period, noise_floor)


DENSE_CHECK_MAX = 4000  # states up to which the exact mode's minimum check may go dense


def reduced_hessian_min_eig(d, shift: float = 0.0) -> float:
    """Smallest eigenvalue of ``Z^T (W + shift I) Z``, Z an orthonormal basis of the null space of
    the ring's constraint Jacobian: the second-order test of a constrained minimum, done densely
    (O((N n)^3)) with an SVD, which is reliable where the block LDL^T of the KKT matrix is not."""
    from .posterior import dense_from_blocks
    N, n = d.grad.shape
    r = d.constraints.shape[1]
    W = dense_from_blocks(d.diag, d.sub) + shift * np.eye(N * n)
    A = np.zeros((N * r, N * n))
    for i in range(N):
        j = (i + 1) % N
        A[i * r:(i + 1) * r, i * n:(i + 1) * n] += d.jac_self[i]
        A[i * r:(i + 1) * r, j * n:(j + 1) * n] += d.jac_next[i]
    _, sv, Vt = np.linalg.svd(A)
    rank = int(np.sum(sv > sv.max() * max(A.shape) * np.finfo(float).eps))
    Z = Vt[rank:].T
    if Z.shape[1] == 0:
        return float("inf")
    return float(np.linalg.eigvalsh(Z.T @ W @ Z)[0])


def _posterior(ring: Ring, X: np.ndarray, lam, period: float, options: Options, controls: np.ndarray) -> dict:
    """Covariance blocks and gains at a converged mean, after checking it is a minimum.

    One block LDL^T of the precision (the KKT matrix in the exact singular-noise mode) gives
    both the definiteness check, by its pivots' inertia, and the selected inverse.
    """
    N, n, r = ring.N, ring.n, ring.r
    with single_blas_thread():
        d = ring.derivatives(X, lam, period, exact_hessian=True)
        shift = ridge_shift(ring, X, d, period, options.ridge)
        blocks = kkt_blocks(d, shift) if ring.exact_constraints else (d.diag + shift * np.eye(n), d.sub)
        try:
            fact = posterior.factorize(*blocks)
            inertia = fact.inertia()
        except np.linalg.LinAlgError:
            inertia = None
        if inertia != (N * n, N * r, 0):
            if ring.exact_constraints:
                lam_min = reduced_hessian_min_eig(d, shift) if N * n <= DENSE_CHECK_MAX else None
                if lam_min is not None and lam_min > 0:
                    return dict(status=Status.POSTERIOR_FAILED, message=(
                        f"a minimum (the reduced Hessian, checked densely, is positive definite: smallest "
                        f"eigenvalue {lam_min:.3g}), but the block LDL^T of the KKT matrix is unreliable at "
                        f"this conditioning (inertia {inertia} instead of {(N * n, N * r, 0)}): no covariance; "
                        "solve again from these means with singular_noise='floor' for the posterior"))
                detail = (f"smallest reduced-Hessian eigenvalue {lam_min:.3g}" if lam_min is not None
                          else "too large for the dense check")
                message = (f"KKT inertia {inertia} instead of {(N * n, N * r, 0)} ({detail}): the reduced "
                           "Hessian is not positive definite (a saddle on the constraint manifold)")
                if lam_min is None:
                    return dict(status=Status.POSTERIOR_FAILED, message=message.replace(
                        "the reduced Hessian is not positive definite (a saddle on the constraint manifold)",
                        "inconclusive: the block LDL^T may be unreliable here; no covariance"))
            else:
                message = ("stationary point with an indefinite Hessian: a saddle, not a posterior mode; "
                           "try another initial guess or continuation")
            return dict(status=Status.SADDLE_POINT, message=message)
        Sk, Ck = posterior.selected_inverse(*blocks, fact)
        S, C = Sk[:, :n, :n], Ck[:, :n, :n]
        gains_ring = conditional_gains(S, C, ring.P)
        gains_chain = chain_gains(*blocks, options.chain_periods, ring.P, n)
        gains_riccati = None
        if not ring.exact_constraints:
            h = period / N
            gains_riccati, _ = riccati_gains(ring.problem, X, controls, ring.P, h, options.chain_periods,
                                             model=_discrete(ring, h, options))
    return dict(status=Status.CONVERGED, message="", cov=S, cov_next=C, gains_ring=gains_ring,
                gains_chain=gains_chain, gains_riccati=gains_riccati, shift=shift)


def _discrete(ring: Ring, h: float, options: Options):
    """The controlled Euler model for the riccati gains, built once per ring and step."""
    from .discrete import discrete_model
    cache = ring.__dict__.setdefault("_discrete_models", {})
    if h not in cache:
        cache[h] = discrete_model(ring.problem, h, compile=options.compile)
        ring.compile_info.extend(cache[h].compile_info)  # its compile is part of the ring's build
    return cache[h]
