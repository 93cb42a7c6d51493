"""Comparison runs: the ring against long-horizon DDP, attached-ends DDP and periodic transcription.

One call, :func:`compare`, runs the methods on one problem in one process (warm Functions, the
same machine) and measures them against the ring's cycle. The measures, as the report defines them:

* **cycle distance**: a method's cycle ``y_j`` (j = 0..N-1) against the ring's means after
  aligning phase: ``min_s sqrt(mean_{j,k} ((y_jk - xbar_k(j + s)) / s_k)^2)``, the RMS over the
  period and the components, each component k in units of its spread ``s_k`` (standard
  deviation) over the ring's cycle, i.e. relative to the cycle's amplitude in that component;
  ``xbar(phi)`` is the ring's cycle linearly interpolated at fractional node phi (continued
  through the closure, so a mirrored ring is compared in the right copy). For DDP, ``y`` is the
  middle period of the long horizon (the transients at both ends are cut off); its own period is
  measured from how far the best shift moves from one period to the next.
* **cost rate**: the stage costs of one period over its duration (the ring: ``l(xbar) / T``).
* **wall time and iterations** to each solver's own convergence test; the ring's time includes
  its posterior and gains, DDP's its gains.
* **gains**: the control gains ``L = du/dx`` of the ring's law (``u(x) = B^+((E[x'|x] - x)/h -
  a(x))``, linearised at each node) against DDP's in the middle period at the matched node:
  relative Frobenius error over the period, and split into the cycle's tangent direction (phase)
  and the directions across it (``L t`` and ``L (I - t t^T)``, t the unit tangent).
* **winding coordinates** (``Problem.winding``): every difference above is taken modulo the
  turn, so a run that has gone round once more than the copy of the ring it is matched with is
  as close; the long horizon's states stay unwrapped, and ``middle_period_turns`` counts the
  turns each winding coordinate made over the middle period (the ring: its closure's).
* **attachment asymmetry**: the jump at the attachment point, ``|x_T - x_0|`` in the state and
  ``|u_0 - u_{T-1}|`` in the control, against the ring's largest step-to-step change of the means
  and of the feed-forward controls; all in the components' spreads (controls in those of the
  ring's feed-forward controls).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Optional, Sequence

import numpy as np

from ..baselines.ddp import require_crocoddyl, solve_attached_constraint, solve_horizon
from ..baselines.transcription import solve_transcription
from ..errors import InputError, PeriodicOCPError
from ..problem import closure
from ..problem.plan import SolvePlan
from ..problem.problem import Problem
from ..problem.winding import wrap
from ..results.result import RingResult
from ..ring.compiled_models import compiled_model
from ..ring.euler_model import discrete_model
from ..ring.measures import component_scale, rms_spread
from ..solver.pipeline import solve
from ..solver.recipe import solve_recipe
from .compare_measures import align_phase, gain_errors, ring_control_gains, unit_tangents
from ..validation import finite_vector, integer, positive_float

METHODS = ("ring", "ddp", "attached", "transcription")


class RingNotConverged(PeriodicOCPError):
    """The ring, the comparison's reference, did not converge (the CLI exits with status 1)."""


# ---- the comparison ------------------------------------------------------------------------
@dataclasses.dataclass
class Comparison:
    """Everything one :func:`compare` call produced.

    problem_name, settings: what was run. ring: the ring's :class:`RingResult`. runs: method
    label -> :class:`~periodic_ocp.baselines.run.TrajectoryRun`. measures: label -> dict of the
    measures above (JSON-able). ring_measures: the ring's own (cost rate, time, largest steps).
    convergence: label -> list of (seconds, cost) per iteration.
    """

    problem_name: str
    settings: dict
    ring: RingResult
    ring_measures: dict
    runs: dict
    measures: dict
    convergence: dict
    ring_control_gains: dict

    def summary(self) -> dict:
        """JSON-able summary (what ``--json`` prints and ``summary.json`` holds)."""
        return dict(problem=self.problem_name, settings=self.settings, ring=self.ring_measures,
                    methods={k: dict(self.runs[k].summary(), **self.measures.get(k, {})) for k in self.runs})


def _check_methods(methods) -> tuple:
    """The methods as a tuple of :data:`METHODS` names (a comma-separated string is split)."""
    if isinstance(methods, str):
        methods = [m.strip() for m in methods.split(",") if m.strip()]
    methods = tuple(methods)
    if not methods:
        raise InputError("methods", f"give at least one of {', '.join(METHODS)}")
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise InputError("methods", f"unknown method {bad[0]!r}; choose from {', '.join(METHODS)} "
                                    "(comma-separated)")
    return methods


def _weights(values) -> tuple:
    out = tuple(positive_float("final_cost_weights", w) for w in values)
    if not out:
        raise InputError("final_cost_weights", "give at least one weight > 0")
    return out


@dataclasses.dataclass
class _Reference:
    """The ring's cycle and everything the measures need from it (built once per comparison)."""

    problem: Problem
    ring: RingResult
    model: object          # periodic_ocp.ring.euler_model.DiscreteModel at the ring's step
    X: np.ndarray          # (N, n) means
    U: np.ndarray          # (N, m) feed-forward controls
    P: np.ndarray
    c: np.ndarray
    Q: np.ndarray          # the closure's action on the controls: P B = B Q
    sx: np.ndarray         # (n,) state spreads
    su: np.ndarray         # (m,) control spreads
    gains: dict            # source -> (N, m, n) control gains
    tangents: np.ndarray   # (N, n)
    measures: dict         # the ring's own measures

    @property
    def N(self) -> int:
        return self.ring.N

    @property
    def T(self) -> float:
        return self.ring.period

    @property
    def h(self) -> float:
        return self.ring.period / self.ring.N

    @classmethod
    def build(cls, problem: Problem, ring: RingResult, compile: bool) -> "_Reference":
        N, T = ring.N, ring.period
        h = T / N
        X, U = np.asarray(ring.means), np.asarray(ring.controls)
        P, c = np.asarray(ring.closure_P), np.asarray(ring.closure_c)
        Q = closure.control_map(P, problem.eval_noise(X[:1])[0])
        X_next = closure.successors(X, P, c)
        X_prev = closure.predecessors(X, P, c)
        # every state and control component in units of its spread over the ring's cycle (over
        # the closure's orbit: a mirrored gait's legs share a scale), so that velocities do not
        # drown angles and activations in a distance of mixed units
        sx = component_scale(closure.orbit(X, P, c))
        su = component_scale(np.vstack([U, U @ Q.T]))
        U_next = np.vstack([U[1:], U[:1] @ Q.T])
        measures = dict(status=ring.status.value, iterations=ring.iterations, cost=ring.cost,
                        cost_rate=ring.mean_cycle_rate, seconds=ring.solve_seconds + ring.posterior_seconds,
                        build_seconds=ring.build_seconds, amplitude=rms_spread(X), N=N, period=T, h=h,
                        max_state_step=float(np.linalg.norm((X_next - X) / sx, axis=1).max()),
                        max_control_step=float(np.linalg.norm((U_next - U) / su, axis=1).max()),
                        state_spread=sx.tolist(), control_spread=su.tolist(),
                        hessian_shape=list(ring.hessian_shape), hessian_nnz=ring.hessian_nnz)
        gains = {src: ring_control_gains(problem, X, X_next, np.asarray(K), h)
                 for src, K in (("riccati", ring.gains_riccati), ("chain", ring.gains_chain),
                                ("ring", ring.gains_ring)) if K is not None}
        model = compiled_model(problem, h) if compile else discrete_model(problem, h)
        return cls(problem, ring, model, X, U, P, c, Q, sx, su, gains,
                   unit_tangents(X, X_next, X_prev), measures)

    def distance(self, segment: np.ndarray, search=None) -> tuple[float, float]:
        """(phase shift, cycle distance) of a segment of states (K, n) against the ring (winding
        coordinates modulo their turn)."""
        sx = self.sx
        s, rms = align_phase(segment / sx, self.X / sx, self.P * sx[None, :] / sx[:, None], self.c / sx,
                             search=search, turns=self.problem.turns / sx)
        return s, rms / math.sqrt(self.problem.n)

    def cost_rate(self, X: np.ndarray, U: np.ndarray) -> float:
        """Stage costs of one period of states X (N, n) and controls U (N, m) over its duration."""
        return float(np.sum(self.model.stage_costs(X, U)) / self.T)

    def cycle(self, steps: int) -> np.ndarray:
        """The ring's cycle continued through the closure over ``steps`` steps: (steps + 1, n)."""
        return closure.cycle_at(self.X, self.P, self.c, np.arange(steps + 1))

    def controls(self, periods: int) -> np.ndarray:
        """The feed-forward controls over ``periods`` rings, copy k mapped by Q^k: (periods N, m)."""
        return np.vstack([self.U @ closure.linear_power(self.Q, k).T for k in range(periods)])


def _recorder(label: str, hist: list, say, verbose: bool):
    def on_iteration(rec):
        hist.append(rec)
        if verbose and rec["iter"] % 25 == 0:
            say(f"  {label}: iteration {rec['iter']}, objective {rec['cost']:.8g}, {rec['time']:.1f} s")
    return on_iteration


def _long_horizon(ref: _Reference, starts: dict, periods: int, opts: dict, warm_start: bool, say, verbose) -> dict:
    """DDP over ``periods`` periods from each start; the middle period against the ring."""
    N, mid = ref.N, (periods // 2) * ref.N
    out = {}
    for label, x0 in starts.items():
        hist: list = []
        run = solve_horizon(ref.model, x0, periods * N, us_init=ref.controls(periods) if warm_start else None,
                            xs_init=ref.cycle(periods * N) if warm_start else None, method=label,
                            on_iteration=_recorder(label, hist, say, verbose), **opts)
        shift, dist = ref.distance(run.X[mid:mid + N], search=range(-N, (periods + 1) * N))
        meas = dict(start=x0.tolist(), middle_period=periods // 2, phase_shift=shift, cycle_distance=dist,
                    cost_rate=ref.cost_rate(run.X[mid:mid + N], run.U[mid:mid + N]),
                    seconds=run.solve_seconds, iterations=run.iterations,
                    speedup_ring=run.solve_seconds / ref.measures["seconds"] if ref.measures["seconds"] > 0 else None)
        winding = ref.problem.winding
        if winding:  # the horizon keeps its angles unwrapped: the turns it made in the middle period
            names = list(ref.problem.state_names)
            meas["middle_period_turns"] = {
                name: float((run.X[mid + N, names.index(name)] - run.X[mid, names.index(name)]) / turn)
                for name, turn in winding.items()}
        if periods >= 3:
            s0 = int(round(shift)) + N
            s_next, _ = ref.distance(run.X[mid + N:mid + 2 * N], search=range(s0 - N // 2, s0 + N // 2))
            meas["own_period"] = float(ref.h * N * N / (s_next - shift))
        for src, Lr in ref.gains.items():
            L_m, t_m = closure.gains_at(Lr, ref.tangents, np.arange(N) + shift, ref.P, ref.Q)
            meas[f"gains_vs_{src}"] = gain_errors(run.control_gains[mid:mid + N], L_m, t_m)
        out[label] = (run, meas, hist)
        say(f"{label}: {run.status.value}, {run.iterations} iterations, {run.solve_seconds:.2f} s, "
            f"cycle distance {dist:.2%}")
    return out


def _attached(ref: _Reference, x_att: np.ndarray, weights, opts: dict, warm_start: bool, say, verbose) -> dict:
    """One period with the ends attached (final costs, multipliers), from x_att and from the cycle."""
    N, P, c, Q, sx, su = ref.N, ref.P, ref.c, ref.Q, ref.sx, ref.su
    us = ref.U.copy() if warm_start else None
    xs = ref.cycle(N) if warm_start else None
    out = {}
    for where, x0 in (("", x_att), ("-on-cycle", ref.X[0].copy())):
        x_end = P @ x0 + c  # the closure's image of the start: x0 itself for a plain ring
        variants = [(f"attached-final-cost-w{w:g}{where}", w) for w in weights] + [(f"attached-constraint{where}", None)]
        for label, w in variants:
            hist: list = []
            common = dict(us_init=us, xs_init=xs, method=label, on_iteration=_recorder(label, hist, say, verbose), **opts)
            if w is None:
                run = solve_attached_constraint(ref.model, x0, N, target=x_end, **common)
            else:
                run = solve_horizon(ref.model, x0, N, terminal_weight=w, terminal_target=x_end, **common)
            shift, dist = ref.distance(run.X[:N])  # a one-period run lies in copies -1..1
            xj = float(np.linalg.norm(wrap(run.X[-1] - (P @ run.X[0] + c), ref.problem.turns) / sx))
            uj = float(np.linalg.norm((Q @ run.U[0] - run.U[-1]) / su))
            r = ref.measures
            meas = dict(start=x0.tolist(), phase_shift=shift, cycle_distance=dist,
                        cost_rate=ref.cost_rate(run.X[:N], run.U),
                        state_jump=xj, control_jump=uj,
                        state_jump_vs_ring_step=xj / r["max_state_step"],
                        control_jump_vs_ring_step=uj / r["max_control_step"] if r["max_control_step"] > 0 else None,
                        max_inner_state_step=float(np.linalg.norm(np.diff(run.X, axis=0) / sx, axis=1).max()),
                        max_inner_control_step=float(np.linalg.norm(np.diff(run.U, axis=0) / su, axis=1).max()),
                        seconds=run.solve_seconds, iterations=run.iterations)
            out[label] = (run, meas, hist)
            say(f"{label}: {run.status.value}, {run.iterations} iterations, state jump {xj:.3g}, "
                f"control jump {uj:.3g}")
    return out


def _transcription(ref: _Reference, seed: int, say) -> dict:
    """The periodic problem by direct transcription, from the ring's own initial guess."""
    X0 = ref.problem.make_initial_guess(ref.N, ref.T, seed)
    run = solve_transcription(ref.model, ref.N, X0, closure_P=ref.P, closure_c=ref.c)
    shift, dist = ref.distance(run.X[:ref.N])
    meas = dict(cycle_distance=dist, phase_shift=shift, cost_rate=float(run.cost / ref.T),
                seconds=run.solve_seconds, iterations=run.iterations)
    say(f"transcription: {run.status.value}, {run.iterations} iterations, {run.solve_seconds:.3f} s, "
        f"cycle distance {dist:.2e}")
    return {"transcription": (run, meas, list(run.history))}


DEFAULTS = dict(periods=5, N=None, period=None, seed=0, ring=None, far_start=None, far_scale=2.0, attach_start=None,
                attach_scale=1.2, final_cost_weights=(1.0, 100.0), ddp_hessian="exact", ddp_max_iter=2000,
                warm_start=False, ddp_starts=("on-cycle", "far"), compile=False, progress=None)
"""The built-in defaults of :func:`compare`'s settings (under ``plan.compare`` and the caller's)."""


def compare_settings(plan: Optional[SolvePlan], settings: dict) -> dict:
    """:func:`compare`'s settings: those given in ``settings``, else ``plan.compare``'s, else
    :data:`DEFAULTS`; an unknown name is a TypeError (a caller's) or an InputError (a plan's)."""
    unknown = sorted(set(settings) - set(DEFAULTS))
    if unknown:
        raise TypeError(f"compare() got an unexpected keyword argument {unknown[0]!r}")
    planned = dict(plan.compare) if plan is not None else {}
    unknown = sorted(set(planned) - set(DEFAULTS))
    if unknown:
        raise InputError("compare", f"the plan's compare settings name {unknown[0]!r}; choose from "
                                    f"{', '.join(DEFAULTS)}")
    return {**DEFAULTS, **planned, **settings}


def _checked(methods, s: dict) -> tuple[tuple, dict]:
    """The methods and the settings validated (in the order their errors are reported)."""
    methods = _check_methods(methods)
    s = dict(s, periods=integer("periods", s["periods"], 1), final_cost_weights=_weights(s["final_cost_weights"]))
    starts = s["ddp_starts"]
    starts = tuple(starts.split(",") if isinstance(starts, str) else starts)
    if not starts or any(st not in ("on-cycle", "far") for st in starts):
        raise InputError("ddp_starts", f"choose from on-cycle, far; got {', '.join(starts) or 'none'}")
    s.update(ddp_starts=starts, ddp_max_iter=integer("ddp_max_iter", s["ddp_max_iter"], 1),
             far_scale=positive_float("far_scale", s["far_scale"]),
             attach_scale=positive_float("attach_scale", s["attach_scale"]))
    return methods, s


def _solve_ring(problem: Problem, plan: Optional[SolvePlan], s: dict):
    """The reference ring, solved with ``plan`` (its recipe when it has one) unless ``s["ring"]``
    gives one: ``(ring, stage rows, trace)``, the trace (seconds, cost) per iteration."""
    trace: list = []
    stages: list = []
    t0 = time.perf_counter()
    ring = s["ring"]
    if ring is None:
        def record(info):
            trace.append((time.perf_counter() - t0, float(info["cost"])))
        if plan is not None and plan.recipe:
            ring, reports = solve_recipe(problem, plan, N=s["N"], period=s["period"], seed=s["seed"],
                                         log=s["progress"])
            stages = [st.to_dict() for st in reports]
        else:
            ring = solve(problem, s["N"], s["period"], seed=s["seed"], plan=plan, callback=record)
    if not ring.converged:
        raise RingNotConverged(f"ring: the ring did not converge ({ring.status.value}: {ring.message}); "
                               "the comparison needs its cycle as the reference")
    return ring, stages, trace


def _run_methods(ref: _Reference, methods: tuple, s: dict, say) -> dict:
    """Every method but the ring: label -> (run, measures, history)."""
    problem = ref.problem
    opts = dict(hessian=s["ddp_hessian"], max_iter=s["ddp_max_iter"])
    verbose = s["progress"] is not None
    centroid = ref.X.mean(axis=0)
    done: dict = {}
    if "ddp" in methods:
        starts = {}
        if "on-cycle" in s["ddp_starts"]:
            starts["ddp-on-cycle"] = ref.X[0].copy()
        if "far" in s["ddp_starts"]:
            starts["ddp-far"] = (centroid + s["far_scale"] * (ref.X[0] - centroid) if s["far_start"] is None
                                 else finite_vector("far_start", s["far_start"], problem.n))
        done.update(_long_horizon(ref, starts, s["periods"], opts, s["warm_start"], say, verbose))
    if "attached" in methods:
        x_att = (centroid + s["attach_scale"] * (ref.X[0] - centroid) if s["attach_start"] is None
                 else finite_vector("attach_start", s["attach_start"], problem.n))
        done.update(_attached(ref, x_att, s["final_cost_weights"], opts, s["warm_start"], say, verbose))
    if "transcription" in methods:
        done.update(_transcription(ref, s["seed"], say))
    return done


def compare(problem: Problem, methods: Sequence[str] | str = METHODS, *, plan: Optional[SolvePlan] = None,
            **settings) -> Comparison:
    """Run the methods on ``problem`` and measure them against the ring. A setting given here wins
    over ``plan.compare``, which wins over :data:`DEFAULTS`.

    Args:
        methods: any of ``ring, ddp, attached, transcription`` (the ring always runs: it is the
            reference).
        plan: the problem's :class:`~periodic_ocp.problem.plan.SolvePlan`: the ring is solved with it (by
            its recipe when it has one), and its ``compare`` holds defaults of the settings below.

    Keyword Args:
        periods: K, the long horizon's number of periods (>= 1; the middle period is compared,
            so K >= 3 leaves a transient on both sides).
        N, period, seed: the ring's size, period and random start (the transcription starts from
            the same guess).
        ring: a converged ring result to use instead of solving (its time is then the result's).
        far_start: the long horizon's far start (n,) (default: the cycle's first node pushed
            ``far_scale`` times as far from the cycle's centroid).
        attach_start: the attached runs' start (n,) (default: the first node pushed
            ``attach_scale`` times from the centroid; the runs are repeated from the node itself
            as a control).
        final_cost_weights: weights w of the final-cost attachment ``w/2 |x_T - x_0|^2``.
        ddp_hessian: ``"exact"`` (full DDP backward pass) or ``"gauss-newton"`` (Crocoddyl's).
        ddp_max_iter: the iteration budget of each DDP solve.
        ddp_starts: which long-horizon runs: from the cycle's first node (``"on-cycle"``) and
            from the far start (``"far"``).
        warm_start: start DDP from the ring's cycle and controls (continued through the
            closure), instead of a rollout of zero controls.
        compile: compile the DDP model's per-node Functions to C (cached on disk).
        progress: called with one line per finished run, and every 25 DDP iterations.
    """
    methods, s = _checked(methods, compare_settings(plan, settings))
    if "ddp" in methods or "attached" in methods:
        require_crocoddyl()  # before any solve: a missing extra is reported at once
    problem.check_derivatives()
    say = s["progress"] or (lambda line: None)

    ring, stages, trace = _solve_ring(problem, plan, s)
    ref = _Reference.build(problem, ring, s["compile"])
    r = ref.measures
    if stages:  # a staged recipe: the ring's cost is all of its stages, not the last alone
        r["seconds"] = sum(st["solve_s"] for st in stages) + ring.posterior_seconds
        r["iterations"] = sum(st["iterations"] for st in stages)
        r["recipe"] = [{k: v for k, v in st.items() if k != "means"} for st in stages]
    say(f"ring: {ring.status.value}, {ring.iterations} iterations, {r['seconds']:.3f} s, cost rate {ring.mean_cycle_rate:.6g}")
    # the trace's clock started before the ring's build; the table's times leave builds out
    convergence = {"ring": [(t - ring.build_seconds, f) for t, f in trace] or [(r["seconds"], ring.cost)]}

    done = _run_methods(ref, methods, s, say)
    runs = {k: v[0] for k, v in done.items()}
    measures = {k: v[1] for k, v in done.items()}
    convergence.update({k: [(h["time"], h["cost"]) for h in v[2]] for k, v in done.items()})

    recorded = dict(methods=list(methods), periods=s["periods"], N=ring.N, period=ring.period, seed=s["seed"],
                    far_scale=s["far_scale"], attach_scale=s["attach_scale"],
                    final_cost_weights=list(s["final_cost_weights"]), ddp_hessian=s["ddp_hessian"],
                    ddp_max_iter=s["ddp_max_iter"], warm_start=s["warm_start"], compile=s["compile"],
                    ddp_starts=list(s["ddp_starts"]))
    return Comparison(problem.name, recorded, ring, r, runs, measures, convergence, ref.gains)
