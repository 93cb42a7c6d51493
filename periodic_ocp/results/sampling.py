"""A solved cycle at any time: :func:`sample_cycle` (``RingResult.sample``), as rockit's solution
object samples a solution.

The ring holds N nodes ``t_i = i h``; a time t is the fractional node phase ``phi = t / h``, and
node ``r + kN`` is copy k of node r under the closure ``T(x) = P x + c`` (a mirrored gait's next
step, a rotor's next turn), so t may run past one period. The state and the covariance follow
the discretisation's nodes linearly between them; the feedback gain and the feed-forward
control are held over each step, as the policy applies them (the control of step i acts on
``[t_i, t_{i+1})``). Copy k maps a state by ``T^k``, a covariance by ``P^k S P^kT``, a gain by
``P^k K P^-k`` and a control by ``Q^k u`` (``P B = B Q``). Winding coordinates come out unwrapped,
continuous in t and counting their turns, unless ``wrap`` asks for them in ``[0, turn)``.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..errors import InputError
from ..problem.closure import control_map, cycle_at, linear_power
from ..problem.winding import turns_vector, wrap_state


@dataclasses.dataclass(frozen=True)
class CycleSample:
    """The cycle at K times: ``t`` (K,), ``phase`` (K,) in nodes, ``state`` (K, n), ``cov``
    (K, n, n) and ``gains`` (K, n, n) (None for an unconverged result: no posterior),
    ``controls`` (K, m) the feed-forward controls."""

    t: np.ndarray
    phase: np.ndarray
    state: np.ndarray
    cov: Optional[np.ndarray]
    gains: Optional[np.ndarray]
    controls: np.ndarray


def sample_cycle(result, t, *, gains: str = "default", problem=None, wrap: bool = False) -> CycleSample:
    """The cycle of ``result`` at times ``t`` (a number or (K,) numbers >= 0): see the module
    docstring. ``gains``: the source (``"default"``: the result's ``options["gains"]``, else
    ``"ring"``, ``"chain"``, ``"riccati"``). ``problem``: the result's problem, needed only for
    the controls past the first ring of a closure that is not the identity (its noise matrix
    gives the closure's action on the controls). ``wrap``: winding coordinates in ``[0, turn)``."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1 or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise InputError("t", f"must be finite times >= 0 (a number or a 1-D array), got {t!r}")
    N, P, c = result.N, np.asarray(result.closure_P), np.asarray(result.closure_c)
    phase = t / result.h
    node = np.floor(np.round(phase, 9)).astype(int)  # a node's own time, i h, is that node's
    copy, r = np.divmod(node, N)
    frac = np.clip(phase - node, 0.0, 1.0)
    state = cycle_at(np.asarray(result.means), P, c, node + frac)
    cov = None if result.cov is None else _interpolated(result.cov, r, frac, copy, P, N)
    K = None if result.cov is None else _held_gains(result, gains, r, copy, P)
    controls = np.asarray(result.controls)[r]
    if np.any(copy != 0) and not np.allclose(P, np.eye(P.shape[0])):
        if problem is None:
            raise InputError("problem", "is needed for the controls past the first ring of a closure that is not "
                                        "the identity (its noise matrix maps the controls); pass the result's problem")
        Q = control_map(P, problem.eval_noise(np.asarray(result.means[:1]))[0])
        controls = np.array([linear_power(Q, int(k)) @ u for k, u in zip(copy, controls)])
    if wrap and result.winding:
        state = wrap_state(state, turns_vector(result.winding, result.state_names))
    return CycleSample(t=t, phase=phase, state=state, cov=cov, gains=K, controls=controls)


def _interpolated(S: np.ndarray, r: np.ndarray, f: np.ndarray, copy: np.ndarray, P: np.ndarray, N: int) -> np.ndarray:
    """The marginals (K, n, n) between nodes r and r + 1 at fractions f, in their copies of the
    orbit (node N is copy 1's node 0)."""
    nxt = (r + 1) % N
    out = np.empty((r.size,) + S.shape[1:])
    for j, (k, a, b, w) in enumerate(zip(copy, r, nxt, f)):
        Sa = _mapped_cov(S[a], P, int(k))
        Sb = _mapped_cov(S[b], P, int(k) + (1 if b == 0 else 0))
        out[j] = (1 - w) * Sa + w * Sb
    return out


def _mapped_cov(S: np.ndarray, P: np.ndarray, k: int) -> np.ndarray:
    A = linear_power(P, k)
    return A @ S @ A.T


def _held_gains(result, source: str, r: np.ndarray, copy: np.ndarray, P: np.ndarray) -> np.ndarray:
    """The gains (K, n, n) of source ``source`` held over each step, in their copies of the orbit."""
    G = result.gains_from(source)
    return np.array([linear_power(P, int(k)) @ G[i] @ linear_power(P, -int(k)) for k, i in zip(copy, r)])
