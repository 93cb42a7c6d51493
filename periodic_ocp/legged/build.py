"""The builder: a :class:`.spec.LeggedSpec` in, a :class:`Legged` out (the ring
:class:`periodic_ocp.Problem`, its suggested plan, and the robot's contact forces, fall test,
standing pose and leg length that metrics and drawings use).

>>> from periodic_ocp.legged import build
>>> legged = build(spec)                        # doctest: +SKIP
>>> result, stages = solve_recipe(legged.problem, legged.plan)   # doctest: +SKIP
>>> legged.metrics(result.means)               # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Mapping, Optional

import casadi as ca
import numpy as np

from ..dynamics import RigidBodyDynamics
from ..errors import InputError
from .contact_recipe import SOLVER_DEFAULTS, contact_recipe
from .drawing import draw_gait
from .gait_start import gait_start
from .expressions import RUNTIME_PARAMS, LeggedFunctions, legged_functions
from .metrics import gait_metrics
from .robot import Robot, resolve
from .spec import STANDING_TARGET, LeggedSpec, describe
from ..problem.plan import SolvePlan
from ..problem.problem import Problem, problem_from_expressions


class FallTest:
    """A legged problem's ``fall_test``: X (R, n) -> (R,) bool, True where the state is
    non-finite, the fall frame is below ``fraction`` of its standing height above the ground, or a
    contact point is deeper than ``penetration`` below it. One CasADi call per call (the simulator
    calls it every step), its map kept per R."""

    def __init__(self, heights: ca.Function, npos: int, ground: float, floor: float, penetration: float):
        self._heights, self._npos = heights, npos
        self.ground, self.floor, self.penetration = ground, floor, penetration
        self._maps = {}

    def heights(self, X: np.ndarray) -> np.ndarray:
        """(R, 1 + K): the fall frame's height and the contact points', for states X (R, n)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if len(X) == 0:
            return np.zeros((0, self._heights.size1_out(0)))
        f = self._maps.get(len(X))
        if f is None:
            if len(self._maps) > 16:
                self._maps.clear()
            f = self._maps[len(X)] = self._heights.map(len(X))
        return f(X[:, :self._npos].T).full().T

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.test(X, self.floor, self.penetration)

    def test(self, X: np.ndarray, floor: float, penetration: Optional[float]) -> np.ndarray:
        """The test at other bounds: the fall frame below ``floor`` above the ground, or (unless
        ``penetration`` is None) a contact point deeper than ``penetration``. X (R, n) -> (R,)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        out = ~np.all(np.isfinite(X), axis=1)
        ok = ~out
        if ok.any():
            H = self.heights(X[ok])
            low = H[:, 0] - self.ground < floor
            out[ok] = low if penetration is None else low | (H[:, 1:].min(axis=1) - self.ground < -penetration)
        return out


@dataclasses.dataclass(frozen=True)
class Legged:
    """What :func:`build` returns.

    Fields:
        spec: the :class:`.spec.LeggedSpec`; robot: its resolved :class:`.robot.Robot`.
        problem: the ring :class:`periodic_ocp.Problem` (runtime parameters ``speed`` and
            ``contact_s``).
        plan: the suggested :class:`periodic_ocp.problem.plan.SolvePlan`: Ipopt along a homotopy in the
            contact smoothing, then Newton for the posterior (:func:`.plan.contact_recipe`).
        standing: the standing state (n,) (the spec's pose, the lowest contact point on the
            ground, still).
        leg_length: what penetration is measured against.
        standing_height: the fall frame's height standing.
        fall_frame: the frame of the fall test and of the height metrics.
    """

    spec: LeggedSpec
    robot: Robot
    problem: Problem
    plan: SolvePlan
    standing: np.ndarray
    leg_length: float
    standing_height: float
    fall_frame: str
    functions: LeggedFunctions = dataclasses.field(repr=False, compare=False, default=None)

    @property
    def weight(self) -> float:
        """The robot's total weight (N): its masses times ``|g|``."""
        return self.robot.weight

    def contact_forces(self, X: np.ndarray, problem: Optional[Problem] = None) -> np.ndarray:
        """(K, ncontacts, 2): per state of X (K, n) and contact point its (tangential, normal)
        force, at the runtime parameters of ``problem`` (default: :attr:`problem`)."""
        problem = self.problem if problem is None else problem
        X = np.atleast_2d(np.asarray(X, dtype=float))
        nc = len(self.robot.contact_frames)
        out = np.asarray(_mapped(self.functions.contact_force, X.shape[0])(X.T, problem.theta))
        return out.reshape(nc, X.shape[0], 2).transpose(1, 0, 2)

    def metrics(self, X: np.ndarray, problem: Optional[Problem] = None, **options) -> dict:
        """:func:`periodic_ocp.legged.metrics.gait_metrics` of the cycle X (N, n)."""
        return gait_metrics(self, X, problem=problem, **options)

    def draw(self, X: np.ndarray, png=None, gif=None, **options):
        """:func:`periodic_ocp.legged.drawing.draw_gait` of the cycle X (N, n)."""
        return draw_gait(self, X, png=png, gif=gif, **options)


class GaitMeasures:
    """A legged problem's ``metrics`` (``Problem.metrics``): ``(problem, X, period) ->``
    :func:`periodic_ocp.legged.metrics.gait_metrics` of the :class:`Legged` in ``legged``, which
    holds the problem (so it is set after the problem is made); figures find the robot there."""

    def __init__(self):
        self.legged: Optional[Legged] = None

    def __call__(self, problem: Problem, X: np.ndarray, period: float) -> dict:
        return gait_metrics(self.legged, X, problem=problem, period=period)


@functools.lru_cache(maxsize=32)
def _mapped(f: ca.Function, K: int) -> ca.Function:
    return f.map(K)


def _pose(robot: Robot, spec: LeggedSpec) -> np.ndarray:
    """The standing positions (npos,) with base height 0 (planar) or as fixed."""
    positions = np.zeros(robot.npos)
    for name, angle in spec.standing.items():
        positions[robot.position_names.index(name)] = angle
    return positions


def _standing(robot: Robot, spec: LeggedSpec, fall_frame: str):
    """The standing state (n,), the leg length and the fall frame's standing height."""
    positions = _pose(robot, spec)
    low = robot.frame_positions(robot.configuration(positions), robot.contact_frames)[:, 2].min()
    if robot.nb == 3:  # the base at height 0 here: lift it until the lowest contact point is on the ground
        positions[0] = spec.ground.height - low
        leg = -low
    else:  # the base's body where the model (or the locked root) puts it
        leg = robot.frame_positions(robot.configuration(positions), (_base_frame(robot),))[0, 2] - low
    leg = spec.leg_length if spec.leg_length is not None else float(leg)
    if not leg > 0:
        raise InputError("leg_length", f"the base is not above the contact points standing ({leg:g}); give leg_length")
    height = float(robot.frame_positions(robot.configuration(positions), (fall_frame,))[0, 2])
    x = np.zeros(len(robot.state_names))
    x[:robot.npos] = positions
    return x, float(leg), height


def _standing_targets(robot: Robot, spec: LeggedSpec) -> LeggedSpec:
    """``spec`` with a height target ``"standing"`` replaced by the frame's standing height."""
    H = spec.cost.height
    if H is None or H.target != STANDING_TARGET:
        return spec
    _, _, height = _standing(robot, spec, robot.frame(spec, H.frame))  # the frame's standing height
    cost = dataclasses.replace(spec.cost, height=dataclasses.replace(H, target=height))
    return dataclasses.replace(spec, cost=cost)


def _fall_test(robot: Robot, spec: LeggedSpec, fall_frame: str, standing_height: float, leg: float) -> FallTest:
    rb = RigidBodyDynamics(robot.model)
    qr = ca.SX.sym("qr", robot.npos)
    q = ca.vertcat(0, qr) if robot.nb == 3 else qr
    frames = (fall_frame,) + robot.contact_frames
    heights = ca.Function("body_heights", [qr], [ca.vertcat(*[rb.frame_position(q, f)[2] for f in frames])])
    g = spec.ground.height
    return FallTest(heights, robot.npos, g, spec.fall.height_fraction * (standing_height - g),
                    spec.fall.penetration * leg)


def _base_frame(robot: Robot) -> str:
    """The frame of the base's body: the planar base's last joint's BODY frame, or for a fixed
    base the first BODY frame on the universe (a locked root's body), else the first joint's."""
    import pinocchio as pin
    model = robot.model
    jid = robot.nb if robot.nb else 0
    for f in model.frames:
        if f.parentJoint == jid and f.type == pin.FrameType.BODY:
            return f.name
    return model.names[max(jid, 1)]


def build(spec: LeggedSpec, params: Optional[Mapping] = None, speed: Optional[float] = None,
          contact_s: Optional[float] = None) -> Legged:
    """The ring problem of ``spec`` (a pure function: about a second for a 9-joint robot).

    ``speed`` and ``contact_s`` set the runtime parameters' values (default: ``spec.cost.speed``
    and ``spec.ground.smoothing``). ``params``: the JSON-able factory parameters the problem
    records (default: the spec, :func:`.spec.describe`); a registered problem module records its
    own factory's arguments instead, so that ``load_problem(name, **params)`` rebuilds it. A
    user's spec file needs neither: a result's problem is rebuilt from a file with only the
    params its factory takes, and the fingerprint checks that it is the problem solved."""
    if not isinstance(spec, LeggedSpec):
        raise InputError("spec", f"must be a periodic_ocp.legged.LeggedSpec, got {type(spec).__name__}")
    robot = resolve(spec)
    spec = _standing_targets(robot, spec)
    h = spec.period / spec.N
    fns = legged_functions(robot, spec, h)
    fall_frame = robot.frame(spec, spec.fall.frame or (spec.cost.height.frame if spec.cost.height else None)
                             or _base_frame(robot))
    standing, leg, standing_height = _standing(robot, spec, fall_frame)
    fall = _fall_test(robot, spec, fall_frame, standing_height, leg)
    speed = spec.cost.speed if speed is None else speed
    contact_s = spec.ground.smoothing if contact_s is None else contact_s

    P = robot.mirror_matrix() if spec.mirror else None

    def initial_guess(N_, period_, rng):
        if spec.guess is not None:
            return spec.guess(N_, period_, rng)
        return gait_start(robot, spec, standing, leg, N_, period_, speed, P)

    metrics = GaitMeasures()
    problem = problem_from_expressions(
        spec.name, fns.x, fns.drift, fns.noise, fns.cost, theta=fns.theta,
        runtime_params=dict(zip(RUNTIME_PARAMS, (speed, contact_s))),
        runtime_param_bounds=dict(contact_s=(0.0, None)), sigma=spec.actuation.sigma,
        state_names=robot.state_names, N=spec.N, period=spec.period, initial_guess=initial_guess, closure_P=P,
        params=describe(spec) if params is None else dict(params), fall_test=fall, metrics=metrics,
    )
    plan = SolvePlan(options=SOLVER_DEFAULTS, recipe=contact_recipe(contact_s),
                     warm_recipe=contact_recipe(contact_s, homotopy=False))
    metrics.legged = Legged(spec, robot, problem, plan, standing, leg, standing_height, fall_frame, fns)
    return metrics.legged
