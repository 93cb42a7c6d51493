"""Every policy from a converged result, by name: the policies over the ring's feedback law
(:mod:`periodic_ocp.control.policies`) and the receding-horizon policy that plans
(:mod:`periodic_ocp.control.receding`)."""

from __future__ import annotations

from .law import FeedbackLaw
from .policies import LAW_POLICIES, Policy, policy_for_law
from .receding import RecedingHorizonPolicy
from ..errors import InputError
from ..problem.problem import Problem

POLICIES = LAW_POLICIES + ("receding",)
RECEDING_OPTIONS = ("horizon", "iterations", "hessian", "start")


def make_policy(result, problem: Problem, kind: str = "nearest", gains: str = "default", **options) -> Policy:
    """A policy ``u = pi(X, k)`` (X (R, n) -> U (R, m)) from a converged result.

    ``options`` are the receding-horizon policy's (``horizon``, ``iterations``, ``hessian``, ``start``:
    :class:`periodic_ocp.control.receding.RecedingHorizonPolicy`); the other policies take none."""
    if kind not in POLICIES:
        raise InputError("policy", f"unknown policy {kind!r}; choose one of {', '.join(POLICIES)}")
    if kind == "receding":
        unknown = sorted(set(options) - set(RECEDING_OPTIONS))
        if unknown:
            raise InputError(unknown[0], "is not an option of the receding policy; it takes "
                                         f"{', '.join(RECEDING_OPTIONS[:-1])} and {RECEDING_OPTIONS[-1]}")
        return RecedingHorizonPolicy(result, problem, gains=gains, **options)
    if options:
        raise InputError(sorted(options)[0], f"is an option of the receding policy only; the {kind!r} policy "
                                             "takes none")
    return policy_for_law(FeedbackLaw.from_result(result, problem, gains), kind)
