"""The problem: what a periodic stochastic optimal control problem is (:class:`~periodic_ocp.problem.problem.Problem`),
how it is best solved (:class:`~periodic_ocp.problem.plan.SolvePlan`), where it is found (by name, entry point or
file path), its closure ``x -> P x + c`` and its winding coordinates.
"""
