"""The result object of a solve (:class:`RingResult`): the cycle, its posterior and gains, the
solve's record; saved and loaded by :mod:`periodic_ocp.results.file_format`.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any, Optional

import numpy as np

from ..errors import InputError
from .file_format import ARRAY_FIELDS, check_result, read_fields, write_result
from .sampling import CycleSample, sample_cycle
from .status import Status

GAIN_SOURCES = ("ring", "chain", "riccati")


@dataclasses.dataclass(frozen=True)
class RingResult:
    """Everything a solve produced. Arrays are read-only.

    status: :class:`Status`; ``converged`` is True only for ``Status.CONVERGED``.
    means: (N, n) the limit cycle (posterior means). controls: (N, m) feed-forward controls.
    cov: (N, n, n) marginals ``S_i``; cov_next: (N, n, n) ``S_{i+1,i} = cov(x_{i+1}, x_i)`` (node
    N's coordinates are node 0's, before the closure). gains_ring, gains_chain: (N, n, n) feedback
    gains (ring conditional / unrolled chain), already mapped through the closure. These four are
    None unless converged. multipliers: (N, r) in the exact singular-noise mode, else None.
    history: one dict per Newton/Ipopt iteration (keys ``HISTORY_KEYS``); of a recipe's last stage
    only, each stage's own in ``recipe`` (:meth:`stage_histories`).
    cost: l at the means; mean_cycle_rate: ``cost / period``, the mean cycle's deterministic rate
    (*not* the stochastic average cost of the closed loop, ``Rollouts.closed_loop_rate`` from
    :mod:`periodic_ocp.simulation.simulate`; ``cost_rate`` is its old name, kept for one release).
    problem_spec: the name or path the problem was loaded by, if known. problem_source: where the
    problem came from (:func:`periodic_ocp.problem.loading.problem_source`: a registered name, or a file
    and the SHA-256 of its source), what :func:`periodic_ocp.results.provenance.problem_for_result` rebuilds
    it from. problem_fingerprint: the problem's drift, noise, cost and sigma at a few of the
    means (:func:`periodic_ocp.results.fingerprint.problem_fingerprint`), what the rebuilt problem is checked against; ``{}``
    when not recorded (a file written before it existed).
    """

    status: Status
    message: str
    iterations: int
    history: tuple
    means: np.ndarray
    controls: np.ndarray
    cost: float
    mean_cycle_rate: float
    N: int
    period: float
    n: int
    m: int
    problem_name: str
    problem_params: dict  # problem_spec (below): the name or path it was loaded by, if known
    state_names: tuple
    options: dict
    closure_P: np.ndarray
    closure_c: np.ndarray
    continuation_periods: tuple = ()
    continuation_floors: tuple = ()
    problem_spec: str = ""
    hessian_nnz: int = 0
    hessian_shape: tuple = (0, 0)
    build_seconds: float = 0.0
    solve_seconds: float = 0.0
    posterior_seconds: float = 0.0
    compile_seconds: float = 0.0  # part of build_seconds spent compiling C (0: from the cache)
    ridge_shift: float = 0.0
    runtime_params: dict = dataclasses.field(default_factory=dict)  # Problem.runtime_params' values
    # where the problem came from (periodic_ocp.problem.loading.problem_source); {}: not recorded
    problem_source: dict = dataclasses.field(default_factory=dict)
    # the problem's values at a few nodes of the cycle (problem_fingerprint); {}: not recorded
    problem_fingerprint: dict = dataclasses.field(default_factory=dict)
    # the free period's search that chose this period (periodic_ocp.studies.period_search); {}: none
    period_search: dict = dataclasses.field(default_factory=dict)
    # the problem's winding coordinates {name: turn} (Problem.winding), for plots; {}: none
    winding: dict = dataclasses.field(default_factory=dict)
    # a staged solve's stages, one dict each (StageReport.record: label "stage", params, status,
    # iterations, cost, times, and its iteration records "history"); (): not a recipe's result
    recipe: tuple = ()
    multipliers: Optional[np.ndarray] = None
    cov: Optional[np.ndarray] = None
    cov_next: Optional[np.ndarray] = None
    gains_ring: Optional[np.ndarray] = None
    gains_chain: Optional[np.ndarray] = None
    gains_riccati: Optional[np.ndarray] = None  # floor mode only

    def __post_init__(self):
        object.__setattr__(self, "status", Status(self.status))
        for name in ARRAY_FIELDS:
            a = getattr(self, name)
            if a is not None:
                a = np.array(a, dtype=float)
                a.setflags(write=False)
                object.__setattr__(self, name, a)
        object.__setattr__(self, "state_names", tuple(self.state_names))
        object.__setattr__(self, "recipe", tuple(self.recipe))
        object.__setattr__(self, "hessian_shape", tuple(int(s) for s in self.hessian_shape))
        object.__setattr__(self, "continuation_periods", tuple(float(t) for t in self.continuation_periods))
        object.__setattr__(self, "continuation_floors", tuple(float(t) for t in self.continuation_floors))

    # ---- derived ------------------------------------------------------------------------------
    @property
    def converged(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def h(self) -> float:
        return self.period / self.N

    @property
    def next_means(self) -> np.ndarray:
        """Successor means (N, n): ``xbar_{i+1}``, with ``P xbar_0 + c`` after the last node."""
        nxt = np.roll(self.means, -1, axis=0)
        nxt[-1] = self.closure_P @ self.means[0] + self.closure_c
        return nxt

    @property
    def gains(self) -> Optional[np.ndarray]:
        """The default gains (``options["gains"]``), (N, n, n); None where the result has none."""
        return getattr(self, f"gains_{self.gain_source()}")

    def gain_source(self, source: str = "default") -> str:
        """The gain source ``source`` names: one of :data:`GAIN_SOURCES`, ``"default"`` the
        result's ``options["gains"]``; InputError("gains") for any other name."""
        name = self.options.get("gains", "chain") if source == "default" else source
        if name not in GAIN_SOURCES:
            raise InputError("gains", f"must be 'default', 'ring', 'chain' or 'riccati', got {source!r}")
        return name

    def gains_from(self, source: str = "default") -> np.ndarray:
        """The feedback gains (N, n, n) of source ``source`` (:meth:`gain_source`); InputError("gains")
        where the result has none of that source."""
        name = self.gain_source(source)
        K = getattr(self, f"gains_{name}")
        if K is None:
            raise InputError("gains", f"the result has no {name!r} gains (the riccati source needs the "
                                      "noise-floor mode: a result of the exact singular-noise mode has none); "
                                      "choose 'ring' or 'chain', or solve again with singular_noise='floor'")
        return K

    @property
    def cost_rate(self) -> float:
        """The old name of :attr:`mean_cycle_rate`, kept for one release (deprecated)."""
        warnings.warn("RingResult.cost_rate is now RingResult.mean_cycle_rate (the mean cycle's rate l / T, "
                      "not the closed loop's); the old name goes in the next release", DeprecationWarning,
                      stacklevel=2)
        return self.mean_cycle_rate

    def sample(self, t, *, gains: str = "default", problem=None, wrap: bool = False) -> CycleSample:
        """The cycle at times ``t`` (a number or (K,) numbers >= 0, past one period through the
        closure): state and covariance interpolated between nodes, gain and feed-forward control
        held over each step, winding coordinates unwrapped unless ``wrap``
        (:func:`periodic_ocp.results.sampling.sample_cycle`, which says what ``problem`` is for).

        >>> s = result.sample(np.linspace(0, result.period, 200))   # doctest: +SKIP
        >>> s.state.shape, s.cov.shape, s.gains.shape, s.controls.shape   # doctest: +SKIP
        ((200, n), (200, n, n), (200, n, n), (200, m))
        """
        return sample_cycle(self, t, gains=gains, problem=problem, wrap=wrap)

    def history_array(self, key: str) -> np.ndarray:
        """One history column over iterations: (iterations,)."""
        return np.array([h[key] for h in self.history], dtype=float)

    def stage_histories(self) -> list[tuple[str, str, tuple]]:
        """``(label, status, history)`` per stage of the solve: a recipe's every stage, else one
        (the problem's name, the result's status, :attr:`history`)."""
        if self.recipe:
            return [(st["stage"], st["status"], tuple(st["history"])) for st in self.recipe]
        return [(self.problem_name, self.status.value, self.history)]

    def summary(self) -> dict[str, Any]:
        """JSON-able scalars, as ``periodic-ocp solve --json`` prints them."""
        return dict(
            status=self.status.value, converged=self.converged, message=self.message,
            iterations=self.iterations, solve_seconds=self.solve_seconds,
            build_seconds=self.build_seconds, compile_seconds=self.compile_seconds,
            posterior_seconds=self.posterior_seconds,
            cost=self.cost, mean_cycle_rate=self.mean_cycle_rate, cost_rate=self.mean_cycle_rate,
            period=self.period, N=self.N, n=self.n,
            m=self.m, h=self.h, hessian_nnz=self.hessian_nnz, hessian_shape=list(self.hessian_shape),
            problem=self.problem_name, backend=self.options.get("backend"),
            hessian=self.options.get("hessian"), singular_noise=self.options.get("singular_noise"),
            continuation_periods=list(self.continuation_periods),
        )

    # ---- files --------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write to ``path`` (``.npz``, :mod:`periodic_ocp.results.file_format`); returns the path.
        Atomic: all or nothing."""
        return write_result(self, Path(path))

    @classmethod
    def load(cls, path) -> "RingResult":
        """Read a file written by :meth:`save`; raises :class:`~periodic_ocp.errors.ResultFileError`
        if it is not one."""
        result = cls(**read_fields(path))
        check_result(result, Path(path))
        return result
