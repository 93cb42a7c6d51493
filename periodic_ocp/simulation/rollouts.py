"""The outcome of a closed-loop simulation (:class:`Rollouts`): the rollouts' fates, their cost
rates and the recorded states; see :mod:`periodic_ocp.simulation.simulate` for how they are made.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Optional

import numpy as np


@dataclasses.dataclass(frozen=True)
class Rollouts:
    """Simulated trajectories.

    states: (K, R, n) states recorded every ``record_every`` steps (K = steps // record_every + 1),
    or None when the run kept none (``keep_states=False``: only the running statistics); with
    ``states_path`` a read-only ``np.memmap`` of that file (``states_path`` then says where);
    closed_loop_rate: the closed loop's average cost rate over steps >= burn_in and all rollouts
    (the stochastic average that compares with the grid optimum; ``cost_rate`` is its old name,
    kept for one release); closed_loop_stderr: its standard error across rollouts; per_rollout: (R,) each rollout's rate; control_cost_rate and
    state_cost_rate: the two parts; diverged: (R,) rollouts that left the finite range (a numerical
    blow-up: a non-finite state or a component beyond 1e8).

    fate: (R,) str, each rollout's end: ``"ok"`` (it ran to the end: walking, for a walker),
    ``"fallen"`` (the problem's ``fall_test`` fired) or ``"diverged"`` (numerical blow-up);
    fate_step: (R,) int, the step after which it fell or diverged, -1 for ``"ok"`` (state
    ``x_{fate_step}`` is the first fallen or out-of-range one; 0: the start had fallen already);
    fate_stride: (R,) float, ``fate_step * h / period`` (with the run's ``period``, default the
    problem's: the period in which it happened, e.g. 2.4 is in the third), nan for ``"ok"``;
    fallen: (R,) bool, the fallen rollouts; diverged_why: (R,) str, how each diverged one did
    (``"state"``, ``"control"`` or ``"neighbourhood"``, see the module docstring), ``""`` for the
    others. A fallen rollout is frozen at the state where its fall
    was detected (the recorded states show the fall from then on); a diverged one is set back to
    its last recorded state. rotation_rate: ``{name: rate}`` for each winding coordinate of the
    problem (:attr:`periodic_ocp.problem.problem.Problem.winding`), its mean advance per unit time over
    steps >= burn_in, averaged over the ``"ok"`` rollouts (nan when none): the states are kept
    unwrapped, so turns add up. Neither adds to the cost sums after that step, each has
    ``per_rollout`` inf, and the rates average the ``"ok"`` rollouts only (inf when there are none).
    """

    policy: str
    steps: int
    rollouts: int
    h: float
    burn_in: int
    seed: Optional[int]
    states: Optional[np.ndarray]
    closed_loop_rate: float
    closed_loop_stderr: float
    state_cost_rate: float
    control_cost_rate: float
    per_rollout: np.ndarray
    diverged: np.ndarray
    states_path: Optional[str] = None
    fate: Optional[np.ndarray] = None
    fate_step: Optional[np.ndarray] = None
    fate_stride: Optional[np.ndarray] = None
    fallen: Optional[np.ndarray] = None
    diverged_why: Optional[np.ndarray] = None
    rotation_rate: Optional[dict] = None

    def __post_init__(self):
        # built without fates (only diverged known): every other rollout ran to the end
        diverged = np.asarray(self.diverged, dtype=bool)
        R = diverged.shape[0]
        if self.fallen is None:
            object.__setattr__(self, "fallen", np.zeros(R, dtype=bool) if self.fate is None
                               else np.asarray(self.fate) == "fallen")
        if self.fate is None:
            object.__setattr__(self, "fate", np.where(diverged, "diverged",
                                                      np.where(self.fallen, "fallen", "ok")).astype("<U8"))
        if self.fate_step is None:
            object.__setattr__(self, "fate_step", np.full(R, -1, dtype=int))
        if self.fate_stride is None:
            object.__setattr__(self, "fate_stride", np.full(R, np.nan))
        if self.diverged_why is None:
            object.__setattr__(self, "diverged_why", np.where(self.fate == "diverged", "state", "").astype("<U13"))

    @property
    def cost_rate(self) -> float:
        """The old name of :attr:`closed_loop_rate`, kept for one release (deprecated)."""
        warnings.warn("Rollouts.cost_rate is now Rollouts.closed_loop_rate; the old name goes in the next release",
                      DeprecationWarning, stacklevel=2)
        return self.closed_loop_rate

    @property
    def cost_rate_stderr(self) -> float:
        """The old name of :attr:`closed_loop_stderr`, kept for one release (deprecated)."""
        warnings.warn("Rollouts.cost_rate_stderr is now Rollouts.closed_loop_stderr; the old name goes in the "
                      "next release", DeprecationWarning, stacklevel=2)
        return self.closed_loop_stderr

    def summary(self) -> dict:
        """JSON-able scalars: the rates, and the fates counted (``diverged``: numerical blow-ups
        only; ``fallen``: the problem's fall test fired; ``fates``: all three counts; ``diverged_why``:
        the diverged ones counted by how)."""
        fates = {f: int(np.sum(self.fate == f)) for f in ("ok", "fallen", "diverged")}
        why = {w: int(np.sum(self.diverged_why == w)) for w in ("state", "control", "neighbourhood")}
        rates = {k: float(v) for k, v in (self.rotation_rate or {}).items()}
        return dict(policy=self.policy, steps=self.steps, rollouts=self.rollouts, h=self.h,
                    burn_in=self.burn_in, seed=self.seed, closed_loop_rate=self.closed_loop_rate,
                    closed_loop_stderr=self.closed_loop_stderr, cost_rate=self.closed_loop_rate,
                    cost_rate_stderr=self.closed_loop_stderr, state_cost_rate=self.state_cost_rate,
                    control_cost_rate=self.control_cost_rate, diverged=int(self.diverged.sum()),
                    fallen=int(self.fallen.sum()), fates=fates, diverged_why=why, rotation_rate=rates)


def rollout_rates(total: np.ndarray, q_total: np.ndarray, alive: np.ndarray, count: int):
    """``(per_rollout (R,), rate, stderr, state rate)`` from the summed costs (R,) over ``count``
    steps; a fallen or diverged rollout's own rate is inf, and with none alive the rates are inf."""
    per = total / count
    per = np.where(alive, per, np.inf)  # a fallen or diverged rollout has no finite average cost
    if alive.any():
        rate = float(per[alive].mean())
        stderr = float(per[alive].std(ddof=1) / np.sqrt(alive.sum())) if alive.sum() > 1 else float("nan")
        qrate = float((q_total / count)[alive].mean())
    else:  # nothing survived: no cost rate to report
        rate, stderr, qrate = float("inf"), float("nan"), float("inf")
    return per, rate, stderr, qrate
