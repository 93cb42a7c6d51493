"""Figures (matplotlib, Agg-safe). Every function draws into a given or new Axes and returns it;
:func:`save_result_figures` writes the standard set of PNG files for a result.

matplotlib is imported inside the functions: its import takes about a second, and the CLI and
the solver load this module's callers without drawing anything.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from .outputs import make_out_dir, write_atomically
from .problem.winding import turns_vector, wrap, wrap_state


def _axes(ax):
    if ax is None:
        import matplotlib.pyplot as plt
        _, ax = plt.subplots(figsize=(5, 4))
    return ax


def covariance_ellipse(mean, cov, nsig: float = 2.0, points: int = 60) -> np.ndarray:
    """Points (points, 2) of the ``nsig``-sigma ellipse of a 2-D Gaussian."""
    w, V = np.linalg.eigh(np.asarray(cov)[:2, :2])
    t = np.linspace(0, 2 * np.pi, points)
    circle = np.stack([np.cos(t), np.sin(t)])
    return (np.asarray(mean)[:2, None] + V @ (nsig * np.sqrt(np.maximum(w, 0))[:, None] * circle)).T


def plot_cycle(result, ax=None, dims=(0, 1), ellipses: int = 12, marginal_cov=None, label="ring means"):
    """The limit cycle in the plane of two state components, with covariance ellipses.

    ``marginal_cov`` (N, n, n) overrides the result's covariance for the ellipses (for example
    the phase-completed selection covariance); by default the part of each S_i orthogonal to the
    cycle's tangent is drawn, since the tangent variance is the (unbounded) phase mode.
    """
    ax = _axes(ax)
    i, j = dims
    turns = _turns(result)
    closed = np.vstack([result.means, result.means[:1] @ np.asarray(result.closure_P).T + np.asarray(result.closure_c)])
    path = wrapped_path(closed, turns)
    ax.plot(path[:, i], path[:, j], "r-", lw=2, label=label)
    X = wrap_state(result.means, turns)
    if result.cov is not None and ellipses:
        covs = marginal_cov if marginal_cov is not None else _normal_covariances(result)
        for k in np.linspace(0, result.N, ellipses, endpoint=False).astype(int):
            sub = covs[k][np.ix_([i, j], [i, j])]
            e = covariance_ellipse(X[k, [i, j]], sub)
            ax.plot(e[:, 0], e[:, 1], "k-", lw=0.6, alpha=0.7)
    for d, set_lim in ((i, ax.set_xlim), (j, ax.set_ylim)):
        if turns[d] > 0:
            set_lim(0.0, turns[d])
    names = result.state_names
    ax.set_xlabel(names[i])
    ax.set_ylabel(names[j])
    ax.set_title(f"{_plain(result.problem_name)}: limit cycle (N={result.N}, T={result.period:g})\n"
                 "black: 2-sigma posterior spread across the cycle", fontsize=10)
    return ax


def _plain(text: str) -> str:
    """``text`` shown as it is in a figure: a ``$`` would start matplotlib's mathtext."""
    return str(text).replace("$", r"\$")


def _turns(result) -> np.ndarray:
    """The result's winding turns (n,), 0 where a coordinate does not wind."""
    return turns_vector(result.winding, result.state_names)


def wrapped_path(X: np.ndarray, turns: np.ndarray) -> np.ndarray:
    """A path of states X (K, n) for plotting, each winding coordinate in ``[0, turn)``, with a
    row of NaN wherever it crosses the seam (so the line breaks instead of jumping back)."""
    X = np.asarray(X, dtype=float)
    if not np.any(turns):
        return X
    W = wrap_state(X, turns)
    jumps = np.any(np.abs(np.diff(W, axis=0)) > 0.5 * np.where(turns > 0, turns, np.inf), axis=1)
    return np.insert(W, np.flatnonzero(jumps) + 1, np.nan, axis=0)


def _normal_covariances(result) -> np.ndarray:
    """S_i with the tangent (phase) component removed: (I - t t^T) S_i (I - t t^T)."""
    X = result.means
    chord = wrap(np.roll(X, -1, axis=0) - np.roll(X, 1, axis=0), _turns(result))  # across a winding seam
    t = chord / np.maximum(np.linalg.norm(chord, axis=1, keepdims=True), 1e-300)
    Pi = np.eye(result.n)[None] - np.einsum("ni,nj->nij", t, t)
    return np.einsum("nij,njk,nlk->nil", Pi, result.cov, Pi)


def control_names(problem, x=None) -> tuple:
    """A name per control: the state it drives where its column of B(x) (at ``x``, default the
    zero state) has one nonzero entry (a legged robot's ``c_FL_HFE``: the control is that
    activation's input), else ``u<k>``."""
    B = problem.eval_noise(np.zeros((1, problem.n)) if x is None else np.atleast_2d(x))[0]
    names = []
    for k in range(B.shape[1]):
        rows = np.flatnonzero(B[:, k])
        name = problem.state_names[rows[0]] if len(rows) == 1 else f"u{k}"
        names.append(name if name not in names else f"u{k}")
    return tuple(names)


def plot_controls(result, ax=None, names=None):
    """Feed-forward controls against phase, labelled by ``names`` (:func:`control_names`;
    default ``u0``, ``u1``, ...)."""
    ax = _axes(ax)
    names = [f"u{k}" for k in range(result.m)] if names is None else list(names)
    phase = np.arange(result.N) / result.N
    for k in range(result.m):
        ax.plot(phase, result.controls[:, k], label=_plain(names[k]))
    ax.set_xlabel("phase (fraction of the period)")
    ax.set_ylabel("feed-forward control" + ("" if names[0] == "u0" else " (legend: the state it drives)"))
    ax.legend(fontsize=7, ncol=2 if result.m > 4 else 1)
    return ax


def plot_gains(result, ax=None, source: str = "both"):
    """Entries of the feedback gains ``K_i - I`` against phase: ``source`` "both" (ring and chain),
    "all" (and riccati), or one of "ring", "chain", "riccati"."""
    ax = _axes(ax)
    if result.gains_ring is None:
        ax.text(0.5, 0.5, f"no gains: status {result.status.value}", ha="center", transform=ax.transAxes)
        return ax
    phase = np.arange(result.N) / result.N
    eye = np.eye(result.n)
    for name, K, style in (("ring", result.gains_ring, "-"), ("chain", result.gains_chain, "--"),
                           ("riccati", result.gains_riccati, ":")):
        if K is None or not (source == name or source == "all" or (source == "both" and name != "riccati")):
            continue
        for a in range(result.n):
            for b in range(result.n):
                ax.plot(phase, (K - eye)[:, a, b] / result.h, style, lw=1,
                        label=f"{name} ({a},{b})" if result.n <= 3 else None)
    ax.set_xlabel("phase")
    ax.set_ylabel("(K_i - I) / h")
    ax.set_title("feedback gains: ring (solid), chain (dashed)" + (", riccati (dotted)" if source == "all" else ""))
    if result.n <= 3:
        ax.legend(fontsize=6, ncol=2)
    return ax


# what a history's columns measure, by the solver that wrote them: (key, label, style)
_TRACES = {"newton": (("grad_inf", "max |gradient| (Newton)", "-", "tab:blue"),
                      ("step_inf", "max |step| (Newton)", "-", "tab:orange")),
           "ipopt": (("grad_inf", "dual infeasibility (Ipopt)", "--", "tab:blue"),
                     ("cons_inf", "constraint violation (Ipopt)", "--", "tab:red"))}


def _positive(values) -> np.ndarray:
    """Values for a log axis: NaN (a gap) where not positive."""
    v = np.asarray(values, dtype=float)
    return np.where(v > 0, v, np.nan)


def plot_convergence(result, ax=None):
    """Every stage of the solve (a recipe's each, :meth:`RingResult.stage_histories`) one after
    another on a log scale: the gradient measure and the step (Newton) or dual and primal
    infeasibility (Ipopt), and the cost less the stage's last; the stages shaded and numbered,
    listed beside the axes with their status. The title says converged only when the result is."""
    ax = _axes(ax)
    stages, start, seen = result.stage_histories(), 0, set()
    backends = [st.get("backend") or "" for st in result.recipe] or [result.options.get("backend", "newton")]
    # the solvers' own counts: an Ipopt history has a row for its starting point too
    counts = [st.get("iterations") for st in result.recipe] or [result.iterations]
    listing = []
    for k, ((label, status, history), backend) in enumerate(zip(stages, backends)):
        it = start + np.arange(1, len(history) + 1)
        ax.axvspan(start + 0.5, start + len(history) + 0.5, color="0.9" if k % 2 else "0.97", lw=0,
                   label=f"_stage {k + 1}")
        ax.text(start + 0.5 + len(history) / 2, 0.98, str(k + 1), transform=ax.get_xaxis_transform(),
                ha="center", va="top", fontsize=8, fontweight="bold")
        column = {key: np.array([h.get(key, np.nan) for h in history], dtype=float)
                  for key in ("grad_inf", "step_inf", "cons_inf", "cost", "stage")}
        for key, name, style, colour in _TRACES.get(backend, _TRACES["newton"]):
            ax.semilogy(it, _positive(column[key]), ls=style, color=colour, marker=".", ms=3, lw=1,
                        label=name if name not in seen else None)
            seen.add(name)
        if len(history) > 1:
            name = "cost - the stage's last"
            ax.semilogy(it, _positive(column["cost"] - column["cost"][-1]), "g:", lw=1,
                        label=name if name not in seen else None)
            seen.add(name)
        for j in np.nonzero(np.diff(column["stage"]))[0]:  # a continuation inside the stage
            ax.axvline(start + j + 1.5, color="0.6", lw=0.6, ls=":")
        listing.append(f"{k + 1}. {label}: {status}, {counts[k]} it.")
        start += len(history)
    ax.set_xlim(0.5, start + 0.5)
    ax.set_xlabel("iteration, stage after stage (dotted: continuation steps inside a stage)")
    ax.legend(fontsize=7, loc="lower left")
    ax.text(1.02, 1.0, _plain("stages:\n" + "\n".join(listing)), transform=ax.transAxes, va="top", fontsize=7)
    last = stages[-1][2][-1] if stages[-1][2] else {}
    verdict = "converged" if result.converged else f"NOT converged ({result.status.value})"
    tail = ", ".join(f"{name} {last[key]:.2g}" for key, name in (("grad_inf", "max|gradient|"), ("step_inf", "step"))
                     if np.isfinite(last.get(key, np.nan)))
    ax.set_title(_plain(f"{result.problem_name}: {verdict}, {sum(counts)} iterations over {len(stages)} "
                        f"stage{'s' * (len(stages) != 1)}\n{result.message[:90]}\nlast iteration: {tail or 'none'}"), fontsize=8)
    return ax


RESULT_FIGURES = ("cycle", "controls", "gains", "convergence")


def result_figure_names(prefix: str) -> list[str]:
    """The file names :func:`save_result_figures` writes with ``prefix``."""
    return [f"{prefix}_{name}.png" for name in RESULT_FIGURES]


def save_figures(out_dir, figures) -> list[Path]:
    """Write PNG files in ``out_dir`` (created with its parents if missing): ``figures`` is a list
    of ``(file name, (width, height) in inches, draw)``, ``draw(fig)`` drawing into a new figure.
    Each file is written whole or not at all; a file of the same name is replaced, anything else
    there (a directory, a FIFO) refused before any figure is drawn (InputError("out_dir"),
    :mod:`periodic_ocp.outputs`); a failed write raises OSError naming the file. Returns the paths."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    out_dir = make_out_dir(out_dir, "out_dir", [name for name, _, _ in figures])
    paths = []
    for name, size, draw in figures:
        fig = plt.figure(figsize=size)
        try:
            draw(fig)
            fig.tight_layout()
            paths.append(write_atomically(out_dir / name, lambda tmp: fig.savefig(tmp, dpi=110, format="png"),
                                          "out_dir"))
        finally:
            plt.close(fig)
    return paths


def save_result_figures(result, out_dir, prefix: Optional[str] = None, names=None) -> list[Path]:
    """Write cycle, controls (labelled by ``names``, :func:`control_names`), gains and convergence
    PNGs (:func:`result_figure_names`) to ``out_dir`` (:func:`save_figures`); returns the paths."""
    files = result_figure_names(prefix or result.problem_name)
    draw = (lambda fig: plot_cycle(result, ax=fig.add_subplot()),
            lambda fig: plot_controls(result, ax=fig.add_subplot(), names=names),
            lambda fig: plot_gains(result, ax=fig.add_subplot()),
            lambda fig: plot_convergence(result, ax=fig.add_subplot()))
    sizes = ((6, 4.5), (6, 4.5), (6, 4.5), (9, 4.5))
    return save_figures(out_dir, list(zip(files, sizes, draw)))


def plot_robustness(study, path=None, max_runs: int = 10):
    """Fig. 4: the fractions of runs back (solid: on the reference orbit, the unperturbed closed
    loop's own, see :mod:`periodic_ocp.studies.robustness`) and not failed (dotted) against perturbation
    size for every policy and integrator (left), and the runs projected on the cycle's two leading
    principal directions (right; the largest magnitude, ``max_runs`` runs per policy, green
    recovered, red failed, grey other; the cycle thick, the reference orbit dashed where it is
    off the cycle).
    Writes ``path`` (PNG) when given; returns the figure."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    keys = list(study.outcome)
    fig, axes = plt.subplots(1, 1 + len(keys), figsize=(4.2 * (1 + len(keys)), 3.8))
    ax = axes[0]
    for j, key in enumerate(keys):
        line, = ax.plot(study.magnitudes, study.fraction(key), "-", marker="osv^"[j % 4],
                        label=f"{key}: back", alpha=0.8)
        ax.plot(study.magnitudes, 1.0 - study.fraction(key, "failed"), ":", marker="osv^"[j % 4],
                color=line.get_color(), label=f"{key}: not failed", alpha=0.8)
    ax.set_xscale("log")
    ax.set_xticks(study.magnitudes)
    ax.set_xticklabels([f"{m:g}" for m in study.magnitudes])
    ax.minorticks_off()
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("perturbation size (cycle spreads)")
    ax.set_ylabel("fraction of runs")
    ax.legend(fontsize=6)
    ax.set_title(f"{study.settings['runs']} runs, {study.settings['periods']} periods", fontsize=10)
    colors = {"recovered": "tab:green", "failed": "tab:red", "other": "0.5"}
    for ax, key in zip(axes[1:], keys):
        P = study.projections[key][-1]
        for r in range(min(max_runs, P.shape[0])):
            ax.plot(P[r, :, 0], P[r, :, 1], "-", lw=0.7, color=colors[study.outcome[key][-1, r]])
        C = study.cycle_projection
        ax.plot(np.append(C[:, 0], C[0, 0]), np.append(C[:, 1], C[0, 1]), "k-", lw=2)
        ref = study.reference.get(key, {})
        if ref.get("kind") == "orbit" and ref.get("offset", 0.0) > 1e-3:  # visibly off the cycle
            Rp = np.asarray(ref["projection"])
            ax.plot(np.append(Rp[:, 0], Rp[0, 0]), np.append(Rp[:, 1], Rp[0, 1]), "k--", lw=1.2,
                    label="the closed loop's own orbit")
            ax.legend(fontsize=6, loc="lower right")
        # frame the starts and the cycle; diverging runs leave the frame instead of squashing it
        lim = 1.3 * max(np.abs(P[:, 0]).max(), np.abs(C).max())
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_title(f"{key}, size {study.magnitudes[-1]:g}", fontsize=10)
        ax.set_xlabel("PC 1")
        ax.set_ylabel("PC 2")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return fig


def plot_period_search(search, path=None, scan=None):
    """The free period's criterion against T (:class:`periodic_ocp.studies.period_search.PeriodSearch`):
    every evaluation of the search with its standard error, the mean cycle's rate ``l / T``
    beside it, and, given ``scan`` (a sequence of ``(T, closed-loop rate, mean-cycle rate)``,
    inf or nan where there is none), fixed periods rated the same way; the periods without a
    cycle (a ring collapsed, twice round, not converged, or rollouts lost) as crosses on top, the
    period found as a dotted line. Writes ``path`` (PNG) when given; returns the figure."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ev = sorted(search.evaluations, key=lambda e: e.period)
    T = np.array([e.period for e in ev])
    crit = np.array([e.criterion for e in ev])
    ok = np.isfinite(crit)
    err = np.array([e.closed_loop_stderr for e in ev])  # inf where nothing was simulated
    ax.errorbar(T[ok], crit[ok], yerr=np.where(np.isfinite(err), err, 0.0)[ok], fmt="o",
                label=f"the search: {search.criterion} (the criterion)")
    cycle = np.array([e.mean_cycle_rate if e.status == "converged" else np.nan for e in ev])
    ax.plot(T[ok], cycle[ok], "^", alpha=0.5, label="the search: mean cycle's rate l / T")
    lost = list(T[~ok])
    rated = list(crit[ok])
    if scan is not None:
        S = np.array([[float(v) for v in row] for row in scan]).reshape(-1, 3)
        good = np.isfinite(S[:, 1])
        ax.plot(S[good, 0], S[good, 1], "s--", mfc="none", label="fixed periods: closed-loop cost rate")
        ax.plot(S[good, 0], S[good, 2], "v:", alpha=0.6, label="fixed periods: mean cycle's rate")
        lost += list(S[~good, 0])
        rated += list(S[good, 1])
    if lost:
        ax.plot(lost, [max(rated) if rated else 1.0] * len(lost), "rx",
                label="no cycle (collapsed, twice round, not converged, or lost)")
    ax.axvline(search.period, color="k", ls=":", lw=0.8, label=f"T found = {search.period:.4g}")
    if rated and max(rated) > 10 * min(rated):
        ax.set_yscale("log")
    ax.set_xlabel("period T")
    ax.set_ylabel("cost rate")
    ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
