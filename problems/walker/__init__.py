"""The paper's 23-dimensional planar walker (section 5.2, Figs. 3-4): the problem
(:mod:`.problem`, a spec for the legged builder :mod:`periodic_ocp.legged` on the rigid-body
model of :mod:`.model`), its solve plan (:mod:`.plan`), gait metrics (:mod:`.metrics`) and
drawing (:mod:`.drawing`)."""

from . import model
from .drawing import draw_gait, stick_points
from .metrics import (FALL_PENETRATION, STANDING_TIP, body_weight, contact_point_heights, fall_test, fallen,
                      gait_distance, gait_metrics, trunk_tip_height, unfold)
from .plan import COMPARE_SETTINGS, CONTACT_HOMOTOPY, GAIT_RECIPE, SOLVER_DEFAULTS, gait_recipe, solve_plan
from .problem import (ACTIVATION_NAMES, CONTACT_FRAMES, JOINT_RANGES, POSITION_NAMES, START_SCALES,
                      STATE_NAMES, VELOCITY_NAMES, contact_forces, gait_guess, legged_of, make_problem,
                      mirror_matrix, perturbed_guess, walker_spec)

__all__ = [
    "model", "make_problem", "solve_plan", "gait_recipe", "GAIT_RECIPE", "CONTACT_HOMOTOPY",
    "SOLVER_DEFAULTS", "COMPARE_SETTINGS", "STATE_NAMES", "POSITION_NAMES", "VELOCITY_NAMES",
    "ACTIVATION_NAMES", "JOINT_RANGES", "CONTACT_FRAMES", "START_SCALES", "STANDING_TIP",
    "walker_spec", "legged_of", "mirror_matrix", "gait_guess",
    "perturbed_guess", "contact_forces", "gait_metrics", "gait_distance", "unfold",
    "trunk_tip_height", "body_weight", "fallen", "fall_test", "FALL_PENETRATION", "contact_point_heights",
    "stick_points", "draw_gait",
]
