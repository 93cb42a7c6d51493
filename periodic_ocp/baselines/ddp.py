"""Finite-horizon DDP with Crocoddyl on the ring's own discrete model (paper section 2).

The paper validates the ring against a finite-horizon method run over several periods with the
transients cut off, and explains why "attaching" the first and last states of a finite-horizon
problem leaves an asymmetry. This module runs both with Crocoddyl (an optional extra:
``pip install 'periodic_ocp[ddp]'``):

* :func:`solve_horizon`: DDP over ``steps`` Euler steps from a fixed ``x0`` with an optional
  terminal cost ``w/2 |x_T - x_ref|^2`` (``w = 0``: none, the long-horizon run; ``x_ref = x0``:
  the final-cost attachment);
* :func:`solve_attached_constraint`: the closure ``x_T = x0`` enforced by multipliers, an
  augmented-Lagrangian outer loop around the same DDP (terminal cost
  ``lam^T (x_T - x0) + rho/2 |x_T - x0|^2``, ``lam <- lam + rho (x_T - x0)``), in the spirit of
  the multiplier method the paper cites (Lantoine and Russell). Crocoddyl's equality-constrained
  solver (``SolverIntro``) handles constraints on a node's control, not a terminal state
  constraint (given one, it leaves ``x_T`` where the unconstrained solve puts it), hence the
  outer loop.

The action model evaluates the problem's CasADi Functions (:mod:`.discrete`): the same dynamics
and stage cost as the ring, with exact derivatives. Crocoddyl's DDP solvers use the dynamics'
first derivatives only (an iLQR-type backward pass), the cost's second derivatives exactly.
With ``hessian="exact"`` (the default) each node's model also receives its costate from the
last backward pass and adds the dynamics' second-order term, which makes the backward pass
that of full DDP. The solver is FDDP (feasibility-driven DDP), started from a rollout of the
initial controls or from a given (possibly infeasible) state guess.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable, Optional

import numpy as np

from .run import TrajectoryRun
from ..compiled.fastcall import BufferedFunction
from ..errors import InputError
from ..interrupts import watch_interrupts
from ..results.status import Status
from ..ring.euler_model import DiscreteModel
from ..validation import choice, finite_float, finite_vector, integer, positive_float, validate_guess

INSTALL_HINT = ("the DDP baselines need Crocoddyl, an optional extra: install it with "
                "pip install 'periodic_ocp[ddp]' (or pip install crocoddyl)")


class MissingDependencyError(InputError):
    """An optional dependency is not installed; the message says how to install it."""


def require_crocoddyl():
    """Import Crocoddyl or raise :class:`MissingDependencyError` with the install command."""
    try:
        # lazy: Crocoddyl is an optional extra, only the DDP baselines need it
        import crocoddyl
    except ImportError:
        raise MissingDependencyError("crocoddyl", INSTALL_HINT) from None
    return crocoddyl


def _running_model_class(crocoddyl):
    """The running action model, defined against the imported Crocoddyl."""

    class RunningModel(crocoddyl.ActionModelAbstract):
        """One Euler step of the problem and its stage cost, from CasADi (x (n,), u (m,)).

        ``costate`` (n,), when set, adds the dynamics' second-order term ``costate . f''`` to the
        cost Hessians: with the next node's value gradient there, Crocoddyl's Gauss-Newton
        backward pass becomes the exact DDP backward pass.
        """

        def __init__(self, model: DiscreteModel):
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(model.n), model.m, 1)
            self._value = BufferedFunction(model.step_value)
            self._deriv = BufferedFunction(model.step_derivatives)
            self._curv = BufferedFunction(model.step_curvature)
            self.costate = None

        def calc(self, data, x, u=None):
            if u is None:  # Crocoddyl asks running models for a terminal-style value too
                data.cost = 0.0
                return
            xn, ell = self._value(x, u)
            data.xnext = xn[:, 0]
            data.cost = float(ell[0, 0])

        def calcDiff(self, data, x, u=None):
            if u is None:
                return
            xn, ell, Fx, Fu, Lx, Lu, Lxx, Luu, Lxu = self._deriv(x, u)
            data.Fx = Fx
            data.Fu = Fu
            data.Lx = Lx[:, 0]
            data.Lu = Lu[:, 0]
            if self.costate is None:
                data.Lxx = Lxx
                data.Luu = Luu
                data.Lxu = Lxu
            else:
                cxx, cuu, cxu = self._curv(x, u, self.costate)
                data.Lxx = Lxx + cxx
                data.Luu = Luu + cuu
                data.Lxu = Lxu + cxu

    return RunningModel


def _terminal_model_class(crocoddyl):
    """The terminal action model, defined against the imported Crocoddyl."""

    class TerminalModel(crocoddyl.ActionModelAbstract):
        """``lam^T e + 1/2 e^T W e``, ``e = x - x_ref``, ``W = w I`` plus an optional matrix
        (all zero: no terminal cost); x (n,)."""

        def __init__(self, n: int, m: int, weight: float, target: np.ndarray, lam: np.ndarray,
                     matrix: Optional[np.ndarray] = None):
            crocoddyl.ActionModelAbstract.__init__(self, crocoddyl.StateVector(n), m, 1)
            self.W = float(weight) * np.eye(n) + (0.0 if matrix is None else np.asarray(matrix, dtype=float))
            self.target = np.array(target, dtype=float)
            self.lam = np.array(lam, dtype=float)

        def calc(self, data, x, u=None):
            e = x - self.target
            data.cost = float(self.lam @ e + 0.5 * (e @ self.W @ e))
            if u is not None:
                data.xnext = x

        def calcDiff(self, data, x, u=None):
            e = x - self.target
            data.Lx = self.lam + self.W @ e
            data.Lxx = self.W

    return TerminalModel


def _recorder_class(crocoddyl):
    """The iteration callback, defined against the imported Crocoddyl."""

    class Recorder(crocoddyl.CallbackAbstract):
        """Cost and time of each DDP iteration; in exact mode, hands each node its costate."""

        def __init__(self, t0: float, offset: int = 0, on_iteration: Optional[Callable] = None,
                     running: Optional[list] = None):
            crocoddyl.CallbackAbstract.__init__(self)
            self.t0, self.offset, self.on_iteration = t0, offset, on_iteration
            self.running = running
            self.history = []
            self.watch = None  # an InterruptWatch, set for the solve

        def __call__(self, solver):
            if self.watch is not None:
                self.watch.raise_if_interrupted()  # between iterations: safe to unwind here
            if self.running is not None:
                Vx = solver.Vx
                for t, node in enumerate(self.running):
                    node.costate = np.array(Vx[t + 1])
            rec = dict(iter=self.offset + int(solver.iter) + 1, cost=float(solver.cost),
                       time=time.perf_counter() - self.t0, infeasibility=float(solver.ffeas),
                       stop=float(solver.stop))
            self.history.append(rec)
            if self.on_iteration is not None:
                self.on_iteration(rec)

    return Recorder


def _action_classes(crocoddyl):
    """The running model, terminal model and callback classes. They subclass Crocoddyl's bases,
    so they are defined once Crocoddyl is imported (it is optional)."""
    return _running_model_class(crocoddyl), _terminal_model_class(crocoddyl), _recorder_class(crocoddyl)


def _initial_states(xs, x0: np.ndarray, steps: int, n: int):
    """An optional state guess (steps + 1, n) whose first row is the fixed start."""
    if xs is None:
        return None
    xs = validate_guess(xs, steps + 1, n, "xs_init")
    xs[0] = x0
    return xs


HESSIANS = ("exact", "gauss-newton")


class _Horizon:
    """A Crocoddyl shooting problem over ``steps`` nodes that can be re-solved with new terminal terms."""

    def __init__(self, model: DiscreteModel, x0: np.ndarray, steps: int, hessian: str):
        choice("hessian", hessian, HESSIANS)
        self.crocoddyl = require_crocoddyl()
        self.model = model
        self.hessian = hessian
        t = time.perf_counter()
        self.Running, self.Terminal, self.Recorder = _action_classes(self.crocoddyl)
        if hessian == "exact":  # one model per node: each carries its own costate
            self.running = [self.Running(model) for _ in range(steps)]
        else:
            self.running = [self.Running(model)] * steps
        self.x0 = x0
        self.steps = steps
        self.build_seconds = time.perf_counter() - t

    def solve(self, us_init, weight, target, lam, max_iter, tol, t0, offset, on_iteration, xs_init=None,
              matrix=None):
        """One FDDP solve with the terminal cost ``lam^T e + 1/2 e^T (weight I + matrix) e``,
        ``e = x_T - target``.

        us_init (steps, m); target, lam (n,); xs_init (steps + 1, n) or None (the rollout of
        us_init). Returns ``(solver, ok, history)``: the Crocoddyl solver after the solve, whether
        it met its stopping test, and one record per iteration (iteration numbers from ``offset``).
        """
        croc = self.crocoddyl
        terminal = self.Terminal(self.model.n, self.model.m, weight, target, lam, matrix)
        problem = croc.ShootingProblem(self.x0, self.running, terminal)
        solver = croc.SolverFDDP(problem)
        solver.th_stop = tol
        rec = self.Recorder(t0, offset, on_iteration, self.running if self.hessian == "exact" else None)
        solver.setCallbacks([rec])
        if xs_init is None:
            xs_init = problem.rollout(list(us_init))
        with watch_interrupts(defer=True) as rec.watch:  # not inside Crocoddyl's parallel loops
            ok = bool(solver.solve(list(xs_init), list(us_init), max_iter, False, 1e-9))
        rec.watch.raise_if_interrupted()
        return solver, ok, rec.history

    def final_gains(self, solver) -> None:
        """In exact mode, recompute the backward pass at the solution with the smallest
        regularisation, the costates of the last iteration in place, so that the gains are the
        solution's own; called once on a run's last solver. FDDP raises its regularisation when a
        step fails and lowers it only on later successes; a solve that stops soon after (a warm
        start already at the optimum, in two iterations) keeps gains shaped by it (measured: with
        the ring's cost-to-go as the final cost, the oscillator's stopped at 1e-3 with gains 40 %
        from riccati; recomputed, 1e-5). When that pass fails (Quu not positive definite) it is
        redone at the solve's own regularisation and, if it fails there too (the last costates
        differ from the ones its pass used), at ten times more each time, as FDDP itself would."""
        if self.hessian != "exact" or solver.preg <= solver.reg_min:
            return
        regs = [solver.reg_min]
        reg = solver.preg
        while reg <= solver.reg_max:
            regs.append(reg)
            reg *= 10.0
        for reg in regs:
            solver.preg = solver.dreg = reg
            try:
                solver.computeDirection(True)
                return
            except Exception:  # noqa: BLE001,S112 -- Crocoddyl raises a plain error on a failed Cholesky
                continue


def _finish(method, solver, ok, history, steps, h, t0, build_seconds, settings, message=None, status=None):
    """The :class:`TrajectoryRun` of a finished FDDP solver: X (steps + 1, n), U (steps, m) and the
    gains ``-K`` (steps, m, n); the status from ``ok`` and finiteness unless one is given."""
    X = np.array(solver.xs)
    U = np.array(solver.us)
    K = np.array(solver.K).reshape(steps, U.shape[1], X.shape[1])
    finite = np.all(np.isfinite(X)) and np.all(np.isfinite(U))
    if status is None:
        status = Status.CONVERGED if ok and finite else (
            Status.NUMERICAL_ERROR if not finite else Status.MAX_ITERATIONS)
    if message is None:
        message = ("stopping test met" if status.converged else
                   f"FDDP stopped without meeting its stopping test (stop = {float(solver.stop):.3g}, "
                   f"th_stop = {solver.th_stop:.3g})")
    return TrajectoryRun(method=method, status=status, message=message, X=X, U=U, control_gains=-K,
                         iterations=len(history), cost=float(solver.cost), history=tuple(history),
                         solve_seconds=time.perf_counter() - t0, build_seconds=build_seconds, h=h,
                         settings=settings)


def solve_horizon(model: DiscreteModel, x0, steps: int, *, terminal_weight: float = 0.0,
                  terminal_target=None, terminal_gradient=None, terminal_hessian=None, us_init=None,
                  xs_init=None, max_iter: int = 1000, tol: float = 1e-9,
                  hessian: str = "exact", method: str = "ddp",
                  on_iteration: Optional[Callable] = None) -> TrajectoryRun:
    """DDP (Crocoddyl FDDP) over ``steps`` steps from ``x0`` (n,).

    Terminal cost ``terminal_weight / 2 |e|^2``, ``e = x_T - terminal_target``
    (``terminal_target`` defaults to ``x0``: the final-cost attachment; weight 0 is the plain
    long horizon), plus ``g^T e + 1/2 e^T H e`` with ``terminal_gradient`` g (n,) and
    ``terminal_hessian`` H (n, n, symmetric) when given: a quadratic
    cost-to-go, such as the ring's (:func:`periodic_ocp.solver.gains.riccati_pass`). ``us_init``
    (steps, m) defaults to zeros; the states start from their rollout, or from ``xs_init``
    (steps + 1, n; its first row is replaced by x0), an infeasible start that FDDP closes. ``tol`` is FDDP's
    ``th_stop`` (its stopping quantity is the squared norm of the control gradient, summed over
    the horizon). ``on_iteration(record)`` is called after each iteration (progress).

    ``hessian="exact"`` (default) adds the dynamics' second-order term with the last backward
    pass's value gradients (full DDP); ``"gauss-newton"`` is Crocoddyl's own backward pass. The
    difference matters for the gains: on the oscillator the Gauss-Newton model along the cycle is
    not positive definite, and Crocoddyl's regularisation (reported in ``settings``) shapes them.
    """
    steps = integer("steps", steps, 1)
    max_iter = integer("max_iter", max_iter, 1)
    x0 = finite_vector("x0", x0, model.n)
    target = x0 if terminal_target is None else finite_vector("terminal_target", terminal_target, model.n)
    weight = finite_float("terminal_weight", terminal_weight)
    if weight < 0:
        raise InputError("terminal_weight", f"must be >= 0, got {terminal_weight!r}")
    grad = (np.zeros(model.n) if terminal_gradient is None
            else finite_vector("terminal_gradient", terminal_gradient, model.n))
    H = None if terminal_hessian is None else _terminal_hessian(terminal_hessian, model.n)
    us = np.zeros((steps, model.m)) if us_init is None else validate_guess(us_init, steps, model.m, "us_init")
    xs = _initial_states(xs_init, x0, steps, model.n)
    horizon = _Horizon(model, x0, steps, hessian)
    t0 = time.perf_counter()
    solver, ok, hist = horizon.solve(us, weight, target, grad, max_iter, tol, t0, 0, on_iteration, xs, H)
    horizon.final_gains(solver)
    settings = dict(steps=steps, terminal_weight=weight, terminal_cost_to_go=H is not None, max_iter=max_iter, tol=tol,
                    x0=x0.tolist(), solver="crocoddyl.SolverFDDP", hessian=hessian,
                    regularization=float(solver.preg))
    return _finish(method, solver, ok, hist, steps, model.h, t0, horizon.build_seconds, settings)


def _terminal_hessian(H, n: int) -> np.ndarray:
    """A terminal cost's Hessian (n, n): finite and symmetric; InputError ("terminal_hessian")
    otherwise. It may be indefinite: an exact backward pass's value Hessian can be (the pass's
    second-order dynamics term), and what DDP needs positive is each step's Quu, which FDDP's
    regularisation keeps."""
    H = np.asarray(H, dtype=float)
    if H.shape != (n, n) or not np.all(np.isfinite(H)):
        raise InputError("terminal_hessian", f"must be a finite ({n}, {n}) matrix, got shape {H.shape}")
    if not np.allclose(H, H.T, rtol=1e-10, atol=1e-12 * max(1.0, float(np.abs(H).max()))):
        raise InputError("terminal_hessian", "must be symmetric")
    return 0.5 * (H + H.T)


def solve_attached_constraint(model: DiscreteModel, x0, steps: int, *, target=None, us_init=None, xs_init=None,
                              rho: float = 100.0,
                              outer_iter: int = 30, closure_tol: float = 1e-8, max_iter: int = 500,
                              tol: float = 1e-10, hessian: str = "exact", method: str = "attached-constraint",
                              on_iteration: Optional[Callable] = None) -> TrajectoryRun:
    """DDP over one horizon with the closure ``x_T = target`` (default x0) enforced by multipliers.

    Augmented Lagrangian: each outer iteration solves the DDP with terminal cost
    ``lam^T e + rho/2 |e|^2``, ``e = x_T - x0``, warm-started from the last, then updates
    ``lam <- lam + rho e``; ``rho`` grows tenfold when ``|e|`` falls by less than a factor of 4.
    Converged when the last inner solve met its stopping test and ``|e|_inf <= closure_tol``.
    x0, target: (n,); us_init (steps, m) and xs_init (steps + 1, n) as in :func:`solve_horizon`.
    The reported cost is the sum of the stage costs (the multiplier terms vanish on the constraint).
    """
    steps = integer("steps", steps, 1)
    outer_iter = integer("outer_iter", outer_iter, 1)
    x0 = finite_vector("x0", x0, model.n)
    target = x0 if target is None else finite_vector("target", target, model.n)
    rho = positive_float("rho", rho)
    us = np.zeros((steps, model.m)) if us_init is None else validate_guess(us_init, steps, model.m, "us_init")
    xs = _initial_states(xs_init, x0, steps, model.n)
    horizon = _Horizon(model, x0, steps, hessian)
    lam = np.zeros(model.n)
    history: list = []
    t0 = time.perf_counter()
    last_err = np.inf
    solver = ok = None
    for outer in range(outer_iter):
        solver, ok, hist = horizon.solve(us, rho, target, lam, max_iter, tol, t0, len(history), on_iteration, xs)
        for rec in hist:
            rec["outer"] = outer
        history.extend(hist)
        e = np.array(solver.xs[-1]) - target
        err = float(np.max(np.abs(e)))
        if history:
            history[-1]["closure"] = err
        us = np.array(solver.us)
        xs = np.array(solver.xs)
        if ok and err <= closure_tol:
            break
        lam = lam + rho * e
        if err > 0.25 * last_err:
            rho *= 10.0
        last_err = err
    horizon.final_gains(solver)
    settings = dict(steps=steps, rho_final=rho, outer_iterations=outer + 1, closure_tol=closure_tol,
                    max_iter=max_iter, tol=tol, x0=x0.tolist(), solver="crocoddyl.SolverFDDP + AL",
                    hessian=hessian, regularization=float(solver.preg))
    err = float(np.max(np.abs(np.array(solver.xs[-1]) - target)))
    conv = bool(ok) and err <= closure_tol
    status = Status.CONVERGED if conv else Status.MAX_ITERATIONS
    msg = (f"closure |x_T - x0|_inf = {err:.2e} after {outer + 1} multiplier updates"
           + ("" if conv else f" (wanted <= {closure_tol:g}, or the last DDP solve did not converge)"))
    run = _finish(method, solver, ok, history, steps, model.h, t0, horizon.build_seconds, settings,
                  message=msg, status=status)
    # the reported cost is the stage costs alone: the multiplier terms vanish on the constraint
    stage = float(np.sum(model.stage_costs(run.X[:-1], run.U)))
    return _replace_cost(run, stage)


def _replace_cost(run: TrajectoryRun, cost: float) -> TrajectoryRun:
    return dataclasses.replace(run, cost=cost)
