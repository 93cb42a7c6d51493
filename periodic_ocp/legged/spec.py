"""A legged robot's ring problem as data: the spec the builder (:func:`periodic_ocp.legged.build`)
turns into a :class:`periodic_ocp.Problem`.

Every part is a frozen dataclass whose numbers are checked when it is made, so a bad value fails
with the field's name at the line that wrote it. Checks that need the robot's model (does this
frame exist, is this mirror pairing a bijection of the joints) are made when the spec is built
(:mod:`.robot`).

Shapes and units: lengths in the model's units (metres for a URDF), angles in radians, time
constants and the period in seconds.
"""

from __future__ import annotations

import dataclasses
import math
from numbers import Real
from typing import Any, Callable, Mapping, Optional

from ..errors import InputError
from .gait import Gait

BASES = ("planar", "fixed")
COUPLINGS = ("newton", "decoupled")
# Height.target: the frame's own standing height
STANDING_TARGET = "standing"


def _number(field: str, value, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
            allow: str = "") -> float:
    """``value`` as a float inside [lo, hi] (``(lo, hi]`` with ``lo_open``), else an InputError
    naming ``field`` and the range."""
    if isinstance(value, bool) or not isinstance(value, Real) or not math.isfinite(value):
        raise InputError(field, f"must be a finite number{allow}, got {value!r}")
    value = float(value)
    if value < lo or value > hi or (lo_open and value == lo):
        left = "(" if lo_open else "["
        raise InputError(field, f"must be in {left}{lo:g}, {hi:g}]{allow}, got {value!r}")
    return value


def _per_joint(field: str, value, lo: float, hi: float, lo_open: bool):
    """A number, or ``{joint name: number}`` (checked the same way); returned as given."""
    if isinstance(value, Mapping):
        for name, v in value.items():
            _number(f"{field}[{name!r}]", v, lo, hi, lo_open)
        return dict(value)
    return _number(field, value, lo, hi, lo_open)


def _names(field: str, value) -> tuple:
    if isinstance(value, str):
        value = (value,)
    try:
        out = tuple(value)
    except TypeError:
        raise InputError(field, f"must be a sequence of names, got {value!r}") from None
    for name in out:
        if not isinstance(name, str) or not name:
            raise InputError(field, f"every entry must be a non-empty string, got {name!r}")
    if len(set(out)) != len(out):
        raise InputError(field, f"names repeat: {list(out)}")
    return out


@dataclasses.dataclass(frozen=True)
class Base:
    """How the robot is attached to the world.

    Fields:
        kind: ``"planar"``: motion in the x-z plane with pitch about y. A free-flyer root is
            replaced by prismatic x, prismatic z and revolute y joints (``base_x``, ``base_z``,
            ``base_pitch``); a model whose first three joints are already those is used as it is.
            The forward position x is dropped from the state: on flat ground nothing depends on
            it. ``"fixed"``: a free-flyer root is locked at ``height`` above the ground (a leg on
            a test stand); a model without one is used as it is.
        height: the world height of a fixed free-flyer root's origin (``kind="fixed"`` only;
            a model without a free flyer stays where its URDF puts it).
        locked: ``{joint name: angle}``: joints removed from the model, frozen at that angle
            (``pinocchio.buildReducedModel``); for a sagittal model of a robot with abduction
            joints, say.
    """

    kind: str = "planar"
    height: float = 0.0
    locked: Mapping[str, float] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.kind not in BASES:
            raise InputError("base.kind", f"must be one of {list(BASES)}, got {self.kind!r}")
        _number("base.height", self.height)
        if not isinstance(self.locked, Mapping):
            raise InputError("base.locked", f"must be {{joint name: angle}}, got {self.locked!r}")
        for name, angle in self.locked.items():
            _number(f"base.locked[{name!r}]", angle)
        object.__setattr__(self, "locked", dict(self.locked))


@dataclasses.dataclass(frozen=True)
class Actuation:
    """The actuated joints and their first-order activation filters.

    Each actuated joint j has an activation ``c_j`` with ``dc_j = (u_j - c_j) / tau_j dt`` and a
    torque ``gain_j c_j``. The paper's noise enters with the controls (``u dt + sigma dw``), so the
    noise channels are the activations' inputs: ``B = [0; diag(1 / tau)]``, constant, of rank
    ``len(joints)``. The control cost is ``|u|^2 / (2 sigma^2)``.

    Fields:
        joints: names of the actuated joints (None: every joint after the base), in the order of
            the controls.
        gain: torque per unit activation (> 0), one number or ``{joint: number}``.
        tau: activation time constant (s), in [1e-4, 10]; one number or ``{joint: number}``.
        damping: viscous damping on every non-base joint (torque per rad/s, >= 0).
        sigma: noise and control-cost scale (> 0).
    """

    joints: Optional[tuple] = None
    gain: Any = 20.0
    tau: Any = 0.025
    damping: float = 0.5
    sigma: float = 3.0

    def __post_init__(self):
        if self.joints is not None:
            object.__setattr__(self, "joints", _names("actuation.joints", self.joints))
            if not self.joints:
                raise InputError("actuation.joints", "needs at least one joint (None: every joint after the base)")
        object.__setattr__(self, "gain", _per_joint("actuation.gain", self.gain, 0.0, math.inf, True))
        object.__setattr__(self, "tau", _per_joint("actuation.tau", self.tau, 1e-4, 10.0, False))
        object.__setattr__(self, "damping", _number("actuation.damping", self.damping, 0.0))
        object.__setattr__(self, "sigma", _number("actuation.sigma", self.sigma, 0.0, math.inf, True))


@dataclasses.dataclass(frozen=True)
class ContactPoint:
    """A point that touches the ground: ``offset`` (3,) in the frame ``frame`` of the model.

    ``name`` names the point in metrics and drawings (and the frame added to the model for it,
    when the offset is not zero)."""

    name: str
    frame: str
    offset: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        for field in ("name", "frame"):
            if not isinstance(getattr(self, field), str) or not getattr(self, field):
                raise InputError(f"contacts.{field}", f"must be a non-empty string, got {getattr(self, field)!r}")
        try:
            offset = tuple(float(v) for v in self.offset)
        except (TypeError, ValueError):
            raise InputError(f"contacts[{self.name!r}].offset", f"must be 3 numbers, got {self.offset!r}") from None
        if len(offset) != 3 or not all(math.isfinite(v) for v in offset):
            raise InputError(f"contacts[{self.name!r}].offset", f"must be 3 finite numbers, got {self.offset!r}")
        object.__setattr__(self, "offset", offset)


@dataclasses.dataclass(frozen=True)
class Ground:
    """Flat ground at ``height`` and the smoothed contact model of
    :mod:`periodic_ocp.dynamics.contact` (its docstring has the physics).

    Fields:
        height: the ground's height.
        friction: Coulomb coefficient mu, in [0, 5].
        smoothing: the normal contact smoothing s (velocity units, in (0, 100]), the problem's
            runtime parameter ``contact_s``: a recipe's homotopy in s compiles nothing.
        friction_smoothing: eps (velocity units, in (0, 10]): sticking is exact while the demand
            is inside the cone by more than about ``2 eps / A_t``.
        coupling: ``"newton"``: the contact points' impulses solved together with the full
            Delassus matrix (what keeps a light flat foot from sinking); ``"decoupled"``: each
            point alone (Jacobi).
        iterations: Newton iterations of the coupled solve (1 to 20).
        friction_coupling: friction solved coupled too (``coupling="newton"`` only).
        compliance: r in [0, 1]: the normal compliance ``R = r / m`` (m the robot's mass) of
            :class:`periodic_ocp.dynamics.contact.ContactParams` (``normal_compliance``), so a
            body landing flat on K points keeps about ``r / (K + r)`` of its approach velocity over
            the step and rests about ``h^2 r g / K`` deep (0.02 mm for the walker). Rigid contact (0) leaves the load split
            between two flat feet under straight legs undetermined; the default 0.05 makes it
            unique and smooth (``docs/legged.md``).
    """

    height: float = 0.0
    friction: float = 1.0
    smoothing: float = 0.3
    friction_smoothing: float = 0.02
    coupling: str = "newton"
    iterations: int = 4
    friction_coupling: bool = True
    compliance: float = 0.05

    def __post_init__(self):
        _number("ground.height", self.height)
        object.__setattr__(self, "friction", _number("ground.friction", self.friction, 0.0, 5.0))
        object.__setattr__(self, "smoothing", _number("ground.smoothing", self.smoothing, 0.0, 100.0, True))
        object.__setattr__(self, "friction_smoothing",
                           _number("ground.friction_smoothing", self.friction_smoothing, 0.0, 10.0, True))
        if self.coupling not in COUPLINGS:
            raise InputError("ground.coupling", f"must be one of {list(COUPLINGS)}, got {self.coupling!r}")
        if isinstance(self.iterations, bool) or not isinstance(self.iterations, int) \
                or not 1 <= self.iterations <= 20:
            raise InputError("ground.iterations", f"must be an integer in [1, 20], got {self.iterations!r}")
        if not isinstance(self.friction_coupling, bool):
            raise InputError("ground.friction_coupling", f"must be True or False, got {self.friction_coupling!r}")
        object.__setattr__(self, "compliance", _number("ground.compliance", self.compliance, 0.0, 1.0))


@dataclasses.dataclass(frozen=True)
class Ranges:
    """Joint ranges, kept by a smooth one-sided spring (zero inside the range, slope
    ``stiffness`` beyond it, smoothed over ``width`` by a softplus).

    Fields:
        limits: ``{joint: (lo, hi)}``, overriding the model's (a URDF's ``<limit>``); a joint
            whose range is infinite on both sides has no spring.
        from_model: take the other joints' ranges from the model.
        stiffness: torque per rad beyond the range (>= 0).
        width: the smoothing width (rad, > 0).
        implicit: treat the springs linearly implicitly at the ring's step h, ``(M + h^2 K) a =
            tau - nle - h K v``: explicit Euler amplifies a stiff spring, and an optimiser uses
            that (docs/walker.md, joint ranges).
    """

    limits: Mapping[str, tuple] = dataclasses.field(default_factory=dict)
    from_model: bool = True
    stiffness: float = 400.0
    width: float = 0.05
    implicit: bool = True

    def __post_init__(self):
        if not isinstance(self.limits, Mapping):
            raise InputError("ranges.limits", f"must be {{joint: (lo, hi)}}, got {self.limits!r}")
        limits = {}
        for name, pair in self.limits.items():
            try:
                lo, hi = (float(v) for v in pair)
            except (TypeError, ValueError):
                raise InputError(f"ranges.limits[{name!r}]", f"must be a pair (lo, hi), got {pair!r}") from None
            if math.isnan(lo) or math.isnan(hi) or not lo < hi:
                raise InputError(f"ranges.limits[{name!r}]", f"needs lo < hi, got {pair!r}")
            limits[name] = (lo, hi)
        object.__setattr__(self, "limits", limits)
        if not isinstance(self.from_model, bool) or not isinstance(self.implicit, bool):
            raise InputError("ranges.from_model" if not isinstance(self.from_model, bool) else "ranges.implicit",
                             "must be True or False")
        object.__setattr__(self, "stiffness", _number("ranges.stiffness", self.stiffness, 0.0))
        object.__setattr__(self, "width", _number("ranges.width", self.width, 0.0, math.inf, True))


@dataclasses.dataclass(frozen=True)
class Height:
    """The cost's height term on a frame's height h (a frame of the model or a contact name).

    With ``target`` None it is eq. 11's reward ``-weight h``, saturated smoothly above ``cap``
    (``h - width softplus((h - cap) / width)``; without a cap an optimiser can ride an infeasible
    direction upwards, docs/walker.md). With a ``target`` it is ``weight (h - target)^2``;
    ``target="standing"`` is the frame's height in the standing pose."""

    frame: str
    weight: float = 0.1
    target: Any = None
    cap: Optional[float] = None
    width: float = 0.1

    def __post_init__(self):
        if not isinstance(self.frame, str) or not self.frame:
            raise InputError("cost.height.frame", f"must be a frame name, got {self.frame!r}")
        _number("cost.height.weight", self.weight, 0.0)
        if self.target is not None and self.target != STANDING_TARGET:
            _number("cost.height.target", self.target, allow=f" or {STANDING_TARGET!r}")
        if self.cap is not None:
            _number("cost.height.cap", self.cap)
        _number("cost.height.width", self.width, 0.0, math.inf, True)


@dataclasses.dataclass(frozen=True)
class Clearance:
    """The foot-clearance term: a contact point near the ground pays for moving along it,
    ``weight sum_k sigmoid((height - z_k) / width) (vx_k^2 + vertical vz_k^2)``, with z_k the
    point's height above the ground and (vx_k, vz_k) its velocity before the step.

    Why: a point that moves fast within ``height`` of the ground either slides on it (a skid,
    loaded or not) or skims it, and a skimming foot catches the ground under the slightest noise
    (a trip: the walker's falls under 1 % of its noise began with the swing heel landing early,
    docs/walker.md). The term asks a stance point to stay put and a swing point to clear the
    ground by about ``height`` before it moves fast; ``vertical`` > 0 also slows the touchdown.
    It needs only kinematics, not the contact forces (friction work's Hessian library is 9.7 MB
    of C for the walker).

    Fields: weight (>= 0), height (m, > 0), width (m, > 0), vertical (>= 0)."""

    weight: float = 0.5
    height: float = 0.03
    width: float = 0.01
    vertical: float = 0.0

    def __post_init__(self):
        _number("cost.clearance.weight", self.weight, 0.0)
        _number("cost.clearance.height", self.height, 0.0, math.inf, True)
        _number("cost.clearance.width", self.width, 0.0, math.inf, True)
        _number("cost.clearance.vertical", self.vertical, 0.0)


@dataclasses.dataclass(frozen=True)
class Cost:
    """The state cost q(x), summed in this order:

    ``speed_weight (v_com,x - speed)^2`` (``speed`` is the runtime parameter of that name, so a
    sweep in speed compiles nothing), the :class:`Height` term, ``posture_weight sum_j (q_j -
    posture_j)^2`` over ``posture`` (joint names, or ``"pitch"`` for the planar base's pitch),
    ``effort |c|^2`` over the activations, ``friction_work`` times the power the contacts'
    friction dissipates, the :class:`Clearance` term, and each named ``extra`` term.

    ``friction_work`` (a weight, >= 0; cost per watt): the power Coulomb friction dissipates at
    the contact points, ``sum_k mu F_n,k (sqrt(vbar_k^2 + eps^2) - eps)``, with ``vbar_k`` the
    point's tangential velocity at mid-step (the mean of the velocities before and after the
    step's impulse, so that a landing the friction stops in one step counts) and ``eps`` the
    friction smoothing: ``mu F_n |vbar|`` for a sliding point, zero for one at rest, never
    negative. It is the heat a sliding foot makes: a gait that brakes a landing foot by sliding
    on it pays for it, one that puts the foot down still does not. (The work of the smoothed
    friction force itself, ``-F_t vbar``, is not sign-definite at a wide smoothing: with it the
    walker's first homotopy stage ended at a cost of 1.4e8 after 500 iterations.)
    """

    speed: float = 1.0
    speed_weight: float = 1.0
    height: Optional[Height] = None
    posture: Mapping[str, float] = dataclasses.field(default_factory=dict)
    posture_weight: float = 0.0
    effort: float = 0.01
    friction_work: float = 0.0
    clearance: Optional[Clearance] = None
    extra: Mapping[str, Callable] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        _number("cost.speed", self.speed)
        _number("cost.speed_weight", self.speed_weight, 0.0)
        if self.height is not None and not isinstance(self.height, Height):
            raise InputError("cost.height", f"must be a periodic_ocp.legged.Height or None, got {self.height!r}")
        for name, angle in dict(self.posture).items():
            _number(f"cost.posture[{name!r}]", angle)
        object.__setattr__(self, "posture", dict(self.posture))
        _number("cost.posture_weight", self.posture_weight, 0.0)
        _number("cost.effort", self.effort, 0.0)
        _number("cost.friction_work", self.friction_work, 0.0)
        if self.clearance is not None and not isinstance(self.clearance, Clearance):
            raise InputError("cost.clearance",
                             f"must be a periodic_ocp.legged.Clearance or None, got {self.clearance!r}")
        for name, fn in dict(self.extra).items():
            if not isinstance(name, str) or not callable(fn):
                raise InputError("cost.extra", f"must be {{name: callable(terms)}}, got {name!r}: {fn!r}")
        object.__setattr__(self, "extra", dict(self.extra))


@dataclasses.dataclass(frozen=True)
class Fall:
    """The simulator's fall test (``Problem.fall_test``): a rollout has fallen when the frame
    ``frame``'s height drops below ``height_fraction`` of its standing height, or a contact point
    is more than ``penetration`` times the leg length below the ground. ``frame`` None: the cost's
    height frame, else the base's body."""

    frame: Optional[str] = None
    height_fraction: float = 0.5
    penetration: float = 0.05

    def __post_init__(self):
        _number("fall.height_fraction", self.height_fraction, 0.0, 1.0, True)
        _number("fall.penetration", self.penetration, 0.0, 1.0, True)


@dataclasses.dataclass(frozen=True)
class LeggedSpec:
    """A legged robot's periodic problem.

    Fields:
        name: the problem's name.
        robot: a ``pinocchio.Model``, a URDF path, or an example-robot-data name (``"solo8"``).
        contacts: the :class:`ContactPoint` s, in the order of the contact forces.
        base, actuation, ground, ranges, cost, fall: the parts above.
        mirror: the closure. ``()``: identity (one ring is one gait cycle). Otherwise pairs of
            name parts ``(("left_", "right_"),)`` or of joint names: after one ring the state is
            the first one with each pair's joints swapped (``x_N = P x_0``, one step of a
            symmetric gait). The swap must be a bijection of the joints.
        standing: ``{joint: angle}`` of the standing pose (other joints 0): the reference for the
            fall test's standing height and the leg length, and the default guess.
        leg_length: the length that penetration is measured against (None: the base's height
            above the lowest contact point in the standing pose).
        N, period: the ring's nodes and period (one step with a mirror closure).
        gait: the :class:`.gait.Gait` of the start (a footfall pattern; the default: a trot for
            four legs, a walk for two).
        guess: ``f(N, period, rng) -> (N, n)`` initial guess (None: the gait start of
            :mod:`.gait_start`, from ``gait``, the standing pose and the target speed).
    """

    name: str
    robot: Any
    contacts: tuple
    base: Base = Base()
    actuation: Actuation = Actuation()
    ground: Ground = Ground()
    ranges: Ranges = Ranges()
    cost: Cost = Cost()
    fall: Fall = Fall()
    mirror: tuple = ()
    standing: Mapping[str, float] = dataclasses.field(default_factory=dict)
    leg_length: Optional[float] = None
    N: int = 80
    period: float = 1.0
    gait: Gait = Gait()
    guess: Optional[Callable] = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise InputError("name", f"must be a non-empty string, got {self.name!r}")
        for field, kind in (("base", Base), ("actuation", Actuation), ("ground", Ground), ("ranges", Ranges),
                            ("cost", Cost), ("fall", Fall), ("gait", Gait)):
            if not isinstance(getattr(self, field), kind):
                raise InputError(field, f"must be a periodic_ocp.legged.{kind.__name__}, got {getattr(self, field)!r}")
        contacts = tuple(self.contacts) if not isinstance(self.contacts, ContactPoint) else (self.contacts,)
        if not contacts or not all(isinstance(c, ContactPoint) for c in contacts):
            raise InputError("contacts", "must be one or more periodic_ocp.legged.ContactPoint")
        names = [c.name for c in contacts]
        if len(set(names)) != len(names):
            raise InputError("contacts", f"contact names repeat: {names}")
        points = [(c.frame, c.offset) for c in contacts]
        if len(set(points)) != len(points):
            twice = sorted({c.name for c in contacts if points.count((c.frame, c.offset)) > 1})
            raise InputError("contacts", f"{twice} are the same point (frame and offset): one contact per point")
        object.__setattr__(self, "contacts", contacts)
        mirror = tuple(tuple(pair) for pair in self.mirror)
        for pair in mirror:
            if len(pair) != 2 or not all(isinstance(p, str) and p for p in pair) or pair[0] == pair[1]:
                raise InputError("mirror", f"every pairing must be two different names, got {pair!r}")
        object.__setattr__(self, "mirror", mirror)
        for name, angle in dict(self.standing).items():
            _number(f"standing[{name!r}]", angle)
        object.__setattr__(self, "standing", dict(self.standing))
        if self.leg_length is not None:
            _number("leg_length", self.leg_length, 0.0, math.inf, True)
        if isinstance(self.N, bool) or not isinstance(self.N, int) or self.N < 3:
            raise InputError("N", f"must be an integer >= 3, got {self.N!r}")
        _number("period", self.period, 0.0, math.inf, True)
        if self.guess is not None and not callable(self.guess):
            raise InputError("guess", f"must be callable f(N, period, rng) or None, got {self.guess!r}")


def describe(spec: LeggedSpec) -> dict:
    """The spec as JSON-able data (a problem's ``params``): numbers and names as they are, the
    robot as its source (path or name; a model given as an object by its ``name``), extra cost
    terms and a guess function by name."""
    def plain(value):
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, Mapping):
            return {str(k): (getattr(v, "__name__", repr(v)) if callable(v) else plain(v)) for k, v in value.items()}
        if isinstance(value, (tuple, list)):
            return [plain(v) for v in value]
        if callable(value):
            return getattr(value, "__name__", repr(value))
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        return str(value)

    out = plain(dataclasses.replace(spec, robot=None))
    robot = spec.robot
    out["robot"] = str(robot) if isinstance(robot, (str,)) or hasattr(robot, "__fspath__") \
        else f"pinocchio.Model {getattr(robot, 'name', '')!r}"
    return out
