"""Closed-loop Euler-Maruyama rollouts and their average cost rate.

``x_{k+1} = x_k + h (a(x_k) + B(x_k) u_k) + sqrt(h) sigma B(x_k) w_k``, ``w_k ~ N(0, I_m)``, the
same discretisation as the ring, vectorised over rollouts. The reported rate is the time average of
``q(x_k) + |u_k|^2 / (2 sigma^2)`` over steps ``k >= burn_in`` and all rollouts: the stochastic
average cost that compares with the grid optimum (method notes 8), unlike the mean cycle's
``l / T``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional

import numpy as np

from .errors import InputError
from .memory import require_memory
from .policy import make_policy
from .problem import Problem
from .validation import integer, positive_float

Policy = Callable[[np.ndarray, int], np.ndarray]


@dataclasses.dataclass(frozen=True)
class Rollouts:
    """Simulated trajectories.

    states: (K, R, n) states recorded every ``record_every`` steps (K = steps // record_every + 1),
    or None when the run kept none (``keep_states=False``: only the running statistics);
    cost_rate: average cost rate over steps >= burn_in and all rollouts; cost_rate_stderr: its
    standard error across rollouts; per_rollout: (R,) each rollout's rate; control_cost_rate and
    state_cost_rate: the two parts; diverged: (R,) rollouts that left the finite range.
    """

    policy: str
    steps: int
    rollouts: int
    h: float
    burn_in: int
    seed: Optional[int]
    states: Optional[np.ndarray]
    cost_rate: float
    cost_rate_stderr: float
    state_cost_rate: float
    control_cost_rate: float
    per_rollout: np.ndarray
    diverged: np.ndarray

    def summary(self) -> dict:
        return dict(policy=self.policy, steps=self.steps, rollouts=self.rollouts, h=self.h,
                    burn_in=self.burn_in, seed=self.seed, cost_rate=self.cost_rate,
                    cost_rate_stderr=self.cost_rate_stderr, state_cost_rate=self.state_cost_rate,
                    control_cost_rate=self.control_cost_rate, diverged=int(self.diverged.sum()))


def simulate(problem: Problem, policy: Policy, x0: np.ndarray, *, steps: int, h: float,
             rollouts: int = 1, seed: Optional[int] = None, burn_in: int = 0,
             record_every: int = 1, progress: bool = False, name: str = "",
             integrator: str = "euler", substeps: int = 1, noise_scale: float = 1.0,
             keep_states: bool = True) -> Rollouts:
    """Roll the closed loop ``u_k = policy(x_k, k)`` forward.

    Args:
        x0: (n,) start for every rollout, or (R, n) one per rollout.
        steps: number of control steps; h: step length (the policy's step).
        integrator, substeps: ``"euler"`` (Euler-Maruyama, the ring's own model) or ``"rk4"``
            (the drift ``a + B u`` by classical Runge-Kutta), each over ``substeps`` sub-steps of
            ``h / substeps`` with the control held over the step and the noise added at every
            sub-step (``sqrt(h / substeps) sigma B w``); the state cost is averaged over them.
        rollouts: R (ignored when x0 is (R, n)); seed: noise seed (reproducible runs).
        burn_in: steps excluded from the cost average (the transient from x0).
        record_every: keep every this-many states; progress: show a tqdm progress bar.
        keep_states: store the recorded states in ``Rollouts.states`` (one (K, R, n) array,
            allocated once after checking its size against the available memory: InputError
            ``record_every`` when it does not fit). False keeps only the running statistics
            (per-rollout sums, divergence flags): memory independent of ``steps``.
        noise_scale: multiplies the noise (0: deterministic closed loop, as in perturbation
            studies; 1: the model's noise).

    Rates average the rollouts that stayed finite; a diverged rollout's own rate is inf, and
    when every rollout diverged the rates are inf (the CLI then exits with status 1).
    """
    n, m, sigma = problem.n, problem.m, problem.sigma
    steps = integer("steps", steps, 1)
    substeps = integer("substeps", substeps, 1)
    if integrator not in ("euler", "rk4"):
        raise InputError("integrator", f"must be 'euler' or 'rk4', got {integrator!r}")
    record_every = integer("record_every", record_every, 1)
    if not (isinstance(burn_in, (int, np.integer)) and 0 <= burn_in < steps):
        raise InputError("burn_in", f"must be an integer in [0, steps) = [0, {steps}), got {burn_in!r}")
    h = positive_float("h", h)
    noise_scale = float(noise_scale)
    if not (np.isfinite(noise_scale) and noise_scale >= 0):
        raise InputError("noise_scale", f"must be a finite number >= 0, got {noise_scale!r}")
    X = _start_states(x0, rollouts, n)
    R = X.shape[0]
    store = _state_store(X, steps, record_every) if keep_states else None
    rng = np.random.default_rng(seed)
    last = X.copy()  # the last recorded state: where a diverged rollout is frozen
    total = np.zeros(R)
    q_total = np.zeros(R)
    alive = np.ones(R, dtype=bool)
    iterator = range(steps)
    if progress:
        from tqdm.auto import tqdm  # lazy: tqdm is only needed with a progress bar
        iterator = tqdm(iterator, desc=f"simulate {name or ''}".strip(), unit="step", leave=False)
    dt = h / substeps

    for k in iterator:
        U = np.asarray(policy(X, k), dtype=float).reshape(R, m)
        q_step = np.zeros(R)
        for _ in range(substeps):
            W = rng.standard_normal((R, m))
            X, q = _substep(problem, X, U, W, dt, noise_scale * np.sqrt(dt) * sigma, integrator)
            q_step += q / substeps
        if k >= burn_in:
            uc = np.einsum("rm,rm->r", U, U) / (2 * sigma ** 2)
            total += np.where(alive, q_step + uc, 0.0)
            q_total += np.where(alive, q_step, 0.0)
        bad = ~np.all(np.isfinite(X), axis=1) | (np.abs(X).max(axis=1) > 1e8)
        if bad.any():
            alive &= ~bad
            X[bad] = last[bad]  # freeze diverged rollouts
        if (k + 1) % record_every == 0:
            last = X.copy()
            if store is not None:
                store[(k + 1) // record_every] = X
    per, rate, stderr, qrate = _rates(total, q_total, alive, steps - burn_in)
    return Rollouts(policy=name, steps=steps, rollouts=R, h=h, burn_in=int(burn_in), seed=seed,
                    states=store, cost_rate=rate, cost_rate_stderr=stderr,
                    state_cost_rate=qrate, control_cost_rate=(rate - qrate) if alive.any() else float("inf"), per_rollout=per,
                    diverged=~alive)


def _state_store(X: np.ndarray, steps: int, record_every: int) -> np.ndarray:
    """The (K, R, n) array of recorded states, K = steps // record_every + 1, with row 0 = X (R, n);
    InputError("record_every") before allocating when it would not fit in the available memory."""
    K = steps // record_every + 1
    needed = K * X.size * X.itemsize
    require_memory("record_every", needed, f"storing {K} x {X.shape[0]} x {X.shape[1]} states",
                   "record fewer states (a larger record_every, fewer steps or rollouts) or pass "
                   "keep_states=False to keep only the running statistics")
    store = np.empty((K,) + X.shape)
    store[0] = X
    return store


def _start_states(x0, rollouts: int, n: int) -> np.ndarray:
    """The rollouts' start (R, n): x0 (n,) repeated ``rollouts`` times, or x0 (R, n) itself (a copy)."""
    x0 = np.asarray(x0, dtype=float)
    if x0.ndim == 1:
        R = integer("rollouts", rollouts, 1)
        X = np.tile(x0, (R, 1))
    else:
        X = x0.copy()
        R = X.shape[0]
    if X.shape != (R, n) or not np.all(np.isfinite(X)):
        raise InputError("x0", f"must be finite with shape ({n},) or (R, {n}), got {x0.shape}")
    return X


def _drift(problem: Problem, Y: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``a(y) + B(y) u`` for each row: Y (R, n), U (R, m) -> (R, n)."""
    A, B, _ = problem.evaluate(Y)
    return A + np.einsum("rnm,rm->rn", B, U)


def _substep(problem: Problem, X: np.ndarray, U: np.ndarray, W: np.ndarray, dt: float, noise_std: float,
             integrator: str) -> tuple[np.ndarray, np.ndarray]:
    """One sub-step of length dt from X (R, n) under the held controls U (R, m) and the standard
    normal draws W (R, m), the noise ``noise_std B(x) W``: returns (X' (R, n), q(X) (R,))."""
    A, B, q = problem.evaluate(X)
    noise = noise_std * np.einsum("rnm,rm->rn", B, W)
    if integrator == "euler":
        return X + dt * (A + np.einsum("rnm,rm->rn", B, U)) + noise, q
    k1 = A + np.einsum("rnm,rm->rn", B, U)
    k2 = _drift(problem, X + 0.5 * dt * k1, U)
    k3 = _drift(problem, X + 0.5 * dt * k2, U)
    k4 = _drift(problem, X + dt * k3, U)
    return X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4) + noise, q


def _rates(total: np.ndarray, q_total: np.ndarray, alive: np.ndarray, count: int):
    """``(per_rollout (R,), rate, stderr, state rate)`` from the summed costs (R,) over ``count``
    steps; a diverged rollout's own rate is inf, and with none alive the rates are inf."""
    per = total / count
    per = np.where(alive, per, np.inf)  # a diverged rollout has no finite average cost
    if alive.any():
        rate = float(per[alive].mean())
        stderr = float(per[alive].std(ddof=1) / np.sqrt(alive.sum())) if alive.sum() > 1 else float("nan")
        qrate = float((q_total / count)[alive].mean())
    else:  # nothing survived: no cost rate to report
        rate, stderr, qrate = float("inf"), float("nan"), float("inf")
    return per, rate, stderr, qrate


def simulate_result(result, problem: Problem, policy: str = "nearest", *, steps: int = 20000,
                    rollouts: int = 20, seed: Optional[int] = 0, gains: str = "default",
                    burn_in: Optional[int] = None, progress: bool = False, record_every: int = 1,
                    integrator: str = "euler", substeps: int = 1, keep_states: bool = False) -> Rollouts:
    """Simulate a converged ring result's policy from its first mean, at the ring's step.

    Keeps only the running statistics unless ``keep_states`` (then every ``record_every``-th
    state, see :func:`simulate`).
    """
    pol = make_policy(result, problem, policy, gains)
    if burn_in is None:
        burn_in = min(result.N, steps // 2)
    return simulate(problem, pol, result.means[0], steps=steps, h=result.h, rollouts=rollouts,
                    seed=seed, burn_in=burn_in, record_every=record_every, progress=progress,
                    name=pol.name, integrator=integrator, substeps=substeps, keep_states=keep_states)
