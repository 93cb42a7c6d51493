"""A study's figures: a sweep's quantities against its parameter, and a multistart's distinct
cycles drawn over each other with how many starts reached each. Written as PNG files, whole or
not at all (:func:`periodic_ocp.outputs.write_atomically`); matplotlib is imported inside (a
second to import, and only a figure needs it)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from ..outputs import write_atomically

# the table's columns a sweep figure draws first; the problem's own measures follow
SWEEP_QUANTITIES = ("cost", "mean_cycle_rate", "iterations")
# at most this many panels of the problem's measures (a legged robot has dozens of columns), the
# legged measures a gait is judged by first (periodic_ocp.legged.metrics' names)
MEASURE_PANELS = 4
PREFERRED_MEASURES = ("com_speed_mean", "worst_loaded_slide_over_step", "height_ratio",
                      "peak_normal_force_over_weight")
NOT_MEASURES = {"key", "seed", "grid_index", "start", "status", "converged", "period", "result_file",
                "carry_from", *SWEEP_QUANTITIES}


def save_sweep_figure(study, path, chain: Optional[str] = None) -> Path:
    """The sweep's cost, mean-cycle rate, iterations and the problem's numeric measures (a legged
    robot's speed, slide ...) against the swept parameter (``chain``, else the first swept one),
    one line per seed and value of the other parameters; unconverged points marked x."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = study.rows
    swept = list(study.extra.get("swept", ()))
    x = chain or (swept[0] if swept else "seed")
    measures = [k for k in rows[0] if k not in NOT_MEASURES and k not in swept and _numeric(rows, k)]
    measures = [k for k in PREFERRED_MEASURES if k in measures] + [k for k in measures if k not in PREFERRED_MEASURES]
    panels = list(SWEEP_QUANTITIES) + measures[:MEASURE_PANELS]
    fig, axes = plt.subplots(len(panels), 1, figsize=(6.4, 1.9 * len(panels)), sharex=True, squeeze=False)
    for label, line in _lines(rows, x, [k for k in swept if k != x] + ["seed"]).items():
        xs = np.array([r[x] for r in line], dtype=float)
        ok = np.array([bool(r["converged"]) for r in line])
        for ax, name in zip(axes[:, 0], panels):
            ys = np.array([_number(r.get(name)) for r in line])
            ax.plot(xs[ok], ys[ok], "o-", ms=3, label=label)
            if (~ok).any():
                ax.plot(xs[~ok], ys[~ok], "x", color="red", label=f"{label}: not converged")
            ax.set_ylabel(name.replace(".", "\n"), fontsize=8)
    axes[-1, 0].set_xlabel(x)
    return _finished(fig, axes, path)


def save_cycles_figure(study, path, components: int = 4) -> Path:
    """Each distinct cycle of a multistart (its cheapest start's means, against the phase), the
    first ``components`` state components one panel each, the legend with how many starts reached
    it and its cost."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups, keys = study.extra["groups"], list(study.results)
    first = study.results[keys[0]]
    shown = min(components, first.means.shape[1])
    fig, axes = plt.subplots(shown, 1, figsize=(6.4, 1.8 * shown + 0.6), sharex=True, squeeze=False)
    for c, group in enumerate(groups):
        result = study.results[keys[group.representative]]
        phase = np.arange(result.N) / result.N
        for j in range(shown):
            axes[j, 0].plot(phase, result.means[:, j], label=f"cycle {c}: {group.count} of {len(keys)} starts, "
                                                             f"cost {group.cost:.6g}")
            axes[j, 0].set_ylabel(f"x[{j}]", fontsize=8)
    axes[-1, 0].set_xlabel("phase (fraction of the period)")
    return _finished(fig, axes, path)


def _finished(fig, axes, path) -> Path:
    """Legend, layout and the PNG written whole (the figure closed whatever happens)."""
    import matplotlib.pyplot as plt

    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    try:
        return write_atomically(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"), "--out")
    finally:
        plt.close(fig)


def _numeric(rows, name: str) -> bool:
    return all(isinstance(r.get(name), (int, float)) and not isinstance(r.get(name), bool) for r in rows)


def _number(value) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else float("nan")


def _lines(rows, x: str, group_by: list) -> dict:
    """``{label: rows along x}``: the rows grouped by the other swept parameters and the seed."""
    lines: dict = {}
    for r in rows:
        label = ", ".join(f"{k}={r[k]:g}" for k in group_by)
        lines.setdefault(label, []).append(r)
    return {k: sorted(v, key=lambda r: r[x]) for k, v in lines.items()}
