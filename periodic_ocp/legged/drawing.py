"""Drawing a legged gait from the model alone: the stick figure's points (:func:`stick_points`)
and the unfolded cycles as a PNG strip and an animated GIF (:func:`draw_gait`).

The figure is the side view (x, z) of the kinematic tree: a segment from every joint's parent to
the joint, from a joint to each contact point and the fall frame it carries, contact points as
dots, one colour per chain below the base.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from ..errors import InputError
from ..outputs import check_out_path, write_atomically
from ..problem.problem import Problem

# forces below this share of the weight draw no arrow: a smoothed contact always carries a trace
# of force, and a forest of stubs hides the figure
_TINY_FORCE = 0.02
_GIF_FRAMES = 120
_CHAIN_COLOURS = ("tab:blue", "tab:red", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive",
                  "tab:cyan", "tab:gray")  # no green: the forces are green


def _states(legged, X) -> np.ndarray:
    X = np.atleast_2d(np.asarray(X, dtype=float))
    n = len(legged.robot.state_names)
    if X.ndim != 2 or X.shape[1] != n or X.shape[0] == 0:
        raise InputError("X", f"must be states (K, {n}) with K >= 1, got shape {np.shape(X)}")
    return X


def unfold(legged, X: np.ndarray, cycles: int = 2) -> np.ndarray:
    """The ring X (N, n) unfolded into ``cycles`` rings (cycles N, n): with a mirror closure each
    next ring is the previous one mapped by P (one step of a symmetric gait becomes the next,
    legs swapped); with the identity closure the ring repeats."""
    X = _states(legged, X)
    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
        raise InputError("cycles", f"must be an integer >= 1, got {cycles!r}")
    P = legged.robot.mirror_matrix() if legged.spec.mirror else np.eye(X.shape[1])
    out = [X]
    while len(out) < cycles:
        out.append(out[-1] @ P.T)
    return np.vstack(out)


def _base_key(robot):
    """How to find the base origin: ('joint', id) for a planar base (its pitch joint); for a fixed
    base the frame the locked root left on the universe (its body's, else any), else the world
    origin (a model fixed to the world)."""
    import pinocchio as pin

    if robot.nb:
        return "joint", robot.nb
    on_world = [k for k, f in enumerate(robot.model.frames) if k and f.parentJoint == 0]
    body = [k for k in on_world if robot.model.frames[k].type == pin.FrameType.BODY]
    return ("frame", (body or on_world)[0]) if on_world else ("joint", 0)


def stick_points(legged, X: np.ndarray, period: float) -> dict:
    """World (x, z) of the figure's points for each state of X (K, n) spanning ``period``: arrays
    (K, 2) keyed by ``"base"`` (the base origin), every joint after the base (its name), every
    contact frame and the fall frame. A planar base moves forward by its integrated speed vx
    (``x_0 = 0``, ``x_k = h (vx_0 + ... + vx_{k-1})``, h = period / K, as the walker's drawing);
    a fixed base stays where the model holds it."""
    import pinocchio as pin  # optional, as in .robot

    X = _states(legged, X)
    robot = legged.robot
    model, npos = robot.model, robot.npos
    data = model.createData()
    K = X.shape[0]
    x_base = np.concatenate([[0.0], np.cumsum(X[:-1, npos]) * (float(period) / K)]) if robot.nb else np.zeros(K)
    keys = {"base": _base_key(robot), **{name: ("joint", model.getJointId(name)) for name in robot.joint_names}}
    for name in robot.contact_frames + (legged.fall_frame,):
        keys.setdefault(name, ("frame", model.getFrameId(name)))
    pts = {k: np.zeros((K, 2)) for k in keys}
    for i in range(K):
        pin.forwardKinematics(model, data, robot.configuration(X[i, :npos], x_base[i]))
        pin.updateFramePlacements(model, data)
        for key, (kind, idx) in keys.items():
            pts[key][i] = (data.oMi[idx] if kind == "joint" else data.oMf[idx]).translation[[0, 2]]
    return pts


class Leg(NamedTuple):
    """A chain of the kinematic tree below the base: ``name`` (what its joints and contact points'
    names share, ``"FL"`` for FL_HFE, FL_KFE and FL_FOOT; else its first joint's name), its
    ``colour`` in every figure, its first joint ``root``, its ``joints`` and its ``contacts``."""

    name: str
    colour: str
    root: str
    joints: tuple
    contacts: tuple

    @property
    def label(self) -> str:
        """The legend's name: the leg and the contact points it carries."""
        return f"{self.name} leg ({', '.join(self.contacts)})" if self.contacts else self.name


def _shared_name(names) -> str:
    """What the names share at their start, without a trailing separator ("" when nothing)."""
    prefix = os.path.commonprefix(list(names))
    return prefix.rstrip("_-. ") if len(names) > 1 else ""


def legs(robot) -> list:
    """The chains below the base of a :class:`~periodic_ocp.legged.robot.Robot` (:class:`Leg`),
    in the order of their first joints, each with its colour (one per chain, no green: the
    forces are green)."""
    model, nb = robot.model, robot.nb

    def root(j):
        while model.parents[j] > nb:
            j = model.parents[j]
        return j

    chains = {}
    for name in robot.joint_names:
        chains.setdefault(root(model.getJointId(name)), ([], []))[0].append(name)
    for name in robot.contact_frames:
        j = model.frames[model.getFrameId(name)].parentJoint
        if j > nb:
            chains.setdefault(root(j), ([], []))[1].append(name)
    out = []
    for k, (j, (joints, contacts)) in enumerate(sorted(chains.items())):
        out.append(Leg(_shared_name(joints + contacts) or model.names[j], _CHAIN_COLOURS[k % len(_CHAIN_COLOURS)],
                       model.names[j], tuple(joints), tuple(contacts)))
    return out


def leg_of(robot) -> dict:
    """Every joint's and contact point's :class:`Leg` (those on the base itself have none)."""
    return {name: leg for leg in legs(robot) for name in leg.joints + leg.contacts}


def _segments(legged):
    """The figure's lines (from, to, colour, width) and the legs (:func:`legs`) for a legend."""
    robot = legged.robot
    model, nb = robot.model, robot.nb
    chains = legs(robot)
    colour_of = {name: leg.colour for name, leg in leg_of(robot).items()}

    def start(j):
        return "base" if j <= nb else model.names[j]

    ids = [model.getJointId(name) for name in robot.joint_names]
    lines, feet = [(start(model.parents[j]), model.names[j], colour_of[model.names[j]], 2.0) for j in ids], {}
    for name in dict.fromkeys(robot.contact_frames + (legged.fall_frame,)):
        j = model.frames[model.getFrameId(name)].parentJoint
        colour = "k" if j <= nb else colour_of[model.names[j]]
        lines.append((start(j), name, colour, 3.0 if j <= nb else 1.0))
        if name in robot.contact_frames:
            feet.setdefault(j, []).append((name, colour))
    for sole in feet.values():  # a sole: the contact points one joint carries, in a row
        lines.extend((a, b, colour, 3.0) for (a, colour), (b, _) in zip(sole, sole[1:]))
    return lines, chains


def draw_gait(legged, X: np.ndarray, png=None, gif=None, frames: int = 8, cycles: int = 2,
              problem: Optional[Problem] = None, force_scale: Optional[float] = None,
              period: Optional[float] = None) -> list:
    """The ring X (N, n) unfolded into ``cycles`` rings (:func:`unfold`) as a PNG strip of
    ``frames`` snapshots and an animated GIF (one frame per node, at most about 120). ``period``:
    the ring's (default the problem's), for the clock and the base's forward travel.

    With ``problem`` the contact forces at its runtime parameters are drawn as green arrows,
    length ``force / force_scale`` (default: the weight per quarter leg length, which for the
    paper's walker, legs 4, is its own drawing's weight per unit length); forces under 2 % of the
    weight draw none. Returns the paths written."""
    png, gif = (None if path is None else check_out_path(os.fspath(path), field)
                for field, path in (("png", png), ("gif", gif)))
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise InputError("frames", f"must be an integer >= 1, got {frames!r}")
    if force_scale is None:
        force_scale = legged.weight * 4.0 / legged.leg_length
    if not isinstance(force_scale, (int, float, np.floating)) or not force_scale > 0:
        raise InputError("force_scale", f"must be a positive number, got {force_scale!r}")
    Xs = unfold(legged, X, cycles)
    if png is None and gif is None:
        return []
    scene = _Scene(legged, Xs, cycles, problem, force_scale, legged.problem.period if period is None else period)
    import matplotlib  # lazy: matplotlib's start-up is not for those who only solve
    matplotlib.use("Agg", force=False)
    written = []
    if png is not None:
        written.append(_strip(scene, png, frames, cycles))
    if gif is not None:
        written.append(_movie(scene, gif))
    return written


class _Scene:
    """A drawing's content: the stick figure's points over the unfolded nodes, its segments and
    chains, the contact forces, and the view's extent."""

    def __init__(self, legged, Xs: np.ndarray, cycles: int, problem: Optional[Problem], force_scale: float,
                 period: float):
        self.legged, self.force_scale = legged, force_scale
        self.K = Xs.shape[0]
        self.period = float(period) * cycles
        self.pts = stick_points(legged, Xs, self.period)
        self.lines, self.chains = _segments(legged)
        self.forces = None if problem is None else legged.contact_forces(Xs, problem)  # (K, ncontacts, 2)
        self.ground, self.feet = legged.spec.ground.height, legged.robot.contact_frames
        self.allx = np.stack([p[:, 0] for p in self.pts.values()], axis=1)  # (K, points)
        allz = np.stack([p[:, 1] for p in self.pts.values()], axis=1)
        self.size = max(float(np.ptp(self.allx, axis=1).max()), float(np.ptp(allz, axis=1).max()), 1e-9)
        self.margin = 0.25 * self.size
        # the ground in view unless it is far below (a fixed base hung high)
        self.z_lo = (min(allz.min(), self.ground) if self.ground > allz.min() - self.size else allz.min()) - self.margin
        self.z_hi = max(allz.max(), self.ground) + self.margin

    def artists(self, ax, alpha: float = 1.0):
        """The figure's artists on ``ax``, and ``pose(k, dx)`` that moves them to node k: a GIF
        updates the same artists, as redrawing the axes from scratch costs most of a frame."""
        segs = [(a, b, ax.plot([], [], "-", color=c, lw=lw, alpha=alpha)[0]) for a, b, c, lw in self.lines]
        dots = ax.plot([], [], "o", color="k", ms=3, alpha=alpha)[0]
        z = np.zeros(len(self.feet))
        arrows = None if self.forces is None else ax.quiver(
            z, z, z, z, angles="xy", scale_units="xy", scale=1.0, color="tab:green", alpha=alpha, width=0.005,
            headwidth=4, minlength=0.0)

        def pose(k, dx=0.0):
            p = {key: v[k] + (dx, 0.0) for key, v in self.pts.items()}
            for a, b, line in segs:
                line.set_data([p[a][0], p[b][0]], [p[a][1], p[b][1]])
            at = np.array([p[c] for c in self.feet])
            dots.set_data(at[:, 0], at[:, 1])
            if arrows is not None:
                f = self.forces[k] / self.force_scale
                f[np.hypot(*self.forces[k].T) < _TINY_FORCE * self.legged.weight] = 0.0
                arrows.set_offsets(at)
                arrows.set_UVC(f[:, 0], f[:, 1])
        return pose

    def frame(self, ax, title: str):
        """The ground (a line, hatched below), the vertical extent, the axes' labels in metres and
        the title on ``ax``; the title's artist."""
        ax.axhline(self.ground, color="0.3", lw=1)
        ax.axhspan(self.z_lo - self.size, self.ground, facecolor="0.92", lw=0)
        ax.set_ylim(self.z_lo, self.z_hi)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m), forward", fontsize=8)
        ax.set_ylabel("z (m), up", fontsize=8)
        ax.tick_params(labelsize=7)
        return ax.set_title(title, fontsize=9)

    def legend_handles(self) -> list:
        """The legend's entries: the legs by name with the contact points they carry, the base,
        and the forces' scale."""
        from matplotlib.lines import Line2D
        handles = [Line2D([], [], color=leg.colour, lw=2, label=leg.label) for leg in self.chains]
        if any(colour == "k" and np.abs(self.pts[a] - self.pts[b]).max() > 1e-9 * self.size
               for a, b, colour, _ in self.lines):  # a segment of the base's own that shows
            handles.append(Line2D([], [], color="k", lw=3, label="base"))
        if self.forces is not None:
            per_weight = self.legged.weight / self.force_scale
            handles.append(Line2D([], [], color="tab:green", lw=1.2,
                                  label=f"contact force\n(arrow {per_weight:.3g} m = 1 body weight)"))
        return handles


_STRIP_COLUMNS = 4  # snapshots per row of the strip


def _strip(scene: _Scene, png: Path, frames: int, cycles: int) -> Path:
    """The PNG strip: ``frames`` snapshots in rows of four, each on its own axes in world metres
    around the base (one axes would pile the snapshots of a body longer than its stride on each
    other), the same height scale throughout; its path."""
    import matplotlib.pyplot as plt
    base, h = scene.pts["base"][:, 0], scene.period / scene.K
    reach = float(np.abs(scene.allx - base[:, None]).max()) + scene.margin
    cols = min(frames, _STRIP_COLUMNS)
    rows = -(-frames // cols)
    panel = 2.4  # inches of a panel's height; its width keeps the aspect equal
    width = panel * 2 * reach / (scene.z_hi - scene.z_lo)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * (width + 0.5) + 2.6, rows * (panel + 0.7) + 0.5),
                             squeeze=False)
    try:
        for j, ax in enumerate(axes.flat):
            if j >= frames:
                ax.set_axis_off()
                continue
            k = int(np.linspace(0, scene.K - 1, frames).astype(int)[j])
            scene.artists(ax)(k)
            scene.frame(ax, f"t = {k * h:.3f} s")
            ax.set_xlim(base[k] - reach, base[k] + reach)
        rings = f"{cycles} ring{'s' * (cycles != 1)}" + (", mirrored: the legs swap each ring"
                                                         if scene.legged.spec.mirror else "")
        fig.suptitle(f"{scene.legged.spec.name}: {frames} frames over {rings} (side view)", fontsize=10)
        fig.legend(handles=scene.legend_handles(), loc="center right", fontsize=8, frameon=False)
        fig.tight_layout(rect=(0, 0, 1 - 2.4 / fig.get_figwidth(), 1))
        return str(write_atomically(png, lambda tmp: fig.savefig(tmp, dpi=100, format="png"), "png"))
    finally:
        plt.close(fig)


def _movie(scene: _Scene, gif: Path) -> Path:
    """The animated GIF, one frame per node (at most about :data:`_GIF_FRAMES`); its path."""
    import matplotlib.pyplot as plt
    from matplotlib import animation
    name, K = scene.legged.spec.name, scene.K
    base, h = scene.pts["base"][:, 0], scene.period / K
    reach = float(np.abs(scene.allx - base[:, None]).max()) + scene.margin
    stride = -(-K // _GIF_FRAMES)  # ceil
    fig, ax = plt.subplots(figsize=(7.5, 4))

    def movie(tmp):
        pose, title = scene.artists(ax), scene.frame(ax, f"{name}: t = 0.000 s")
        ax.legend(handles=scene.legend_handles(), loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7,
                  frameon=False)
        ax.set_xlim(base[0] - reach, base[0] + reach)
        fig.tight_layout()  # once: a layout per frame would make the axes jitter
        # the writer by hand, not FuncAnimation: that draws every frame twice
        writer = animation.PillowWriter(fps=max(1.0, min(50.0, 1.0 / (stride * h))))  # real time if it can
        with writer.saving(fig, tmp, dpi=100):
            for k in range(0, K, stride):
                pose(k)
                ax.set_xlim(base[k] - reach, base[k] + reach)
                title.set_text(f"{name}: t = {k * h:.3f} s")
                writer.grab_frame()
    try:
        return str(write_atomically(gif, movie, "gif", suffix=".gif"))  # Pillow picks GIF by the suffix
    finally:
        plt.close(fig)
