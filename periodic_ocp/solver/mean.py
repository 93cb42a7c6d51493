"""The mean stage of ``solve``: continuation stages and the back ends (Newton or Ipopt).

Globalisation by period continuation (method notes 6). The collapsed fixed point (all nodes at
one equilibrium) is a stationary point of every ring. On the oscillator it is a *strict local
minimum* at the default period: linearised at the origin the drift is a double integrator and
the cost curvature ``q''(0) = -2.05``, so a Fourier mode of frequency w = 2 pi / T lowers l only if
``w^2 < -q''(0) sigma^2``, i.e. T > 8.8 (7.5 is below). Newton from random starts then collapses
onto it for most seeds (we measured 3 of 15 reaching the cycle without continuation). At a longer
period the fixed point is a saddle, which the inertia-corrected Newton leaves. So
``continuation="period"`` first solves the ring at ``continuation_start * T`` and then brings the
period down to T in geometric stages of ratio at most ``continuation_ratio``, each warm-started
from the last, with the same N (one build: the step h is an input of the ring's Functions).
``continuation="none"`` solves at T directly.

The default, ``continuation="auto"``: from a start the caller gives (``X0``: a warm start, a
neighbouring solution, a perturbed cycle), the plain solve first and the continuation only when it
is needed; from the problem's own generator (no ``X0``: a cold start, random for the oscillator)
the period continuation at once, exactly as ``"period"``. Why the split: on the oscillator's 15
random starts the plain attempt collapsed 12 times, and recognising that cost 12-18 iterations
each (the 15 solves took 660 iterations in all against 551 with the continuation at once), while
a start near a cycle never needs it. The continuation costs iterations that a good start does
not need: on the coupled oscillators (``problems/coupled_oscillators.py``) from a noisy copy of the cycle, the period
continuation took 106 / 141 / 201 iterations at n = 4 / 8 / 16 where the plain solve took 8 / 12 /
51 (``benchmarks/bench_scaling.py``). So "auto" runs the plain solve at T first (stage 0, with
the usual ``max_iter``) and keeps it when it converged and did not collapse; otherwise it runs the
``"period"`` stages from the same start and the result's stages, history and
iteration count hold both attempts: ``stages`` is ``((T, eps), (1.6 T, eps), ..., (T, eps))``,
the plain attempt's history entries carry ``stage`` 0 and the continuation's 1, 2, ....

Recognising a collapse. At T = 7.5 the collapsed fixed point is a strict local minimum (above),
so neither the Hessian's inertia nor the convergence test tells it from the cycle; its geometry
does: every node at one state. The measure is the nodes' RMS distance from their centroid,
relative to the start's, ``rms_spread(X_k) / rms_spread(X_0)``. Measured on the oscillator's 15 random
starts without continuation: the 12 that collapse fall below 1e-1 by iteration 4-9, below 1e-3 by
iteration 11-17 and end at 1e-9 to 1e-13 (9 of them then crawl along the fixed point's flat x1
direction to ``max_iter`` without converging); the 3 that reach the cycle dip to 0.11-0.15 and
end at 0.64-0.68; the near-cycle starts of the coupled family never go below 0.77. The threshold
``collapse_tol = 1e-3`` leaves a factor of 100 to the lowest successful dip. Newton is stopped at
the first iterate below it (a check in the stage's callback: the back ends are not changed);
Ipopt, whose iterates are reported after its solve, is judged at its end. A ring with a winding
closure (``c != 0``) cannot collapse and never triggers it.

Saddles, failures, stalls. A plain solve that converged without collapsing is also checked for
being a minimum, by the posterior's own test (the inertia of the exact Hessian with the ridge:
:func:`is_saddle`, about one iteration's work): Ipopt's plain solves of the oscillator stop after
7 iterations at saddles of cost 29.0-29.7 for each of seeds 0-5 (spread 0.16-0.40 of the
start's, not collapsed), where the continuation reaches the cycle. A plain solve that fails
(line search, regularisation, a non-finite value) or stalls (runs out of ``max_iter``: the
plain attempt has the same budget as any stage) falls back too.

Which result. A false alarm costs only time: after a fallback the attempts are compared -- the
plain one, if it converged to a minimum (collapsed, say), is kept over a continuation that did
not converge or that converged to a higher ring cost at T (ties: the continuation) -- so after a
fallback the result is never worse than the continuation's. A plain solve that is kept may be
another minimum than the continuation would have reached (on 16 coupled copies the plain solve
finds a lower one, ``benchmarks/bench_scaling.py``); that is the price of not running both. What
it costs: on the
oscillator's 15 random starts (seeds 0-14, all reaching the cycle, cost 14.2046769101168) the 12
collapsing seeds pay the 12-18 iterations of their plain attempt on top of the continuation
(46-59 iterations against 33-41 under ``"period"``) and the 3 others converge in 18-21 instead
of 34-35: 660 iterations in all against 551. From a start near the cycle it saves most of the
continuation's (tables in docs/results.md, tests in tests/test_continuation.py).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from typing import Callable, Optional

import numpy as np

from ..linalg.threads import single_blas_thread
from ..options import Options
from ..problem.problem import Problem
from ..results.status import Status
from ..ring.likelihood import Ring
from ..ring.measures import collapsed, rms_spread
from .ipopt import ipopt_solve
from .newton import newton_solve
from .outcome import MeanSolution
from .posterior import check_minimum
from ..validation import validate_guess, validate_seed

log = logging.getLogger("periodic_ocp")


@dataclasses.dataclass(frozen=True)
class MeanStage:
    """The mean stage's result: the ring's mean after every continuation stage.

    ring: the ring solved. solution: the :class:`MeanSolution` of stage ``last_stage`` (its ``X`` (N, n) are
    the means, ``lam`` (N, r) the multipliers of the exact singular-noise mode, else None). N,
    period: the ring size and the final period. stages: ``(period, noise_floor)`` of every
    continuation stage run; last_stage: the index of the stage whose solution this is (the last
    one run, unless ``"auto"`` kept its plain attempt, stage 0, over the continuation; a
    non-finite stage ends the continuation). iterations and history: over all stages run (each
    history entry carries its ``stage`` and ``period``), a failed plain attempt of ``"auto"``
    included. build_seconds: the ring's build (0 for a ring passed in); solve_seconds: the
    stages'. fallback: under ``"auto"``, why the plain attempt did not suffice (empty when it
    did, and for the other modes).
    """

    ring: Ring
    solution: MeanSolution
    N: int
    period: float
    stages: tuple
    last_stage: int
    iterations: int
    history: tuple
    build_seconds: float
    solve_seconds: float
    fallback: str = ""

    @property
    def X(self) -> np.ndarray:
        """The means (N, n)."""
        return self.solution.X

    @property
    def periods(self) -> tuple:
        """The periods of the continuation stages."""
        return tuple(T for T, _ in self.stages)

    @property
    def status(self) -> Status:
        return self.solution.status

    @property
    def message(self) -> str:
        """The last stage's message, saying which stage it is when the continuation has several."""
        message = self.solution.message
        if len(self.stages) > 1 and self.solution.status is not Status.CONVERGED:
            T, eps = self.stages[self.last_stage]
            message = (f"continuation stage {self.last_stage + 1} of {len(self.stages)} "
                       f"(period {T:g}, floor {eps:g}): {message}")
            if self.fallback:
                message += f" (the continuation ran because the plain solve {self.fallback})"
        return message


def geometric(start: float, end: float, ratio: float) -> list[float]:
    """Values from ``start`` to ``end`` in geometric steps of ratio at most ``ratio``."""
    if start == end:
        return [float(end)]
    stages = 1 + math.ceil(abs(math.log(start / end)) / math.log(ratio) - 1e-12)
    return [float(t) for t in np.geomspace(start, end, stages)]


def continuation_periods(period: float, options: Options) -> list[float]:
    """The periods of the continuation stages, ending at ``period`` (``"auto"``: of its first
    attempt, the plain solve; its fallback's are those of ``"period"``)."""
    if options.continuation not in ("period", "both"):
        return [period]
    return geometric(period * options.continuation_start, period, options.continuation_ratio)


def continuation_stages(period: float, options: Options) -> list[tuple[float, float]]:
    """``(period, noise_floor)`` of every continuation stage; the last is ``(period, noise_floor)``.

    ``"auto"``: its first attempt, the plain solve (one stage; the fallback's stages are those
    of ``"period"``, see :func:`solve_on_ring`).
    ``"period"``: the period comes down from ``continuation_start * T`` at the final floor.
    ``"floor"``: the noise floor comes down from ``floor_start`` by at most ``floor_ratio`` per
    stage at the final period (a penalty continuation: a large floor makes the noiseless
    dynamics soft, so early iterates may violate them cheaply). ``"both"``: the period stages at
    ``floor_start``, then the floor stages. ``"none"``: one stage.
    """
    eps = options.noise_floor
    mode = options.continuation
    floors = geometric(max(options.floor_start, eps), eps, options.floor_ratio)
    if mode in ("none", "auto"):
        return [(period, eps)]
    if mode == "period":
        return [(T, eps) for T in continuation_periods(period, options)]
    if mode == "floor":
        return [(period, e) for e in floors]
    return [(T, floors[0]) for T in continuation_periods(period, options)[:-1]] + [(period, e) for e in floors]


def solve_stage(ring: Ring, X: np.ndarray, options: Options, callback, period: float,
                noise_floor: float) -> MeanSolution:
    """One continuation stage from X (N, n) on the back end ``options.backend`` names."""
    if options.backend == "newton":
        return newton_solve(ring, X, options, callback, period, noise_floor)
    return ipopt_solve(ring, X, options, callback, period, noise_floor)


class _Collapsed(Exception):
    """Raised from the plain attempt's callback to stop a Newton solve that has collapsed."""


@dataclasses.dataclass(frozen=True)
class _Run:
    """The stages one attempt ran: the last stage's solution, stages, history, iterations;
    stopped: why the collapse check stopped it ("" when it was not)."""

    solution: MeanSolution
    stages: list
    last_stage: int
    history: list
    iterations: int
    stopped: str = ""


def _run_stages(ring: Ring, X: np.ndarray, stages, options: Options, callback, first_index: int = 0,
                watch=None) -> _Run:
    """Run ``stages`` in turn from X, each warm-started from the last; stage indices in the
    history and the callback start at ``first_index``. ``watch(info)`` (the plain attempt's
    collapse check) may raise :class:`_Collapsed` to stop the solve at that iteration."""
    history: list[dict] = []
    total_iters = 0
    sol: Optional[MeanSolution] = None
    stage = first_index
    stopped = ""
    for offset, (T, eps) in enumerate(stages):
        stage = first_index + offset
        seen: list[dict] = []

        def stage_callback(info, stage=stage, T=T, eps=eps, seen=seen):
            seen.append({k: v for k, v in info.items() if k != "X"})
            if callback is not None:
                callback(dict(info, stage=stage, period=T, noise_floor=eps))
            if watch is not None:
                watch(info)

        try:
            sol = solve_stage(ring, X, options, stage_callback, T, eps)
        except _Collapsed as stop:
            X_stop, stopped = stop.args
            sol = MeanSolution(Status.MAX_ITERATIONS, X_stop, None, len(seen), tuple(seen),
                               f"stopped: {stopped}")
        history.extend(dict(h, stage=stage, period=T) for h in sol.history)
        total_iters += sol.iterations
        X = sol.X
        if sol.status is Status.NUMERICAL_ERROR or stopped:
            break  # an unconverged earlier stage is only a warm start; a NaN is final
    return _Run(sol, list(stages[:stage - first_index + 1]), stage, history, total_iters, stopped)


def is_saddle(ring: Ring, X: np.ndarray, lam: Optional[np.ndarray], period: float, options: Options) -> bool:
    """True when the stationary point X is a saddle by the posterior's own test
    (:func:`periodic_ocp.solver.posterior.check_minimum`; an inconclusive exact-mode check is not a
    saddle): about one iteration's work."""
    with single_blas_thread():
        failure = check_minimum(ring, X, lam, period, options)[3]
    return failure is not None and failure.status is Status.SADDLE_POINT


def _plain_verdict(ring: Ring, run: _Run, X0: np.ndarray, options: Options) -> tuple[str, bool]:
    """Why the plain attempt of ``"auto"`` does not suffice (``""`` when it does), and whether
    its solution may still be kept over the continuation's (a converged minimum, collapsed)."""
    sol = run.solution
    if run.stopped:
        return run.stopped, False
    if sol.status is not Status.CONVERGED:
        return f"did not converge ({sol.status.value}: {sol.message})", False
    s0 = rms_spread(X0)
    if rms_spread(sol.X) <= options.collapse_tol * s0:
        return (f"collapsed onto a fixed point (the nodes' spread {rms_spread(sol.X):.2e} is at most "
                f"{options.collapse_tol:g} of the start's {s0:.2e})"), True
    (T, _), = run.stages
    if is_saddle(ring, sol.X, sol.lam, T, options):
        return "converged to a saddle point (the Hessian's inertia is wrong)", False
    return "", True


def _better(plain: _Run, fallback: _Run, ring: Ring) -> bool:
    """True when the plain attempt's converged minimum beats the continuation's solution: over
    an unconverged one, or by a lower ring cost at the final period (ties go to the
    continuation)."""
    p, f = plain.solution, fallback.solution
    if f.status is not Status.CONVERGED:
        return True
    (T, eps), = plain.stages
    vp, vf = ring.value(p.X, T, eps), ring.value(f.X, T, eps)
    return bool(np.isfinite(vp) and vp < vf - 1e-9 * max(abs(vf), 1.0))


def solve_on_ring(problem: Problem, ring: Ring, period: float, *, X0: Optional[np.ndarray],
                  seed: Optional[int], options: Options, callback: Optional[Callable[[dict], None]] = None,
                  build_seconds: float = 0.0) -> MeanStage:
    """Run the continuation stages on ``ring`` (built for ``problem``) down to ``period``, from
    X0 (N, n) (default: the problem's generator with ``seed``, at the first stage's period).
    ``callback`` gets each iteration's history entry plus ``X``, ``stage``, ``period`` and
    ``noise_floor``.

    ``continuation="auto"``: the plain solve at ``period`` (stage 0), kept when it converged and
    did not collapse; otherwise the ``"period"`` stages (1, 2, ...) from the same start, and the
    better of the two attempts (see the module docstring). ``MeanStage.fallback`` says why it
    fell back; its stages, history and iterations count both attempts."""
    N = ring.N
    seed = validate_seed(seed)
    given = X0 is not None
    if options.continuation == "auto" and not given:  # a cold start: the continuation at once
        options = options.replace(continuation="period")
    stages = continuation_stages(period, options)
    if X0 is None:
        X0 = problem.make_initial_guess(N, stages[0][0], seed)
    X = validate_guess(X0, N, problem.n)
    t0 = time.perf_counter()
    period_options = options.replace(continuation="period") if options.continuation == "auto" else None
    fallback_stages = continuation_stages(period, period_options) if period_options else []
    if len(fallback_stages) < 2:  # not "auto", or an "auto" whose continuation is one plain stage
        run = _run_stages(ring, X, stages, options, callback)
        return _mean_stage(ring, N, period, _named_if_collapsed(ring, run, X, options), build_seconds,
                           time.perf_counter() - t0)

    # "auto": the plain solve first, stopped as soon as it has collapsed (see the module docstring)
    threshold = options.collapse_tol * rms_spread(X)

    def watch(info):
        Xk = info.get("X")
        if Xk is not None and rms_spread(Xk) <= threshold:
            raise _Collapsed(np.array(Xk), f"collapsed onto a fixed point at iteration {info['iter']} (the nodes' "
                                           f"spread {rms_spread(Xk):.2e} is at most {options.collapse_tol:g} of the "
                                           f"start's {rms_spread(X):.2e})")

    plain = _run_stages(ring, X, stages, options, callback, watch=watch)
    why, may_win = _plain_verdict(ring, plain, X, options)
    if not why:
        return _mean_stage(ring, N, period, _named_if_collapsed(ring, plain, X, options), build_seconds,
                           time.perf_counter() - t0)
    log.info("continuation auto: the plain solve %s; running the period continuation from the start", why)
    fb = _run_stages(ring, X, fallback_stages, options, callback, first_index=1)
    keep = plain if may_win and _better(plain, fb, ring) else fb
    run = _named_if_collapsed(ring, _Run(keep.solution, plain.stages + fb.stages, keep.last_stage,
                                   plain.history + fb.history, plain.iterations + fb.iterations), X, options)
    return _mean_stage(ring, N, period, run, build_seconds, time.perf_counter() - t0, fallback=why)


def _named_if_collapsed(ring: Ring, run: _Run, X0: np.ndarray, options: Options) -> _Run:
    """``run``, its converged solution marked ``COLLAPSED`` where every node ended at one state:
    a fixed point, not a cycle, which no later stage should take for one (its Riccati gains
    are singular). Collapsed (:func:`periodic_ocp.ring.measures.collapsed`): a spread at most
    ``collapse_tol**2`` of the start's (a collapse ends at round-off; a cycle smaller than its
    start by 1e6 is not taken for one), or none where the start had none (every node at one
    state, which a ring never leaves). A fixed point that is a saddle stays for the posterior
    stage to name. ``options.fixed_point="accept"`` (a regulator) keeps it converged."""
    sol = run.solution
    s0, spread = rms_spread(X0), rms_spread(sol.X)
    if (options.fixed_point == "accept" or sol.status is not Status.CONVERGED
            or not collapsed(sol.X, s0, options.collapse_tol ** 2)):
        return run
    if is_saddle(ring, sol.X, sol.lam, run.stages[run.last_stage][0], options):
        return run  # not even a minimum: the posterior stage names the saddle
    message = (f"the ring collapsed onto a fixed point (the nodes' spread {spread:.2e}, the start's "
               f"{s0:.2e}): no cycle at this period from this start. Give a start near a cycle (the "
               "problem's initial_guess, or --seed for the default random start), try another period, "
               "or search one (--period free)")
    return dataclasses.replace(run, solution=dataclasses.replace(sol, status=Status.COLLAPSED, message=message))


def _mean_stage(ring: Ring, N: int, period: float, run: _Run, build_seconds: float, solve_seconds: float,
                fallback: str = "") -> MeanStage:
    return MeanStage(ring=ring, solution=run.solution, N=N, period=period, stages=tuple(run.stages),
                     last_stage=run.last_stage, iterations=run.iterations, history=tuple(run.history),
                     build_seconds=build_seconds, solve_seconds=solve_seconds, fallback=fallback)
