"""The outcome of a closed-loop simulation (:class:`Rollouts`): the rollouts' fates, their cost
rates and the recorded states; see :mod:`periodic_ocp.simulation.simulate` for how they are made.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Optional, Sequence

import numpy as np

from ..errors import InputError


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

    seed: the seed of the rollouts' noise streams (:mod:`periodic_ocp.simulation.noise`; a run
    given none records the fresh entropy it drew, an int, which reproduces it); first_rollout:
    the global index of the first of these rollouts (rollout r's noise is stream
    ``first_rollout + r``: a shard of a larger batch). The per-rollout quantities that the rates
    are reduced from, so that shards combine (:func:`combine_rollouts`) to the numbers of one run:
    ``per_rollout``; state_per_rollout: (R,) each rollout's state-cost rate, inf for a fallen or
    diverged one; rotation_per_rollout: ``{name: (R,)}`` each rollout's advance per unit time of
    each winding coordinate, nan for a fallen or diverged one. Both None in a Rollouts built by
    hand without them (it does not combine).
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
    first_rollout: int = 0
    state_per_rollout: Optional[np.ndarray] = None
    rotation_per_rollout: Optional[dict] = None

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



def per_rollout_rates(total: np.ndarray, q_total: np.ndarray, alive: np.ndarray, count: int):
    """Each rollout's cost rate and state-cost rate ``(per (R,), state_per (R,))`` from its summed
    costs (R,) over ``count`` steps; inf for a fallen or diverged rollout (not ``alive``), which has
    no finite average cost."""
    per = np.where(alive, total / count, np.inf)
    state_per = np.where(alive, q_total / count, np.inf)
    return per, state_per


def rollouts_from(*, policy: str, steps: int, h: float, burn_in: int, seed, first_rollout: int, states,
                  states_path, per_rollout: np.ndarray, state_per_rollout: np.ndarray, rotation_per_rollout: dict,
                  fate: np.ndarray, fate_step: np.ndarray, fate_stride: np.ndarray,
                  diverged_why: np.ndarray) -> Rollouts:
    """The :class:`Rollouts` of the per-rollout quantities (each (R,), ``rotation_per_rollout``
    ``{name: (R,)}``), its rates reduced from them over the ``"ok"`` rollouts: the mean of
    ``per_rollout`` and its standard error across rollouts, the mean state-cost rate, the control
    cost rate their difference, each winding coordinate's mean advance; inf rates (nan standard
    error and rotation rates) when none is ``"ok"``, a nan standard error with one. Both a run
    (:func:`periodic_ocp.simulation.simulate.simulate`) and :func:`combine_rollouts` end here, so
    combined shards reduce exactly as one run of all their rollouts does."""
    alive = fate == "ok"
    if alive.any():
        per = per_rollout[alive]
        rate = float(per.mean())
        stderr = float(per.std(ddof=1) / np.sqrt(alive.sum())) if alive.sum() > 1 else float("nan")
        qrate = float(state_per_rollout[alive].mean())
        control = rate - qrate
    else:  # nothing survived: no cost rate to report
        rate, stderr, qrate, control = float("inf"), float("nan"), float("inf"), float("inf")
    rotation = {name: float(adv[alive].mean()) if alive.any() else float("nan")
                for name, adv in rotation_per_rollout.items()}
    return Rollouts(policy=policy, steps=steps, rollouts=int(fate.shape[0]), h=h, burn_in=int(burn_in), seed=seed,
                    states=states, closed_loop_rate=rate, closed_loop_stderr=stderr, state_cost_rate=qrate,
                    control_cost_rate=control, per_rollout=per_rollout, diverged=fate == "diverged",
                    states_path=states_path, fate=fate, fate_step=fate_step, fate_stride=fate_stride,
                    fallen=fate == "fallen", diverged_why=diverged_why, rotation_rate=rotation,
                    first_rollout=int(first_rollout), state_per_rollout=state_per_rollout,
                    rotation_per_rollout=rotation_per_rollout)


def combine_rollouts(parts: Sequence[Rollouts]) -> Rollouts:
    """The one :class:`Rollouts` of all the rollouts of shards ``parts``: runs of one simulation
    over consecutive ranges of global rollouts (``simulate(..., first_rollout=...)``), in any
    order, which together cover ``min first_rollout ..`` without gap or overlap.

    The per-rollout arrays are concatenated in rollout order and the rates reduced from them as
    one run of all the rollouts reduces its own (:func:`rollouts_from`): the same numbers, to the
    last digit. States kept in memory concatenate along the rollout axis (every part must have
    them, or none). InputError ``parts`` for shards of different runs (policy, steps, h, burn_in,
    seed, winding coordinates), ranges that leave a gap or overlap, or a Rollouts without its
    per-rollout state costs; ``states_path`` for states written to a file (they stay in the
    shards' files); ``states`` for states kept by some parts only.
    """
    parts = sorted(parts, key=lambda p: p.first_rollout)
    if not parts:
        raise InputError("parts", "is empty: give the Rollouts of at least one shard")
    first = parts[0]
    _check_shards(parts)
    states = None
    if any(p.states_path is not None for p in parts):
        raise InputError("states_path", "is set in a shard: states written to files stay in each shard's file "
                                        "and are not combined; run the shards with keep_states in memory, or none")
    kept = [p.states is not None for p in parts]
    if any(kept):
        if not all(kept):
            raise InputError("states", f"are kept by {sum(kept)} of the {len(parts)} shards: keep them in all or none")
        states = np.concatenate([np.asarray(p.states) for p in parts], axis=1)

    def joined(field: str) -> np.ndarray:
        return np.concatenate([getattr(p, field) for p in parts])

    rotation = {name: np.concatenate([p.rotation_per_rollout[name] for p in parts])
                for name in first.rotation_per_rollout}
    return rollouts_from(policy=first.policy, steps=first.steps, h=first.h, burn_in=first.burn_in, seed=first.seed,
                         first_rollout=first.first_rollout, states=states, states_path=None,
                         per_rollout=joined("per_rollout"), state_per_rollout=joined("state_per_rollout"),
                         rotation_per_rollout=rotation, fate=joined("fate"), fate_step=joined("fate_step"),
                         fate_stride=joined("fate_stride"), diverged_why=joined("diverged_why"))


def _check_shards(parts: list) -> None:
    """InputError("parts") unless the shards (sorted by first rollout) are of one run and tile a
    range of rollouts."""
    first = parts[0]
    for p in parts:
        if p.state_per_rollout is None or p.rotation_per_rollout is None:
            raise InputError("parts", "holds a Rollouts without its per-rollout state costs and advances "
                                      "(built by hand, not by simulate): it cannot be combined")
        for field in ("policy", "steps", "h", "burn_in", "seed"):
            if getattr(p, field) != getattr(first, field):
                raise InputError("parts", f"are not shards of one run: {field} {getattr(first, field)!r} in the "
                                          f"shard from rollout {first.first_rollout}, {getattr(p, field)!r} in the "
                                          f"one from rollout {p.first_rollout} (a run without a seed draws its own "
                                          "entropy: give the shards one seed)")
        if sorted(p.rotation_per_rollout) != sorted(first.rotation_per_rollout):
            raise InputError("parts", "are not shards of one run: their winding coordinates differ")
    for a, b in zip(parts, parts[1:]):
        end = a.first_rollout + a.rollouts
        if b.first_rollout != end:
            what = "overlaps" if b.first_rollout < end else "leaves a gap before"
            raise InputError("parts", f"do not tile one range of rollouts: the shard of rollouts {a.first_rollout} .. "
                                      f"{end - 1} {what} the one from rollout {b.first_rollout}")
