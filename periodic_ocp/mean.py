"""The mean stage of ``solve``: continuation stages and the back ends (Newton or Ipopt).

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

import dataclasses
import math
import time
from typing import Callable, Optional

import numpy as np

from .ipopt import ipopt_solve
from .newton import newton_solve
from .options import Options
from .problem import Problem
from .result_types import MeanSolution, Status
from .ring import Ring
from .validation import validate_guess, validate_seed


@dataclasses.dataclass(frozen=True)
class MeanStage:
    """The mean stage's result: the ring's mean after every continuation stage.

    ring: the ring solved. solution: the last stage's :class:`MeanSolution` (its ``X`` (N, n) are
    the means, ``lam`` (N, r) the multipliers of the exact singular-noise mode, else None). N,
    period: the ring size and the final period. stages: ``(period, noise_floor)`` of every
    continuation stage; last_stage: the index of the last one run (a non-finite stage ends the
    continuation). iterations and history: over all stages run (each history entry carries its
    ``stage`` and ``period``). build_seconds: the ring's build (0 for a ring passed in);
    solve_seconds: the stages'.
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
        return message


def geometric(start: float, end: float, ratio: float) -> list[float]:
    """Values from ``start`` to ``end`` in geometric steps of ratio at most ``ratio``."""
    if start == end:
        return [float(end)]
    stages = 1 + math.ceil(abs(math.log(start / end)) / math.log(ratio) - 1e-12)
    return [float(t) for t in np.geomspace(start, end, stages)]


def continuation_periods(period: float, options: Options) -> list[float]:
    """The periods of the continuation stages, ending at ``period``."""
    if options.continuation not in ("period", "both"):
        return [period]
    return geometric(period * options.continuation_start, period, options.continuation_ratio)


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
    floors = geometric(max(options.floor_start, eps), eps, options.floor_ratio)
    if mode == "none":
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


def solve_on_ring(problem: Problem, ring: Ring, period: float, *, X0: Optional[np.ndarray],
                  seed: Optional[int], options: Options, callback: Optional[Callable[[dict], None]] = None,
                  build_seconds: float = 0.0) -> MeanStage:
    """Run the continuation stages on ``ring`` (built for ``problem``) down to ``period``, from
    X0 (N, n) (default: the problem's generator with ``seed``, at the first stage's period).
    ``callback`` gets each iteration's history entry plus ``X``, ``stage``, ``period`` and
    ``noise_floor``."""
    N = ring.N
    stages = continuation_stages(period, options)
    periods = [T for T, _ in stages]
    if X0 is None:
        X0 = problem.make_initial_guess(N, periods[0], validate_seed(seed))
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
        sol = solve_stage(ring, X, options, stage_callback, T, eps)
        history.extend(dict(h, stage=stage, period=T) for h in sol.history)
        total_iters += sol.iterations
        X = sol.X
        if sol.status is Status.NUMERICAL_ERROR:
            break  # an unconverged earlier stage is only a warm start; a NaN is final
    solve_seconds = time.perf_counter() - t0
    return MeanStage(ring=ring, solution=sol, N=N, period=period, stages=tuple(stages), last_stage=stage,
                     iterations=total_iters, history=tuple(history), build_seconds=build_seconds,
                     solve_seconds=solve_seconds)
