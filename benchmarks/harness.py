"""The one benchmark harness: warm-up, several timed runs with perf_counter, median, results to file.

Every benchmark script in this folder times through :func:`measure` and writes through
:func:`write_results`, so all numbers in ``benchmarks/results/*.json`` carry the machine, the date
and the run statistics in the same form. Timings are benchmarks, never test assertions.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import statistics
import time
from pathlib import Path
from typing import Any, Callable

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def machine() -> dict[str, Any]:
    """A description of this machine for the results files."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    import numpy, scipy, casadi
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "casadi": casadi.__version__,
        "platform": platform.platform(),
    }


def measure(fn: Callable[[], Any], *, warmup: int = 1, repeat: int = 7) -> dict[str, Any]:
    """Time ``fn()``: ``warmup`` untimed calls, then ``repeat`` timed ones.

    Returns ``{"median_s", "min_s", "max_s", "runs_s", "last"}`` where ``last`` is the return
    value of the final call (so callers can check what was timed actually worked).
    """
    if repeat < 1:
        raise ValueError("repeat: must be >= 1")
    last = None
    for _ in range(warmup):
        last = fn()
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        last = fn()
        runs.append(time.perf_counter() - t0)
    return {
        "median_s": statistics.median(runs),
        "min_s": min(runs),
        "max_s": max(runs),
        "runs_s": runs,
        "last": last,
    }


def write_results(name: str, results: dict[str, Any], paper: dict[str, Any] | None = None) -> Path:
    """Write ``results`` (JSON-able; a ``last`` key of measure() output is dropped) to
    ``benchmarks/results/<name>.json`` with the machine, the date and the paper's figures."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)

    def clean(obj):
        if isinstance(obj, dict):
            return {k: clean(v) for k, v in obj.items() if k != "last"}
        if isinstance(obj, (list, tuple)):
            return [clean(v) for v in obj]
        if hasattr(obj, "item") and getattr(obj, "ndim", 1) == 0:
            return obj.item()
        if hasattr(obj, "tolist"):
            return obj.tolist()
        return obj

    payload = {
        "benchmark": name,
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine(),
        "paper": paper or {},
        "results": clean(results),
    }
    path = RESULTS_DIR / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    os.replace(tmp, path)  # never leave a half-written results file
    return path
