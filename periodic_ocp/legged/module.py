"""A spec file's problem module in one line: ``make_problem, solve_plan = problem_module(SPEC)``.

A file the CLI runs by path (``periodic-ocp solve my_robot.py``) needs a ``make_problem`` and, for
the legged recipe, a ``solve_plan``; the result file records the factory's arguments, and
``simulate --problem my_robot.py`` / ``plot --problem my_robot.py`` rebuild the problem with them.
:func:`problem_module` gives both, with the runtime parameters ``speed`` and ``contact_s`` as
their only (optional) arguments, and builds the robot once for the two.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional

from ..problem.plan import SolvePlan
from ..problem.problem import Problem
from ..validation import finite_float, positive_float
from .build import Legged, build
from .spec import LeggedSpec


def problem_module(spec: LeggedSpec) -> tuple[Callable[..., Problem], Callable[..., SolvePlan]]:
    """``(make_problem, solve_plan)`` of ``spec``: ``make_problem(speed=None, contact_s=None)``
    is the built problem (None: the spec's target speed and smoothing), ``solve_plan`` (same
    arguments) the builder's plan. The problem records only the arguments given, so a result
    rebuilds from the file with nothing else."""
    @functools.lru_cache(maxsize=4)
    def legged(speed: Optional[float], contact_s: Optional[float]) -> Legged:
        params = {k: v for k, v in (("speed", speed), ("contact_s", contact_s)) if v is not None}
        return build(spec, params=params, speed=speed, contact_s=contact_s)

    def checked(speed, contact_s):
        return (None if speed is None else finite_float("speed", speed),
                None if contact_s is None else positive_float("contact_s", contact_s))

    def make_problem(speed: Optional[float] = None, contact_s: Optional[float] = None) -> Problem:
        """The ring problem of the spec at target ``speed`` (m/s) and contact smoothing ``contact_s``."""
        return legged(*checked(speed, contact_s)).problem

    def solve_plan(speed: Optional[float] = None, contact_s: Optional[float] = None) -> SolvePlan:
        """The legged builder's plan for ``make_problem(speed, contact_s)``."""
        plan = legged(*checked(speed, contact_s)).plan
        return dataclasses.replace(plan, factory=make_problem)

    legged(None, None)  # a wrong spec fails when the file is loaded, naming the field
    return make_problem, solve_plan
