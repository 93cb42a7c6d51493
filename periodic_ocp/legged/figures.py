"""The figures of a legged robot's result (:func:`save_legged_figures`), what ``periodic-ocp plot``
draws for a problem the builder made: the robot as a strip of frames and a GIF
(:func:`periodic_ocp.legged.drawing.draw_gait`), the contact points' heights and forces
(:func:`plot_feet`), the joints' angles and torques (:func:`plot_joints`), the feedback gains
in the controls' space (:func:`plot_gains`) and the convergence of every recipe stage
(:func:`periodic_ocp.plotting.plot_convergence`).

Every curve runs over one stride: two rings with a mirror closure (the second one mapped by P,
the legs swapped), else one. Lengths are metres, forces newtons and body weights, torques N m:
a pinocchio model's units.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from ..outputs import make_out_dir
from ..plotting import plot_convergence, save_figures
from ..problem.problem import Problem
from ..ring.controls import control_from_target
from .build import Legged
from .drawing import leg_of, legs, unfold
from .metrics import LOAD_FRACTION, kinematics

LEGGED_FIGURES = ("robot.png", "robot.gif", "feet.png", "joints.png", "gains.png", "convergence.png")
_JOINT_STYLES = ("-", "--", ":", "-.")


def legged_figure_names(prefix: str) -> list[str]:
    """The file names :func:`save_legged_figures` writes with ``prefix``."""
    return [f"{prefix}_{name}" for name in LEGGED_FIGURES]


def legged_of(problem: Problem) -> Optional[Legged]:
    """The :class:`~periodic_ocp.legged.build.Legged` that :func:`~periodic_ocp.legged.build.build` made
    ``problem`` from (its ``metrics``' ``legged``); None for a problem the builder did not make."""
    found = getattr(getattr(problem, "metrics", None), "legged", None)
    return found if isinstance(found, Legged) else None


def stride(legged: Legged, result) -> tuple[np.ndarray, np.ndarray]:
    """Times (K + 1,) and states (K + 1, n) of one stride of the result's ring, its first state
    repeated at the end: two rings with a mirror closure, else one."""
    cycles = 2 if legged.spec.mirror else 1
    X = unfold(legged, result.means, cycles + 1)[:cycles * result.N + 1]
    return np.arange(len(X)) * result.h, X


def _colour(legged: Legged) -> dict:
    return {name: leg.colour for name, leg in leg_of(legged.robot).items()}


def _mark_rings(ax, legged: Legged, result) -> None:
    """A dashed line where the second ring of a mirrored stride starts."""
    if legged.spec.mirror:
        ax.axvline(result.period, color="0.5", lw=0.8, ls="--")


def plot_feet(fig, legged: Legged, result, problem: Problem):
    """Four rows over one stride, one colour per leg: the contact points' heights above the
    ground (mm), the footfall diagram (a bar where a point carries at least
    :data:`LOAD_FRACTION` of the weight, its share of the stride beside it), the normal and the
    tangential forces (body weights, newtons on the right). Returns the axes."""
    t, X = stride(legged, result)
    feet, colour = legged.robot.contact_frames, _colour(legged)
    height = (kinematics(legged, X)["z"] - legged.spec.ground.height) * 1e3
    F = legged.contact_forces(X, problem) / legged.weight  # (K, nc, 2): tangential, normal
    loaded = F[:, :, 1] >= LOAD_FRACTION
    axes = fig.subplots(4, 1, sharex=True, gridspec_kw=dict(height_ratios=(3, 1.6, 3, 3)))
    for j, foot in enumerate(feet):
        c = colour.get(foot, "k")
        axes[0].plot(t, height[:, j], color=c, label=foot)
        axes[2].plot(t, F[:, j, 1], color=c)
        axes[3].plot(t, F[:, j, 0], color=c)
        on = loaded[:-1, j]
        axes[1].broken_barh([(t[k], result.h) for k in np.flatnonzero(on)], (j - 0.35, 0.7), color=c)
        axes[1].text(t[-1] * 1.01, j, f"{on.mean():.0%}", va="center", fontsize=7)
    axes[0].axhline(0.0, color="0.3", lw=0.8)
    axes[0].set_ylabel("height above\nthe ground (mm)")
    axes[0].legend(fontsize=7, ncol=len(feet), loc="upper right")
    axes[1].set_yticks(range(len(feet)), feet, fontsize=7)
    axes[1].set_ylim(len(feet) - 0.5, -0.5)
    axes[1].set_ylabel(f"loaded\n(>= {LOAD_FRACTION:.0%} weight)", fontsize=8)
    for ax, what in ((axes[2], "normal force\n(body weights)"), (axes[3], "tangential force, + forward\n(body weights)")):
        ax.set_ylabel(what)
        ax.axhline(0.0, color="0.3", lw=0.8)
        newtons = ax.secondary_yaxis("right", functions=(lambda w: w * legged.weight, lambda f: f / legged.weight))
        newtons.set_ylabel("N")
    for ax in axes:
        _mark_rings(ax, legged, result)
    axes[3].set_xlabel("time (s)" + (", dashed: the second ring, the legs mirrored" if legged.spec.mirror else ""))
    axes[3].set_xlim(0, t[-1])
    fig.suptitle(f"{legged.spec.name}: the contact points over one stride ({t[-1]:.3g} s); weight "
                 f"{legged.weight:.3g} N, peak normal force {F[:, :, 1].max():.2f} body weights on one point",
                 fontsize=10)
    return axes


def _joint_columns(legged: Legged) -> tuple[int, int]:
    """The state indices of the first joint angle and the first joint rate."""
    robot = legged.robot
    nj = len(robot.joint_names)
    return robot.npos - nj, robot.npos + robot.model.nv - nj


def _joint_style(legged: Legged) -> dict:
    """Per joint its (colour, line style): the leg's colour, a style per joint along the leg."""
    out = {}
    for leg in legs(legged.robot):
        for k, joint in enumerate(leg.joints):
            out[joint] = (leg.colour, _JOINT_STYLES[k % len(_JOINT_STYLES)])
    return out


def motor_torques(legged: Legged, X: np.ndarray) -> np.ndarray:
    """(K, m): each actuated joint's motor torque, gain times activation, for states X (K, n)."""
    robot = legged.robot
    return np.asarray(X)[:, robot.npos + robot.model.nv:] * np.asarray(robot.gains, dtype=float)


def plot_joints(fig, legged: Legged, result):
    """Two rows over one stride, by joint name (a colour per leg, a line style per joint along
    it): the joint angles (rad) and the motors' torques (N m, gain times activation; the range
    springs and damping act beside them). Returns the axes."""
    t, X = stride(legged, result)
    robot = legged.robot
    first, _ = _joint_columns(legged)
    style = _joint_style(legged)
    axes = fig.subplots(2, 1, sharex=True)
    for j, joint in enumerate(robot.joint_names):
        c, ls = style.get(joint, ("k", "-"))
        axes[0].plot(t, X[:, first + j], color=c, ls=ls, label=joint)
    tau = motor_torques(legged, X)
    for k, j in enumerate(robot.actuated):
        c, ls = style.get(robot.joint_names[j], ("k", "-"))
        axes[1].plot(t, tau[:, k], color=c, ls=ls, label=robot.joint_names[j])
    axes[0].set_ylabel("joint angle (rad)")
    axes[1].set_ylabel("motor torque (N m)\n= gain x activation")
    axes[1].axhline(0.0, color="0.3", lw=0.8)
    for ax in axes:
        _mark_rings(ax, legged, result)
        ax.legend(fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    axes[1].set_xlabel("time (s)" + (", dashed: the second ring, the legs mirrored" if legged.spec.mirror else ""))
    axes[1].set_xlim(0, t[-1])
    fig.suptitle(f"{legged.spec.name}: joints over one stride; largest torque {np.abs(tau).max():.3g} N m "
                 f"({np.abs(tau).max() / float(np.max(robot.gains)):.0%} of the gain)", fontsize=10)
    return axes


def control_gains(problem: Problem, result, source: str = "default") -> np.ndarray:
    """(N, m, n): per node the feedback law's control gain ``du / dx`` at the mean, the control
    ``B^+ ((E[x' | x] - x) / h - a(x))`` (:mod:`periodic_ocp.control.law`) differentiated by
    central differences (exact where a and B are linear in the state, as for the activations)."""
    K = result.gains_from(source)
    X, nxt, h = np.asarray(result.means), result.next_means, result.h
    N, n = X.shape
    eps = 1e-6 * np.maximum(1.0, np.abs(X).max(axis=0))
    D = np.eye(n) * eps  # row j: the step of state j
    states = X[:, None, :] + np.stack([D, -D])[:, None]  # (2, N, n, n): sign, node, state j, x
    targets = nxt[:, None, :] + np.stack([np.einsum("iab,jb->ija", K, s * D) for s in (1, -1)])
    U = control_from_target(problem, states.reshape(-1, n), targets.reshape(-1, n), h).reshape(2, N, n, -1)
    return np.transpose((U[0] - U[1]) / (2 * eps[None, :, None]), (0, 2, 1))


def gain_groups(legged: Legged) -> list[tuple[str, np.ndarray]]:
    """The state's columns in groups for the gains' map: the base's positions and velocities,
    then per leg its joint angles, rates and activations (``(label, indices)``, empty ones out)."""
    robot = legged.robot
    first, rate = _joint_columns(legged)
    act = robot.npos + robot.model.nv
    joints = list(robot.joint_names)
    groups = [("base pose", np.arange(first)), ("base velocity", np.arange(robot.npos, rate))]
    for leg in legs(legged.robot):
        j = np.array([joints.index(name) for name in leg.joints], dtype=int)
        a = np.array([act + k for k, i in enumerate(robot.actuated) if joints[i] in leg.joints], dtype=int)
        groups += [(f"{leg.name} angles", first + j), (f"{leg.name} rates", rate + j), (f"{leg.name} activations", a)]
    return [(label, idx) for label, idx in groups if idx.size]


def plot_gains(fig, legged: Legged, result, problem: Problem):
    """The feedback law's gains in the motors' torque (:func:`control_gains` times each motor's
    gain): left, a map with one row per actuated joint and one column per state group
    (:func:`gain_groups`), each cell the block's Frobenius norm, root mean square over the
    ring's nodes; right, each joint's own stiffness ``-d tau / d angle`` and damping ``-d tau /
    d rate`` over the ring. Returns the axes."""
    axes = fig.subplots(1, 3, gridspec_kw=dict(width_ratios=(1.7, 1, 1)))
    if result.gains is None:
        for ax in axes:
            ax.text(0.5, 0.5, f"no gains: status {result.status.value}", ha="center", transform=ax.transAxes)
        return axes
    robot = legged.robot
    L = control_gains(problem, result) * np.asarray(robot.gains, dtype=float)[None, :, None]  # N m per unit
    groups = gain_groups(legged)
    M = np.array([[np.sqrt(np.mean(np.sum(L[:, k][:, idx] ** 2, axis=1))) for _, idx in groups]
                  for k in range(L.shape[1])])
    ax = axes[0]
    image = ax.imshow(np.log10(np.maximum(M, 1e-12)), cmap="viridis", aspect="auto")
    names = [robot.joint_names[j] for j in robot.actuated]
    ax.set_yticks(range(len(names)), names, fontsize=8)
    ax.set_xticks(range(len(groups)), [label for label, _ in groups], rotation=60, ha="right", fontsize=7)
    for (r, c), v in np.ndenumerate(M):  # dark text on the map's bright end, light on its dark end
        ax.text(c, r, f"{v:.2g}", ha="center", va="center", fontsize=6,
                color="k" if image.norm(np.log10(max(v, 1e-12))) > 0.6 else "w")
    fig.colorbar(image, ax=ax, shrink=0.8).set_label("log10 of N m per unit of the state\n(rad, m, rad/s, m/s, "
                                                      "activation)", fontsize=7)
    ax.set_title(f"|gain| of each motor on each state group\n(RMS over the ring, {result.gain_source()} gains)",
                 fontsize=9)
    first, rate = _joint_columns(legged)
    t = np.arange(result.N) * result.h
    style = _joint_style(legged)
    for k, j in enumerate(robot.actuated):
        c, ls = style.get(robot.joint_names[j], ("k", "-"))
        axes[1].plot(t, -L[:, k, first + j], color=c, ls=ls, label=robot.joint_names[j])
        axes[2].plot(t, -L[:, k, rate + j], color=c, ls=ls)
    for ax, what in ((axes[1], "stiffness -d tau / d angle (N m/rad)"), (axes[2], "damping -d tau / d rate (N m s/rad)")):
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_xlabel("time in the ring (s)")
        ax.set_ylabel(what)
        ax.set_title("each motor on its own joint", fontsize=9)
    axes[1].legend(fontsize=6, ncol=2)
    return axes


def save_legged_figures(legged: Legged, result, problem: Problem, out_dir, prefix: Optional[str] = None,
                        gif: bool = True) -> list[Path]:
    """Write :func:`legged_figure_names` (the GIF only with ``gif``) in ``out_dir``, created with
    its parents if missing (files replaced whole, as :func:`periodic_ocp.plotting.save_figures`
    does); ``problem`` is the result's, at its runtime parameters. Returns the paths."""
    names = legged_figure_names(prefix or result.problem_name)
    out_dir = make_out_dir(out_dir, "out_dir", names)
    drawn = legged.draw(result.means, png=out_dir / names[0], gif=out_dir / names[1] if gif else None,
                        problem=problem, period=result.period, force_scale=legged.weight / legged.leg_length)
    return [Path(p) for p in drawn] + save_figures(out_dir, [
        (names[2], (9, 9), lambda fig: plot_feet(fig, legged, result, problem)),
        (names[3], (10, 6.5), lambda fig: plot_joints(fig, legged, result)),
        (names[4], (15, 5.5), lambda fig: plot_gains(fig, legged, result, problem)),
        (names[5], (9, 4.5), lambda fig: plot_convergence(result, ax=fig.add_subplot())),
    ])
