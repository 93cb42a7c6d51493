"""A free period: the ring's period T chosen to minimise the closed-loop system's average cost rate.

N stays fixed, so the step ``h = T / N`` varies; h is a runtime input of the ring, so one ring
serves every T and nothing recompiles.

The criterion is the quantity itself: the closed-loop average cost rate of the ring's default law
(the nearest mean with the result's default gains), estimated by simulation with common random
numbers (the same seed for every T, so that differences between periods are measured more
precisely than each rate), ``rollouts`` rollouts of ``periods`` periods from the cycle's first
mean, the first period left out. The control is held over the ring's step h and the system is
integrated by RK4 at h / 4: at the ring's own Euler step the rate would carry the O(h) error of a
step that changes with T (the oscillator's cycle run at T = 15, twice round, rated 1.99 under
Euler at h = 0.1 against 2.12 at T = 7.5, h = 0.05; under RK4 at h / 4, 2.17 and 2.16; measured
with the former single noise stream of all rollouts). A period
whose ring did not converge, or whose closed loop lost any rollout (fallen, or diverged: the
simulator's neighbourhood test catches a law that drives the state away without overflowing),
or whose ring collapsed onto a fixed point (status ``collapsed``), or goes round its cycle more
than once (:func:`coverings`: a multiple of the cycle's period, the same cycle), has the
criterion inf. Why not the ring's own numbers: the mean cycle's rate ``l / T`` rewards the
collapse at short periods (it is lowest where the cycle has shrunk to the fixed point), and the
Laplace evidence would need the normalisers that depend on h; the closed-loop rate is what a user
compares, and measuring it costs a simulation of a few seconds per period.

``criterion="mean-cycle"`` minimises the mean cycle's rate ``l / T`` instead, over the same
qualified rings (converged, not collapsed, once round), with no simulation: the period of the
best deterministic cycle at N nodes, what a deterministic periodic planner would choose. It is a
cheap reference beside the closed-loop choice, not a substitute for it: the rotating pendulum's
best deterministic period is 3.583 and its closed loop's 3.488, the oscillator's 7.582 and 7.615
(``docs/rotation.md``).

The search, within ``max_solves`` ring solves: a coarse pass of ``coarse`` periods spaced
geometrically over the bounds (periods scale), each warm-started from the converged ring of the
nearest period already solved with a finite criterion (its means: N is the same), or from the
problem's generator when there is none (a warm start from a collapsed ring would stay collapsed); then a golden-section search in log T on the bracket around the best coarse
period, with the remaining solves. :class:`PeriodSearch` records every evaluation.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from ..errors import InputError
from ..problem.problem import Problem
from ..results.result import RingResult
from ..results.status import Status
from ..ring.build import compile_mode
from ..simulation.simulate import simulate_result
from ..solver.pipeline import build_ring, resolve_options, solve
from .search import golden_section
from ..validation import integer

CRITERIA = {"closed-loop": "closed-loop average cost rate (nearest law, default gains)",
            "mean-cycle": "the mean cycle's cost rate l / T"}


@dataclasses.dataclass(frozen=True)
class PeriodEvaluation:
    """One period tried: T, the ring's status, the mean cycle's rate ``l / T``, the closed loop's
    rate and standard error (inf when not simulated, or when a rollout was lost), its fates and
    the criterion's value (inf for a ring that does not qualify)."""

    period: float
    status: str
    mean_cycle_rate: float
    closed_loop_rate: float
    closed_loop_stderr: float
    fates: dict
    criterion: float
    stage: str

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class PeriodSearch:
    """The free period's outcome: ``result`` (the ring at the best period, its ``period_search``
    this record, :meth:`to_dict`; ``periodic_ocp.plotting.plot_period_search`` draws it), ``period`` (T found),
    ``bounds``, ``evaluations`` (every period tried, in order), ``criterion`` (what was
    minimised) and ``found`` (False when no period had a finite criterion: then ``result`` is the
    last ring solved and must not be taken as the answer)."""

    result: RingResult
    period: float
    bounds: tuple
    evaluations: tuple
    criterion: str
    found: bool

    def to_dict(self) -> dict:
        """JSON-able: the period found, the bounds, the criterion's name and every evaluation."""
        return dict(period=self.period, bounds=list(self.bounds), criterion=self.criterion, found=self.found,
                    evaluations=[e.to_dict() for e in self.evaluations])


def coverings(means: np.ndarray) -> int:
    """How many times the ring's means (N, n) go round their cycle: 1 plus the interior returns
    to the first node (a local minimum of ``|x_j - x_0|`` below a tenth of the cycle's diameter,
    for j between N / 8 and N - N / 8)."""
    N = means.shape[0]
    d = np.linalg.norm(means - means[0], axis=1)
    diameter = float(d.max())
    if diameter == 0.0:
        return 1
    lo, hi = max(1, N // 8), N - max(1, N // 8)
    inner = d[lo:hi]
    dips = (inner[1:-1] < inner[:-2]) & (inner[1:-1] <= inner[2:]) & (inner[1:-1] < 0.1 * diameter)
    return 1 + int(dips.sum())


def validate_bounds(bounds, field: str = "period_bounds") -> tuple[float, float]:
    """``(lo, hi)`` with ``0 < lo < hi``, both finite; InputError(field) otherwise."""
    try:
        lo, hi = (float(b) for b in bounds)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a pair (lo, hi) of numbers with 0 < lo < hi, got {bounds!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise InputError(field, f"must satisfy 0 < lo < hi, both finite; got ({lo:g}, {hi:g})")
    return lo, hi


def require_runtime_step(problem: Problem, options, field: str = "compile") -> None:
    """InputError(field) when the options compile the step h into the code (``compile`` "on":
    the riccati gains' discrete model is compiled for each h), so that every period tried would
    compile; a free period needs h as a runtime input."""
    if compile_mode(problem, options) == "on":
        raise InputError(field, "with compile 'on' the riccati gains' discrete model is compiled for each "
                                "step h, so h is not a runtime input and every period tried would compile; "
                                "use compile 'background' (the default) or 'off' with a free period")


class _Search:
    """The periods a free-period search has tried: each one's ring solved (warm-started from the
    nearest period with a finite criterion) and rated (:meth:`evaluate`)."""

    def __init__(self, problem: Problem, N: int, seed, options, ring, criterion: str, rollouts: int,
                 periods: int, sim_seed: int, log):
        self.problem, self.N, self.seed, self.options, self.ring = problem, N, seed, options, ring
        self.criterion, self.rollouts, self.periods, self.sim_seed, self.log = (criterion, rollouts, periods,
                                                                                 sim_seed, log)
        self.done: dict[float, tuple[PeriodEvaluation, RingResult]] = {}

    def evaluate(self, T: float, stage: str) -> float:
        """Solve and rate the ring at period T; returns the criterion (inf: not qualified)."""
        good = [t for t, (ev, _) in self.done.items() if math.isfinite(ev.criterion)]
        X0 = self.done[min(good, key=lambda t: abs(math.log(t / T)))][1].means if good else None
        result = solve(self.problem, self.N, T, X0=X0, seed=self.seed, options=self.options, ring=self.ring)
        rounds = coverings(result.means) if result.converged else 1
        flat = result.status is Status.COLLAPSED
        qualified = result.converged and rounds == 1
        rate, err, fates = self._closed_loop(result) if qualified and self.criterion == "closed-loop" else (
            math.inf, math.inf, {})
        if rounds > 1:
            stage += f"; the ring goes round its cycle {rounds} times"
        if flat:
            stage += "; the ring collapsed onto a fixed point"
        value = rate if self.criterion == "closed-loop" else float(result.mean_cycle_rate) if qualified else math.inf
        ev = PeriodEvaluation(period=T, status=result.status.value, mean_cycle_rate=float(result.mean_cycle_rate),
                              closed_loop_rate=rate, closed_loop_stderr=err, fates=fates, criterion=value,
                              stage=stage)
        self.done[T] = (ev, result)
        if self.log is not None:
            loop = (f"{rate:.5g} +- {err:.2g}" if math.isfinite(rate) else f"lost ({fates})" if fates
                    else "not simulated")
            self.log(f"T = {T:.5g} ({stage}): ring {ev.status}, mean cycle {ev.mean_cycle_rate:.5g}, "
                     f"closed loop {loop}")
        return value

    def _closed_loop(self, result: RingResult) -> tuple[float, float, dict]:
        """The closed loop's rate, its standard error and the fates; the rate inf unless every
        rollout ran to the end."""
        roll = simulate_result(result, self.problem, "nearest", steps=self.periods * result.N,
                               rollouts=self.rollouts, seed=self.sim_seed, burn_in=result.N, integrator="rk4",
                               substeps=4)
        fates = roll.summary()["fates"]
        if fates["ok"] == self.rollouts:
            return roll.closed_loop_rate, roll.closed_loop_stderr, fates
        return math.inf, math.inf, fates


def free_period(problem: Problem, bounds=None, *, N: Optional[int] = None, seed: Optional[int] = 0,
                options=None, plan=None, max_solves: int = 15, coarse: int = 6, rollouts: int = 8,
                periods: int = 20, sim_seed: int = 2024, log: Optional[Callable[[str], None]] = None,
                criterion: str = "closed-loop", **option_overrides) -> PeriodSearch:
    """Choose the ring's period in ``bounds`` = (lo, hi) (default: half and twice the problem's)
    to minimise the closed-loop average cost rate (``criterion="closed-loop"``) or the mean
    cycle's rate (``"mean-cycle"``; module docstring), in at most ``max_solves`` ring solves
    (``coarse`` of them spread over the bounds first). The search's record is also in
    ``PeriodSearch.result.period_search``. ``options``, ``plan`` and ``option_overrides`` are resolved as by
    :func:`periodic_ocp.solver.pipeline.solve`; ``log`` gets one line per evaluation."""
    if criterion not in CRITERIA:
        raise InputError("criterion", f"choose from {', '.join(CRITERIA)}, got {criterion!r}")
    lo, hi = validate_bounds((0.5 * problem.period, 2.0 * problem.period) if bounds is None else bounds)
    max_solves = integer("max_solves", max_solves, 3)
    coarse = integer("coarse", coarse, 3)
    if coarse > max_solves:
        raise InputError("coarse", f"must be at most max_solves = {max_solves}, got {coarse}")
    rollouts = integer("rollouts", rollouts, 2)
    periods = integer("periods", periods, 2)
    N = problem.N if N is None else N
    options = resolve_options(options, plan, **option_overrides)
    require_runtime_step(problem, options)
    search = _Search(problem, N, seed, options, build_ring(problem, N, lo, options), criterion, rollouts, periods,
                     sim_seed, log)
    grid = np.geomspace(lo, hi, coarse)
    values = np.array([search.evaluate(float(T), "coarse") for T in grid])
    if np.isfinite(values).any():
        k = int(np.argmin(values))
        a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, coarse - 1)])
        # golden section in log T on [a, b]: the best coarse point is inside (or at an edge)
        golden_section(lambda logT: search.evaluate(math.exp(logT), "golden section"), math.log(a), math.log(b),
                       max_solves - len(search.done))
    return _outcome(search, (lo, hi), criterion)


def _outcome(search: _Search, bounds: tuple, criterion: str) -> PeriodSearch:
    """The search's record, attached to the best period's result (so that a saved file records
    how its period was chosen)."""
    evaluations = tuple(ev for ev, _ in search.done.values())
    finite = [ev for ev in evaluations if math.isfinite(ev.criterion)]
    pick = min(finite, key=lambda ev: ev.criterion) if finite else evaluations[-1]
    found = PeriodSearch(result=search.done[pick.period][1], period=pick.period, bounds=bounds,
                         evaluations=evaluations, criterion=CRITERIA[criterion], found=bool(finite))
    return dataclasses.replace(found, result=dataclasses.replace(found.result, period_search=found.to_dict()))
