"""Closed-loop Euler-Maruyama rollouts and their average cost rate.

``x_{k+1} = x_k + h (a(x_k) + B(x_k) u_k) + sqrt(h) sigma B(x_k) w_k``, ``w_k ~ N(0, I_m)``, the
same discretisation as the ring, vectorised over rollouts. The reported rate is the time average of
``q(x_k) + |u_k|^2 / (2 sigma^2)`` over steps ``k >= burn_in`` and all rollouts: the stochastic
average cost that compares with the grid optimum (method notes 8), unlike the mean cycle's
``l / T``.

Fates. Each rollout ends one of three ways (``Rollouts.fate``): ``"ok"``, it ran to the end;
``"fallen"``, the problem's own fall test (:attr:`periodic_ocp.problem.Problem.fall_test`, for the
walker the trunk low or a foot through the ground) fired at some state; ``"diverged"``, and
``Rollouts.diverged_why`` says how: ``"state"``, the state left the finite range (non-finite, or
a component beyond 1e8), a numerical blow-up; ``"control"``, the policy's control did (non-finite,
or beyond ``control_limit``); ``"neighbourhood"``, the state stayed outside the ring's
neighbourhood (:class:`periodic_ocp.neighbourhood.Neighbourhood`: more than a stated number of
marginal spreads from every node) for a stated number of steps: it left the cycle, whether or not
any number overflowed. :func:`simulate_result` watches the ring's neighbourhood by default;
:func:`simulate` only when given one. A fallen rollout is stopped at the step its fall is
detected, so a fall never goes on to become a blow-up.

Memory. The statistics are running sums: without stored states a run's memory does not depend on
``steps``. Recorded states (every ``record_every``-th) are kept only when asked, in one of three
places: in memory (``keep_states=True``, the default of :func:`simulate`: one (K, R, n) array whose
size is checked against the available memory before the run starts), on disk
(``states_path="run.npy"``: written chunk by chunk to an ``.npy`` file, the memory held being one
chunk of at most ``chunk_records`` recorded steps, and ``Rollouts.states`` then the file opened
read-only as a memory map) or nowhere but a callback (``on_states(first, chunk)`` sees every chunk
as it is filled, e.g. to keep a reduction of the states).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .errors import InputError
from .memory import available_bytes, format_bytes, require_memory
from .neighbourhood import DEFAULT_RADIUS, Neighbourhood
from .policy import make_policy
from .problem import Problem
from .validation import integer, positive_float

Policy = Callable[[np.ndarray, int], np.ndarray]
StatesCallback = Callable[[int, np.ndarray], None]

CHUNK_BYTES = 32 * 2 ** 20  # default size of one chunk of recorded states (chunk_records=None)


@dataclasses.dataclass(frozen=True)
class Rollouts:
    """Simulated trajectories.

    states: (K, R, n) states recorded every ``record_every`` steps (K = steps // record_every + 1),
    or None when the run kept none (``keep_states=False``: only the running statistics); with
    ``states_path`` a read-only ``np.memmap`` of that file (``states_path`` then says where);
    cost_rate: average cost rate over steps >= burn_in and all rollouts; cost_rate_stderr: its
    standard error across rollouts; per_rollout: (R,) each rollout's rate; control_cost_rate and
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
    problem (:attr:`periodic_ocp.problem.Problem.winding`), its mean advance per unit time over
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
    cost_rate: float
    cost_rate_stderr: float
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

    def summary(self) -> dict:
        """JSON-able scalars: the rates, and the fates counted (``diverged``: numerical blow-ups
        only; ``fallen``: the problem's fall test fired; ``fates``: all three counts; ``diverged_why``:
        the diverged ones counted by how)."""
        fates = {f: int(np.sum(self.fate == f)) for f in ("ok", "fallen", "diverged")}
        why = {w: int(np.sum(self.diverged_why == w)) for w in ("state", "control", "neighbourhood")}
        rates = {k: float(v) for k, v in (self.rotation_rate or {}).items()}
        return dict(policy=self.policy, steps=self.steps, rollouts=self.rollouts, h=self.h,
                    burn_in=self.burn_in, seed=self.seed, cost_rate=self.cost_rate,
                    cost_rate_stderr=self.cost_rate_stderr, state_cost_rate=self.state_cost_rate,
                    control_cost_rate=self.control_cost_rate, diverged=int(self.diverged.sum()),
                    fallen=int(self.fallen.sum()), fates=fates, diverged_why=why, rotation_rate=rates)


def simulate(problem: Problem, policy: Policy, x0: np.ndarray, *, steps: int, h: float,
             rollouts: int = 1, seed: Optional[int] = None, burn_in: int = 0,
             record_every: int = 1, progress: bool = False, name: str = "",
             integrator: str = "euler", substeps: int = 1, noise_scale: float = 1.0,
             keep_states: bool = True, states_path=None, on_states: Optional[StatesCallback] = None,
             chunk_records: Optional[int] = None, period: Optional[float] = None,
             neighbourhood=None, control_limit: float = 1e8) -> Rollouts:
    """Roll the closed loop ``u_k = policy(x_k, k)`` forward.

    The policy gets every rollout's row (R, n), the ended ones held where they ended, unless it
    has ``running_rows_only = True``: then only the running rollouts' rows (a planning policy,
    :class:`periodic_ocp.receding.RecedingHorizonPolicy`, would pay for the others).

    Args:
        x0: (n,) start for every rollout, or (R, n) one per rollout.
        steps: number of control steps; h: step length (the policy's step).
        integrator, substeps: ``"euler"`` (Euler-Maruyama, the ring's own model) or ``"rk4"``
            (the drift ``a + B u`` by classical Runge-Kutta), each over ``substeps`` sub-steps of
            ``h / substeps`` with the control held over the step and the noise added at every
            sub-step (``sqrt(h / substeps) sigma B w``); the state cost is averaged over them.
        rollouts: R (ignored when x0 is (R, n)); seed: noise seed (reproducible runs).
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
            studies; 1: the model's noise).
        period: the period ``Rollouts.fate_stride`` counts in (default ``problem.period``; a
            ring result's own period when it was solved at another).
        neighbourhood: a :class:`periodic_ocp.neighbourhood.Neighbourhood` (None: not watched):
            a rollout whose state is outside it for ``neighbourhood.steps`` consecutive steps is
            ``"diverged"`` (why ``"neighbourhood"``), its fate step the first of those steps.
        control_limit: a control with a component beyond this, or non-finite, makes its rollout
            ``"diverged"`` (why ``"control"``) at the state that produced it.

    Falls: with ``problem.fall_test`` set, it is evaluated on the start and after every step on
    the rollouts still running; a rollout it flags is ``"fallen"`` at that step and frozen there
    (the recorded states hold the fallen state from then on). A fall test that raises or does not
    return (R,) booleans is an InputError naming ``fall_test``. Divergence (a non-finite state, or
    a component beyond 1e8) is checked first: it is a numerical blow-up, ``"diverged"``, whatever
    the fall test would say.

    Rates average the ``"ok"`` rollouts (those that neither fell nor diverged); a fallen or
    diverged rollout's own rate is inf, and when every rollout fell or diverged the rates are inf
    (the CLI then exits with status 1).
    """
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
    period = problem.period if period is None else positive_float("period", period)
    control_limit = positive_float("control_limit", control_limit)
    if neighbourhood is not None:
        if not isinstance(neighbourhood, Neighbourhood):
            raise InputError("neighbourhood", f"must be a Neighbourhood or None, got {type(neighbourhood).__name__}")
        if neighbourhood.means.shape[1] != problem.n:
            raise InputError("neighbourhood", f"has states of size {neighbourhood.means.shape[1]}; the "
                                              f"problem's are of size {problem.n}")
    X = _start_states(x0, rollouts, problem.n)
    recorder = _Recorder(X, steps, record_every, keep_states, states_path, on_states, chunk_records)
    try:
        return _run(problem, policy, X, recorder, steps=steps, h=h, seed=seed, burn_in=burn_in,
                    record_every=record_every, progress=progress, name=name, integrator=integrator,
                    substeps=substeps, noise_scale=noise_scale, period=period,
                    neighbourhood=neighbourhood, control_limit=control_limit)
    finally:
        recorder.close()  # a run that failed or was interrupted leaves no partial states file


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


def _run(problem, policy, X, recorder, *, steps, h, seed, burn_in, record_every, progress, name,
         integrator, substeps, noise_scale, period, neighbourhood, control_limit) -> Rollouts:
    """The rollouts' loop of :func:`simulate` (arguments validated), recording through ``recorder``."""
    R, m, sigma = X.shape[0], problem.m, problem.sigma
    # a policy whose rows are independent and costly may ask for the running rollouts' rows only
    running_rows = bool(getattr(policy, "running_rows_only", False))
    rng = np.random.default_rng(seed)
    last = X.copy()  # the last recorded state: where a diverged rollout is frozen
    total = np.zeros(R)
    q_total = np.zeros(R)
    alive = np.ones(R, dtype=bool)
    fall_test = problem.fall_test
    fallen = np.zeros(R, dtype=bool)
    fate_step = np.full(R, -1, dtype=int)
    held = X.copy()  # rows of the fallen rollouts: the state at which each fell
    why = np.full(R, "", dtype="<U13")  # how each diverged rollout diverged
    away = np.zeros(R, dtype=int)  # consecutive steps outside the neighbourhood, up to now

    def check_falls(step: int) -> None:
        """Mark and freeze the running rollouts that the fall test flags at X (after ``step`` steps)."""
        idx = np.flatnonzero(alive)
        if fall_test is None or idx.size == 0:
            return
        hit = idx[_fall_flags(fall_test, X[idx], step)]
        if hit.size:
            fallen[hit] = True
            alive[hit] = False
            fate_step[hit] = step
            held[hit] = X[hit]

    check_falls(0)  # a start that has fallen already (and the fall test's shape, before any work)
    iterator = range(steps)
    if progress:
        from tqdm.auto import tqdm  # lazy: tqdm is only needed with a progress bar
        iterator = tqdm(iterator, desc=f"simulate {name or ''}".strip(), unit="step", leave=False)
    dt = h / substeps

    at_burn_in = X.copy()  # x_{burn_in}, where the rotation rates start counting
    for k in iterator:
        if k == burn_in:
            at_burn_in = X.copy()
        if alive.all() or not running_rows:
            U = np.asarray(policy(X, k), dtype=float).reshape(R, m)
        else:  # a planning policy would pay for an ended rollout's control
            U = np.zeros((R, m))
            idx = np.flatnonzero(alive)
            if idx.size:
                U[idx] = np.asarray(policy(X[idx], k), dtype=float).reshape(idx.size, m)
        wild = alive & (~np.all(np.isfinite(U), axis=1) | (np.abs(U).max(axis=1) > control_limit))
        if wild.any():  # the control blew up at x_k: diverged there, integrated no further
            fate_step[wild], why[wild], held[wild] = k, "control", X[wild]
            alive &= ~wild
        run = np.flatnonzero(alive)  # only the running rollouts are integrated
        q_step = np.zeros(R)
        for _ in range(substeps):
            W = rng.standard_normal((R, m))  # drawn for every rollout: a rollout's noise is its own
            if run.size:
                X[run], q = _substep(problem, X[run], U[run], W[run], dt, noise_scale * np.sqrt(dt) * sigma,
                                     integrator)
                q_step[run] += q / substeps
        if k >= burn_in:
            Ua = np.where(alive[:, None], U, 0.0)  # an ended rollout's control may be non-finite
            total += np.where(alive, q_step + np.einsum("rm,rm->r", Ua, Ua) / (2 * sigma ** 2), 0.0)
            q_total += np.where(alive, q_step, 0.0)
        bad = alive & (~np.all(np.isfinite(X), axis=1) | (np.abs(X).max(axis=1) > 1e8))
        if bad.any():  # a numerical blow-up: set back to its last recorded state
            fate_step[bad], why[bad], held[bad] = k + 1, "state", last[bad]
            alive &= ~bad
        if neighbourhood is not None and alive.any():
            idx = np.flatnonzero(alive)
            away[idx] = np.where(neighbourhood.outside(X[idx]), away[idx] + 1, 0)
            gone = idx[away[idx] >= neighbourhood.steps]
            if gone.size:  # off the cycle for the stated steps: diverged from the first of them
                fate_step[gone], why[gone], held[gone] = k + 2 - away[gone], "neighbourhood", X[gone]
                alive[gone] = False
        if not alive.all():
            X[~alive] = held[~alive]  # every ended rollout stays where it ended
        check_falls(k + 1)
        if (k + 1) % record_every == 0:
            last = X.copy()
            recorder.record((k + 1) // record_every, X)
        if not alive.any():
            # every rollout has fallen or diverged: nothing adds to the sums any more, and the
            # remaining records are the states they are frozen at (a noise study at high noise
            # would otherwise integrate dead rollouts for most of its steps)
            for j in range((k + 1) // record_every + 1, steps // record_every + 1):
                recorder.record(j, X)
            break
    states, path = recorder.finish()
    per, rate, stderr, qrate = _rates(total, q_total, alive, steps - burn_in)
    diverged = ~alive & ~fallen
    fate = np.where(fallen, "fallen", np.where(diverged, "diverged", "ok")).astype("<U8")
    why = np.where(diverged, why, "")
    rates = {}
    for coord in problem.winding:  # alive rollouts ran every step: their advance over the counted ones
        j = problem.state_names.index(coord)
        advance = (X[alive, j] - at_burn_in[alive, j]) / ((steps - burn_in) * h)
        rates[coord] = float(advance.mean()) if alive.any() else float("nan")
    stride = np.where(alive, np.nan, fate_step * h / period)
    return Rollouts(policy=name, steps=steps, rollouts=R, h=h, burn_in=int(burn_in), seed=seed,
                    states=states, cost_rate=rate, cost_rate_stderr=stderr,
                    state_cost_rate=qrate, control_cost_rate=(rate - qrate) if alive.any() else float("inf"), per_rollout=per,
                    diverged=diverged, states_path=path, fate=fate, fate_step=fate_step,
                    fate_stride=stride, fallen=fallen, diverged_why=why, rotation_rate=rates)


class _Recorder:
    """Where the recorded states go: records 0 .. K-1 (K = steps // record_every + 1, record 0 =
    the start X (R, n)) are filled into a buffer of at most ``chunk`` records, and each filled
    chunk is handed on (written to the states file, given to ``on_states``).

    In memory the buffer is a window of the one (K, R, n) store (so the store is filled in place);
    otherwise it is one (chunk, R, n) array reused for every chunk, the only states held. Every
    size is checked before the run: the store or the buffer against the available memory, the
    file against the disk's free space.
    """

    def __init__(self, X: np.ndarray, steps: int, record_every: int, keep: bool, path, on_states,
                 chunk: Optional[int]):
        R, n = X.shape
        self.K = K = steps // record_every + 1
        row = R * n * X.itemsize
        if on_states is not None and not callable(on_states):
            raise InputError("on_states", f"must be a callable on_states(first, chunk), got {on_states!r}")
        if path is not None and not keep:
            raise InputError("states_path", "was given with keep_states=False; drop one of them "
                                            "(keep_states=False keeps no states anywhere)")
        self.path = self.tmp = self.fh = None
        self.store = self.buffer = None
        self.on_states = on_states
        if chunk is not None:
            self.chunk = min(integer("chunk_records", chunk, 1), K)
        elif path is None and on_states is None:
            self.chunk = K  # in memory only: the store is one window
        else:  # 32 MiB, or an eighth of the available memory if less
            have = available_bytes()
            size = CHUNK_BYTES if have is None else min(CHUNK_BYTES, have // 8)
            self.chunk = max(1, min(K, size // max(row, 1)))
        if keep and path is None:
            self.store = _state_store(X, steps, record_every)
        elif keep or on_states is not None:
            if path is not None:
                self.path = _states_target(path, K * row)
            require_memory("chunk_records", self.chunk * row,
                           f"a chunk of {self.chunk} x {R} x {n} recorded states",
                           "pass a smaller chunk_records")
            self.buffer = np.empty((self.chunk, R, n))
        self.active = self.store is not None or self.buffer is not None
        if not self.active:
            return
        if self.path is not None:
            self.fh, self.tmp = _open_npy(self.path, (K, R, n))
        self.first = 0      # the first record of the chunk being filled
        try:
            self._window()
            self.put(0, X)
        except BaseException:  # on_states refused the first chunk: no temporary file left
            self.close()
            raise

    def _window(self) -> None:
        size = min(self.chunk, self.K - self.first)
        self.window = (self.store[self.first:self.first + size] if self.store is not None
                       else self.buffer[:size])

    def put(self, j: int, X: np.ndarray) -> None:
        self.window[j - self.first] = X
        if j - self.first + 1 == len(self.window):
            self._hand_on()

    def record(self, j: int, X: np.ndarray) -> None:
        """Record j (the state after step ``j * record_every``), X (R, n)."""
        if self.active:
            self.put(j, X)

    def _hand_on(self) -> None:
        chunk = self.window
        if self.fh is not None:
            self.fh.write(np.ascontiguousarray(chunk).data)
        if self.on_states is not None:
            view = chunk.view()
            view.flags.writeable = False
            self.on_states(self.first, view)
        self.first += len(chunk)
        if self.first < self.K:
            self._window()

    def finish(self) -> tuple[Optional[np.ndarray], Optional[str]]:
        """After the last record: (Rollouts.states, Rollouts.states_path)."""
        if self.active and self.first != self.K:  # pragma: no cover -- every record is put
            raise RuntimeError(f"recorded {self.first} of {self.K} states")
        if self.fh is None:
            return self.store, None
        self.fh.close()
        self.fh = None
        os.replace(self.tmp, self.path)
        self.tmp = None
        return np.load(self.path, mmap_mode="r"), str(self.path)

    def close(self) -> None:
        """Remove the temporary states file of a run that did not finish."""
        if self.fh is not None:
            self.fh.close()
            self.fh = None
        if self.tmp is not None:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass
            self.tmp = None


def _state_store(X: np.ndarray, steps: int, record_every: int) -> np.ndarray:
    """The (K, R, n) array of recorded states, K = steps // record_every + 1, with row 0 = X (R, n);
    InputError("record_every") before allocating when it would not fit in the available memory."""
    K = steps // record_every + 1
    needed = K * X.size * X.itemsize
    require_memory("record_every", needed, f"storing {K} x {X.shape[0]} x {X.shape[1]} states",
                   "record fewer states (a larger record_every, fewer steps or rollouts), write them "
                   "to disk with states_path=..., or pass keep_states=False to keep only the running "
                   "statistics")
    store = np.empty((K,) + X.shape)
    store[0] = X
    return store


def _states_target(path, needed: int) -> Path:
    """The states file ``path`` (.npy, in an existing directory) after checking that the disk
    there has ``needed`` bytes free; InputError("states_path") otherwise."""
    text = str(path).strip() if path is not None else ""
    target = Path(text)
    if not text or target.suffix != ".npy" or target.is_dir():
        raise InputError("states_path", f"must be a file path ending in .npy, got {str(path)!r}")
    if not target.parent.is_dir():
        raise InputError("states_path", f"the directory {str(target.parent)!r} does not exist; create "
                                        "it first or choose another path")
    free = shutil.disk_usage(target.parent).free
    if needed > free:
        raise InputError("states_path", f"the recorded states need about {format_bytes(needed)} "
                                        f"({needed} bytes) but {format_bytes(free)} ({free} bytes) is "
                                        f"free in {str(target.parent)!r}; record fewer states (a larger "
                                        "record_every) or choose another disk")
    return target


def _open_npy(path: Path, shape: tuple) -> tuple:
    """A temporary file beside ``path`` holding the .npy header of a C-ordered float64 array of
    ``shape``, open for appending its data: (file, temporary path)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    fh = os.fdopen(fd, "wb")
    try:
        np.lib.format.write_array_header_1_0(fh, {"descr": np.lib.format.dtype_to_descr(np.dtype(float)),
                                                  "fortran_order": False, "shape": tuple(int(d) for d in shape)})
    except BaseException:
        fh.close()
        os.unlink(tmp)
        raise
    return fh, tmp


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


def simulate_result(result, problem: Problem, policy: str = "nearest", *, steps: int = 20000,
                    rollouts: int = 20, seed: Optional[int] = 0, gains: str = "default",
                    burn_in: Optional[int] = None, progress: bool = False, record_every: int = 1,
                    integrator: str = "euler", substeps: int = 1, keep_states: bool = False,
                    states_path=None, on_states: Optional[StatesCallback] = None,
                    chunk_records: Optional[int] = None, neighbourhood: Optional[float] = DEFAULT_RADIUS,
                    neighbourhood_steps: Optional[int] = None, policy_options: Optional[dict] = None) -> Rollouts:
    """Simulate a converged ring result's policy from its first mean, at the ring's step.

    ``policy_options``: the receding policy's options (``horizon``, ``iterations``, ``hessian``,
    ``start``; :func:`periodic_ocp.policy.make_policy`).

    Keeps only the running statistics unless ``keep_states`` (every ``record_every``-th state in
    memory), ``states_path`` (the same written to an .npy file, chunk by chunk) or ``on_states``
    (each chunk given to a callback), see :func:`simulate`.

    neighbourhood: the radius, in marginal spreads, of the ring's neighbourhood
    (:class:`periodic_ocp.neighbourhood.Neighbourhood` of the policy's law, default 10); a rollout
    outside it for ``neighbourhood_steps`` consecutive steps (default the ring's N, one period) is
    ``"diverged"``. None does not watch it.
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
                    period=result.period, neighbourhood=watch)
