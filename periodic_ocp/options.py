"""Solver options as validated, immutable data.

An unknown or misspelled option is an error that suggests the closest valid name, never silently
ignored; every value is checked on construction, so a bad option fails before any work is done.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from typing import Any, Mapping

from .errors import InputError
from .validation import choice as _choice, integer as _integer, positive_float as _positive

BACKENDS = ("newton", "ipopt")
HESSIANS = ("exact", "gauss-newton")
SINGULAR_NOISE = ("floor", "exact")
GAIN_SOURCES = ("ring", "chain", "riccati")
COMPILE_MODES = ("background", "on", "off")
EDGE_FORMS = ("auto", "nodes", "symbolic")
CONTINUATION = ("auto", "period", "floor", "both", "none")
GLOBALIZATIONS = ("line-search", "trust-region")


# the largest chain_periods: a riccati pass of this many periods of a ring of N nodes takes N times
# as many node steps, seconds on the walker; a forged result file's 10**9 would never finish
MAX_CHAIN_PERIODS = 1001

@dataclasses.dataclass(frozen=True)
class Options:
    """Options of :func:`periodic_ocp.solve`.

    Ring model:
        hessian: ``"exact"`` (CasADi's exact Hessian, the paper's quadratic dynamics model, eq. 9)
            or ``"gauss-newton"`` (drops the second-order dynamics term U: eq. 8; under Ipopt in
            the exact singular-noise mode also the constraints' curvature).
        singular_noise: ``"floor"`` (Sigma + noise_floor * h * I, a proper Gaussian) or
            ``"exact"`` (residual components outside range B are equality constraints).
        noise_floor: eps of the floor treatment, in the units of sigma^2 B B^T.
    Solver:
        backend: ``"newton"`` (the custom damped Newton loop, eq. 7) or ``"ipopt"``.
        max_iter: iteration limit.
        gtol: stop when the largest gradient component of the negative log-likelihood is below
            this (the likelihood is dimensionless, so an absolute tolerance is meaningful) ...
        xtol: ... and the largest Newton step component is below ``xtol * (1 + max|x|)``.
        armijo: sufficient-decrease constant of the backtracking line search.
        min_step: line search gives up below this step length.
        reg_min, reg_max: range of the extra diagonal shift added when the Hessian is not
            positive definite (inertia correction, grown 8x per try as in Ipopt): from
            ``reg_min`` (absolute) to ``reg_max * max(1, max|diag H|)`` (relative, so that it
            suits problems of any scale).
        ridge: relative size of the diagonal shift always present in the Newton matrix and in
            the posterior precision, in units of the control-cost curvature
            ``1 / (h sigma^2 lambda_min(B^T B))`` (at least 1000 k eps max|diag H|). The ring's
            phase direction has an exponentially small curvature of either sign (a sum over a
            smooth periodic cycle is spectrally insensitive to sliding it), so H is singular
            there to working precision; the shift pins that mode (variance 1/shift) and moves
            the physical curvatures by a relative ``ridge``. See
            :func:`periodic_ocp.solver.newton.ridge_shift`.
        globalization: how the floor-mode Newton loop is kept on course far from the solution:
            ``"line-search"`` (inertia correction by a diagonal shift, then Armijo backtracking)
            or ``"trust-region"`` (More-Sorensen: the exact model minimised in a ball of radius
            ``tr_radius``, adapted between ``0`` and ``tr_radius_max``; a step is taken when the
            actual decrease is at least ``tr_accept`` of the predicted one; ``tr_subproblem_iter``
            secular-equation iterations per step). See :func:`periodic_ocp.solver.newton._trust_region`
            for when the trust region pays.
        compile: ``"background"`` (the default), ``"on"`` or ``"off"``: whether the ring's
            Functions run as compiled C (generated once and cached on disk; for large models
            many times faster than CasADi's virtual machine). ``"on"`` waits for the compiles
            before the first iteration; ``"background"`` starts at once in the virtual machine,
            compiles meanwhile and switches to each library between iterations as it lands
            (:mod:`periodic_ocp.ring.background`), and does not compile problems too small
            to pay (the oscillator); ``"off"`` never compiles. ``True`` and ``False`` mean
            ``"on"`` and ``"off"``.
        edge_form: ``"auto"`` (the default), ``"nodes"`` or ``"symbolic"``: how the ring's edge
            derivatives are built. ``"nodes"`` (constant noise B only) assembles each edge's
            value, gradient, Hessian and constraints in numpy from per-node derivatives of the
            problem's drift and cost (:mod:`periodic_ocp.ring.node_derivatives`), whose libraries one
            compile serves for every ring of the problem (both singular-noise modes, every N,
            floor and Hessian kind); ``"symbolic"`` differentiates each edge Function whole.
            They agree to rounding. ``"auto"``: nodes for a problem large enough to compile
            (:func:`periodic_ocp.ring.background.pays_to_compile`) with a constant B; else
            symbolic, cheaper for small problems (the oscillator: 0.29 against 0.51 ms an
            evaluation, the numpy assembly's overhead).
        threads: threads over which the ring's edge Hessians are evaluated (CasADi's threaded
            ``map``). ``0`` (the default) is automatic: one per CPU core when ``compile`` is on
            and one serial evaluation of the Hessians, timed at build, takes more than 5 ms
            (:data:`periodic_ocp.ring.mapped_edges.THREAD_MIN_SECONDS`); otherwise one. Starting the threads
            costs about a millisecond per call, so they pay on the walker (57 ms serial, 29 ms
            on two threads) and not on the oscillator. The cheap value and first-order
            Functions always stay serial. The numbers are the same either way (tested).
        continuation: ``"auto"`` (the default: first the plain solve at T from the start; only
            if it fails, runs out of ``max_iter`` or collapses onto a fixed point, the
            ``"period"`` continuation from the same start; see :mod:`periodic_ocp.solver.mean` for the
            decision and its measurements), ``"period"`` (solve first at
            ``continuation_start * T``, then bring the period down to T in geometric stages of
            ratio at most ``continuation_ratio``), ``"floor"`` (the noise floor brought down from
            ``floor_start`` by at most ``floor_ratio`` per stage), ``"both"``, or ``"none"``;
            see :func:`periodic_ocp.solver.mean.continuation_stages`.
        collapse_tol: under ``"auto"``, the plain solve has collapsed when the nodes' RMS
            distance from their centroid falls to ``collapse_tol`` times the start's (a ring
            shrunk onto one state); it is then stopped (Newton: at that iteration) and the
            period continuation runs. In (0, 1).
        fixed_point: what a ring that converges onto one state is: ``"collapsed"`` (the status
            of that name: no cycle, so no posterior and no gains, exit 1 with what to try) or
            ``"accept"`` (a regulator, whose optimum is a point: the result is converged, and
            its gains are the stationary LQR law there).
    Posterior and policy:
        gains: default source of feedback gains: ``"ring"`` (the ring's own pairwise
            conditional) or ``"chain"`` (the local model unrolled into an open chain; see
            :mod:`periodic_ocp.control.policies` for why this is the default).
        chain_periods: periods in the unrolled chain and the riccati pass (odd, 3 to
            :data:`MAX_CHAIN_PERIODS`: a pass costs this many times the ring's N node steps).
    Ipopt:
        ipopt: extra Ipopt options (name -> number or string), passed through.
    """

    backend: str = "newton"
    hessian: str = "exact"
    singular_noise: str = "floor"
    noise_floor: float = 1e-6
    max_iter: int = 200
    gtol: float = 1e-7
    xtol: float = 1e-9
    armijo: float = 1e-4
    min_step: float = 1e-10
    reg_min: float = 1e-8
    reg_max: float = 10.0
    ridge: float = 1e-8
    globalization: str = "line-search"
    tr_radius: float = 1.0
    tr_radius_max: float = 1e3
    tr_accept: float = 1e-4
    tr_subproblem_iter: int = 10
    compile: str = "background"
    edge_form: str = "auto"
    threads: int = 0
    continuation: str = "auto"
    continuation_start: float = 1.6
    continuation_ratio: float = 1.3
    floor_start: float = 1e-1
    floor_ratio: float = 10.0
    collapse_tol: float = 1e-3
    fixed_point: str = "collapsed"
    gains: str = "chain"
    chain_periods: int = 5
    ipopt: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        _choice("backend", self.backend, BACKENDS)
        _choice("hessian", self.hessian, HESSIANS)
        _choice("singular_noise", self.singular_noise, SINGULAR_NOISE)
        _choice("gains", self.gains, GAIN_SOURCES)
        _choice("continuation", self.continuation, CONTINUATION)
        _choice("globalization", self.globalization, GLOBALIZATIONS)
        for name in ("tr_radius", "tr_radius_max"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        if self.tr_radius > self.tr_radius_max:
            raise InputError("tr_radius", f"must be at most tr_radius_max ({self.tr_radius_max}), got {self.tr_radius}")
        tra = _positive("tr_accept", self.tr_accept)
        if tra >= 0.25:
            raise InputError("tr_accept", f"must be in (0, 0.25), got {tra}")
        object.__setattr__(self, "tr_accept", tra)
        object.__setattr__(self, "tr_subproblem_iter", _integer("tr_subproblem_iter", self.tr_subproblem_iter, 1))
        if isinstance(self.compile, bool):
            object.__setattr__(self, "compile", "on" if self.compile else "off")
        _choice("compile", self.compile, COMPILE_MODES)
        _choice("edge_form", self.edge_form, EDGE_FORMS)
        object.__setattr__(self, "threads", _integer("threads", self.threads, 0))
        start = _positive("continuation_start", self.continuation_start)
        if start < 1:
            raise InputError("continuation_start", f"must be >= 1 (a factor on the period), got {start}")
        ratio = _positive("continuation_ratio", self.continuation_ratio)
        if ratio <= 1:
            raise InputError("continuation_ratio", f"must be > 1, got {ratio}")
        object.__setattr__(self, "floor_start", _positive("floor_start", self.floor_start))
        fr = _positive("floor_ratio", self.floor_ratio)
        if fr <= 1:
            raise InputError("floor_ratio", f"must be > 1, got {fr}")
        object.__setattr__(self, "floor_ratio", fr)
        ct = _positive("collapse_tol", self.collapse_tol)
        if ct >= 1:
            raise InputError("collapse_tol", f"must be in (0, 1), got {ct}")
        object.__setattr__(self, "collapse_tol", ct)
        if self.fixed_point not in ("collapsed", "accept"):
            raise InputError("fixed_point", f"must be 'collapsed' or 'accept', got {self.fixed_point!r}")
        object.__setattr__(self, "continuation_start", start)
        object.__setattr__(self, "continuation_ratio", ratio)
        for name in ("noise_floor", "gtol", "xtol", "min_step", "reg_min", "reg_max", "ridge"):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        armijo = _positive("armijo", self.armijo)
        if armijo >= 0.5:
            raise InputError("armijo", f"must be in (0, 0.5), got {armijo}")
        object.__setattr__(self, "armijo", armijo)
        if self.reg_min >= self.reg_max:
            raise InputError("reg_min", f"must be below reg_max ({self.reg_max}), got {self.reg_min}")
        object.__setattr__(self, "max_iter", _integer("max_iter", self.max_iter, 1))
        cp = _integer("chain_periods", self.chain_periods, 3)
        if cp % 2 == 0:
            raise InputError("chain_periods", f"must be odd (the middle period is used), got {cp}")
        if cp > MAX_CHAIN_PERIODS:
            raise InputError("chain_periods", f"must be at most {MAX_CHAIN_PERIODS} (a pass takes this many "
                                              f"times N node steps), got {cp}")
        object.__setattr__(self, "chain_periods", cp)
        if not isinstance(self.ipopt, Mapping):
            raise InputError("ipopt", "must be a mapping of Ipopt option names to values")
        for k, v in self.ipopt.items():
            if not isinstance(k, str) or not isinstance(v, (int, float, str)) or isinstance(v, bool):
                raise InputError("ipopt", f"option {k!r}: names are strings, values numbers or strings")
        object.__setattr__(self, "ipopt", dict(self.ipopt))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None = None, **overrides) -> "Options":
        """Build from a mapping (e.g. a result file's metadata); unknown names are errors."""
        merged = dict(values or {})
        merged.update(overrides)
        _check_names(merged)
        return cls(**merged)

    def replace(self, **changes) -> "Options":
        return Options.from_mapping(self.to_dict(), **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["ipopt"] = dict(self.ipopt)
        return d


def _check_names(values: Mapping[str, Any]) -> None:
    """Refuse a name that is not an option, suggesting the closest one."""
    known = {f.name for f in dataclasses.fields(Options)}
    for key in values:
        if key not in known:
            close = difflib.get_close_matches(key, sorted(known), n=1)
            hint = f"; did you mean {close[0]!r}?" if close else f"; valid options: {', '.join(sorted(known))}"
            raise InputError(key, f"unknown option{hint}")


def _named_init(init):
    """The dataclass ``__init__`` with :func:`_check_names` first, so that ``Options(foo=1)``
    suggests the closest name as the mapping form does (not Python's plain TypeError)."""
    @functools.wraps(init)
    def checked(self, *args, **kwargs):
        _check_names(kwargs)
        init(self, *args, **kwargs)
    return checked


Options.__init__ = _named_init(Options.__init__)
