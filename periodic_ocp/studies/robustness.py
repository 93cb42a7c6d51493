"""Robustness of the feedback law under state perturbations (the paper's Fig. 4).

Start runs from states on the cycle pushed off it at increasing magnitudes, simulate the closed
loop for several periods and classify each run:

* ``recovered``: over the last period every recorded state is within ``tol`` of the reference
  orbit, the distance being the scaled nearest-point distance ``min_i max_j |x_j - r_ij| / s_j``;
* ``failed``: the problem's failure test fired at some point (for the walker: the trunk fell), the
  simulator stopped the run on the problem's own fall test (``Problem.fall_test``: for the walker
  also a foot through the ground), or the run diverged;
* ``other``: neither (still on the way back, or settled elsewhere).

The reference orbit (``reference="orbit"``, the default) is where the same closed loop settles
when it is *not* perturbed (and without noise): one run from the cycle's node 0 under the same
policy and integrator, ``periods + 1`` periods long, its last period recorded at every step. Why:
the ring's cycle is an orbit of the Euler-discretised model only. Under a finer integrator the
plant is a different map, the cycle is not one of its orbits, and the closed loop settles on a
neighbouring one (the walker under RK4 at h/4: about 1.5 spreads from the Euler cycle in its
largest component, the landing ankle rate, while the runs that do not fall end within 1e-2 of
that orbit; README). Measured against the Euler cycle no run could ever count as back, however
well the law holds it. Under the Euler step the reference is the cycle itself (to rounding).
The reference falls back to the cycle, and says why in ``reference[key]``, when the unperturbed run fails or has not settled (its last period further
than ``tol`` from the one before: an open-loop replay of an unstable cycle, say).
On a winding coordinate (``Problem.winding``) every distance is taken modulo the turn: a run
that has gone round once more than the reference, or once less, is as close to it.
Distances to the ring's cycle itself are kept beside (``cycle_distance``, ``on_cycle``), so both
readings are reported; ``reference="cycle"`` measures against the cycle for the outcomes too.

Perturbations. The start ``x = xbar_i + m D w`` takes a random node i, a magnitude m and
``w ~ N(0, I)``; ``D = diag(s)`` scales each component by its spread over the cycle (its standard
deviation over the nodes, floored at ``1e-3`` of the largest), so that m is dimensionless and a
perturbation of m = 1 is as large as the cycle's own excursion in every component. ``mask``
restricts the perturbed components (the walker perturbs positions and velocities, not the
activation filters). The same (node, w) draws are used at every magnitude and for every policy, so
the comparison is paired.

Policies. ``"feedback"``: the law of the posterior, time-invariant (nearest mean by default, or
Mahalanobis nearest, or the mixture) or ``"clock"`` (node ``start + k``, the time-indexed law from
each run's start node); ``"feedforward"``: the cycle's open-loop controls
``u_i = B^+((xbar_{i+1} - xbar_i)/h - a(xbar_i))`` played on the ring's clock from the start node,
no state feedback. Simulations are deterministic by default (``noise=0``): the question is
whether the law brings a perturbed state back, not the stationary spread; ``noise=1`` adds the
model's noise.

Memory. The M R runs of one key are simulated together, and their recorded states (K = periods
N' / record_every + 1 per run) are kept for the judging and the figure's projections, which are
kept for every key: with L = N' / record_every the study needs about
``8 M R (K (3 n + 2 keys + 2) + 4 n L + n)`` bytes, and a reference orbit
(:func:`study_memory_need`). That is checked against the available memory
(:mod:`periodic_ocp.memory`) before any run starts: ``InputError`` naming ``runs``,
``magnitudes`` or ``periods`` (whichever factor is largest) with the need and the fix.
:func:`floquet_multipliers` holds only a few copies of the (N', 2n, n) pushed states, a multiple
of the result's own covariance blocks, with no argument that makes it grow.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Sequence

import numpy as np

from ..control.law import FeedbackLaw
from ..control.policies import ClockPolicy, FeedforwardPolicy, policy_for_law
from ..errors import InputError
from ..memory import require_memory
from ..problem.problem import Problem
from ..problem.winding import wrap, wrap_state
from ..ring.measures import component_scale
from ..simulation.simulate import simulate
from ..validation import integer, positive_float

OUTCOMES = ("recovered", "failed", "other")


@dataclasses.dataclass(frozen=True)
class RobustnessStudy:
    """Outcomes of a perturbation study.

    magnitudes (M,); outcome[key] (M, R) strings of :data:`OUTCOMES` for each key
    ``"{policy}/{integrator}"``, judged against the reference orbit (module docstring);
    final_distance[key] (M, R) scaled distance to the reference over the last period (inf for
    failed runs); cycle_distance[key] (M, R) the same to the ring's cycle; on_cycle[key] (M, R)
    bool, ``cycle_distance <= tol``; reference[key]: the reference actually used (``kind`` "orbit"
    or "cycle", its ``offset`` from the cycle, the unperturbed run's ``drift`` between its last two
    periods, ``note``: why it fell back, if it did, and for an orbit its last period projected
    like the runs, ``projection`` (N', 2) as a list); projections[key] (M, R, K, 2) the recorded
    states projected on the two leading principal directions of the cycle's means (for the
    figure); cycle_projection (N', 2) the means so projected; scale (n,) the per-component scale s;
    settings: what was run.
    """

    magnitudes: np.ndarray
    outcome: dict
    final_distance: dict
    projections: dict
    cycle_projection: np.ndarray
    scale: np.ndarray
    last_period_mean: dict
    settings: dict
    cycle_distance: dict = dataclasses.field(default_factory=dict)
    on_cycle: dict = dataclasses.field(default_factory=dict)
    reference: dict = dataclasses.field(default_factory=dict)

    def fraction(self, key: str, outcome: str = "recovered") -> np.ndarray:
        """Fraction of runs per magnitude with that outcome (or ``"on_cycle"``): (M,)."""
        if outcome == "on_cycle":
            return self.on_cycle[key].mean(axis=1)
        return (self.outcome[key] == outcome).mean(axis=1)

    def table(self) -> list[dict]:
        """One row per magnitude: the recovered, on-the-cycle and failed fractions for every key."""
        rows = []
        for k, m in enumerate(self.magnitudes):
            row = {"magnitude": float(m)}
            for key in self.outcome:
                row[f"{key} recovered"] = float(self.fraction(key)[k])
                row[f"{key} on cycle"] = float(self.fraction(key, "on_cycle")[k])
                row[f"{key} failed"] = float(self.fraction(key, "failed")[k])
            rows.append(row)
        return rows

    def summary(self) -> dict:
        """JSON-ready: settings, magnitudes, the fractions and the references (no trajectories)."""
        return dict(settings=self.settings, magnitudes=self.magnitudes.tolist(),
                    recovered={k: self.fraction(k).tolist() for k in self.outcome},
                    on_cycle={k: self.fraction(k, "on_cycle").tolist() for k in self.outcome},
                    failed={k: self.fraction(k, "failed").tolist() for k in self.outcome},
                    reference=self.reference, table=self.table())


def principal_directions(means: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and the two leading principal directions (2, n) of the scaled means (N, n)."""
    Z = means / scale
    centre = Z.mean(axis=0)
    _, _, Vt = np.linalg.svd(Z - centre, full_matrices=False)
    return centre, Vt[:2]


def perturbation_study(result, problem: Problem, *, magnitudes: Sequence[float], runs: int = 20,
                       periods: int = 5, feedback: str = "nearest", gains: str = "default",
                       integrators: Sequence[tuple[str, int]] = (("euler", 1), ("rk4", 4)),
                       failure: Optional[Callable[[np.ndarray], np.ndarray]] = None,
                       mask: Optional[np.ndarray] = None, distance_mask: Optional[np.ndarray] = None,
                       tol: float = 0.25, noise: float = 0.0, reference: str = "orbit",
                       seed: int = 0, record_every: int = 1, progress: bool = False) -> RobustnessStudy:
    """Run the study (module docstring) for the feedback and the feed-forward policy.

    Args:
        result: a converged :class:`RingResult`; problem: its problem.
        magnitudes: perturbation sizes m (in units of the cycle's spread, > 0).
        runs: R runs per magnitude; periods: simulated length in periods of the *orbit* (for a
            mirror ring, one period is two rings: a stride).
        failure: ``failure(X (R, n)) -> (R,) bool``, true where a state counts as failed.
        mask: (n,) bool, the components to perturb (default all).
        distance_mask: (n,) bool, the components the distance to the cycle is measured on
            (default all; the walker uses its positions and velocities: its activation filters,
            tau = 2 h, are integrated differently by a finer integrator).
        tol: recovered when the scaled distance to the reference stays below this over the last
            period.
        reference: ``"orbit"`` (the unperturbed closed loop's own orbit, per policy and
            integrator) or ``"cycle"`` (the ring's cycle); module docstring.
        integrators: (name, substeps) pairs for :func:`periodic_ocp.simulation.simulate.simulate`; the
            substep is ``h / substeps``.
        record_every: record every this-many states of the runs (1 to N', the orbit's nodes: the
            last period is judged on its records).

    Raises:
        InputError: naming the field for invalid settings, and ``runs``, ``magnitudes`` or
            ``periods`` before any run when the study would not fit in the available memory
            (module docstring, memory).
    """
    mags, R, periods, tol = _checked_study(magnitudes, runs, periods, tol, noise, reference)
    record_every = integer("record_every", record_every, 1)
    integrators = _checked_integrators(integrators)
    law = FeedbackLaw.from_result(result, problem, gains)
    n = law.means.shape[1]
    mask = _checked_mask("mask", mask, n)
    dmask = _checked_mask("distance_mask", distance_mask, n)
    if record_every > law.N:
        raise InputError("record_every", f"must be at most the orbit's {law.N} nodes (one period), got "
                                         f"{record_every}: the last period, which the runs are judged "
                                         "on, would have no recorded state")
    _require_study_memory(mags.size, R, periods, law.N, record_every, n, 2 * len(integrators))
    scale = component_scale(law.means)
    start_nodes, X0 = _perturbed_starts(law, mags, R, mask, scale, seed)
    steps = periods * law.N
    centre, V = principal_directions(law.means, scale)
    study = _Study(problem, law, scale, dmask, (law.means / scale)[:, dmask], centre, V, failure, tol, seed, steps,
                   (law.turns / scale)[dmask])
    outcome, final_distance, cycle_distance, on_cycle, last_mean, projections, references = _run_policies(
        study, law, feedback, integrators, start_nodes, X0, (mags.size, R), reference=reference,
        record_every=record_every, progress=progress, noise=noise)
    settings = dict(runs=R, periods=periods, feedback=feedback, gains=gains, tol=tol, noise=noise,
                    seed=seed, integrators=[list(i) for i in integrators], steps=steps, h=law.h,
                    perturbed=int(mask.sum()), distance_on=int(dmask.sum()), nodes_in_orbit=law.N,
                    reference=reference)
    return RobustnessStudy(mags, outcome, final_distance, projections,
                           ((law.means / scale) - centre) @ V.T, scale, last_mean, settings,
                           cycle_distance, on_cycle, references)


def _perturbed_starts(law: FeedbackLaw, mags: np.ndarray, R: int, mask: np.ndarray, scale: np.ndarray,
                      seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The runs' start nodes (M R,) and perturbed starts (M R, n): R seeded nodes and directions
    (on the ``mask`` components), each direction at every magnitude of ``mags`` (M,), in units of
    the cycle's ``scale``."""
    n, M = law.means.shape[1], mags.size
    rng = np.random.default_rng(seed)
    nodes = rng.integers(0, law.N, size=R)
    W = rng.standard_normal((R, n)) * mask
    start_nodes = np.tile(nodes, M)
    X0 = law.means[start_nodes] + (np.repeat(mags, R)[:, None] * W[None].repeat(M, 0).reshape(M * R, n)) * scale
    return start_nodes, X0


def _run_policies(study: "_Study", law: FeedbackLaw, feedback: str, integrators, start_nodes, X0, shape, *,
                  reference, record_every, progress, noise) -> tuple:
    """The feedback and the feed-forward policy run from the perturbed starts under each
    integrator and judged: per ``"policy/integrator"`` key the outcome, final distance, cycle
    distance, on-cycle flag (each (M, R)), last period's mean (M, R, n), projections and reference."""
    M, R = shape
    n = law.means.shape[1]
    fb = None if feedback == "clock" else policy_for_law(law, feedback)

    def make_fb(nodes):  # the clock must start at each run's own node
        return ClockPolicy(law, nodes) if fb is None else fb

    outcome, final_distance, projections, last_mean = {}, {}, {}, {}
    cycle_distance, on_cycle, references = {}, {}, {}
    policies = (("feedback", make_fb), ("feedforward", lambda nodes: FeedforwardPolicy(law, nodes)))
    for integrator, substeps in integrators:
        for pname, make in policies:
            key = f"{pname}/{integrator}"
            roll = simulate(study.problem, make(start_nodes), X0, steps=study.steps, h=law.h, seed=study.seed,
                            record_every=record_every, progress=progress, name=key, integrator=integrator,
                            substeps=substeps, noise_scale=noise)
            if reference == "orbit":
                points, references[key] = study.reference_orbit(key, make, integrator, substeps)
            else:
                points, references[key] = study.Mz, dict(kind="cycle", offset=0.0, drift=None, note="asked for")
            out, dist, dcyc, S = study.judge(roll, points, law.N // record_every)
            outcome[key] = out.reshape(M, R)
            final_distance[key] = dist.reshape(M, R)
            cycle_distance[key] = dcyc.reshape(M, R)
            on_cycle[key] = (dcyc <= study.tol).reshape(M, R)
            last_mean[key] = S[-(law.N // record_every):].mean(axis=0).reshape(M, R, n)
            projections[key] = study.project(S).transpose(1, 0, 2).reshape(M, R, S.shape[0], 2)
            del roll, S  # the next key's run is not to find this one's states still held
    return outcome, final_distance, cycle_distance, on_cycle, last_mean, projections, references


def _checked_study(magnitudes, runs, periods, tol, noise, reference):
    """The study's scalar settings validated: ``(magnitudes (M,), runs, periods, tol)``."""
    mags = np.asarray(magnitudes, dtype=float).reshape(-1)
    if mags.size == 0 or not np.all(np.isfinite(mags)) or np.any(mags <= 0):
        raise InputError("magnitudes", f"must be a non-empty list of positive finite numbers, got {magnitudes!r}")
    R = integer("runs", runs, 1)
    periods = integer("periods", periods, 1)
    tol = positive_float("tol", tol)
    if not (np.isfinite(noise) and noise >= 0):
        raise InputError("noise", f"must be a finite number >= 0, got {noise!r}")
    if reference not in ("orbit", "cycle"):
        raise InputError("reference", f"must be 'orbit' or 'cycle', got {reference!r}")
    return mags, R, periods, tol


def _checked_integrators(integrators) -> tuple:
    """The ``(name, substeps)`` pairs as a non-empty tuple (names and substeps are checked by
    :func:`periodic_ocp.simulation.simulate.simulate`)."""
    try:
        pairs = tuple((name, substeps) for name, substeps in integrators)
    except (TypeError, ValueError):
        raise InputError("integrators", f"must be (name, substeps) pairs, got {integrators!r}") from None
    if not pairs:
        raise InputError("integrators", "must name at least one (name, substeps) pair")
    return pairs


def study_memory_need(magnitudes: int, runs: int, periods: int, nodes: int, record_every: int,
                      n: int, keys: int) -> float:
    """Estimated peak bytes of :func:`perturbation_study`: ``magnitudes x runs`` runs of
    ``periods x nodes`` steps (N' = ``nodes``), every ``record_every``-th state of ``n``
    components recorded, for ``keys`` policy/integrator pairs.

    Per run, K = periods N' / record_every + 1 recorded states of 8 n bytes: the simulated states,
    two temporaries as large while they are projected, the projection (K x 2) and its reshaped
    copy, and the projections of the other keys kept; judging the last period (N' / record_every
    states) takes about four temporaries of its size; the starts, n. Besides, one reference orbit
    at a time: one run of (periods + 1) N' steps, all recorded, and temporaries of its size.
    """
    K = periods * nodes // record_every + 1
    last = nodes // record_every
    per_run = K * (3 * n + 2 * 2) + 2 * K * (keys - 1) + 4 * last * n + n
    reference = 4 * ((periods + 1) * nodes + 1) * n
    return 8.0 * (magnitudes * runs * per_run + reference)


def _require_study_memory(M: int, R: int, periods: int, nodes: int, record_every: int, n: int,
                          keys: int) -> None:
    """InputError (``runs``, ``magnitudes`` or ``periods``, the largest factor) before any work
    when the study would not fit in the available memory."""
    need = study_memory_need(M, R, periods, nodes, record_every, n, keys)
    K = periods * nodes // record_every + 1
    field = max((("runs", R), ("magnitudes", M), ("periods", K)), key=lambda fv: fv[1])[0]
    require_memory(field, need, f"the perturbation study ({M} magnitudes x {R} runs, each {periods} "
                                f"periods of {nodes} steps with {K} recorded states of n = {n}, for "
                                f"{keys} policy/integrator pairs)",
                   "use fewer runs, magnitudes or periods, or a larger record_every")


def _checked_mask(field: str, mask, n: int) -> np.ndarray:
    """A component mask (n,) bool with at least one True; None: all components."""
    mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    if mask.shape != (n,) or not mask.any():
        raise InputError(field, f"must be a boolean array of shape ({n},) with at least one True")
    return mask


@dataclasses.dataclass
class _Study:
    """What every run of one perturbation study is judged by: the law, the scale s (n,), the
    distance mask (n,), the scaled cycle ``Mz`` (N', n') on the masked components, the
    principal directions (centre (n,), V (2, n)), the failure test and the tolerance."""

    problem: Problem
    law: FeedbackLaw
    scale: np.ndarray
    dmask: np.ndarray
    Mz: np.ndarray
    centre: np.ndarray
    V: np.ndarray
    failure: Optional[Callable[[np.ndarray], np.ndarray]]
    tol: float
    seed: int
    steps: int
    turns: np.ndarray  # (n',) the winding turns of the masked components, in units of the scale

    def distance(self, S: np.ndarray, points: np.ndarray) -> np.ndarray:
        """S (K, RR, n), points (P, n') scaled -> (K, RR) nearest-point distance (winding
        components modulo their turn: a run that has gone round k more times is as close)."""
        K, RR, _ = S.shape
        Z = (S / self.scale)[..., self.dmask].reshape(K * RR, int(self.dmask.sum()))
        best = np.full(K * RR, np.inf)
        for p in points:  # points in a loop keep memory at O(K R n)
            best = np.minimum(best, np.abs(wrap(Z - p, self.turns)).max(axis=1))
        return best.reshape(K, RR)

    def project(self, S: np.ndarray) -> np.ndarray:
        """States S (..., n) on the cycle's principal directions: (..., 2). Winding components
        are first brought into the turn that starts at the cycle's first mean, where the
        cycle's own projection lies."""
        turns = self.law.turns
        if np.any(turns):
            x0 = self.law.means[0]
            S = x0 + wrap_state(S - x0, turns)
        return ((S / self.scale) - self.centre) @ self.V.T

    def failed_runs(self, roll) -> np.ndarray:
        """(RR,) bool: the runs that fell (the problem's fall test stopped them) or diverged, or
        fired the failure test at a recorded state."""
        failed = roll.fate != "ok"
        if self.failure is not None:
            for k in range(roll.states.shape[0]):
                failed |= np.asarray(self.failure(roll.states[k]), dtype=bool)
        return failed

    def reference_orbit(self, key, make, integrator, substeps):
        """The unperturbed closed loop from node 0, periods + 1 periods: (points, info)."""
        law, scale, Mz, tol = self.law, self.scale, self.Mz, self.tol
        roll = simulate(self.problem, make(np.zeros(1, dtype=int)), law.means[:1], steps=self.steps + law.N,
                        h=law.h, seed=self.seed, record_every=1, name=f"{key} reference", integrator=integrator,
                        substeps=substeps, noise_scale=0.0)
        S = roll.states  # (steps + N + 1, 1, n)
        lastp, prev = S[-law.N:], S[-2 * law.N:-law.N]
        if self.failed_runs(roll)[0]:
            return Mz, dict(kind="cycle", offset=0.0, drift=None, note="the unperturbed run failed")
        points = (lastp[:, 0] / scale)[:, self.dmask]
        drift = float(self.distance(prev, points).max())
        offset = float(self.distance(lastp, Mz).max())
        if drift > tol:
            return Mz, dict(kind="cycle", offset=offset, drift=drift,
                            note=f"the unperturbed run had not settled (drift {drift:.3g} > tol)")
        projected = self.project(lastp[:, 0]).tolist()  # for the figure
        return points, dict(kind="orbit", offset=offset, drift=drift, note="", projection=projected)

    def judge(self, roll, points: np.ndarray, last: int):
        """Outcomes (RR,) of the runs over their last ``last`` recorded states against ``points``,
        their distances to it and to the cycle (RR,) (inf for failed runs), and the states (K, RR, n)."""
        S = roll.states  # (K, M R, n)
        failed = self.failed_runs(roll)
        dcyc = self.distance(S[-last:], self.Mz).max(axis=0)
        dcyc[failed] = np.inf
        dist = dcyc.copy() if points is self.Mz else self.distance(S[-last:], points).max(axis=0)
        dist[failed] = np.inf
        out = np.where(failed, "failed", np.where(dist <= self.tol, "recovered", "other"))
        return out, dist, dcyc, S


def floquet_multipliers(result, problem: Problem, *, policy: str = "clock", gains: str = "default",
                        integrator: str = "euler", substeps: int = 1, delta: float = 1e-6) -> np.ndarray:
    """Floquet multipliers of the closed loop around the cycle: the local answer to Fig. 4.

    The eigenvalues of the monodromy matrix ``M = J_{N'-1} ... J_1 J_0`` over one period of the
    orbit (the unfolded law's N' nodes: a stride for the walker's mirror ring), where ``J_i`` is
    the Jacobian of one simulated step from the cycle's node i under ``policy`` (``"clock"``: the
    law of node i; ``"feedforward"``: node i's open-loop control). Moduli below 1: small
    perturbations die out; above 1: they grow, and every run falls however small its push.
    ``J_i`` is taken by central differences of :func:`periodic_ocp.simulation.simulate.simulate` itself
    (step ``delta`` times each component's spread over the cycle), so it is the step the
    perturbation study runs, whatever the model's step treats implicitly. Only meaningful for the
    integrator whose orbit the cycle is (the ring's Euler step at ``substeps=1``): under another
    one the cycle is not an orbit (:mod:`periodic_ocp.studies.robustness`).

    Returns the multipliers (n,) complex, largest modulus first.
    """
    if policy not in ("clock", "feedforward"):
        raise InputError("policy", f"must be 'clock' or 'feedforward', got {policy!r}")
    delta = positive_float("delta", delta)
    law = FeedbackLaw.from_result(result, problem, gains)
    Np, n = law.means.shape
    scale = component_scale(law.means)
    E = np.eye(n) * (delta * scale)  # (n, n): row j pushes component j
    X0 = np.concatenate([law.means[:, None, :] + E[None], law.means[:, None, :] - E[None]], axis=1)  # (N', 2n, n)
    nodes = np.repeat(np.arange(Np), 2 * n)
    pol = ClockPolicy(law, nodes) if policy == "clock" else FeedforwardPolicy(law, nodes)
    roll = simulate(problem, pol, X0.reshape(-1, n), steps=1, h=law.h, record_every=1, integrator=integrator,
                    substeps=substeps, noise_scale=0.0, name=f"floquet {policy}")
    X1 = roll.states[-1].reshape(Np, 2, n, n)  # (node, +/-, pushed component, state)
    J = ((X1[:, 0] - X1[:, 1]) / (2 * delta * scale)[None, :, None]).transpose(0, 2, 1)  # (N', n, n)
    M = np.eye(n)
    for i in range(Np):
        M = J[i] @ M
    ev = np.linalg.eigvals(M)
    return ev[np.argsort(-np.abs(ev))]
