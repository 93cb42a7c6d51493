"""example-robot-data's Solo-8 quadruped in the sagittal plane: a spec for the legged builder
(:mod:`periodic_ocp.legged`, ``docs/legged.md``), trotting.

State (29): the base's height z and pitch, the eight joints (FL_HFE, FL_KFE, FR_HFE, FR_KFE,
HL_HFE, HL_KFE, HR_HFE, HR_KFE; ``Base("planar")`` drops the forward position), 11 velocities
and 8 activations. Contacts at the four FOOT frames (the centres of the foot balls; the standing
pose puts them on the ground, so the body rides 1.2 cm lower than on the real robot).

Design, and why (measured on AMD EPYC, 2 cores shared with another engineer's test
runs and compiles, ``periodic-ocp solve solo8``):

- **Gait: a trot**, the mirror closure ``(("FL_", "FR_"), ("HL_", "HR_"))``: one ring is half a
  stride, the diagonal pairs alternate, and the closure makes the two halves symmetric by
  construction (half the nodes of a stride). The recipe converges on it from the kinematic
  guess, so the bound (``gait="bound"``, identity closure, one stride per ring) is an option
  that was never solved.
- **Speed 0.4 m/s, period 0.25 s (a stride of 0.5 s, 2 Hz), N = 40 (h = 6.25 ms)**: a step of
  10 cm, under half the standing leg (0.223 m), so the guess's legs stay far from straight;
  N = 40 keeps the ring small (1160 unknowns) at a step where the activation filter is resolved
  (h / tau = 1/4).
- **Actuation**: gain 2.5 N m per unit activation (Solo's joints give about 2.7 N m), so the
  activations are fractions of the motor's torque (the gait uses at most 0.24); tau 0.025 s, the
  builder's; damping 0.05 N m s/rad (the builder's 0.5 would be 5 N m at 10 rad/s, twice the
  motor). **sigma = 1**: the control cost is ``|u|^2 / 2``, so holding a joint at full torque
  (u = 1.1) costs about 0.6 per second against the speed term's 1.6 for standing still: moving
  pays, and torque is not free.
- **Cost**: ``10 (v_com - 0.4)^2`` (weight 10: the biped of ``tests/test_legged.py`` converged
  standing still at weight 1), ``10 (z_base - 0.223)^2`` (the standing height), ``1 pitch^2``,
  ``0.01 |c|^2``, and **friction work 0.05** (below). The height target is a soft one: the
  optimiser rides the base at 0.29-0.30 m (1.32 standing heights, knees straighter), paying
  0.05 per second of height error for lower knee torques.
- **Joint ranges**: the URDF's are +-10 rad (none); HFE in [-1.7, 1.7], front KFE in [-3, -0.15],
  hind KFE in [0.15, 3] (each knee bent its own way, as in the robot's q0), by springs of
  stiffness 20 N m/rad and width 0.05 rad: 0.7 N m at the boundary, a quarter of the motor, so
  they fence the joints without acting inside (the gait stays 0.31 rad or more inside them).
- **Ground**: the builder's defaults (friction 1, normal compliance 0.05, coupled Newton
  contacts, smoothing 0.3): nothing measured called for another.
- **Friction work**: without it (``friction_work=0``) the recipe converged (239 iterations) on a
  shuffle, the feet never more than 5 mm up and sliding while loaded: worst loaded slide 18.0 %
  of the step (FR; FL 7.4, HL 11.0, HR 5.7 %), speed 0.394, penetration 0.6 % of the leg. On the
  same design before the contact model's compliance became ``R = r / m`` (recipe from s = 12):
  17.4 % (FL), 0.86 W of sliding power on average (``mu F_n |v_x|`` at the nodes) against a
  cost rate of 0.092, so a weight of 0.05 per watt prices that skid at 0.04 per second, half
  the cost. With 0.05 the recipe converges on a trot, FL with HR, the sliding power 0.23 W.
- **Recipe**: the builder's (:func:`periodic_ocp.legged.contact_recipe.contact_recipe`) from s = 3
  (:data:`FIRST_S`) instead of 12. From s = 12 (the builder's default, on the contact model
  before the compliance change) it took 330 iterations (52, 62, 99, 57, 21, 10, 21, 8) to a
  trot of cost 0.026083; from s = 3, 96 iterations (31, 17, 10, 12, 18, 8) to a trot of cost
  0.026215 (0.5 % higher; the same metrics to 0.1 % of the step: slide 3.13 against 3.17 %,
  speed 0.3962 against 0.3963). s = 3 then straight to 1 and 0.3 took 245 (158 at s = 1).

The recipe's gait (``periodic-ocp solve solo8``): converged, 96 iterations; centre-of-mass speed
0.3962 (0.95 % under the target: the speed is a penalty); deepest penetration 2.1 mm (0.93 % of
the leg); worst loaded slide 3.13 % of the step (FL 2.32, FR 3.13, HL 3.00, HR 2.26 %); peak
force on one foot 0.53 weights, on all four 1.32; never airborne. ``docs/solo8.md`` has the
solve times (4.0 s after compile, 63 s for the first run on an empty cache, on the project's
2-core machine), Fig. 4 and the law under noise.

Oddities of the gait: the swing feet clear the ground by at most 7.5 mm (front) and 6.5 mm
(hind) (nothing in the cost asks for more), and the diagonal pairs are not in lockstep (the
front foot of a pair lands 7 nodes and lifts off 10 nodes, about a tenth of a stride, before the
hind one; each foot carries a tenth of the weight or more for 0.56-0.6 of the stride).
"""

from __future__ import annotations

import dataclasses
import functools
import inspect

import numpy as np

from ..errors import InputError
from ..legged import (Actuation, Base, ContactPoint, Cost, Fall, Ground, Height, Legged, LeggedSpec, Ranges,
                      build)
from ..legged.contact_recipe import SOLVER_DEFAULTS, contact_recipe
from ..problem.plan import SolvePlan
from ..problem.problem import Problem
from ..validation import finite_float, integer, positive_float

JOINTS = ("FL_HFE", "FL_KFE", "FR_HFE", "FR_KFE", "HL_HFE", "HL_KFE", "HR_HFE", "HR_KFE")
FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
LEGS = ("FL", "FR", "HL", "HR")
# example-robot-data's standing pose (its q0): front knees bent backwards (KFE < 0), hind knees
# forwards (KFE > 0)
STANDING = {"FL_HFE": 0.8, "FL_KFE": -1.6, "FR_HFE": 0.8, "FR_KFE": -1.6,
            "HL_HFE": -0.8, "HL_KFE": 1.6, "HR_HFE": -0.8, "HR_KFE": 1.6}
# the model's geometry (pinocchio, neutral pose): hip (HFE) to knee and knee to foot frame, and
# the hips' forward offsets from the base
THIGH, SHIN = 0.16, 0.16
HIP_X = {"FL": 0.19, "FR": 0.19, "HL": -0.19, "HR": -0.19}
GAITS = ("trot", "bound")
# the URDF's limits are +-10 rad (none): ranges that keep each knee bent its own way
JOINT_RANGES = {"HFE": (-1.7, 1.7), "KFE_front": (-3.0, -0.15), "KFE_hind": (0.15, 3.0)}

_SPEC_PARAMS = ("N", "period", "gait", "gain", "sigma", "tau", "damping", "speed_weight", "height_weight",
                "pitch_weight", "effort", "friction_work", "friction", "contact_compliance", "limit_stiffness",
                "limit_width")
# and the runtime parameters' defaults: solo8_spec's parameters
_MODEL_PARAMS = _SPEC_PARAMS + ("speed", "contact_s")


def _ranges() -> dict:
    out = {}
    for leg in LEGS:
        out[f"{leg}_HFE"] = JOINT_RANGES["HFE"]
        out[f"{leg}_KFE"] = JOINT_RANGES["KFE_front" if leg[0] == "F" else "KFE_hind"]
    return out


def standing_height() -> float:
    """The base's height standing (the feet's frames on the ground): 2 * 0.16 cos 0.8."""
    return THIGH * np.cos(STANDING["FL_HFE"]) + SHIN * np.cos(STANDING["FL_HFE"] + STANDING["FL_KFE"])


def solo8_spec(N: int = 40, period: float = 0.25, gait: str = "trot", gain: float = 2.5, sigma: float = 1.0,
               tau: float = 0.025, damping: float = 0.05, speed_weight: float = 10.0, height_weight: float = 10.0,
               pitch_weight: float = 1.0, effort: float = 0.01, friction_work: float = 0.05, friction: float = 1.0,
               contact_compliance: float = 0.05, limit_stiffness: float = 20.0, limit_width: float = 0.05,
               speed: float = 0.4, contact_s: float = 0.3) -> LeggedSpec:
    """Solo-8 as data for the legged builder (the parameters are :func:`make_problem`'s)."""
    return LeggedSpec(
        name="solo8", robot="solo8", base=Base("planar"),
        contacts=tuple(ContactPoint(f, f) for f in FEET),
        actuation=Actuation(gain=gain, tau=tau, damping=damping, sigma=sigma),
        ground=Ground(friction=friction, smoothing=contact_s, compliance=contact_compliance),
        ranges=Ranges(limits=_ranges(), from_model=False, stiffness=limit_stiffness, width=limit_width),
        cost=Cost(speed=speed, speed_weight=speed_weight,
                  height=Height("base_link", weight=height_weight, target=standing_height()),
                  posture={"pitch": 0.0} if pitch_weight else {}, posture_weight=pitch_weight,
                  effort=effort, friction_work=friction_work),
        fall=Fall(frame="base_link", height_fraction=0.5, penetration=0.05),
        mirror=(("FL_", "FR_"), ("HL_", "HR_")) if gait == "trot" else (),
        standing=STANDING, N=N, period=period)


def _leg_angles(leg: str, x, z):
    """HFE, KFE (arrays) that put the foot at (x, z) from the hip (z < 0), the knee bent the
    leg's own way. HFE > 0 swings the foot back: foot = -(L1 sin a + L2 sin(a + b), L1 cos a +
    L2 cos(a + b))."""
    D2 = x ** 2 + z ** 2
    cb = np.clip((D2 - THIGH ** 2 - SHIN ** 2) / (2 * THIGH * SHIN), -1.0, 1.0)
    b = np.arccos(cb) * (-1.0 if leg[0] == "F" else 1.0)
    phi = np.arctan2(-x, -z)
    a = phi - np.arctan2(SHIN * np.sin(b), THIGH + SHIN * np.cos(b))
    return a, b


def gait_guess(N: int, period: float, speed: float, gait: str = "trot", lift: float = 0.04) -> np.ndarray:
    """A kinematic guess (N, 29) of one ring: the base level at its standing height moving at
    ``speed``; each leg's foot still on the ground for half a stride (its stance) while the hip
    moves on, then swung forward along a cosine, lifted by ``lift`` on a half sine. Trot: one
    ring is half a stride, FL with HR in stance, FR with HL in swing, ending on the mirrored
    start. Bound: one ring is a stride, the front pair half a stride behind the hind pair.
    Velocities by central differences around the ring (through the closure), activations 0."""
    stride = 2 * period if gait == "trot" else period
    t = np.arange(N) * period / N
    step = speed * stride / 2  # the hip's travel over a stance (duty factor 1/2)
    z0 = standing_height()
    offset = {"trot": {"FL": 0.0, "HR": 0.0, "FR": 0.5, "HL": 0.5},
              "bound": {"FL": 0.0, "FR": 0.0, "HL": 0.5, "HR": 0.5}}[gait]
    X = np.zeros((N, 29))
    X[:, 0] = z0
    for k, leg in enumerate(LEGS):
        ph = np.mod(t / stride + offset[leg], 1.0)
        stance = ph < 0.5
        s = np.where(stance, ph / 0.5, (ph - 0.5) / 0.5)
        fx = np.where(stance, step / 2 - s * step, -step / 2 + step * (1 - np.cos(np.pi * s)) / 2)
        fz = np.where(stance, -z0, -z0 + lift * np.sin(np.pi * s))
        X[:, 2 + 2 * k], X[:, 3 + 2 * k] = _leg_angles(leg, fx, fz)
    P = mirror_matrix() if gait == "trot" else np.eye(29)
    pos = np.zeros((N, 29))
    pos[:, :10] = X[:, :10]
    nxt = np.vstack([pos[1:], P @ pos[0]])[:, :10]
    prv = np.vstack([P.T @ pos[-1], pos[:-1]])[:, :10]
    X[:, 11:21] = (nxt - prv) / (2 * period / N)
    X[:, 10] = speed
    return X


def mirror_matrix() -> np.ndarray:
    """P (29, 29) of the trot's closure: FL with FR and HL with HR swapped."""
    return legged_of().robot.mirror_matrix()


def make_problem(N: int = 40, period: float = 0.25, gait: str = "trot", speed: float = 0.4, gain: float = 2.5,
                 sigma: float = 1.0, tau: float = 0.025, damping: float = 0.05, speed_weight: float = 10.0,
                 height_weight: float = 10.0, pitch_weight: float = 1.0, effort: float = 0.01,
                 friction_work: float = 0.05, friction: float = 1.0, contact_compliance: float = 0.05,
                 limit_stiffness: float = 20.0, limit_width: float = 0.05, contact_s: float = 0.3,
                 lift: float = 0.04) -> Problem:
    """Solo-8 trotting (or bounding) in the sagittal plane (see the module docstring).

    ``speed`` (the target, m/s) and ``contact_s`` (the contact smoothing) are runtime
    parameters. ``lift``: the guess's swing-foot height (m)."""
    if gait not in GAITS:
        raise InputError("gait", f"must be one of {list(GAITS)}, got {gait!r}")
    params = dict(N=integer("N", N, 3), period=positive_float("period", period), gait=gait,
                  speed=finite_float("speed", speed), gain=positive_float("gain", gain),
                  sigma=positive_float("sigma", sigma), tau=positive_float("tau", tau),
                  damping=finite_float("damping", damping), speed_weight=finite_float("speed_weight", speed_weight),
                  height_weight=finite_float("height_weight", height_weight),
                  pitch_weight=finite_float("pitch_weight", pitch_weight), effort=finite_float("effort", effort),
                  friction_work=finite_float("friction_work", friction_work),
                  friction=finite_float("friction", friction),
                  contact_compliance=finite_float("contact_compliance", contact_compliance),
                  limit_stiffness=finite_float("limit_stiffness", limit_stiffness),
                  limit_width=positive_float("limit_width", limit_width),
                  contact_s=positive_float("contact_s", contact_s), lift=finite_float("lift", lift))
    for name in ("damping", "speed_weight", "height_weight", "pitch_weight", "effort", "friction_work",
                 "friction", "limit_stiffness", "lift"):
        if params[name] < 0:
            raise InputError(name, f"must be >= 0, got {params[name]!r}")
    if not params["tau"] <= 10:
        raise InputError("tau", f"must be in (0, 10], got {tau!r}")
    if not 0.0 <= params["contact_compliance"] <= 1.0:
        raise InputError("contact_compliance", f"must be in [0, 1], got {contact_compliance!r}")
    if params["friction"] > 5:
        raise InputError("friction", f"must be in [0, 5], got {friction!r}")

    def initial_guess(N_, period_, rng):
        return gait_guess(N_, period_, params["speed"], gait, params["lift"])

    spec = dataclasses.replace(solo8_spec(**{k: v for k, v in params.items() if k in _MODEL_PARAMS}),
                               guess=initial_guess)
    return build(spec, params=params, speed=params["speed"], contact_s=params["contact_s"]).problem


# The recipe's first smoothing: the builder's recipe from s = 3 rather than its 12 (see the
# module docstring, "Recipe")
FIRST_S = 3.0


def solve_plan(**params) -> SolvePlan:
    """The plan for ``make_problem(**params)``: the legged builder's recipe (Ipopt along the
    contact-smoothing homotopy from s = :data:`FIRST_S`, then Newton for the posterior) at the
    problem's smoothing."""
    try:
        bound = inspect.signature(make_problem).bind(**params)
    except TypeError as exc:
        raise InputError("param", f"{exc}; solve_plan takes make_problem's parameters") from None
    contact_s = bound.arguments.get("contact_s", 0.3)
    contact_s = positive_float("contact_s", contact_s)
    return SolvePlan(options=SOLVER_DEFAULTS, recipe=contact_recipe(contact_s, first_s=FIRST_S),
                     warm_recipe=contact_recipe(contact_s, homotopy=False), factory=make_problem)


def legged_of(problem: Problem = None) -> Legged:
    """The builder's :class:`periodic_ocp.legged.Legged` of a solo8 problem (default: the
    default one), built once per model: for metrics, contact forces and drawings."""
    params = {} if problem is None else problem.params
    model = {k: params[k] for k in _MODEL_PARAMS if k in params}
    return _legged(tuple(sorted(model.items())))


@functools.lru_cache(maxsize=8)
def _legged(model_params: tuple) -> Legged:
    return build(solo8_spec(**dict(model_params)))


def metrics(problem: Problem, X: np.ndarray) -> dict:
    """:func:`periodic_ocp.legged.metrics.gait_metrics` of a cycle X (N, 29) of ``problem``."""
    return legged_of(problem).metrics(X, problem)
