"""Closed-loop Euler-Maruyama rollouts and their average cost rate.

``x_{k+1} = x_k + h (a(x_k) + B(x_k) u_k) + sqrt(h) sigma B(x_k) w_k``, ``w_k ~ N(0, I_m)``, the
same discretisation as the ring, vectorised over rollouts. Each rollout draws its ``w_k`` from a
stream of its own, seeded by the run's seed and the rollout's global index
(:mod:`periodic_ocp.simulation.noise`), so a batch of rollouts cut into shards
(``first_rollout``) and combined (:func:`periodic_ocp.simulation.rollouts.combine_rollouts`) gives
the numbers of one run of them all, to the last digit. The reported rate is the time average of
``q(x_k) + |u_k|^2 / (2 sigma^2)`` over steps ``k >= burn_in`` and all rollouts: the stochastic
average cost that compares with the grid optimum (method notes 8), unlike the mean cycle's
``l / T``.

Fates. Each rollout ends one of three ways (``Rollouts.fate``): ``"ok"``, it ran to the end;
``"fallen"``, the problem's own fall test (:attr:`periodic_ocp.problem.problem.Problem.fall_test`, for the
walker the trunk low or a foot through the ground) fired at some state; ``"diverged"``, and
``Rollouts.diverged_why`` says how: ``"state"``, the state left the finite range (non-finite, or
a component beyond 1e8), a numerical blow-up; ``"control"``, the policy's control did (non-finite,
or beyond ``control_limit``); ``"neighbourhood"``, the state stayed outside the ring's
neighbourhood (:class:`periodic_ocp.simulation.neighbourhood.Neighbourhood`: more than a stated number of
marginal spreads from every node) for a stated number of steps: it left the cycle, whether or not
any number overflowed. :func:`simulate_result` watches the ring's neighbourhood by default;
:func:`simulate` only when given one. A fallen rollout is stopped at the step its fall is
detected, so a fall never goes on to become a blow-up.

Falls: with ``problem.fall_test`` set, it is evaluated on the start and after every step on the
rollouts still running; a rollout it flags is ``"fallen"`` at that step and frozen there (the
recorded states hold the fallen state from then on). A fall test that raises or does not return
(R,) booleans is an InputError naming ``fall_test``. Divergence (a non-finite state, or a
component beyond 1e8) is checked first: it is a numerical blow-up, ``"diverged"``, whatever the
fall test would say.

Memory. The statistics are running sums and the noise is drawn ahead in blocks of at most 64
steps (:mod:`periodic_ocp.simulation.noise`): without stored states a run's memory does not depend
on ``steps``. Recorded states (every ``record_every``-th) are kept only when asked, in one of three
places: in memory (``keep_states=True``, the default of :func:`simulate`: one (K, R, n) array whose
size is checked against the available memory before the run starts), on disk
(``states_path="run.npy"``: written chunk by chunk to an ``.npy`` file, the memory held being one
chunk of at most ``chunk_records`` recorded steps, and ``Rollouts.states`` then the file opened
read-only as a memory map) or nowhere but a callback (``on_states(first, chunk)`` sees every chunk
as it is filled, e.g. to keep a reduction of the states).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from ..control.factory import make_policy
from ..control.policies import Policy
from ..errors import InputError
from ..memory import require_memory
from ..problem.problem import Problem
from .neighbourhood import DEFAULT_RADIUS, Neighbourhood
from .noise import STREAM_BYTES, RolloutNoise, run_seed
from .recording import StateRecorder, StatesCallback
from .rollouts import Rollouts, per_rollout_rates, rollouts_from
from ..validation import integer, positive_float


def simulate(problem: Problem, policy: Policy, x0: np.ndarray, *, steps: int, h: float,
             rollouts: int = 1, seed: Optional[int] = None, burn_in: int = 0,
             record_every: int = 1, progress: bool = False, name: str = "",
             integrator: str = "euler", substeps: int = 1, noise_scale: float = 1.0,
             keep_states: bool = True, states_path=None, on_states: Optional[StatesCallback] = None,
             chunk_records: Optional[int] = None, period: Optional[float] = None,
             neighbourhood=None, control_limit: float = 1e8, first_rollout: int = 0) -> Rollouts:
    """Roll the closed loop ``u_k = policy(x_k, k)`` forward.

    The policy gets every rollout's row (R, n), the ended ones held where they ended, unless it
    has ``running_rows_only = True``: then only the running rollouts' rows (a planning policy,
    :class:`periodic_ocp.control.receding.RecedingHorizonPolicy`, would pay for the others).

    Args:
        x0: (n,) start for every rollout, or (R, n) one per rollout.
        steps: number of control steps; h: step length (the policy's step).
        integrator, substeps: ``"euler"`` (Euler-Maruyama, the ring's own model) or ``"rk4"``
            (the drift ``a + B u`` by classical Runge-Kutta), each over ``substeps`` sub-steps of
            ``h / substeps`` with the control held over the step and the noise added at every
            sub-step (``sqrt(h / substeps) sigma B w``); the state cost is averaged over them.
        rollouts: R (ignored when x0 is (R, n)); their working memory (:func:`rollout_bytes`) is
            checked against the available memory first (InputError ``rollouts`` if it does not fit).
        seed: the noise seed, an integer >= 0 (None: fresh entropy, recorded as ``Rollouts.seed``);
            rollout r's noise is its stream ``first_rollout + r`` (:mod:`periodic_ocp.simulation.noise`).
        first_rollout: the global index of the first rollout: the R rollouts are a shard of a
            batch (``x0`` (R, n) and a policy's per-rollout start nodes are the shard's rows), and
            shards of one seed combine into one run (:func:`~periodic_ocp.simulation.rollouts.combine_rollouts`).
        burn_in: steps excluded from the cost average (the transient from x0).
        record_every: record every this-many states (K = steps // record_every + 1 of them, the
            start first); progress: show a tqdm progress bar.
        keep_states: keep the recorded states in ``Rollouts.states``: in memory as one (K, R, n)
            array, its size checked against the available memory before the run (InputError
            ``record_every`` when it does not fit), or on disk with ``states_path``. False keeps
            only the running statistics (per-rollout sums, divergence flags): memory independent
            of ``steps``.
        states_path: an ``.npy`` file to write the recorded states to instead of memory, chunk by
            chunk as the run goes (through a temporary file beside it, renamed when the run ends,
            removed if it fails); the disk's free space is checked first (InputError
            ``states_path``). ``Rollouts.states`` is then the file opened read-only as a memory
            map. Needs ``keep_states`` (an error with ``keep_states=False``).
        on_states: called as ``on_states(first, chunk)`` with each chunk of recorded states, in
            order: ``chunk`` (c, R, n) holds records ``first .. first + c - 1`` (record j is the
            state after step ``j * record_every``, record 0 the start). The array is read-only
            and reused after the call: copy what you keep. Works with any ``keep_states``: with
            ``keep_states=False`` the callback is the only place the states go.
        chunk_records: recorded steps per chunk (for ``states_path`` and ``on_states``; default:
            as many as fit in 32 MiB or an eighth of the available memory, whichever is less, at
            least 1; checked against the available memory, InputError ``chunk_records``); outside
            memory only one chunk is held.
        noise_scale: multiplies the noise (0: deterministic closed loop, as in perturbation
            studies, and nothing is drawn; 1: the model's noise).
        period: the period ``Rollouts.fate_stride`` counts in (default ``problem.period``; a
            ring result's own period when it was solved at another).
        neighbourhood: a :class:`periodic_ocp.simulation.neighbourhood.Neighbourhood` (None: not watched):
            a rollout whose state is outside it for ``neighbourhood.steps`` consecutive steps is
            ``"diverged"`` (why ``"neighbourhood"``), its fate step the first of those steps.
        control_limit: a control with a component beyond this, or non-finite, makes its rollout
            ``"diverged"`` (why ``"control"``) at the state that produced it.

    Falls and divergence: see the module docstring. Rates average the ``"ok"`` rollouts (those
    that neither fell nor diverged); a fallen or diverged rollout's own rate is inf, and when
    every rollout fell or diverged the rates are inf (the CLI then exits with status 1).
    """
    steps, substeps, record_every, h, noise_scale, control_limit = _checked_settings(
        problem, steps=steps, substeps=substeps, integrator=integrator, record_every=record_every, burn_in=burn_in,
        h=h, noise_scale=noise_scale, control_limit=control_limit, neighbourhood=neighbourhood)
    period = problem.period if period is None else positive_float("period", period)
    first_rollout, seed = integer("first_rollout", first_rollout, 0), run_seed(seed)
    X = _start_states(x0, rollouts, problem.n, lambda R: rollout_bytes(problem, policy, R, integrator))
    recorder = StateRecorder(X, steps, record_every, keep_states, states_path, on_states, chunk_records)
    try:
        return _run(problem, policy, X, recorder, steps=steps, h=h, seed=seed, burn_in=burn_in,
                    record_every=record_every, progress=progress, name=name, integrator=integrator,
                    substeps=substeps, noise_scale=noise_scale, period=period,
                    neighbourhood=neighbourhood, control_limit=control_limit, first_rollout=first_rollout)
    finally:
        recorder.close()  # a run that failed or was interrupted leaves no partial states file


def rollout_bytes(problem: Problem, policy, R: int, integrator: str = "euler") -> int:
    """The memory R rollouts work with at once, the recorded states aside (checked on their own):
    the simulator's per-rollout arrays, and the policy's working arrays per state row when it
    says (``policy.row_bytes()``; a policy that does not is counted with none).

    Measured (the slope of the peak resident memory from R = 10^4 to 10^5 rollouts of four
    steps): the clock law, whose own arrays are a few n x n, 430-545 bytes a rollout on the
    oscillator and the rotating pendulum (n = 2, m = 1), 1706 on four coupled oscillators
    (n = 8, m = 4), with rk4 and without the neighbourhood watch alike. The simulator's share
    below, 8 (48 + 12 n + 6 n m) bytes and 64 for the fates, with the clock law's own
    (:meth:`~periodic_ocp.control.policies.ClockPolicy.row_bytes`) is 1.5 to 2.5 times that: the
    per-step copies (rows of the running rollouts, the noise, the problem's a and B and their
    transposes in the batch evaluator, the integrator's stages) come and go, and the margin
    keeps the check from passing a run that then does not fit. Each rollout's noise stream
    (:data:`periodic_ocp.simulation.noise.STREAM_BYTES`) comes on top; the block of noise drawn
    ahead is bounded on its own (:data:`periodic_ocp.simulation.noise.NOISE_BLOCK_BYTES`)."""
    n, m = problem.n, problem.m
    per_row = 48 + 12 * n + 6 * n * m + (8 * n + 2 * n * m if integrator == "rk4" else 0)
    row_bytes = getattr(policy, "row_bytes", None)
    policy_row = int(row_bytes()) if callable(row_bytes) else 0
    return int(R) * (8 * per_row + 64 + STREAM_BYTES + policy_row)


def _checked_settings(problem: Problem, *, steps, substeps, integrator, record_every, burn_in, h, noise_scale,
                      control_limit, neighbourhood) -> tuple:
    """:func:`simulate`'s settings validated (InputError naming the argument): ``(steps,
    substeps, record_every, h, noise_scale, control_limit)``."""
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
    control_limit = positive_float("control_limit", control_limit)
    if neighbourhood is not None:
        if not isinstance(neighbourhood, Neighbourhood):
            raise InputError("neighbourhood", f"must be a Neighbourhood or None, got {type(neighbourhood).__name__}")
        if neighbourhood.means.shape[1] != problem.n:
            raise InputError("neighbourhood", f"has states of size {neighbourhood.means.shape[1]}; the "
                                              f"problem's are of size {problem.n}")
    return steps, substeps, record_every, h, noise_scale, control_limit


def _fall_flags(fall_test, X: np.ndarray, step: int) -> np.ndarray:
    """``fall_test`` on the rows X (r, n) (a copy: the test cannot change the run) as (r,) bool;
    InputError("fall_test") when it raises or returns anything else."""
    try:
        out = fall_test(X)
    except Exception as exc:  # noqa: BLE001 -- the problem's own code
        raise InputError("fall_test", f"raised {type(exc).__name__}: {exc} (on {X.shape[0]} states "
                                      f"after step {step})") from exc
    flags = np.asarray(out)
    if flags.shape != (X.shape[0],) or flags.dtype.kind not in "biu":
        raise InputError("fall_test", f"must return one bool per state, shape ({X.shape[0]},), for "
                                      f"X of shape {X.shape}; got {type(out).__name__} of shape "
                                      f"{flags.shape} and dtype {flags.dtype}")
    return flags.astype(bool)


class _Fates:
    """How each of a run's R rollouts stands: running (``alive``), or ended at ``step`` (fallen,
    or diverged as ``why`` says) and ``held`` at the state where it ended."""

    def __init__(self, X: np.ndarray, fall_test):
        R = X.shape[0]
        self.fall_test = fall_test
        self.alive = np.ones(R, dtype=bool)
        self.fallen = np.zeros(R, dtype=bool)
        self.step = np.full(R, -1, dtype=int)
        self.held = X.copy()  # rows of the ended rollouts: the state at which each ended
        self.why = np.full(R, "", dtype="<U13")  # how each diverged rollout diverged
        self.away = np.zeros(R, dtype=int)  # consecutive steps outside the neighbourhood, up to now

    def diverge(self, mask: np.ndarray, step, why: str, states: np.ndarray) -> None:
        """End the rollouts of ``mask`` (R,) as diverged (``why``) at ``step`` (a step, or (R,)
        steps), held at their rows of ``states`` (R, n)."""
        if mask.any():
            self.step[mask] = step if np.isscalar(step) else step[mask]
            self.why[mask], self.held[mask] = why, states[mask]
            self.alive &= ~mask

    def check_falls(self, X: np.ndarray, step: int) -> None:
        """Mark and freeze the running rollouts that the fall test flags at X (after ``step`` steps)."""
        idx = np.flatnonzero(self.alive)
        if self.fall_test is None or idx.size == 0:
            return
        hit = idx[_fall_flags(self.fall_test, X[idx], step)]
        if hit.size:
            self.fallen[hit] = True
            self.alive[hit] = False
            self.step[hit] = step
            self.held[hit] = X[hit]

    def check_neighbourhood(self, X: np.ndarray, k: int, neighbourhood) -> None:
        """After step k: end the running rollouts that have stayed outside ``neighbourhood`` for
        its stated steps, diverged from the first of them."""
        if neighbourhood is None or not self.alive.any():
            return
        idx = np.flatnonzero(self.alive)
        self.away[idx] = np.where(neighbourhood.outside(X[idx]), self.away[idx] + 1, 0)
        gone = np.zeros_like(self.alive)
        gone[idx[self.away[idx] >= neighbourhood.steps]] = True
        self.diverge(gone, k + 2 - self.away, "neighbourhood", X)

    def hold(self, X: np.ndarray) -> None:
        """Every ended rollout's row of X (R, n) set back to where it ended."""
        if not self.alive.all():
            X[~self.alive] = self.held[~self.alive]


def _run(problem, policy, X, recorder, *, steps, h, seed, burn_in, record_every, progress, name,
         integrator, substeps, noise_scale, period, neighbourhood, control_limit, first_rollout) -> Rollouts:
    """The rollouts' loop of :func:`simulate` (arguments validated), recording through ``recorder``."""
    R, m, sigma = X.shape[0], problem.m, problem.sigma
    # a policy whose rows are independent and costly may ask for the running rollouts' rows only
    running_rows = bool(getattr(policy, "running_rows_only", False))
    noise = RolloutNoise(seed, first_rollout, R, m, substeps, steps, zero=noise_scale == 0)
    last = X.copy()  # the last recorded state: where a diverged rollout is frozen
    total, q_total = np.zeros(R), np.zeros(R)
    fates = _Fates(X, problem.fall_test)
    fates.check_falls(X, 0)  # a start that has fallen already (and the fall test's shape, before any work)
    iterator = range(steps)
    if progress:
        from tqdm.auto import tqdm  # lazy: it costs 0.13 s to import, and only a progress bar needs it
        iterator = tqdm(iterator, desc=f"simulate {name or ''}".strip(), unit="step", leave=False)
    dt = h / substeps
    at_burn_in = X.copy()  # x_{burn_in}, where the rotation rates start counting
    for k in iterator:
        if k == burn_in:
            at_burn_in = X.copy()
        alive = fates.alive
        U = _controls(policy, X, k, m, None if alive.all() or not running_rows else alive)
        wild = alive & (~np.all(np.isfinite(U), axis=1) | (np.abs(U).max(axis=1) > control_limit))
        fates.diverge(wild, k, "control", X)  # the control blew up at x_k: integrated no further
        alive = fates.alive
        run = np.flatnonzero(alive)  # only the running rollouts are integrated
        q_step = np.zeros(R)
        W = noise.draws(k, alive)  # (R, substeps, m), each running rollout's from its own stream
        for s in range(substeps):
            if run.size:
                X[run], q = _substep(problem, X[run], U[run], W[run, s], dt, noise_scale * np.sqrt(dt) * sigma,
                                     integrator)
                q_step[run] += q / substeps
        if k >= burn_in:
            Ua = np.where(alive[:, None], U, 0.0)  # an ended rollout's control may be non-finite
            total += np.where(alive, q_step + np.einsum("rm,rm->r", Ua, Ua) / (2 * sigma ** 2), 0.0)
            q_total += np.where(alive, q_step, 0.0)
        bad = alive & (~np.all(np.isfinite(X), axis=1) | (np.abs(X).max(axis=1) > 1e8))
        fates.diverge(bad, k + 1, "state", last)  # a numerical blow-up: back to its last recorded state
        fates.check_neighbourhood(X, k, neighbourhood)
        fates.hold(X)  # every ended rollout stays where it ended
        fates.check_falls(X, k + 1)
        if (k + 1) % record_every == 0:
            last = X.copy()
            recorder.record((k + 1) // record_every, X)
        if not fates.alive.any():
            # every rollout has fallen or diverged: nothing adds to the sums any more, and the
            # remaining records are the states they are frozen at (a noise study at high noise
            # would otherwise integrate dead rollouts for most of its steps)
            for j in range((k + 1) // record_every + 1, steps // record_every + 1):
                recorder.record(j, X)
            break
    return _rollouts(problem, fates, recorder, X, at_burn_in, total, q_total, name=name, steps=steps, h=h,
                     burn_in=burn_in, seed=seed, period=period, first_rollout=first_rollout)


def _controls(policy, X: np.ndarray, k: int, m: int, running: Optional[np.ndarray]) -> np.ndarray:
    """The policy's controls (R, m) at step k; with ``running`` (R,) only those rows are asked for
    (a planning policy would pay for an ended rollout's control), the others 0."""
    R = X.shape[0]
    if running is None:
        return np.asarray(policy(X, k), dtype=float).reshape(R, m)
    U = np.zeros((R, m))
    idx = np.flatnonzero(running)
    if idx.size:
        U[idx] = np.asarray(policy(X[idx], k), dtype=float).reshape(idx.size, m)
    return U


def _rollouts(problem, fates: _Fates, recorder, X, at_burn_in, total, q_total, *, name, steps, h, burn_in, seed,
              period, first_rollout) -> Rollouts:
    """The :class:`Rollouts` of a finished run: its per-rollout quantities, reduced to rates by
    :func:`periodic_ocp.simulation.rollouts.rollouts_from` (as combined shards are)."""
    alive, fallen = fates.alive, fates.fallen
    states, path = recorder.finish()
    per, state_per = per_rollout_rates(total, q_total, alive, steps - burn_in)
    diverged = ~alive & ~fallen
    fate = np.where(fallen, "fallen", np.where(diverged, "diverged", "ok")).astype("<U8")
    advance = {}
    for coord in problem.winding:  # alive rollouts ran every step: their advance over the counted ones
        j = problem.state_names.index(coord)
        with np.errstate(invalid="ignore", over="ignore"):  # an ended rollout's advance is not kept
            advance[coord] = np.where(alive, (X[:, j] - at_burn_in[:, j]) / ((steps - burn_in) * h), np.nan)
    return rollouts_from(policy=name, steps=steps, h=h, burn_in=burn_in, seed=seed, first_rollout=first_rollout,
                         states=states, states_path=path, per_rollout=per, state_per_rollout=state_per,
                         rotation_per_rollout=advance, fate=fate, fate_step=fates.step,
                         fate_stride=np.where(alive, np.nan, fates.step * h / period),
                         diverged_why=np.where(diverged, fates.why, ""))


def _start_states(x0, rollouts: int, n: int, need) -> np.ndarray:
    """The rollouts' start (R, n): x0 (n,) repeated ``rollouts`` times, or x0 (R, n) itself (a copy),
    after checking that ``need(R)`` bytes, the run's working memory, are available (InputError
    ``rollouts``)."""
    x0 = np.asarray(x0, dtype=float)
    R = integer("rollouts", rollouts, 1) if x0.ndim == 1 else (x0.shape[0] if x0.ndim == 2 else 1)
    require_memory("rollouts", need(R), f"simulating {R} rollouts at once",
                   "run fewer rollouts, or several runs of fewer")
    if x0.ndim == 1:
        X = np.tile(x0, (R, 1))
    else:
        X = x0.copy()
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


def simulate_result(result, problem: Problem, policy: str = "nearest", *, steps: int = 20000,
                    rollouts: int = 20, seed: Optional[int] = 0, gains: str = "default",
                    burn_in: Optional[int] = None, progress: bool = False, record_every: int = 1,
                    integrator: str = "euler", substeps: int = 1, keep_states: bool = False,
                    states_path=None, on_states: Optional[StatesCallback] = None,
                    chunk_records: Optional[int] = None, neighbourhood: Optional[float] = DEFAULT_RADIUS,
                    neighbourhood_steps: Optional[int] = None, policy_options: Optional[dict] = None,
                    noise_scale: float = 1.0, first_rollout: int = 0) -> Rollouts:
    """Simulate a converged ring result's policy from its first mean, at the ring's step.

    ``policy_options``: the receding policy's options (``horizon``, ``iterations``, ``hessian``,
    ``start``; :func:`periodic_ocp.control.factory.make_policy`).

    Keeps only the running statistics unless ``keep_states`` (every ``record_every``-th state in
    memory), ``states_path`` (the same written to an .npy file, chunk by chunk) or ``on_states``
    (each chunk given to a callback), see :func:`simulate`.

    neighbourhood: the radius, in marginal spreads, of the ring's neighbourhood
    (:class:`periodic_ocp.simulation.neighbourhood.Neighbourhood` of the policy's law, default 10); a rollout
    outside it for ``neighbourhood_steps`` consecutive steps (default the ring's N, one period) is
    ``"diverged"``. None does not watch it. noise_scale: the noise as a multiple of the model's
    (0: none), as :func:`simulate`. seed and first_rollout: the noise streams, as :func:`simulate`
    (rollouts ``first_rollout ..`` of a batch cut into shards; every rollout starts from the first
    mean, so a shard needs nothing else of the batch).
    """
    if states_path is not None:
        keep_states = True
    if neighbourhood is not None:  # its settings checked before any work
        radius = positive_float("neighbourhood", neighbourhood)
        ahead = result.N if neighbourhood_steps is None else integer("neighbourhood_steps", neighbourhood_steps, 1)
    elif neighbourhood_steps is not None:
        raise InputError("neighbourhood_steps", "was given with neighbourhood=None; give a radius too, "
                                                "or drop neighbourhood_steps")
    pol = make_policy(result, problem, policy, gains, **(policy_options or {}))
    if burn_in is None:
        burn_in = min(result.N, steps // 2)
    watch = None if neighbourhood is None else Neighbourhood.of_law(pol.law, radius, ahead)
    return simulate(problem, pol, result.means[0], steps=steps, h=result.h, rollouts=rollouts,
                    seed=seed, burn_in=burn_in, record_every=record_every, progress=progress,
                    name=pol.name, integrator=integrator, substeps=substeps, keep_states=keep_states,
                    states_path=states_path, on_states=on_states, chunk_records=chunk_records,
                    period=result.period, neighbourhood=watch, noise_scale=noise_scale,
                    first_rollout=first_rollout)
