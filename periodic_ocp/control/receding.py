"""A receding-horizon policy whose horizon ends in the ring's cost-to-go (the paper's Discussion).

The ring's law is local: linear about the cycle, it holds the states its linearisation
describes. The paper suggests widening the basin with model-predictive control whose finite
horizon ends in the ring's infinite-horizon value. :class:`RecedingHorizonPolicy` does that: at
step k, for each rollout's state x, Crocoddyl's FDDP (:func:`periodic_ocp.baselines.ddp.solve_horizon`)
plans ``horizon`` Euler steps of the ring's own discrete model (the controlled step and its
stage cost, exact derivatives) from x, with the final cost the riccati pass's quadratic
cost-to-go at the node the horizon ends on (:func:`ring_cost_to_go`), and the plan's first
control is applied.

Decisions, and why:

- **The clock fixes the phase**, as :class:`~periodic_ocp.control.policies.ClockPolicy`'s does: the plan
  from step k ends on node ``k + horizon``'s cost-to-go.
- **Two warm starts** (``start``): ``"cycle"``, the cycle's nodes ``k, k + 1, ...`` and their
  feed-forward controls (an infeasible start, whose gaps FDDP closes), or ``"clock"``, the clock
  law's own closed loop from x through the ring's model (a feasible start: a plan that accepts
  no step applies the clock law's control). The default is ``"cycle"``, by measurement: on the
  walker under 3 % of its noise (``docs/solo8.md``) the plans started on the cycle kept 10 of 10
  runs walking, the plans started on the clock law's loop none (that loop from a noisy state
  drifts, in 20 steps, into the contact states that end in a fall). From a state several nodes off its clock node the
  cycle start can accept no step in a few iterations (its first control then the feed-forward
  one); a plan whose first control is not finite falls back to the clock law's.
- **Few iterations, exact backward pass** by default (3, ``hessian="exact"``): measured on the
  walker under noise, three iterations of the exact pass held runs that one Gauss-Newton
  iteration lost (``docs/solo8.md``, "The receding-horizon policy"). Each step costs ``horizon``
  node evaluations per iteration per rollout (36 ms a plan on the walker, 240 ms on Solo-8, on
  the project's 2-core machine), so this is a policy for studies, not a real-time one.
- **Winding coordinates**: the horizon's states are unwrapped from x (the cycle's nodes shifted
  by whole turns to x's frame, and by the closure's shift each time the horizon passes the
  orbit's seam), so the plan and the cost-to-go see one continuous reference.
- Crocoddyl is an optional extra (``pip install 'periodic_ocp[ddp]'``); without it the policy
  says so when it is built.
"""

from __future__ import annotations

import time

import numpy as np

from ..baselines.ddp import require_crocoddyl, solve_horizon
from .law import FeedbackLaw
from .policies import ClockPolicy
from ..errors import InputError
from ..memory import require_memory
from ..problem.closure import linear_power
from ..problem.problem import Problem
from ..problem.winding import wrap
from ..ring.compiled_models import compiled_model
from ..solver.gains import riccati_pass
from ..validation import choice, integer

HESSIANS = ("exact", "gauss-newton")
STARTS = ("cycle", "clock")
# The plan ends in the ring's infinite-horizon cost-to-go, so steps beyond an orbit or two add
# only more of the cycle it already values, while every plan costs time and memory in proportion
# to its steps (each simulation step plans once per rollout): a horizon of more orbits than this
# is a mistake, refused, not a study.
MAX_HORIZON_ORBITS = 10
# Memory of one plan per horizon step: Crocoddyl's per-step models and data, the solver's
# per-step matrices, our rollouts of the states and controls. Measured (peak resident memory of
# one plan, horizons 10^3 to 4 x 10^4): 14.6 kB a step on the oscillator (n = 2, m = 1), 25.6 kB
# on four coupled oscillators (n = 8, m = 4), about 14 kB + 190 n^2 bytes; taken at 1.7 times that.
PLAN_STEP_BYTES, PLAN_STEP_BYTES_PER_N2 = 24_000, 300


def ring_cost_to_go(result, problem: Problem, law: FeedbackLaw, model=None) -> tuple[np.ndarray, np.ndarray]:
    """The ring's quadratic cost-to-go on the law's unfolded nodes: V (N', n, n), g (N', n).

    :func:`periodic_ocp.solver.gains.riccati_pass` gives ``V_r``, ``g_r`` on the ring's N nodes (in
    ``x - xbar_r``). Node ``r + jN`` of the unfolded orbit is copy j of node r, whose states are
    ``y = T^j(x) = P^j x + c_j``; its value is node r's at ``T^-j(y)``, so ``V = A^T V_r A`` and
    ``g = A^T g_r`` with ``A = P^-j`` (covariances transform the other way, which is why
    :func:`periodic_ocp.problem.closure.unfold_law` does not serve)."""
    P = np.asarray(result.closure_P, dtype=float)
    _, _, V, g = riccati_pass(problem, result.means, result.controls, P, result.h,
                              int(result.options.get("chain_periods", 5)), model=model)
    Vs, gs = [], []
    for j in range(law.N // result.N):
        A = linear_power(P, -j)
        Vs.append(np.einsum("ji,njk,kl->nil", A, V, A))
        gs.append(g @ A)
    return np.concatenate(Vs), np.concatenate(gs)


class RecedingHorizonPolicy:
    """``u = pi(X, k)`` (X (R, n) -> U (R, m)): FDDP over ``horizon`` steps from each state, ending
    in the ring's cost-to-go, the first control applied (see the module docstring).

    ``iterations``: FDDP iterations per plan (>= 1); ``hessian``: ``"exact"`` (the dynamics'
    second-order term with the last pass's costates) or ``"gauss-newton"`` (Crocoddyl's own pass);
    ``start``: the plans' warm start, ``"cycle"`` or ``"clock"`` (the module docstring).
    ``solves``, ``seconds`` and ``failed`` count the plans, their time, and the plans whose first
    control was not finite (then the clock law's control is applied instead)."""

    name = "receding"
    running_rows_only = True  # each row is a plan: the simulator passes only the running rollouts

    def __init__(self, result, problem: Problem, horizon: int = 20, iterations: int = 3, hessian: str = "exact",
                 gains: str = "default", start: str = "cycle"):
        require_crocoddyl()
        self.H = integer("horizon", horizon, 1)
        self.iterations = integer("iterations", iterations, 1)
        self.hessian = choice("hessian", hessian, HESSIANS)
        self.start = choice("start", start, STARTS)
        self.law = FeedbackLaw.from_result(result, problem, gains)
        self._check_horizon()  # before the cost-to-go and the model are built
        self.clock = ClockPolicy(self.law)  # the warm start's loop and the fallback of a failed plan
        self.model = compiled_model(problem, result.h)
        self.V, self.g = ring_cost_to_go(result, problem, self.law, self.model)
        self.U = self.law.feedforward()
        # what the unfolded orbit's seam adds to the winding coordinates: whole turns (zero elsewhere)
        seam = self.law.next_means[-1] - self.law.means[0]
        self.seam = seam - wrap(seam, self.law.turns)
        self.solves, self.seconds, self.failed = 0, 0.0, 0

    def _check_horizon(self) -> None:
        """InputError("horizon") for a horizon of more than :data:`MAX_HORIZON_ORBITS` orbits of
        the law's nodes, or one whose plan does not fit in the available memory."""
        limit = MAX_HORIZON_ORBITS * self.law.N
        if self.H > limit:
            raise InputError("horizon", f"must be at most {limit} steps ({MAX_HORIZON_ORBITS} orbits of the "
                                        f"{self.law.N} nodes of the cycle; the plan ends in the ring's infinite-horizon "
                                        f"cost-to-go), got {self.H}")
        n = self.law.means.shape[1]
        require_memory("horizon", self.H * (PLAN_STEP_BYTES + PLAN_STEP_BYTES_PER_N2 * n * n),
                       f"a plan of {self.H} steps", "plan fewer steps ahead")

    def row_bytes(self) -> int:
        """Memory a call works with per state row (the rows are planned one at a time; a plan's own
        memory is checked when the policy is built)."""
        return 8 * (2 * self.law.means.shape[1] + self.U.shape[1])

    def reference(self, x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The horizon's reference from state x (n,) at step k: nodes (H + 1,) and the cycle's states
        at them (H + 1, n), from node ``k mod N'`` on, in x's unwrapped frame (the ``"cycle"``
        start, and the final cost's target at its end)."""
        law, H = self.law, self.H
        steps = k + np.arange(H + 1)
        nodes = steps % law.N
        start = nodes[0]
        d = x - law.means[start]
        shift = d - wrap(d, law.turns)  # whole turns between x and its clock node
        laps = steps // law.N - steps[0] // law.N
        return nodes, law.means[nodes] + shift + laps[:, None] * self.seam

    def warm_start(self, x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``"clock"`` start from state x at step k: nodes (H + 1,), then the clock law's closed
        loop through the ring's model, states (H + 1, n) and controls (H, m). A feasible start: a
        plan that accepts no step applies the clock law's control. Where that loop leaves the
        finite numbers, the cycle's nodes and feed-forward controls (the ``"cycle"`` start)
        instead."""
        nodes, ref = self.reference(x, k)
        return (nodes, *self._clock_loop(x, k, nodes, ref))

    def _clock_loop(self, x: np.ndarray, k: int, nodes: np.ndarray, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`warm_start`'s states and controls, given the reference ``(nodes, ref)``."""
        xs = np.empty((self.H + 1, x.size))
        us = np.empty((self.H, self.U.shape[1]))
        xs[0] = x
        for t in range(self.H):
            us[t] = self.clock(xs[t][None], k + t)[0]
            xs[t + 1] = np.asarray(self.model.step(xs[t], us[t])).reshape(-1)
        if not (np.all(np.isfinite(xs)) and np.all(np.isfinite(us))):
            return ref, self.U[nodes[:-1]]
        return xs, us

    def plan(self, x: np.ndarray, k: int):
        """The FDDP run (:class:`periodic_ocp.baselines.run.TrajectoryRun`) from state x at step k."""
        nodes, ref = self.reference(x, k)
        xs, us = (ref, self.U[nodes[:-1]]) if self.start == "cycle" else self._clock_loop(x, k, nodes, ref)
        end = nodes[-1]
        return solve_horizon(self.model, x, self.H, terminal_target=ref[-1], terminal_gradient=self.g[end],
                             terminal_hessian=self.V[end], us_init=us, xs_init=xs,
                             max_iter=self.iterations, hessian=self.hessian, method="receding horizon")

    def __call__(self, X: np.ndarray, k: int) -> np.ndarray:
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if X.shape[1] != self.law.means.shape[1]:
            raise InputError("X", f"must have {self.law.means.shape[1]} columns (the state), got shape {X.shape}")
        out = np.zeros((X.shape[0], self.U.shape[1]))
        t0 = time.perf_counter()
        for r, x in enumerate(X):
            if not np.all(np.isfinite(x)):
                continue  # a rollout the simulator has already given up on
            u = self.plan(x, k).U[0]
            self.solves += 1
            if not np.all(np.isfinite(u)):
                self.failed += 1
                u = self.clock(x[None], k)[0]
            out[r] = u
        self.seconds += time.perf_counter() - t0
        return out
