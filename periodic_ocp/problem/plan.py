"""How a problem is best solved: the solver defaults, a staged recipe and comparison settings.

A :class:`Problem` says what the problem is; a :class:`SolvePlan` says how to solve it. A problem
module exports ``make_problem(**params)`` and, when it has advice, ``solve_plan(**params)`` with
the same parameters; :func:`periodic_ocp.problem.loading.load_plan` finds it (an empty ``SolvePlan()``
when the module has none). ``solve(problem, plan=plan)`` applies ``plan.options`` under the
user's own options, :func:`periodic_ocp.solver.recipe.solve_recipe` runs ``plan.recipe`` and
:func:`periodic_ocp.studies.compare.compare` takes ``plan.compare`` as the defaults of its settings.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping, Optional

from ..errors import InputError
from ..options import Options
from .problem import Problem


@dataclasses.dataclass(frozen=True)
class RecipeStage:
    """One stage of a staged solve: solved in turn, each warm-started from the last.

    Fields:
        label: a short name for logs and reports.
        options: option values of this stage (names of :class:`Options`), over ``SolvePlan.options``.
        params: problem parameters of this stage: the stage then solves a variant of the problem,
            ``problem.with_runtime_params(**params)`` when every name is a runtime parameter (no
            rebuild), else ``SolvePlan.factory(**{**problem.params, **params})`` (a homotopy in a
            model parameter). Empty: the problem itself.
        required: whether the stage must converge. A required stage that does not (its iteration
            limit, a failed line search) ends the recipe with its status and a message naming it:
            a later stage started from it can converge onto nonsense and call it converged (a
            quadruped's trot through the ground, 32 body weights on one foot). False for a
            budgeted warm start (``max_iter`` set low on purpose), whose status is only reported.
    """

    label: str
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    required: bool = True

    def __post_init__(self):
        if not isinstance(self.label, str) or not self.label:
            raise InputError("recipe", f"a stage's label must be a non-empty string, got {self.label!r}")
        for field in ("options", "params"):
            value = getattr(self, field)
            if not isinstance(value, Mapping):
                raise InputError(f"recipe[{self.label!r}].{field}", f"must be a mapping, got "
                                                                    f"{type(value).__name__}")
            object.__setattr__(self, field, dict(value))
        if not isinstance(self.required, bool):
            raise InputError(f"recipe[{self.label!r}].required", f"must be True or False, got {self.required!r}")


@dataclasses.dataclass(frozen=True)
class SolvePlan:
    """A problem's advice on solving it (immutable, validated on construction).

    options: the problem's solver defaults (names of :class:`Options`), applied by ``solve``
        under the user's own options.
    recipe: the stages of a staged solve (:class:`RecipeStage`, or ``(label, options)`` /
        ``(label, options, params)`` tuples, converted), for problems one continuation cannot
        carry. The last stage must solve the problem itself (no params). Empty: one solve.
    warm_recipe: the stages of a solve that starts from a converged cycle of a neighbouring
        problem (a sweep's warm start, :mod:`periodic_ocp.studies.sweep`), as ``recipe``. Empty:
        the recipe's last stage alone (a plan without a recipe: one solve).
    compare: defaults of :func:`periodic_ocp.studies.compare.compare`'s keyword settings (a setting the
        caller gives wins).
    factory: the problem's factory ``factory(**params) -> Problem``, needed by recipe stages
        whose params are not runtime parameters.
    """

    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    recipe: tuple = ()
    warm_recipe: tuple = ()
    compare: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    factory: Optional[Callable[..., Problem]] = dataclasses.field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.options, Mapping):
            raise InputError("options", "must be a mapping of option names to values")
        Options.from_mapping(dict(self.options))  # unknown names and bad values fail here
        object.__setattr__(self, "options", dict(self.options))
        if not isinstance(self.compare, Mapping):
            raise InputError("compare", "must be a mapping of compare() settings to values")
        object.__setattr__(self, "compare", dict(self.compare))
        if self.factory is not None and not callable(self.factory):
            raise InputError("factory", "must be callable as factory(**params) -> Problem")
        for field in ("recipe", "warm_recipe"):
            object.__setattr__(self, field, self._checked_stages(field))

    def _checked_stages(self, field: str) -> tuple:
        """``recipe`` or ``warm_recipe`` as a tuple of :class:`RecipeStage`, validated."""
        value = getattr(self, field)
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
            raise InputError(field, "must be a sequence of stages")
        stages = tuple(_as_stage(k, stage) for k, stage in enumerate(value))
        for k, stage in enumerate(stages):
            try:
                Options.from_mapping(self.stage_options(stage))
            except InputError as e:
                raise InputError(field, f"stage {k} ({stage.label!r}): {e}") from None
        if stages and stages[-1].params:
            raise InputError(field, f"the last stage ({stages[-1].label!r}) must solve the problem "
                                    "itself, not a variant with other params")
        return stages

    def warm_plan(self) -> "SolvePlan":
        """The plan of a solve from a neighbouring problem's converged cycle: this plan with
        ``warm_recipe`` as its recipe, or the recipe's last stage alone when there is none."""
        stages = self.warm_recipe or self.recipe[-1:]
        return dataclasses.replace(self, recipe=stages, warm_recipe=())

    def stage_options(self, stage: RecipeStage) -> dict:
        """The option values of ``stage``: ``{**self.options, **stage.options}``."""
        return {**self.options, **stage.options}

    def check_for(self, problem: Problem) -> None:
        """Raise :class:`InputError` (field ``recipe``) if this plan's recipe cannot be run on
        ``problem``: a stage names a parameter the problem does not have, or changes a factory
        parameter when the plan has no factory."""
        names = set(problem.params) | set(problem.runtime_params)
        for k, stage in enumerate(self.recipe):
            if not stage.params:
                continue
            unknown = sorted(set(stage.params) - names)
            if unknown:
                raise InputError("recipe", f"stage {k} ({stage.label!r}): unknown problem params "
                                           f"{unknown}; this problem's are {sorted(names)}")
            if self.factory is None and not set(stage.params) <= set(problem.runtime_params):
                raise InputError("recipe", f"stage {k} ({stage.label!r}) changes the problem's "
                                           "parameters: the plan needs the problem's factory (factory=)")


def _as_stage(k: int, stage) -> RecipeStage:
    """A recipe entry as a :class:`RecipeStage`: one already, or a ``(label, options)`` pair or
    ``(label, options, params)`` triple."""
    if isinstance(stage, RecipeStage):
        return stage
    if not (isinstance(stage, (tuple, list)) and len(stage) in (2, 3) and isinstance(stage[0], str)
            and all(isinstance(part, Mapping) for part in stage[1:])):
        raise InputError("recipe", f"stage {k} must be a RecipeStage, a (label, options) pair or a "
                                   "(label, options, problem params) triple of mappings")
    return RecipeStage(*stage)
