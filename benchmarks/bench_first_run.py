"""A legged problem's first run on an empty compile cache: ``periodic-ocp solve walker`` (or
``--problem solo8``) in a fresh
process, with its compiles one after the other (``PERIODIC_OCP_COMPILE_JOBS=1``) and side by side
(the default: one compiler per core, within the memory), timed with the harness.

One run per setting and no warm-up: a warm-up would fill the cache this measures, and a first run
takes minutes on two cores (``docs/results.md`` has the figures). Each run gets its own
empty cache directory, deleted after. The command runs with ``-v`` and its stderr is read line by
line, each line timed: each library's C size and compile time come from its notices
(``compiling NAME (X MB of C ...``, ``compiled NAME [(quick build)] in T s``, each with the time
it landed), the time to the first iteration
from the first iteration's line, and the libraries still compiling at exit from the exit notice.
Writes ``benchmarks/results/first_run.json`` (``first_run_<problem>.json`` for another problem)::

    python -m benchmarks.bench_first_run                 # both settings
    python -m benchmarks.bench_first_run --jobs default  # side by side only
    python -m benchmarks.bench_first_run --jobs default --problem solo8
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time

from benchmarks.harness import RESULTS_DIR, measure, write_results

SETTINGS = {"serial": "1", "default": None}  # PERIODIC_OCP_COMPILE_JOBS for each setting
_COMPILED = re.compile(r"^compiled (\S+)( \(quick build\))? in ([0-9.]+) s$")
_COMPILING = re.compile(r"^compiling (\S+) \(([0-9.]+) MB of C")
# the first iteration's line under -v: Ipopt's ("ipopt    0 ...") or the Newton table's first row
_ITERATION = re.compile(r"^(ipopt +[0-9]+ |\s+1 +-?[0-9.]+e[+-][0-9]+ )")
_STAGE = re.compile(r"^stage (\d+)/(\d+) (.*): (\S+) after (\d+) iterations")


def first_run(jobs, problem: str = "walker") -> dict:
    """One ``periodic-ocp solve PROBLEM`` on an empty cache with ``PERIODIC_OCP_COMPILE_JOBS=jobs``
    (None: unset). Returns its exit code, wall time, compiles and stages."""
    from periodic_ocp.results.result import RingResult
    with tempfile.TemporaryDirectory(prefix="periodic_ocp_first_run_") as tmp:
        env = dict(os.environ, PERIODIC_OCP_CACHE=os.path.join(tmp, "cache"))
        env.pop("PERIODIC_OCP_COMPILE_JOBS", None)
        if jobs is not None:
            env["PERIODIC_OCP_COMPILE_JOBS"] = jobs
        out = os.path.join(tmp, "result")
        cmd = [sys.executable, "-m", "periodic_ocp.cli", "solve", problem, "--out", out, "-v"]

        def run():  # stderr read line by line, each line timed from the start
            t0 = time.perf_counter()
            proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            timed = [(time.perf_counter() - t0, line.rstrip("\n")) for line in proc.stderr]
            proc.stdout.read()
            proc.wait()
            return proc, timed

        timing = measure(run, warmup=0, repeat=1)
        proc, timed = timing["last"]
        lines = [line for _, line in timed]
        sizes = {m[1]: float(m[2]) for m in map(_COMPILING.match, lines) if m}
        compiles = [dict(name=m[1], build="quick" if m[2] else "optimised", seconds=float(m[3]), c_mb=sizes.get(m[1]),
                         at_s=round(t, 1))
                    for t, m in ((t, _COMPILED.match(line)) for t, line in timed) if m]
        stages = [dict(stage=m[3], status=m[4], iterations=int(m[5]), line=m[0])
                  for m in map(_STAGE.match, lines) if m]
        first = next((t for t, line in timed if _ITERATION.match(line)), None)
        row = dict(compile_jobs=int(jobs) if jobs else _default_jobs(),
                   returncode=proc.returncode, wall_s=timing["median_s"], first_iteration_s=first,
                   compiles=compiles, compiler_s=sum(c["seconds"] for c in compiles), stages=stages,
                   still_compiling=[line for line in lines if "still compiling in the background" in line])
        if proc.returncode == 0:
            result = RingResult.load(out)
            row.update(status=result.status.value, cost=result.cost)
        else:
            row.update(status="failed", stderr_tail="\n".join(lines[-40:]))
    return row


def _default_jobs() -> int:
    """How many compilers run at once on this machine with the setting unset."""
    from periodic_ocp.compiled.pool import compile_jobs
    saved = os.environ.pop("PERIODIC_OCP_COMPILE_JOBS", None)
    try:
        return compile_jobs()
    finally:
        if saved is not None:
            os.environ["PERIODIC_OCP_COMPILE_JOBS"] = saved


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", default="serial,default",
                    help="comma-separated settings to run: serial (one compiler), default (side by side)")
    ap.add_argument("--problem", default="walker", help="the registered problem to solve (default walker)")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.jobs.split(",") if s.strip()]
    unknown = [s for s in names if s not in SETTINGS]
    if unknown or not names:
        ap.error(f"--jobs: unknown setting(s) {unknown or names}; choose from {', '.join(SETTINGS)}")
    out = {}
    for name in names:
        t0 = time.strftime("%H:%M:%S", time.gmtime())
        print(f"{name}: periodic-ocp solve {args.problem} on an empty cache (started {t0} UTC) ...", flush=True)
        out[name] = dict(first_run(SETTINGS[name], args.problem), started_utc=t0, problem=args.problem)
        print(f"{name}: {out[name]['status']} in {out[name]['wall_s']:.0f} s, {out[name]['compiler_s']:.0f} s "
              f"of compiler time over {len(out[name]['compiles'])} libraries", flush=True)
    results_name = "first_run" if args.problem == "walker" else f"first_run_{args.problem}"
    previous = RESULTS_DIR / f"{results_name}.json"
    if previous.exists():  # the runs of the settings not rerun, and the record before this one, stay
        before = json.loads(previous.read_text())
        for name, row in before.get("results", {}).items():
            if name not in out and name != "before":
                out[name] = row
        out["before"] = {"date": before.get("date"), "results": {k: v for k, v in before.get("results", {}).items()
                                                                 if k != "before"}}
    path = write_results(results_name, out)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
