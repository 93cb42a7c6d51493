"""Batched numeric evaluation of a problem's a, B and q over rows of states.

Rollouts, baselines and tests evaluate the same problem at many states every step; one mapped
CasADi Function per batch size R, evaluated through preallocated buffers, does that without
CasADi's per-call conversions. The compiled evaluators live in a bounded cache here, keyed by the
problem's Functions and R, so a :class:`periodic_ocp.problem.problem.Problem` stays immutable data.
"""

from __future__ import annotations

import collections
import threading

import casadi as ca
import numpy as np

from ..compiled.fastcall import BufferedFunction
from ..errors import InputError

# a rollout uses one or two batch sizes per problem; a sweep touches a few problems at once
CACHE_SIZE = 32

_lock = threading.Lock()
# (id drift, id noise, id cost, R) -> (drift, noise, cost, evaluator); the Functions are held so
# that their ids cannot be reused by other objects while the entry lives
_cache: "collections.OrderedDict[tuple, tuple]" = collections.OrderedDict()


def batch_evaluator(problem, R: int) -> BufferedFunction:
    """The buffered evaluator of ``x (n,) -> (a (n,), vec B (n m,), q)`` mapped over R columns,
    built once per (problem Functions, R) and kept in a least-recently-used cache."""
    key = (id(problem.drift), id(problem.noise), id(problem.cost), R)
    with _lock:
        hit = _cache.get(key)
        if hit is not None and hit[0] is problem.drift and hit[1] is problem.noise and hit[2] is problem.cost:
            _cache.move_to_end(key)
            return hit[3]
    x = ca.SX.sym("x", problem.n)
    F = ca.Function("aBq", [x], [ca.densify(problem.drift(x)), ca.densify(ca.vec(problem.noise(x))),
                                 ca.densify(problem.cost(x))])
    f = BufferedFunction(F.map(R))
    with _lock:
        _cache[key] = (problem.drift, problem.noise, problem.cost, f)
        _cache.move_to_end(key)
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    return f


def evaluate(problem, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """a, B and q of ``problem`` for each row of X (R, n): returns (R, n), (R, n, m), (R,)
    (fresh arrays)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    R, n, m = X.shape[0], problem.n, problem.m
    if X.shape[1] != n:
        raise InputError("X", f"states must have {n} columns, got shape {X.shape}")
    f = batch_evaluator(problem, R)
    with _lock:  # the evaluator's buffers are shared: one call at a time
        a, b, q = f(X.T)
        return a.T.copy(), b.reshape(m, n, R, order="C").transpose(2, 1, 0).copy(), q.reshape(-1).copy()


def cached_evaluators() -> int:
    """How many evaluators the cache holds (at most :data:`CACHE_SIZE`)."""
    with _lock:
        return len(_cache)
