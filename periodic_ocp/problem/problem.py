"""The Problem data type: what a periodic stochastic optimal control problem *is*.

A problem is the controlled Ito diffusion and its cost (paper eqs. 1-2)::

    dx = a(x) dt + B(x) (u dt + sigma dw),      cost rate  q(x) + |u|^2 / (2 sigma^2)

stored as immutable data: CasADi Functions for ``a``, ``B`` and ``q``, the noise scale, names of
the state components, a default ring size and period, a generator of initial guesses, and the
periodic closure ``x_N = P x_0 + c`` (identity and zero by default; a rotating angle or a mirrored
gait is a ring too). Values the user sweeps (a target speed, say) may be *runtime parameters*: the
Functions then take them as a second input, and the compiled code is shared by every value
(``Problem.runtime_params``). Problem modules are pure factories ``make_problem(**params) -> Problem``;
how to solve a problem is a :class:`periodic_ocp.problem.plan.SolvePlan`, and
:mod:`periodic_ocp.problem.loading` finds both by name, entry point or file path.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Optional

import casadi as ca
import numpy as np

from ..errors import InputError
from . import batched as evaluation
from . import winding as winding_
from .closure import closure_order
from ..validation import finite_float, positive_float, validate_N, validate_period

InitialGuess = Callable[[int, float, np.random.Generator], np.ndarray]


def _as_function(name: str, fn, x: ca.SX | None, theta: ca.SX | None = None) -> ca.Function:
    if isinstance(fn, ca.Function):
        return fn
    if x is None:
        raise InputError(name, "give a casadi.Function, or expressions together with the symbol x")
    expr = fn if isinstance(fn, (ca.SX, ca.MX)) else type(x)(ca.DM(fn))
    if theta is None:
        return ca.Function(name, [x], [expr], ["x"], [name])
    return ca.Function(name, [x, theta], [expr], ["x", "theta"], [name])


@dataclasses.dataclass(frozen=True)
class Problem:
    """A periodic stochastic optimal control problem (immutable).

    Fields:
        name: short identifier, e.g. ``"oscillator"``.
        drift: ``casadi.Function`` x (n,) -> a(x) (n,).
        noise: ``casadi.Function`` x (n,) -> B(x) (n, m); m noise/control channels.
        cost: ``casadi.Function`` x (n,) -> q(x) scalar.
        sigma: noise scale (finite, > 0).
        state_names: n names.
        N: default ring size (>= 3).
        period: default period T (> 0); the Euler step is ``h = T / N``.
        initial_guess: ``f(N, period, rng) -> (N, n)`` array of node states; None means the
            default start (:meth:`make_initial_guess`).
        closure_P: (n, n) matrix and closure_c: (n,) offset, ``x_N = P x_0 + c``.
        noise_perp: optional ``casadi.Function`` x -> (n, n - m) orthonormal basis of the complement
            of range B(x); needed by the exact singular-noise mode only when B depends on x.
        params: the factory parameters (JSON-able), kept in result files' metadata.
        runtime_params: ``{name: value}`` of parameters that ``drift`` and ``cost`` may take as
            a second input ``theta`` (k,), in this mapping's order. The fields ``drift``,
            ``noise`` and ``cost`` then hold the Functions of x alone at these values (what
            every numeric caller uses), and :meth:`parametric` the Functions of ``(x, theta)``.
            The ring and the discrete model are built and compiled from the parametric ones,
            with ``theta`` an input like the step h: problems that differ only in these values
            share one compiled library, and one ring solves them all
            (:meth:`with_runtime_params`, ``solve(..., ring=)``). Why: each new value of a
            factory parameter is a new problem, and the walker's libraries take minutes to
            compile. The noise B may not depend on them (the ring factors a constant B once).
        runtime_param_bounds: ``{name: (lo, hi)}``: the open interval a runtime parameter's value
            must lie in (``None``: unbounded on that side), checked whenever values are set
            (:meth:`with_runtime_params`, result files): a value the model cannot take, such as a
            smoothing of 0, is refused by name instead of reaching the compiled code.
        winding: ``{state name: turn}`` of the coordinates that live on a circle (an angle that
            keeps turning: ``{"theta": 2 * pi}``); a closure may shift them by whole turns only, and
            everything that compares a state with the ring takes their difference modulo the turn
            (:mod:`periodic_ocp.problem.winding`). A closure that never returns otherwise is refused,
            naming the coordinate to declare.
        fall_test: optional ``f(X (R, n)) -> (R,) bool``, True where a state has failed in a way
            the model cannot recover from (a walker fallen: trunk low, a body point through the
            ground); the simulator stops such a rollout at that step (its fate ``"fallen"``,
            :class:`periodic_ocp.simulation.simulate.Rollouts`). Not part of the model: it takes no part in
            equality or in the compiled code (:meth:`compiled_from`).
        metrics: optional ``f(problem, X (N, n), period) -> dict`` of physical measures of a cycle
            (a legged robot's: its speed, loaded slide, penetration, peak force, stance and
            lift per foot; :func:`periodic_ocp.legged.metrics.gait_metrics`), which the command
            line's ``solve`` prints and puts in its JSON. Not part of the model, like ``fall_test``.
    """

    name: str
    drift: ca.Function
    noise: ca.Function
    cost: ca.Function
    sigma: float
    state_names: tuple
    N: int = 100
    period: float = 1.0
    initial_guess: Optional[InitialGuess] = None
    closure_P: Optional[np.ndarray] = None
    closure_c: Optional[np.ndarray] = None
    noise_perp: Optional[ca.Function] = None
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    runtime_params: Mapping[str, float] = dataclasses.field(default_factory=dict)
    runtime_param_bounds: Mapping[str, tuple] = dataclasses.field(default_factory=dict)
    winding: Mapping[str, float] = dataclasses.field(default_factory=dict)
    fall_test: Optional[Callable[[np.ndarray], np.ndarray]] = dataclasses.field(default=None, compare=False)
    metrics: Optional[Callable[..., dict]] = dataclasses.field(default=None, compare=False)
    # {field: (Function of (x, theta), the Function of x derived from it)}, filled in
    # __post_init__; an init field only so that dataclasses.replace carries it (see there)
    _parametric: Optional[dict] = dataclasses.field(default=None, repr=False, compare=False)

    def __post_init__(self):
        self._bind_runtime_params()
        n = self.drift.size1_in(0)
        if self.drift.size2_in(0) != 1 or n < 1:
            raise InputError("drift", f"input must be a column x of shape (n, 1), got {self.drift.size_in(0)}")
        if self.drift.size_out(0) != (n, 1):
            raise InputError("drift", f"a(x) must have shape ({n}, 1) to match x, got {self.drift.size_out(0)}")
        for field in ("noise", "cost"):
            if getattr(self, field).size_in(0) != (n, 1):
                raise InputError(field, f"input must be x of shape ({n}, 1), got "
                                        f"{getattr(self, field).size_in(0)}")
        n_rows, m = self.noise.size_out(0)
        if n_rows != n or m < 1 or m > n:
            raise InputError("noise", f"B(x) must have shape ({n}, m) with 1 <= m <= {n}, got {(n_rows, m)}")
        if self.cost.size_out(0) != (1, 1):
            raise InputError("cost", f"q(x) must be a scalar, got shape {self.cost.size_out(0)}")
        object.__setattr__(self, "sigma", positive_float("sigma", self.sigma))
        names = tuple(str(s) for s in self.state_names)
        if len(names) != n:
            raise InputError("state_names", f"need {n} names (one per state), got {len(names)}")
        object.__setattr__(self, "state_names", names)
        object.__setattr__(self, "N", validate_N(self.N))
        object.__setattr__(self, "period", validate_period(self.period))
        P = np.eye(n) if self.closure_P is None else np.array(self.closure_P, dtype=float)
        c = np.zeros(n) if self.closure_c is None else np.array(self.closure_c, dtype=float).reshape(-1)
        if P.shape != (n, n) or not np.all(np.isfinite(P)):
            raise InputError("closure_P", f"must be a finite ({n}, {n}) matrix, got shape {P.shape}")
        if c.shape != (n,) or not np.all(np.isfinite(c)):
            raise InputError("closure_c", f"must be a finite vector of length {n}, got shape {c.shape}")
        rank = np.linalg.matrix_rank(P)
        if rank < n:  # x_N = P x_0 + c must be a map the ring can run backwards
            raise InputError("closure_P", f"must be invertible (rank {n}); this one has rank {rank}: "
                                          "a closure maps the last node onto the first state, e.g. the identity, a "
                                          "mirror or a permutation")
        P.setflags(write=False)
        c.setflags(write=False)
        object.__setattr__(self, "closure_P", P)
        object.__setattr__(self, "closure_c", c)
        object.__setattr__(self, "winding", winding_.validate(self.winding, names))
        turns = winding_.turns_vector(self.winding, names)
        turns.setflags(write=False)
        object.__setattr__(self, "_turns", turns)  # read by the laws every simulation step
        self._check_closure_returns()
        if self.noise_perp is not None:
            if not isinstance(self.noise_perp, ca.Function) or self.noise_perp.size_in(0) != (n, 1):
                raise InputError("noise_perp", f"must be a casadi.Function of x ({n}, 1)")
            if self.noise_perp.size_out(0) != (n, n - m):
                raise InputError("noise_perp", f"must return shape ({n}, {n - m}), got "
                                               f"{self.noise_perp.size_out(0)}")
        if self.initial_guess is not None and not callable(self.initial_guess):
            raise InputError("initial_guess", "must be callable as f(N, period, rng) -> (N, n) array")
        if self.metrics is not None and not callable(self.metrics):
            raise InputError("metrics", "must be None or callable as f(problem, X (N, n), period) -> dict")
        if self.fall_test is not None and not callable(self.fall_test):
            raise InputError("fall_test", f"must be None or callable as f(X (R, n)) -> (R,) bool, got "
                                          f"{type(self.fall_test).__name__}")
        object.__setattr__(self, "params", dict(self.params))

    def _check_closure_returns(self) -> None:
        """A shift on a coordinate not declared winding, which P leaves alone, never returns: it is
        refused here with what to declare. P must respect the winding coordinates
        (:func:`periodic_ocp.problem.winding.check`), and c shift them by whole turns
        (:func:`periodic_ocp.problem.winding.check_shift`)."""
        turns = self.turns
        winding_.check(self.closure_P, turns, self.state_names)
        winding_.check_shift(self.closure_c, turns, self.state_names)
        if self.has_identity_closure:
            return
        try:
            closure_order(self.closure_P, self.closure_c, turns=turns)
        except InputError:
            P, c = self.closure_P, self.closure_c
            # a coordinate P leaves alone and c shifts never comes back: name it and its turn
            free = [j for j in range(self.n) if turns[j] == 0 and c[j] != 0
                    and np.array_equal(P[j], np.eye(self.n)[j])]
            if free:
                hint = ", ".join(f"{self.state_names[j]!r}: {float(abs(c[j]))!r}" for j in free)
                raise InputError("closure_c", f"shifts {', '.join(repr(self.state_names[j]) for j in free)} "
                                              f"every period and the orbit never returns; if "
                                              f"{'it is an angle that keeps' if len(free) == 1 else 'they are angles that keep'} "
                                              f"turning, declare winding={{{hint}}} (a "
                                              "shift of whole turns), else close the ring without the shift") from None
            # any other closure of infinite order still solves (a ring closes through any P);
            # only a time-invariant law cannot be unfolded over it, and says so when asked

    @property
    def turns(self) -> np.ndarray:
        """Each state coordinate's turn (n,): the winding ones' (:attr:`winding`), 0 elsewhere."""
        return self._turns

    def _bind_runtime_params(self):
        """Validate ``runtime_params`` and the Functions, and set the fields to the Functions of
        x at the parameters' values (the parametric ones kept for :meth:`parametric`)."""
        if not isinstance(self.runtime_params, Mapping):
            raise InputError("runtime_params", "must be a mapping {name: value}")
        values = {}
        for name, value in self.runtime_params.items():
            if not isinstance(name, str) or not name.isidentifier():
                raise InputError("runtime_params", f"names must be identifiers, got {name!r}")
            values[name] = finite_float(f"runtime_params[{name!r}]", value)
        object.__setattr__(self, "runtime_params", values)
        object.__setattr__(self, "runtime_param_bounds", self._check_bounds(values))
        k = len(values)
        theta_value = ca.DM(list(values.values())) if k else ca.DM.zeros(0, 1)
        carried = self._parametric if isinstance(self._parametric, dict) else {}
        bound = {}
        for field in ("drift", "noise", "cost"):
            f = getattr(self, field)
            if not isinstance(f, ca.Function):
                raise InputError(field, f"must be a casadi.Function, got {type(f).__name__}")
            if field in carried and carried[field][1] is f:
                f = carried[field][0]  # dataclasses.replace: the field is the one derived here
            if f.n_out() != 1 or f.n_in() not in (1, 2):
                raise InputError(field, f"must map x (or x and the runtime parameters theta) to one "
                                        f"output, got {f.n_in()} inputs and {f.n_out()} outputs")
            if f.size2_in(0) != 1:
                raise InputError(field, f"input must be a column x of shape (n, 1), got {f.size_in(0)}")
            if f.n_in() == 2 and f.size_in(1) != (k, 1):
                raise InputError(field, f"takes theta of shape {f.size_in(1)}, but runtime_params has "
                                        f"{k} entries ({list(values)}); give theta shape ({k}, 1)")
            sym = ca.SX if f.is_a("SXFunction") else ca.MX
            x, theta = sym.sym("x", f.size1_in(0)), sym.sym("theta", k)
            if f.n_in() == 1:
                fp = ca.Function(f.name(), [x, theta], [f(x)], ["x", "theta"], [f.name_out(0)])
                fx = f
            else:
                fp = f
                fx = ca.Function(f.name(), [x], [f(x, theta_value)], ["x"], [f.name_out(0)])
            if field == "noise" and k and ca.depends_on(fp(x, theta), theta):
                raise InputError("noise", "B may not depend on the runtime parameters (the ring factors "
                                          "a constant B once at build); make it a factory parameter")
            bound[field] = (fp, fx)
            object.__setattr__(self, field, fx)
        object.__setattr__(self, "_parametric", bound)

    def _check_bounds(self, values: dict) -> dict:
        """Validate ``runtime_param_bounds`` and the values against them; returns the bounds as
        ``{name: (lo or None, hi or None)}`` of floats."""
        if not isinstance(self.runtime_param_bounds, Mapping):
            raise InputError("runtime_param_bounds", "must be a mapping {name: (lo, hi)}")
        bounds = {}
        for name, pair in self.runtime_param_bounds.items():
            if name not in values:
                raise InputError("runtime_param_bounds", f"bounds for {name!r}, which is not a runtime "
                                                         f"parameter (they are {sorted(values)})")
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
                raise InputError(f"runtime_param_bounds[{name!r}]", f"must be a pair (lo, hi) (None: "
                                                                    f"unbounded), got {pair!r}")
            lo, hi = (None if b is None else finite_float(f"runtime_param_bounds[{name!r}]", b) for b in pair)
            if lo is not None and hi is not None and not lo < hi:
                raise InputError(f"runtime_param_bounds[{name!r}]", f"needs lo < hi, got {pair!r}")
            v = values[name]
            if (lo is not None and not v > lo) or (hi is not None and not v < hi):
                inside = " and ".join(t for t in ((f"> {lo:g}" if lo is not None else ""),
                                                  (f"< {hi:g}" if hi is not None else "")) if t)
                raise InputError(f"runtime_params[{name!r}]", f"must be {inside}, got {v!r}")
            bounds[name] = (lo, hi)
        return bounds

    def parametric(self, field: str) -> ca.Function:
        """``drift``, ``noise`` or ``cost`` as a Function of ``(x (n,), theta (k,))``, ``theta``
        the :attr:`runtime_params` in their order (a zero-length input when there are none)."""
        if field not in self._parametric:
            raise InputError("field", f"must be 'drift', 'noise' or 'cost', got {field!r}")
        return self._parametric[field][0]

    def compiled_from(self) -> tuple:
        """What code compiled from this problem depends on, its runtime parameters' values
        excluded: the parametric drift, the noise, the parametric cost, noise_perp and sigma
        (parts for :func:`periodic_ocp.compiled.keys.provenance`)."""
        return (self.parametric("drift"), self.noise, self.parametric("cost"), self.noise_perp, self.sigma)

    @property
    def theta(self) -> np.ndarray:
        """The runtime parameters' values (k,), in their order."""
        return np.array(list(self.runtime_params.values()), dtype=float)

    def with_runtime_params(self, **values) -> "Problem":
        """This problem at other values of its runtime parameters (the same parametric
        Functions, so a ring built for one serves the other). ``params`` records them too."""
        unknown = sorted(set(values) - set(self.runtime_params))
        if unknown:
            raise InputError("runtime_params", f"unknown runtime parameters {unknown}; this problem's are "
                                               f"{sorted(self.runtime_params)} (others need the factory)")
        new = {**self.runtime_params, **values}
        params = {**self.params, **{k: v for k, v in values.items() if k in self.params}}
        return dataclasses.replace(self, runtime_params=new, params=params)

    # ---- sizes -------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """State dimension."""
        return self.drift.size1_in(0)

    @property
    def m(self) -> int:
        """Number of noise (and control) channels: the columns of B."""
        return self.noise.size2_out(0)

    @property
    def noise_is_constant(self) -> bool:
        """True when B does not depend on x (then its log-determinant term is constant)."""
        x = ca.SX.sym("x", self.n)
        return not ca.depends_on(self.noise(x), x)

    @property
    def has_identity_closure(self) -> bool:
        return bool(np.array_equal(self.closure_P, np.eye(self.n)) and not np.any(self.closure_c))

    # ---- numeric evaluation, batched over rows -----------------------------------------------
    def evaluate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """a, B and q for each row of X (R, n): returns (R, n), (R, n, m), (R,) (fresh arrays).

        One mapped CasADi Function evaluated through preallocated buffers, built once per R
        (:func:`periodic_ocp.problem.batched.evaluate`): rollouts call this every step.
        """
        return evaluation.evaluate(self, X)

    def eval_drift(self, X: np.ndarray) -> np.ndarray:
        """a(x) for each row of X: (R, n) -> (R, n)."""
        return self.evaluate(X)[0]

    def eval_noise(self, X: np.ndarray) -> np.ndarray:
        """B(x) for each row of X: (R, n) -> (R, n, m)."""
        return self.evaluate(X)[1]

    def eval_cost(self, X: np.ndarray) -> np.ndarray:
        """q(x) for each row of X: (R, n) -> (R,)."""
        return self.evaluate(X)[2]

    def make_initial_guess(self, N: int, period: float, seed: int | None = None) -> np.ndarray:
        """An (N, n) initial guess of the node states from the problem's generator, or without
        one the default start: every node state drawn from a standard normal with ``seed``, plus
        ``k / N`` of the closure's shift ``c`` at node k where P is the identity (a start that
        winds as the closure does). A start with every node at one state (zeros, say) is a fixed
        point that the ring never leaves; a random one of unit scale finds the paper's oscillator
        cycle from every seed tried (0 to 5). A problem whose states live on another scale should
        give its own ``initial_guess``."""
        rng = np.random.default_rng(seed)
        if self.initial_guess is None:
            X = rng.standard_normal((N, self.n))
            if np.array_equal(self.closure_P, np.eye(self.n)):
                X += np.outer(np.arange(N) / N, self.closure_c)
            return X
        return np.asarray(self.initial_guess(N, period, rng), dtype=float)

    def check_derivatives(self) -> None:
        """Raise ``InputError`` naming the field whose Function CasADi cannot differentiate.

        The ring (Newton, Ipopt) and the baselines (DDP, transcription) all need exact first and
        second derivatives; a ``casadi.Callback`` without them would otherwise fail deep inside
        the first Hessian with CasADi's own message.
        """
        x = ca.SX.sym("x", self.n)
        for field in ("drift", "noise", "cost"):
            f = getattr(self, field)
            if f.class_name() == "SXFunction" and not any(
                    f.instruction_id(k) == ca.OP_CALL for k in range(f.n_instructions())):
                continue  # scalar expressions only: differentiable to any order, no need to try
            try:
                out = ca.vec(getattr(self, field)(x))
                ca.jacobian(ca.jacobian(out, x), x)
            except RuntimeError as exc:
                first = next((ln for ln in str(exc).splitlines() if "Derivatives" in ln or "failed" in ln),
                             str(exc).splitlines()[0])
                raise InputError(field, f"CasADi cannot differentiate the problem's {field} Function "
                                        f"({first.strip()[:120]}); exact first and second derivatives "
                                        "are needed: write it in CasADi expressions, or give the "
                                        "Callback its derivatives (has_jacobian/get_jacobian)") from None

    def with_options(self, **changes) -> "Problem":
        """A copy with some fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)


def problem_from_expressions(name: str, x: ca.SX, drift, noise, cost, theta: ca.SX | None = None,
                             **fields) -> Problem:
    """Build a :class:`Problem` from CasADi expressions in the symbol ``x`` (n, 1), and in
    ``theta`` (k, 1), the symbols of ``runtime_params`` (give both or neither)."""
    if (theta is None) != (not fields.get("runtime_params")):
        raise InputError("theta", "give the symbols theta together with runtime_params {name: value}, "
                                  "one symbol per entry, or neither")
    return Problem(
        name=name,
        drift=_as_function("drift", drift, x, theta),
        noise=_as_function("noise", noise, x, theta),
        cost=_as_function("cost", cost, x, theta),
        **fields,
    )
