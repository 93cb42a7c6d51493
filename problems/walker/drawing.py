"""Drawing a walker gait (Fig. 3): the stick figure's points and the frames as PNG and GIF."""

from __future__ import annotations

import numpy as np

from ...problem.problem import Problem
from . import model as wm
from .metrics import body_weight, unfold
from .problem import CONTACT_FRAMES, contact_forces


def stick_points(X: np.ndarray, period: float) -> dict:
    """World (x, z) of the walker's joints and contact points for each node of X (K, 23), with
    the horizontal position integrated from v_x (``x_0 = 0``). Returns arrays (K, 2) keyed by
    ``hip``, ``trunk_tip``, ``{left,right}_{knee,ankle,heel,toe}``."""
    import pinocchio as pin  # an optional extra (periodic_ocp[walker]), as in .model

    X = np.asarray(X, dtype=float)
    model = wm.build_model()
    data = model.createData()
    h = period / (X.shape[0] if X.shape[0] else 1)
    x_base = np.concatenate([[0.0], np.cumsum(X[:-1, 8]) * h])
    names = {"hip": ("joint", "left_hip"), "trunk_tip": ("frame", "trunk_tip")}
    for leg in wm.LEGS:
        names[f"{leg}_knee"] = ("joint", f"{leg}_knee")
        names[f"{leg}_ankle"] = ("joint", f"{leg}_ankle")
        names[f"{leg}_heel"] = ("frame", f"{leg}_heel")
        names[f"{leg}_toe"] = ("frame", f"{leg}_toe")
    pts = {k: np.zeros((X.shape[0], 2)) for k in names}
    for i, x in enumerate(X):
        q = np.concatenate([[x_base[i]], x[:8]])
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        for key, (kind, name) in names.items():
            if kind == "joint":
                p = data.oMi[model.getJointId(name)].translation
            else:
                p = data.oMf[model.getFrameId(name)].translation
            pts[key][i] = p[[0, 2]]
    return pts


def draw_gait(X: np.ndarray, period: float, png=None, gif=None, frames: int = 8, steps: int = 2,
              problem: Problem = None, force_scale: float = None):
    """Fig. 3: stick-figure frames of the unfolded gait as a PNG strip and an animated GIF.

    X: (N, 23) one step of the mirror ring. With ``problem`` the contact forces of its contact
    model are drawn as arrows at the contact points (green; length ``force / force_scale``,
    default: the body weight per unit length). Returns the paths written."""
    import matplotlib  # lazy: importing matplotlib costs start-up time that metrics users need not pay
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib import animation

    Xs = unfold(X, steps)
    pts = stick_points(Xs, period * steps)
    K = Xs.shape[0]
    forces = None
    if problem is not None:
        forces = contact_forces(problem, Xs)  # (K, 4, 2)
        if force_scale is None:
            force_scale = body_weight()

    def draw(ax, k, alpha=1.0):
        for leg, color in (("left", "tab:blue"), ("right", "tab:red")):
            chain = [pts["hip"][k], pts[f"{leg}_knee"][k], pts[f"{leg}_ankle"][k]]
            xs, zs = zip(*chain)
            ax.plot(xs, zs, "-", color=color, lw=2, alpha=alpha)
            foot = np.array([pts[f"{leg}_heel"][k], pts[f"{leg}_toe"][k]])
            ax.plot(foot[:, 0], foot[:, 1], "-", color=color, lw=3, alpha=alpha)
            ax.plot([pts[f"{leg}_ankle"][k][0], foot[0, 0]], [pts[f"{leg}_ankle"][k][1], foot[0, 1]], "-",
                    color=color, lw=1, alpha=alpha)
        trunk = np.array([pts["hip"][k], pts["trunk_tip"][k]])
        ax.plot(trunk[:, 0], trunk[:, 1], "k-", lw=3, alpha=alpha)
        if forces is not None:
            for j, frame in enumerate(CONTACT_FRAMES):
                f = forces[k, j] / force_scale
                if np.hypot(*f) > 0.02:
                    p = pts[frame][k]
                    ax.annotate("", xy=(p[0] + f[0], p[1] + f[1]), xytext=(p[0], p[1]),
                                arrowprops=dict(arrowstyle="->", color="tab:green", lw=1.2, alpha=alpha))

    written = []
    x_lo = min(p[:, 0].min() for p in pts.values()) - 1
    x_hi = max(p[:, 0].max() for p in pts.values()) + 1
    if png is not None:
        fig, ax = plt.subplots(figsize=(12, 3.5))
        for j, k in enumerate(np.linspace(0, K - 1, frames).astype(int)):
            draw(ax, k, alpha=0.35 + 0.65 * j / max(frames - 1, 1))
        ax.axhline(0, color="0.3", lw=1)
        ax.set_xlim(x_lo, x_hi)
        ax.set_aspect("equal")
        ax.set_title(f"walker gait: {frames} frames over {steps} steps (blue left, red right"
                     + (", green: contact forces, body weight = 1)" if forces is not None else ")"))
        fig.tight_layout()
        fig.savefig(png, dpi=100)
        plt.close(fig)
        written.append(str(png))
    if gif is not None:
        fig, ax = plt.subplots(figsize=(6, 4))

        def update(k):
            ax.clear()
            draw(ax, k)
            ax.axhline(0, color="0.3", lw=1)
            cx = pts["hip"][k][0]
            ax.set_xlim(cx - 4, cx + 4)
            ax.set_ylim(-0.5, 7)
            ax.set_aspect("equal")
            ax.set_title(f"t = {k * period / X.shape[0]:.3f}")
        anim = animation.FuncAnimation(fig, update, frames=range(0, K, 2))
        anim.save(gif, writer=animation.PillowWriter(fps=20))
        plt.close(fig)
        written.append(str(gif))
    return written
