"""Legged robots from a ``pinocchio.Model`` (a URDF path, an example-robot-data name, or a model
built in code): a :class:`LeggedSpec` of data in, a :class:`Legged` (the ring problem, a
suggested plan, metrics and drawing) out, by :func:`build`.

The parts, in the order the data flows: :mod:`.spec` (the spec's dataclasses), :mod:`.robot`
(the model loaded, its base made planar or fixed, names checked), :mod:`.expressions` (the
CasADi drift, noise, cost and contact forces), :mod:`.build` (the Problem and its fall test),
:mod:`.contact_recipe` (the contact-smoothing recipe), :mod:`.metrics` and :mod:`.drawing`.
"""

from .build import FallTest, Legged, build
from .contact_recipe import CONTACT_HOMOTOPY, contact_recipe
from .gait import Gait
from .module import problem_module
from .expressions import RUNTIME_PARAMS, Terms
from .robot import Robot, load_model, resolve
from .spec import (Actuation, Base, Clearance, ContactPoint, Cost, Fall, Ground, Height, LeggedSpec, Ranges,
                   describe)

__all__ = [
    "LeggedSpec", "Base", "Actuation", "ContactPoint", "Ground", "Ranges", "Cost", "Height", "Clearance", "Fall",
    "describe", "build", "Legged", "FallTest", "Robot", "resolve", "load_model", "contact_recipe",
    "CONTACT_HOMOTOPY", "RUNTIME_PARAMS", "Terms", "Gait", "problem_module",
]
