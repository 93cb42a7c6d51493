"""The robot of a :class:`.spec.LeggedSpec`: its ``pinocchio.Model`` loaded (from an object, a
URDF path or an example-robot-data name), its base made planar or fixed, locked joints removed,
contact frames added, and every name of the spec checked against it (:func:`resolve`).

The model is always rebuilt joint by joint (:func:`_rebuild`), the same joints, placements,
inertias and frames in the same order. That is where a free flyer becomes the planar base, and a
continuous joint (``RUBY``, two configuration entries) its revolute twin: the ring's state needs
one position per velocity.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from xml.etree import ElementTree
from typing import Optional

import numpy as np

from ..errors import InputError
from .spec import LeggedSpec

PLANAR_JOINTS = ("base_x", "base_z", "base_pitch")
_PLANAR_KINDS = ("JointModelPX", "JointModelPZ", "JointModelRY")
_UNBOUNDED = {"JointModelRUBX": "JointModelRX", "JointModelRUBY": "JointModelRY", "JointModelRUBZ": "JointModelRZ"}


@dataclasses.dataclass(frozen=True)
class Robot:
    """A spec's model, ready for the ring.

    Fields:
        model: the ``pinocchio.Model`` (planar or fixed base, locked joints removed, contact
            frames added); nq = nv.
        nb: base degrees of freedom (3 planar: x, z, pitch; 0 fixed).
        joint_names: the non-base joints, in the model's velocity order (nv - nb,).
        position_names, velocity_names, activation_names: the state's parts; positions drop the
            planar base's x.
        actuated: indices into ``joint_names`` of the actuated joints, in control order.
        gains, taus: (m,) per actuated joint.
        ranges: (nv - nb, 2) per joint (lo, hi); infinite: no spring.
        contact_frames: frame names of the contact points (the spec's contact names when a frame
            was added for an offset).
        mirror: the permutation of ``joint_names`` the mirror closure applies (identity: none).
    """

    model: object
    nb: int
    joint_names: tuple
    position_names: tuple
    velocity_names: tuple
    activation_names: tuple
    actuated: tuple
    gains: np.ndarray
    taus: np.ndarray
    ranges: np.ndarray
    contact_frames: tuple
    mirror: tuple

    @property
    def state_names(self) -> tuple:
        return self.position_names + self.velocity_names + self.activation_names

    @property
    def npos(self) -> int:
        return len(self.position_names)

    def configuration(self, positions: np.ndarray, x: float = 0.0) -> np.ndarray:
        """q (nq,) of the state's positions (npos,): the dropped forward position set to ``x``."""
        positions = np.asarray(positions, dtype=float)
        return np.concatenate([[x], positions]) if self.nb == 3 else positions.copy()

    @property
    def weight(self) -> float:
        """The robot's total weight (N): its masses times ``|g|``."""
        m = self.model
        return float(sum(i.mass for i in m.inertias) * np.linalg.norm(m.gravity.linear))

    def frame_positions(self, q: np.ndarray, frames) -> np.ndarray:
        """(len(frames), 3) the world positions of the model's ``frames`` at configuration q (nq,)."""
        import pinocchio as pin
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return np.array([data.oMf[self.model.getFrameId(f)].translation for f in frames])

    def frame(self, spec: LeggedSpec, name: str) -> str:
        """The model frame of ``name``: a frame of the model, or a contact point's name."""
        for c, frame in zip(spec.contacts, self.contact_frames):
            if c.name == name and not self.model.existFrame(name):
                return frame
        return name

    def mirror_matrix(self) -> np.ndarray:
        """P (n, n): the closure's swap of the state (positions, velocities and activations)."""
        names = self.state_names
        perm = np.arange(len(names))
        swap = dict(zip(self.joint_names, (self.joint_names[j] for j in self.mirror)))
        for group in (self.position_names, self.velocity_names, self.activation_names):
            for i, name in enumerate(group):
                joint = _joint_of(name, swap)
                if joint is not None:
                    perm[names.index(name)] = names.index(name.replace(joint, swap[joint], 1))
        return np.eye(len(names))[perm]


def _joint_of(state_name: str, swap: dict) -> Optional[str]:
    """The joint a state name (``j``, ``j_rate``, ``c_j``) belongs to, if it is in ``swap``."""
    for candidate in (state_name, state_name.removesuffix("_rate"), state_name.removeprefix("c_")):
        if candidate in swap:
            return candidate
    return None


def load_model(source, floating: bool = False):
    """A ``pinocchio.Model`` from ``source``: a model (copied), a URDF path (``.urdf``), or an
    example-robot-data name. Meshes are never loaded: the ring needs the kinematic tree and the
    inertias only. ``floating``: a URDF whose root link is not already on a free flyer gets one
    (``root_joint=JointModelFreeFlyer()``): a legged robot's URDF is usually its body's tree,
    and pinocchio would otherwise fix that body to the world."""
    import pinocchio as pin

    if isinstance(source, pin.Model):
        return pin.Model(source)
    if not isinstance(source, (str, os.PathLike)) or not str(source):
        raise InputError("robot", f"must be a pinocchio.Model, a URDF path or an example-robot-data name, got {source!r}")
    text = str(source)
    if text.endswith(".urdf") or os.sep in text or Path(text).exists():
        path = Path(text)
        if path.is_dir():
            raise InputError("robot", f"{text!r} is a directory, not a URDF file")
        if not path.is_file():
            raise InputError("robot", f"URDF file {text!r} does not exist")
        _check_urdf_masses(path)
        try:
            model = pin.buildModelFromUrdf(str(path))
            if floating and not _has_free_flyer(model) and not _is_planar(model):
                model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
            return model
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError with the parser's message
            raise InputError("robot", f"the URDF {text!r} does not load: {exc}") from None
    try:
        import example_robot_data as erd
    except ImportError:
        raise InputError("robot", f"{text!r} is not a file, and example-robot-data is not installed "
                                  "(pip install example-robot-data)") from None
    try:
        return erd.load(text).model
    except Exception as exc:  # erd raises its own error types for an unknown name
        raise InputError("robot", f"{text!r} is not a URDF file nor an example-robot-data robot "
                                  f"({type(exc).__name__}: {exc})") from None


def _check_urdf_masses(path: Path) -> None:
    """InputError("robot") naming the first link of the URDF whose ``<inertial><mass value>`` is
    not a finite number >= 0. Read from the file, before pinocchio: urdfdom drops an inertial whose
    mass it cannot parse (NaN), loading the link massless, and pinocchio merges a link fixed to its
    parent into one body, where a negative mass can hide in a positive sum."""
    try:
        root = ElementTree.parse(path).getroot()
    except (ElementTree.ParseError, OSError):
        return  # not XML: pinocchio's parser says why
    for link in root.iter("link"):
        for mass in link.iterfind("inertial/mass"):
            text = mass.get("value")
            try:
                value = float(text)
            except (TypeError, ValueError):
                value = math.nan
            if not (math.isfinite(value) and value >= 0):
                raise InputError("robot", f"link {link.get('name')!r} of {str(path)!r} has mass {text!r}: a mass "
                                          "must be a finite number >= 0 (kg); fix the link's <inertial><mass value=...>")


def _check_masses(model) -> None:
    """InputError("robot") for a body of ``model`` whose mass is not a finite number >= 0 (naming
    its joint and links), or a total mass that is not positive: the weight and the contacts'
    compliance are scaled by it."""
    import pinocchio as pin

    for i in range(1, model.njoints):
        mass = float(model.inertias[i].mass)
        if not (math.isfinite(mass) and mass >= 0):
            links = [f.name for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint == i]
            raise InputError("robot", f"the body of joint {model.names[i]!r} (links {links}) has mass {mass!r}: "
                                      "a mass must be a finite number >= 0 (kg)")
    total = sum(float(model.inertias[i].mass) for i in range(1, model.njoints))
    if not total > 0:
        raise InputError("robot", f"the robot's total mass is {total:g}: it must be positive; give its links "
                                  "their masses (a URDF's <inertial><mass value=...>)")


def _joint_ranges(model, nb: int, joints: tuple, spec_ranges) -> np.ndarray:
    """(joints, 2): each joint's (lo, hi), the model's (with ``from_model``) overridden by
    ``ranges.limits``; InputError("robot") for a model range whose lower limit exceeds its upper
    that is not overridden (the range spring would push every angle out of it)."""
    ranges = np.full((len(joints), 2), (-np.inf, np.inf))
    if spec_ranges.from_model:
        lo, hi = model.lowerPositionLimit[nb:], model.upperPositionLimit[nb:]
        for j, name in enumerate(joints):
            if not lo[j] <= hi[j] and name not in spec_ranges.limits:
                raise InputError("robot", f"joint {name!r} has lower limit {lo[j]:g} and upper limit {hi[j]:g} in "
                                          "the model (a URDF's <limit>): the lower must be at most the upper; "
                                          f"fix them, or give ranges.limits[{name!r}] = (lo, hi)")
        ranges = np.column_stack([np.where(lo < -1e300, -np.inf, lo), np.where(hi > 1e300, np.inf, hi)])
    for name, (lo, hi) in spec_ranges.limits.items():
        if name not in joints:
            raise InputError(f"ranges.limits[{name!r}]", f"no joint {name!r} after the base; joints: {list(joints)}")
        ranges[joints.index(name)] = (lo, hi)
    return ranges


def _has_free_flyer(model) -> bool:
    return model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer"


def _is_planar(model) -> bool:
    if model.njoints < 4:
        return False
    kinds = tuple(model.joints[i].shortname() for i in (1, 2, 3))
    chained = all(model.parents[i] == i - 1 for i in (1, 2, 3))
    return kinds == _PLANAR_KINDS and chained


def _rebuild(model, planar: bool):
    """A copy of ``model`` joint by joint: the free-flyer root as the planar base (with
    ``planar``), continuous joints as revolute ones, everything else as it is."""
    import pinocchio as pin

    out = pin.Model()
    out.name = model.name
    out.gravity = model.gravity
    new_id = {0: 0}
    for i in range(1, model.njoints):
        joint = model.joints[i]
        kind = joint.shortname()
        parent = new_id[model.parents[i]]
        placement = model.jointPlacements[i]
        iq, nq, iv, nv = joint.idx_q, joint.nq, joint.idx_v, joint.nv
        if kind == "JointModelFreeFlyer" and planar:
            jx = out.addJoint(parent, pin.JointModelPX(), placement, PLANAR_JOINTS[0])
            jz = out.addJoint(jx, pin.JointModelPZ(), pin.SE3.Identity(), PLANAR_JOINTS[1])
            jid = out.addJoint(jz, pin.JointModelRY(), pin.SE3.Identity(), PLANAR_JOINTS[2])
        elif kind in _UNBOUNDED:
            jid = out.addJoint(parent, getattr(pin, _UNBOUNDED[kind])(), placement, model.names[i])
        else:
            lo, hi = model.lowerPositionLimit[iq:iq + nq], model.upperPositionLimit[iq:iq + nq]
            jid = out.addJoint(parent, joint, placement, model.names[i], model.effortLimit[iv:iv + nv],
                               model.velocityLimit[iv:iv + nv], lo, hi)
        out.appendBodyToJoint(jid, model.inertias[i], pin.SE3.Identity())
        new_id[i] = jid
    old_frames = {}
    for k, frame in enumerate(model.frames):
        if k == 0:
            old_frames[0] = 0
            continue
        parent_frame = old_frames.get(frame.parentFrame, 0)
        f = pin.Frame(frame.name, new_id[frame.parentJoint], parent_frame, frame.placement, frame.type, frame.inertia)
        old_frames[k] = out.addFrame(f, False)
    return out


# A model's rotation entries within ROUND_OFF of 0 or +-1, and its translations', levers' and
# inertias' entries within ROUND_OFF of 0 relative to their largest, are set to those values
# (:func:`_clean_numbers`): a URDF's angles written to 12 digits leave HyQ's hip placements with
# entries of 5e-12 where 0 belongs, and CasADi drops a product by an exact 0 or 1 only, so they
# cost HyQ's sagittal model a fifth of its drift's instructions (8285 against 6567) and its every
# derivative. 1e-10 moves no result by more than that relative.
ROUND_OFF = 1e-10


def _snapped(values, rotation: bool = False) -> np.ndarray:
    """``values`` with their round-off removed: a rotation's entries within ROUND_OFF of 0 or
    +-1 set to them, other values' entries within ROUND_OFF of 0 relative to their largest set
    to 0; every other entry as it is."""
    out = np.array(values, dtype=float)
    scale = 1.0 if rotation else (float(np.abs(out).max()) if out.size else 0.0)
    for target in ((0.0, 1.0) if rotation else (0.0,)):
        near = np.abs(np.abs(out) - target) < ROUND_OFF * scale
        out[near] = np.sign(out[near]) * target if target else 0.0  # +0.0, not -0.0: one zero in every serialisation
    return out


def _clean_placement(placement):
    import pinocchio as pin

    return pin.SE3(_snapped(placement.rotation, rotation=True), _snapped(placement.translation))


def _clean_numbers(model):
    """``model`` (changed in place and returned) with its joint and frame placements and its
    inertias rounded by :data:`ROUND_OFF`: near-zero and near-unit rotation entries exact, and
    translation, lever and inertia entries negligible against their largest exactly zero."""
    import pinocchio as pin

    for i in range(model.njoints):
        model.jointPlacements[i] = _clean_placement(model.jointPlacements[i])
        Y = model.inertias[i]
        model.inertias[i] = pin.Inertia(Y.mass, _snapped(Y.lever), _snapped(Y.inertia))
    for frame in model.frames:
        frame.placement = _clean_placement(frame.placement)
    return model


def _locked_model(model, locked: dict, fixed_height: Optional[float]):
    """``model`` with the joints of ``locked`` frozen at their angles, and with ``fixed_height``
    the free-flyer root frozen at that height (upright)."""
    import pinocchio as pin

    ids, q_ref = [], pin.neutral(model)
    for name, angle in locked.items():
        if name in PLANAR_JOINTS:
            raise InputError(f"base.locked[{name!r}]", "is a base joint: the base is set by base.kind "
                                                        "('planar' or 'fixed'), not by locking")
        if not model.existJointName(name):
            raise InputError(f"base.locked[{name!r}]", f"no joint {name!r} in the model; its joints: {list(model.names)[1:]}")
        jid = model.getJointId(name)
        if model.joints[jid].nq != 1:
            raise InputError(f"base.locked[{name!r}]", "only one-angle joints can be locked at an angle")
        q_ref[model.joints[jid].idx_q] = angle
        ids.append(jid)
    if fixed_height is not None and _has_free_flyer(model):
        q_ref[2] = fixed_height
        ids.append(1)
    if not ids:
        return model
    return pin.buildReducedModel(model, sorted(ids), q_ref)


def _contact_frames(model, spec: LeggedSpec) -> tuple:
    """Each contact point's frame name, adding a frame to ``model`` for a non-zero offset."""
    import pinocchio as pin

    names = []
    for c in spec.contacts:
        if not model.existFrame(c.frame):
            raise InputError(f"contacts[{c.name!r}].frame", f"no frame {c.frame!r} in the model; "
                                                            f"its frames: {[f.name for f in model.frames][1:]}")
        if not any(c.offset) and (c.name == c.frame or not model.existFrame(c.name)):
            names.append(c.frame)
            continue
        if model.existFrame(c.name):
            raise InputError(f"contacts[{c.name!r}].name", "a frame of the model has this name already; rename the contact")
        base = model.frames[model.getFrameId(c.frame)]
        placement = base.placement * pin.SE3(np.eye(3), np.asarray(c.offset))
        model.addFrame(pin.Frame(c.name, base.parentJoint, model.getFrameId(c.frame), placement, pin.FrameType.OP_FRAME),
                       False)
        names.append(c.name)
    return tuple(names)


def _joint_numbers(field: str, value, joints: tuple, actuated: tuple) -> np.ndarray:
    """(m,) per actuated joint from a number or ``{joint: number}`` (every actuated joint named)."""
    if not isinstance(value, dict):
        return np.full(len(actuated), float(value))
    unknown = sorted(set(value) - set(joints))
    if unknown:
        raise InputError(field, f"names joints that are not actuated joints of the model: {unknown}")
    missing = [joints[j] for j in actuated if joints[j] not in value]
    if missing:
        raise InputError(field, f"gives no value for the actuated joints {missing}")
    return np.array([float(value[joints[j]]) for j in actuated])


def _mirror_permutation(pairs: tuple, joints: tuple) -> tuple:
    """The permutation of ``joints`` that swapping each pair (whole names, or name parts) gives;
    an error unless it is a bijection of the joints."""
    if not pairs:
        return tuple(range(len(joints)))
    image = []
    for name in joints:
        new = name
        for a, b in pairs:
            if name == a or name == b:
                new = b if name == a else a
                break
            if a in name:
                new = name.replace(a, b)
                break
            if b in name:
                new = name.replace(b, a)
                break
        if new not in joints:
            raise InputError("mirror", f"maps joint {name!r} to {new!r}, which is not a joint of the model "
                                       f"(joints: {list(joints)})")
        image.append(joints.index(new))
    if sorted(image) != list(range(len(joints))):
        twice = sorted({joints[j] for j in image if image.count(j) > 1})
        raise InputError("mirror", f"is not a bijection of the joints: {twice} are each the image of two joints")
    for a, b in pairs:
        if not any(a in n or b in n for n in joints):
            raise InputError("mirror", f"the pairing {(a, b)} matches no joint of the model")
    return tuple(image)


def resolve(spec: LeggedSpec) -> Robot:
    """The :class:`Robot` of ``spec``: load, rebuild, lock, add contact frames, check names."""
    raw = load_model(spec.robot, floating=True)
    _check_masses(raw)
    planar = spec.base.kind == "planar"
    has_ff = _has_free_flyer(raw)
    for name in spec.base.locked:  # before the rebuild: the base's own joints are not lockable
        if raw.existJointName(name) and raw.getJointId(name) == 1 and has_ff:
            raise InputError(f"base.locked[{name!r}]", "is the free-flyer root: the base is set by base.kind "
                                                        "('planar' or 'fixed'), not by locking")
    if planar and not has_ff and not _is_planar(raw):
        raise InputError("base.kind", "'planar' needs a model with a free-flyer root, or whose first three "
                                      f"joints are prismatic x, prismatic z and revolute y (as {PLANAR_JOINTS})")
    model = _rebuild(raw, planar)
    model = _clean_numbers(_locked_model(model, spec.base.locked, None if planar else spec.base.height))
    if model.nq != model.nv:
        kinds = sorted({model.joints[i].shortname() for i in range(1, model.njoints) if model.joints[i].nq != model.joints[i].nv})
        raise InputError("robot", f"joints {kinds} have nq != nv; the ring's state needs one position per velocity "
                                  "(lock them in base.locked, or use revolute and prismatic joints)")
    nb = 3 if planar else 0
    joints = tuple(model.names[i] for i in range(1, model.njoints))[nb:]
    if len(joints) != model.nv - nb:
        raise InputError("robot", "every non-base joint must have one degree of freedom")
    base_names = ("z", "pitch", "vx", "vz", "pitch_rate") if planar else ()
    clash = sorted(set(base_names) & (set(joints) | {f"{j}_rate" for j in joints}))
    if clash:
        raise InputError("robot", f"joint names collide with the base's state names: {clash} "
                                  "(rename those joints in the URDF)")
    act = spec.actuation
    actuated_names = joints if act.joints is None else act.joints
    for name in actuated_names:
        if name not in joints:
            raise InputError("actuation.joints", f"{name!r} is not a joint of the model after the base; joints: {list(joints)}")
    actuated = tuple(joints.index(n) for n in actuated_names)
    gains = _joint_numbers("actuation.gain", act.gain, joints, actuated)
    taus = _joint_numbers("actuation.tau", act.tau, joints, actuated)
    ranges = _joint_ranges(model, nb, joints, spec.ranges)
    for field, names in (("standing", spec.standing), ("cost.posture", spec.cost.posture)):
        for name in names:
            if name not in joints and not (name == "pitch" and planar):
                raise InputError(f"{field}[{name!r}]", f"no joint {name!r} after the base; joints: {list(joints)}")
    contact_frames = _contact_frames(model, spec)
    for field, frame in (("cost.height.frame", spec.cost.height.frame if spec.cost.height else None),
                         ("fall.frame", spec.fall.frame)):
        if frame is not None and not model.existFrame(frame) and frame not in [c.name for c in spec.contacts]:
            raise InputError(field, f"no frame {frame!r} in the model; its frames: {[f.name for f in model.frames][1:]}")
    positions = (("z", "pitch") if planar else ()) + joints
    velocities = (("vx", "vz", "pitch_rate") if planar else ()) + tuple(f"{j}_rate" for j in joints)
    activations = tuple(f"c_{joints[j]}" for j in actuated)
    mirror = _mirror_permutation(spec.mirror, joints)
    if spec.mirror:
        act_set = set(actuated)
        if {mirror[j] for j in act_set} != act_set:
            raise InputError("mirror", "maps an actuated joint to one that is not actuated")
        if not np.allclose(ranges[list(mirror)], ranges, equal_nan=True):
            bad = [joints[j] for j in range(len(joints)) if not np.allclose(ranges[mirror[j]], ranges[j])]
            raise InputError("mirror", f"pairs joints with different ranges: {bad}")
    return Robot(model=model, nb=nb, joint_names=joints, position_names=positions, velocity_names=velocities,
                 activation_names=activations, actuated=actuated, gains=gains, taus=taus, ranges=ranges,
                 contact_frames=contact_frames, mirror=mirror)
