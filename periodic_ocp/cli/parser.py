"""The ``periodic-ocp`` command's parser: one subcommand builder a command, every flag with what
it is and its default.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..control.factory import POLICIES
from ..problem.loading import available_problems
from ..studies.period_search import CRITERIA as PERIOD_CRITERIA

# Python's spellings of the JSON constants: a factory's flag given as declare=False must not
# arrive as the string "False", which is true
PYTHON_CONSTANTS = {"True": True, "False": False, "None": None}


def param_type(text: str):
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"--param must be NAME=VALUE, got {text!r}")
    if value in PYTHON_CONSTANTS:
        return key, PYTHON_CONSTANTS[value]
    try:  # JSON: numbers, true/false (refused where a number is due: validation.finite_float), ...
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def period_type(text: str):
    """``--period``: a number, or ``free`` (the period chosen by :mod:`periodic_ocp.studies.period_search`)."""
    if text == "free":
        return "free"
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--period must be a number or 'free', got {text!r}") from None


def swept_values(text: str):
    """``--param NAME=LO:HI:K`` (K values from LO to HI) or ``NAME=V1,V2,...``: ``(name, values)``;
    ``NAME=VALUE``: ``(name, value)``, a factory parameter fixed for the study."""
    name, sep, value = text.partition("=")
    if not sep or not name.isidentifier():
        raise argparse.ArgumentTypeError(f"--param must be NAME=LO:HI:K, NAME=V1,V2,... or NAME=VALUE, got {text!r}")
    try:
        if ":" in value:
            lo, hi, k = value.split(":")
            count = int(k)
            if count < 1:
                raise argparse.ArgumentTypeError(f"--param {name}: K must be >= 1 (the number of values), got {k}")
            return name, [float(v) for v in np.linspace(float(lo), float(hi), count)]
        if "," in value:
            return name, [float(v) for v in value.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name}: {value!r} is not LO:HI:K or V1,V2,... of numbers") from None
    return param_type(text)


def seeds_type(text: str):
    """``--seeds S`` (seeds 0 .. S-1) or ``--seeds 3,7,11``."""
    try:
        if "," in text:
            return [int(v) for v in text.split(",") if v.strip()]
        count = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds must be a count S or a list like 0,3,7, got {text!r}") from None
    if count < 1:
        raise argparse.ArgumentTypeError(f"--seeds must be >= 1, got {count}")
    return list(range(count))


def add_engine_flags(p) -> None:
    """``--workers`` and ``--scheduler``: where a study's tasks run."""
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="tasks run at once on a local Dask cluster of W worker processes (default: one a "
                        "core; 1: in this process, without Dask)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask cluster's scheduler, tcp://host:8786 (default: a local cluster)")


def add_study_flags(p, kind: str) -> None:
    p.add_argument("problem", help="a registered problem or path/to/problem.py[:factory]")
    p.add_argument("--N", type=int, default=None, help="ring size (default: the problem's)")
    p.add_argument("--period", type=float, default=None, help="period T (default: the problem's)")
    add_engine_flags(p)
    p.add_argument("--out", type=Path, default=None,
                   help=f"the study's directory: new or empty, or a stopped study's with --resume; created if "
                        f"missing, its parent must exist (default ./PROBLEM-{kind})")
    p.add_argument("--resume", action="store_true",
                   help="complete the study in --out (same settings), recomputing no finished task (default: "
                        "a new study)")
    p.add_argument("--no-figure", action="store_true", help="write no figure (default: one PNG in --out)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (default: one)")


def build_parser() -> argparse.ArgumentParser:
    """The ``periodic-ocp`` parser: one subcommand per command."""
    p = argparse.ArgumentParser(prog="periodic-ocp", description=(
        "Optimal limit-cycle control as Gaussian inference on a ring (Tassa, Erez and Todorov)."))
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_add_solve, _add_simulate, _add_sweep, _add_multistart, _add_lmdp, _add_compare, _add_plot):
        add(sub)
    return p


def _add_solve(sub) -> None:
    s = sub.add_parser("solve", help="find the limit cycle, covariance and feedback gains")
    s.add_argument("problem", help=f"a registered problem ({', '.join(available_problems())}) or "
                                   "path/to/problem.py[:factory]")
    s.add_argument("--N", type=int, default=None, help="ring size (default: the problem's)")
    s.add_argument("--period", type=period_type, default=None,
                   help="period T (default: the problem's), or 'free': the period in --period-bounds "
                        "that minimises the closed-loop average cost rate (at most 15 ring solves)")
    s.add_argument("--period-bounds", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="with --period free: the search interval, 0 < LO < HI (default: half and "
                        "twice the problem's period)")
    s.add_argument("--period-criterion", choices=tuple(PERIOD_CRITERIA), default=None,
                   help="with --period free: what the period minimises, closed-loop (the default: the "
                        "closed loop's average cost rate, simulated) or mean-cycle (the mean cycle's "
                        "rate l / T, no simulation)")
    s.add_argument("--seed", type=int, default=0, help="seed of the initial guess (default 0)")
    s.add_argument("--backend", choices=("newton", "ipopt"), default=None,
                   help="the mean's solver: newton (the damped Newton loop) or ipopt (default: the "
                        "problem's plan, else newton)")
    s.add_argument("--hessian", choices=("exact", "gauss-newton"), default=None,
                   help="exact (with the dynamics' second-order term) or gauss-newton (without it; "
                        "default: the plan's, else exact)")
    s.add_argument("--singular-noise", choices=("floor", "exact"), default=None,
                   help="a residual the noise cannot explain: floor (a small noise floor) or exact "
                        "(an equality constraint; default: the plan's, else floor)")
    s.add_argument("--noise-floor", type=float, default=None,
                   help="with the floor: the floor eps added to each step's covariance as eps h I "
                        "(default: the plan's, else 1e-6)")
    s.add_argument("--max-iter", type=int, default=None,
                   help="iterations allowed to the mean's solver per stage (default: the plan's, else 200)")
    s.add_argument("--continuation", choices=("auto", "period", "floor", "both", "none"), default=None,
                   help="default auto: the plain solve first from a given start, the period continuation at once "
                        "from the generator's")
    s.add_argument("--compile", nargs="?", const="on", choices=("off", "on", "background"), default=None,
                   help="generate and compile C, cached on disk: background (the default) starts at once in "
                        "CasADi's virtual machine and switches to each library as it lands; on waits for "
                        "them; off never compiles (--compile alone: on)")
    s.add_argument("--threads", type=int, default=None,
                   help="threads for the edge Hessians (default 0: one per core when compiled)")
    s.add_argument("--no-recipe", action="store_true",
                   help="one solve with the options, even if the problem declares a staged recipe "
                        "(by default its stages run in turn and the options apply to the last)")
    s.add_argument("--param", type=param_type, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable; default: none)")
    s.add_argument("--out", default=None,
                   help="result file (.npz) to write: a new path or a regular file (replaced whole), never a "
                        "device, FIFO or directory; its directory must exist. Checked before the solve "
                        "(default: none written)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")
    s.add_argument("-v", "--verbose", action="store_true", help="iteration table on stderr (default: off)")


def _add_simulate(sub) -> None:
    m = sub.add_parser("simulate", help="closed-loop rollouts of a result's feedback policy")
    m.add_argument("file", type=Path, help="a result file (.npz) of a converged solve")
    m.add_argument("--policy", choices=POLICIES, default="nearest",
                   help="the feedback policy (default nearest); receding re-plans a finite horizon "
                        "ending in the ring's cost-to-go at every step (needs Crocoddyl)")
    m.add_argument("--horizon", type=int, default=None, metavar="STEPS",
                   help="with --policy receding: the steps each plan looks ahead (default 20)")
    m.add_argument("--plan-iterations", type=int, default=None, metavar="K",
                   help="with --policy receding: FDDP iterations per plan (default 3)")
    m.add_argument("--gains", choices=("default", "ring", "chain", "riccati"), default="default",
                   help="the law's gains: ring, chain or riccati (default: the result's options.gains)")
    m.add_argument("--steps", type=int, default=20000, help="control steps per rollout (default 20000)")
    m.add_argument("--rollouts", type=int, default=20, help="rollouts, each with its own noise (default 20)")
    m.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    m.add_argument("--noise-scale", type=float, default=1.0, metavar="S",
                   help="the noise as a multiple of the model's (default 1; 0: none); the output states it "
                        "as a standard deviation per control channel and step, in the controls' units")
    m.add_argument("--burn-in", type=int, default=None, help="steps left out of the average (default N)")
    m.add_argument("--integrator", choices=("euler", "rk4"), default="euler",
                   help="euler (the ring's own discretisation, the default) or rk4, the control held "
                        "over each step")
    m.add_argument("--substeps", type=int, default=1,
                   help="integrator sub-steps per control step (default 1; e.g. 4 with rk4)")
    m.add_argument("--states", type=Path, default=None, metavar="PATH.npy",
                   help="write the recorded states, (K, rollouts, n) with K = steps // record-every + 1, "
                        "to this .npy file as the run goes, chunk by chunk (memory: one chunk; the "
                        "disk's free space is checked first): a new path or a regular file (replaced "
                        "whole), never a device, FIFO or directory; its directory must exist (default: "
                        "none, only the statistics)")
    m.add_argument("--record-every", type=int, default=None, metavar="K",
                   help="with --states: record every K-th state (default 1)")
    m.add_argument("--neighbourhood", type=float, default=10.0, metavar="SPREADS",
                   help="a rollout farther than this many marginal spreads from every node of the ring "
                        "for --neighbourhood-steps consecutive steps has diverged (default 10; 0: not "
                        "watched, only numerical blow-ups count)")
    m.add_argument("--neighbourhood-steps", type=int, default=None, metavar="STEPS",
                   help="see --neighbourhood (default the ring's N, one period)")
    m.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")
    m.add_argument("--progress", action="store_true", help="progress bar on stderr (default: off)")
    m.add_argument("--problem", type=Path, default=None, metavar="PATH",
                   help="the problem file that a result of a file problem was solved with (checked "
                        "against the SHA-256 the result records); results of registered problems need none "
                        "(default: none)")
    m.add_argument("--workers", type=int, default=None, metavar="W",
                   help="shard the rollouts over a local Dask cluster of W worker processes (the same numbers "
                        "to the last digit; default: this process, one run)")
    m.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="shard the rollouts over a running Dask cluster, tcp://host:8786 (default: none)")
    m.add_argument("--shard", type=int, default=None, metavar="R",
                   help="with workers: rollouts a task (default: one shard a worker, at most 5000)")
    m.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="a study directory for the shards' records and the table (new or empty; default: "
                        "none, kept in memory)")
    m.add_argument("--resume", action="store_true",
                   help="with --out: complete a stopped simulation there, recomputing no finished shard "
                        "(default: a new one)")


def _add_lmdp(sub) -> None:
    g = sub.add_parser("lmdp", help="grid LMDP baseline of a 2-D problem (paper Fig. 2a-d)")
    g.add_argument("problem", help="problem name or path/to/problem.py[:factory] (a 2-D state)")
    g.add_argument("--grid", type=int, default=201, help="grid points per coordinate (default 201)")
    g.add_argument("--dt", type=float, default=0.05, help="the LMDP's time step h (default 0.05)")
    g.add_argument("--bounds", type=float, nargs=2, default=(-4.0, 4.0), metavar=("LO", "HI"),
                   help="the grid's extent in each coordinate (default -4 4)")
    g.add_argument("--param", type=param_type, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable; default: none)")
    g.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")


def _add_compare(sub) -> None:
    """The ``compare`` subcommand; its settings default to None: unset ones come from the plan."""
    c = sub.add_parser("compare", help="the ring against long-horizon DDP, attached-ends DDP and "
                                       "periodic direct transcription: a markdown report, figures, JSON")
    c.add_argument("problem", help="problem name or path/to/problem.py[:factory]")
    c.add_argument("--methods", default="ring,ddp,attached,transcription",
                   help="comma-separated: ring, ddp, attached, transcription (default: all)")
    c.add_argument("--periods", type=int, default=None, help="K, periods of the long horizon (default 5)")
    c.add_argument("--N", type=int, default=None, help="ring size (default: the plan's, else the problem's)")
    c.add_argument("--period", type=float, default=None,
                   help="period T (default: the plan's, else the problem's)")
    c.add_argument("--seed", type=int, default=None, help="seed of the ring's initial guess (default 0)")
    c.add_argument("--ddp-hessian", choices=("exact", "gauss-newton"), default=None,
                   help="DDP backward pass: exact (with the dynamics' second derivatives, default) "
                        "or gauss-newton (Crocoddyl's own)")
    c.add_argument("--warm-start", action="store_true", default=None,
                   help="start DDP from the ring's cycle and controls instead of a rollout of zero "
                        "controls (default: as the problem's plan says, else off)")
    c.add_argument("--ddp-starts", default=None,
                   help="long-horizon starts: on-cycle, far (comma-separated; default both)")
    c.add_argument("--ddp-iterations", type=int, default=None, help="DDP iteration budget per run (default 2000)")
    c.add_argument("--compile", action="store_true", default=None,
                   help="compile the DDP model's Functions to C, cached (default: the plan's, else off)")
    c.add_argument("--param", type=param_type, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable; default: none)")
    c.add_argument("--out", type=Path, default=Path("compare"),
                   help="report directory for report.md, summary.json and four PNG files (replaced whole), "
                        "checked before any solve; created if missing, but its parent must exist, as a "
                        "file's directory must (default ./compare)")
    c.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")


def _add_plot(sub) -> None:
    f = sub.add_parser("plot", help="write a result's figures as PNG files (and a GIF of a legged robot)")
    f.add_argument("file", type=Path, help="a result file (.npz)")
    f.add_argument("--out-dir", type=Path, default=None,
                   help="directory for the figures (replaced whole: the cycle, controls, gains and "
                        "convergence; for a legged robot the robot's frames and GIF, its feet, joints, "
                        "gains and convergence); created if missing, but its "
                        "parent must exist, as a file's directory must (default: the result file's "
                        "directory)")
    f.add_argument("--no-gif", action="store_true",
                   help="a legged robot's figures without its GIF (most of a robot's plot time: about 12 s "
                        "for a 30-state robot; default: with it)")
    f.add_argument("--problem", type=Path, default=None, metavar="PATH",
                   help="as for simulate: the problem file of a result of a file problem (default: none)")
    f.add_argument("--json", action="store_true", help="print one JSON object on stdout (default: text)")


def _add_sweep(sub) -> None:
    w = sub.add_parser("sweep", help="solve over a grid of runtime parameters (and seeds), each point of a chain "
                                     "from its neighbour, on Dask workers: a table and a figure")
    w.add_argument("--param", type=swept_values, action="append", default=[], metavar="NAME=LO:HI:K",
                   help="a swept runtime parameter, K values from LO to HI (or NAME=V1,V2,...); NAME=VALUE "
                        "sets a factory parameter for the whole study (repeatable; default: none, give one "
                        "swept parameter at least)")
    w.add_argument("--chain", default=None, metavar="NAME",
                   help="along this swept parameter each point starts from its converged neighbour "
                        "(default: none, every point from the problem's guess)")
    w.add_argument("--anchor", type=float, action="append", default=None, metavar="VALUE",
                   help="with --chain: a value where a chain starts from the guess (repeatable; default: the "
                        "value nearest the problem's own)")
    w.add_argument("--seeds", type=seeds_type, default=[0], metavar="S",
                   help="the guess's seeds: S (0 .. S-1) or a list 0,3,7; every point for each (default 0)")
    add_study_flags(w, "sweep")


def _add_multistart(sub) -> None:
    m = sub.add_parser("multistart", help="solve from K seeded starts on Dask workers, then the distinct cycles "
                                          "they reached, their counts and stability")
    m.add_argument("--starts", type=int, default=16, metavar="K", help="seeded starts 0 .. K-1 (default 16)")
    m.add_argument("--param", type=param_type, action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of the problem factory (repeatable; default: none)")
    add_study_flags(m, "multistart")
