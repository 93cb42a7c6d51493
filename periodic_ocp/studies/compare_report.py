"""The comparison report: a markdown file with a table, figures as PNG files, a JSON summary.

``write_report(comparison, out_dir)`` writes ``report.md``, ``summary.json`` and
``cycles.png``, ``controls.png``, ``gains.png``, ``convergence.png`` into ``out_dir`` (created).
Each file is written to a temporary name and renamed, so an interrupted run or a full disk leaves
no half-written file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..outputs import make_out_dir, write_atomically
from ..plotting import wrapped_path
from ..problem.closure import orbit
from ..problem.winding import turns_vector
from ..results.strict_json import strict_json
from .compare import Comparison

FIGURES = ("cycles.png", "controls.png", "gains.png", "convergence.png")
REPORT_FILES = FIGURES + ("summary.json", "report.md")  # what write_report writes into its directory

DEFINITIONS = """\
## Definitions

- **cycle distance**: `min_s sqrt(mean_{j,k} ((y_jk - xbar_k(j + s)) / s_k)^2)`, a method's cycle
  `y_j` against the ring's means `xbar` interpolated at fractional phase `j + s` (continued
  through the closure), RMS over the period and the state components, each component in units of
  its spread `s_k` (standard deviation over the ring's cycle): a distance relative to the cycle's
  amplitude that mixed units (angles, velocities, activations) cannot skew. For long-horizon DDP,
  `y` is the middle period; the transients at both ends are cut off.
- **own period**: DDP's cycle period, `h (N - ds)` with `ds` the change of the best phase shift
  from the middle period to the next.
- **cost rate**: the stage costs `sum h q(x) + h |u|^2 / (2 sigma^2)` over one period, divided by
  its duration (the ring: `l(xbar) / T`).
- **time, iterations**: each solver to its own stopping test, in one process with warm Functions;
  the ring's time includes its posterior and gains, DDP's its gains; build times are separate.
- **gains**: control gains `L = du/dx`. The ring's law `u(x) = B^+((E[x'|x] - x)/h - a(x))`
  linearised at each node: the stationary law computed in control space (`riccati`: a backward
  pass around the cycle with the ring's costates) and in state space (`chain`: the Hessian
  blocks unrolled into an open chain), and the ring's own conditional (`ring`, the bridge that
  keeps the ring's clock) against DDP's feedback gains in the middle period at the matched node:
  relative Frobenius error `|L_ddp - L_ring|_F / |L_ring|_F` over the period, and the same for
  `L t` (along the cycle, t the unit tangent: the phase direction) and `L (I - t t^T)` (across it).
- **attachment jump**: `|x_T - x_0|` (state) and `|u_0 - u_{T-1}|` (control) at the attachment
  point of a one-period finite-horizon problem (with the closure's map where it is not the
  identity), each component in units of its spread over the ring's cycle, against the ring's
  largest step-to-step change of its means and of its feed-forward controls in the same units
  (the ring has no attachment point: every node is an interior node).
"""


def _fmt(v, spec=".3g"):
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return format(v, spec)


def _atomic_write(path: Path, text: str):
    def write(tmp):
        with open(tmp, "x") as fh:
            fh.write(text)

    write_atomically(path, write, "out_dir")


def _atomic_fig(fig, path: Path):
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png"), "out_dir")


def _projector(cmp: Comparison):
    """Map states to 2-D for the phase-plane figure: the states themselves for n = 2, else the
    two leading principal directions of the ring's means over the closure's orbit, each component
    in units of its spread (as the distances are), so that a few fast velocities do not fill
    the picture."""
    X = np.asarray(cmp.ring.means)
    turns = turns_vector(cmp.ring.winding, cmp.ring.state_names)

    def frame(Y):  # winding coordinates in the turn that starts at the ring's first mean, seams broken
        return X[0] + wrapped_path(np.asarray(Y) - X[0], turns)

    if X.shape[1] == 2:
        return frame, tuple(cmp.ring.state_names)
    s = np.asarray(cmp.ring_measures["state_spread"])
    scaled = orbit(X, np.asarray(cmp.ring.closure_P), np.asarray(cmp.ring.closure_c)) / s
    center = scaled.mean(axis=0)
    _, _, Vt = np.linalg.svd(scaled - center, full_matrices=False)
    return ((lambda Y: (frame(Y) / s - center) @ Vt[:2].T),
            ("principal direction 1 (scaled states)", "principal direction 2 (scaled states)"))


def figures(cmp: Comparison, out_dir: Path) -> list[Path]:
    """The four figures; returns their paths."""
    import matplotlib  # lazy: matplotlib's import is slow and only the report needs it
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    for name, size, draw in zip(FIGURES, ((6, 5), (7, 4), (7, 4), (7, 4)),
                                (_draw_cycles, _draw_controls, _draw_gains, _draw_convergence)):
        fig, ax = plt.subplots(figsize=size)
        try:
            draw(ax, cmp)
            path = out_dir / name
            _atomic_fig(fig, path)
        finally:
            plt.close(fig)
        out.append(path)
    return out


def _phases(cmp: Comparison, label: str) -> np.ndarray:
    """The ring phase (fraction of the period) of the N steps a run's measures aligned: (N,)."""
    N = cmp.ring.N
    return ((np.arange(N) + cmp.measures[label]["phase_shift"]) % N) / N


def _draw_cycles(ax, cmp: Comparison):
    """The cycles in the phase plane (or the principal plane): the ring's orbit and the runs'."""
    ring = cmp.ring
    X, N = np.asarray(ring.means), ring.N
    P, c = np.asarray(ring.closure_P), np.asarray(ring.closure_c)
    proj, names = _projector(cmp)
    means = orbit(X, P, c)
    Z = proj(np.vstack([means, means[:1]]))
    ax.plot(Z[:, 0], Z[:, 1], "k-", lw=3, alpha=0.35, label="ring")
    for label, run in cmp.runs.items():
        if label.startswith("ddp"):
            mid = cmp.measures[label]["middle_period"] * N
            Y = proj(run.X[mid:mid + N + 1])
            ax.plot(Y[:, 0], Y[:, 1], "--", lw=1.2, label=f"{label} (middle period)")
        elif label.startswith("attached") and not label.endswith("on-cycle"):
            Y = proj(run.X)
            ax.plot(Y[:, 0], Y[:, 1], lw=1, label=label)
            ax.plot(Y[[0, -1], 0], Y[[0, -1], 1], "o", ms=4, color=ax.lines[-1].get_color())
        elif label == "transcription":
            Y = proj(run.X)
            ax.plot(Y[:, 0], Y[:, 1], ":", lw=1.5, label=label)
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(f"{cmp.problem_name}: cycles (dots: attachment points)")
    ax.legend(fontsize=7)


def _draw_controls(ax, cmp: Comparison):
    """The first control against phase: the ring's feed-forward and the runs'."""
    U, N = np.asarray(cmp.ring.controls), cmp.ring.N
    ax.plot(np.arange(N) / N, U[:, 0], "k-", lw=3, alpha=0.35, label="ring (feed-forward)")
    for label, run in cmp.runs.items():
        if label.startswith("ddp"):
            mid = cmp.measures[label]["middle_period"] * N
            ax.plot(_phases(cmp, label), run.U[mid:mid + N, 0], ".", ms=2, label=f"{label} (middle)")
        elif label.startswith("attached") and not label.endswith("on-cycle"):
            ph = _phases(cmp, label)
            order = np.argsort(ph)
            ax.plot(ph[order], run.U[order, 0], lw=1, label=label)
            ax.plot(ph[[0, -1]], run.U[[0, -1], 0], "o", ms=4, color=ax.lines[-1].get_color())
    ax.set_xlabel("phase (fraction of the period, ring's node 0 = 0)")
    ax.set_ylabel("control u[0]")
    ax.set_title("controls (dots: first and last control of the attached runs)")
    ax.legend(fontsize=7)


def _draw_gains(ax, cmp: Comparison):
    """The first control's gains against phase: the ring's laws and DDP's."""
    N = cmp.ring.N
    phase = np.arange(N) / N
    styles = {"riccati": "-", "chain": "-.", "ring": "--"}
    for src, L in cmp.ring_control_gains.items():
        for j in range(min(L.shape[2], 4)):
            name = {"riccati": "riccati", "chain": "chain", "ring": "bridge"}[src]
            ax.plot(phase, L[:, 0, j], styles[src], lw=2, alpha=0.5, label=f"ring, {name} law, du/dx[{j}]")
    for label, run in cmp.runs.items():
        if label.startswith("ddp") and run.control_gains is not None:
            mid = cmp.measures[label]["middle_period"] * N
            ph = _phases(cmp, label)
            for j in range(min(run.control_gains.shape[2], 4)):
                ax.plot(ph, run.control_gains[mid:mid + N, 0, j], ".", ms=2, label=f"{label}, du/dx[{j}]")
    ax.set_xlabel("phase")
    ax.set_ylabel("gain (first control)")
    ax.set_title("feedback gains against phase")
    ax.legend(fontsize=6, ncol=2)


def _draw_convergence(ax, cmp: Comparison):
    """Each method's objective per iteration against wall time, relative to its final value."""
    for label, trace in cmp.convergence.items():
        if not trace or label.endswith("on-cycle") and label.startswith("attached"):
            continue
        t = np.array([a for a, _ in trace])
        f = np.array([b for _, b in trace])
        excess = np.maximum(np.abs(f - f[-1]) / max(abs(f[-1]), 1.0), 1e-16)
        ax.plot(np.maximum(t, 1e-4), excess, ".-", ms=3, lw=1, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time (s)")
    ax.set_ylabel("|f_k - f_final| / max(|f_final|, 1)")
    ax.set_title("objective per iteration against time (each method's own objective;\n"
                 "the ring's continuation stages change its period)", fontsize=9)
    ax.legend(fontsize=7)


def markdown(cmp: Comparison) -> str:
    """The report's text."""
    r = cmp.ring_measures
    s = cmp.settings
    lines = [f"# Comparison on `{cmp.problem_name}`", "",
             f"Ring: N = {r['N']}, period {r['period']:g}, h = {r['h']:g}; {r['status']} after "
             f"{r['iterations']} iterations in {r['seconds']:.3g} s (build {r['build_seconds']:.3g} s); "
             f"Hessian {r['hessian_shape'][0]} x {r['hessian_shape'][1]}, {r['hessian_nnz']} nonzeros. "
             f"Long horizon K = {s['periods']} periods; DDP backward pass: {s['ddp_hessian']}.", "",
             "| method | status | iterations | time (s) | ring faster by | cost rate | cycle distance | own period |",
             "|---|---|---|---|---|---|---|---|",
             f"| ring | {r['status']} | {r['iterations']} | {r['seconds']:.3g} | 1 | {r['cost_rate']:.6g} | 0 | {r['period']:g} |"]
    for label, run in cmp.runs.items():
        m = cmp.measures.get(label, {})
        speed = run.solve_seconds / r["seconds"] if r["seconds"] > 0 else None
        lines.append(f"| {label} | {run.status.value} | {run.iterations} | {run.solve_seconds:.3g} | "
                     f"{_fmt(speed, '.1f')} | {_fmt(m.get('cost_rate'), '.6g')} | "
                     f"{_fmt(m.get('cycle_distance'), '.2e')} | {_fmt(m.get('own_period'), '.4g')} |")
    gl = [(k, m) for k, m in cmp.measures.items() if "gains_vs_chain" in m]
    if gl:
        lines += ["", "## Feedback gains in the middle period", "",
                  "| DDP run | against | relative Frobenius | along the cycle | across the cycle | per node median / max |",
                  "|---|---|---|---|---|---|"]
        for k, m in gl:
            for src in ("riccati", "chain", "ring"):
                g = m.get(f"gains_vs_{src}")
                if g:
                    law = {"riccati": "riccati (stationary, control space)", "chain": "chain (stationary, state space)",
                           "ring": "ring conditional (bridge)"}[src]
                    lines.append(f"| {k} | {law} | {g['relative_frobenius']:.1%} | {g['along_cycle']:.1%} | "
                                 f"{g['across_cycle']:.1%} | {g['per_node_median']:.1%} / {g['per_node_max']:.1%} |")
    al = [(k, m) for k, m in cmp.measures.items() if "state_jump" in m]
    if al:
        lines += ["", "## Attachment asymmetry", "",
                  f"Ring's largest step-to-step change: state {_fmt(r['max_state_step'])}, control "
                  f"{_fmt(r['max_control_step'])}.", "",
                  "| run | start | state jump | / ring step | control jump | / ring step | largest inner control step | cycle distance | cost rate |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for k, m in al:
            start = "on the cycle" if k.endswith("on-cycle") else f"{s['attach_scale']:g} x off"
            lines.append(f"| {k} | {start} | {_fmt(m['state_jump'])} | {_fmt(m['state_jump_vs_ring_step'], '.2f')} | "
                         f"{_fmt(m['control_jump'])} | {_fmt(m['control_jump_vs_ring_step'], '.2f')} | "
                         f"{_fmt(m['max_inner_control_step'])} | {_fmt(m['cycle_distance'], '.2e')} | "
                         f"{_fmt(m['cost_rate'], '.6g')} |")
    bad = [k for k, run in cmp.runs.items() if not run.converged]
    if bad:
        lines += ["", "**Not converged:** " + ", ".join(f"{k} ({cmp.runs[k].message})" for k in bad)]
    lines += ["", "![cycles](cycles.png)", "", "![controls](controls.png)", "", "![gains](gains.png)", "",
              "![convergence](convergence.png)", "", DEFINITIONS]
    return "\n".join(lines) + "\n"


def write_report(cmp: Comparison, out_dir) -> dict:
    """Write report.md, summary.json and the figures (:data:`REPORT_FILES`) into ``out_dir``,
    created with its parents if missing; returns their paths. What is not a regular file among
    them is refused before any is written (InputError("out_dir"), :mod:`periodic_ocp.outputs`); a
    failed write raises OSError naming the file, and leaves the files before it complete."""
    out_dir = make_out_dir(out_dir, "out_dir", REPORT_FILES)
    figs = figures(cmp, out_dir)
    summary = out_dir / "summary.json"
    _atomic_write(summary, json.dumps(strict_json(cmp.summary()), indent=1, allow_nan=False))
    report = out_dir / "report.md"
    _atomic_write(report, markdown(cmp))
    return dict(report=str(report), summary=str(summary), figures=[str(f) for f in figs])
