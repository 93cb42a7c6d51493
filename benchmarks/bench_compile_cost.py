"""What a robot's node libraries cost to build: per library its instructions, its C and its
compile time at the quick flags (-O0) and the default ones (-O1), one library at a time (issue
31, item 6: no library of a 30-state robot over about five minutes at any level)::

    python -m benchmarks.bench_compile_cost                       # solo8 and examples/legged/anymal.py
    python -m benchmarks.bench_compile_cost --problems examples/legged/hyq.py

Each library is compiled once per flag level into a fresh cache directory (no warm-up: a warm-up
would make the timed build a cached one), through the project's own compile path
(:func:`periodic_ocp.compiled.codegen.compiled`); ``compile_s`` is the compiler's wall time and
``cpu_s`` the children's CPU time, the steadier figure on a shared machine. Writes
``benchmarks/results/compile_cost.json``.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

from benchmarks.harness import measure, write_results

PROBLEMS = ("solo8", "examples/legged/anymal.py")


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def library_costs(problem_spec: str) -> dict:
    """Per node library of ``problem_spec`` (a registered name or a file): instructions, MB of
    C and the build at each flag level."""
    from periodic_ocp import load_problem
    from periodic_ocp.compiled.codegen import compiled
    from periodic_ocp.compiled.keys import DEFAULT_FLAGS, QUICK_FLAGS
    from periodic_ocp.ring.node_derivatives import NodeFunctions

    problem = load_problem(problem_spec)
    nodes = NodeFunctions(problem)
    rows = {}
    for name in nodes.names("gauss-newton"):
        f = nodes.function(name)
        row = dict(instructions=f.n_instructions())
        for level, flags in (("O0", QUICK_FLAGS), ("O1", DEFAULT_FLAGS)):
            with tempfile.TemporaryDirectory(prefix="periodic_ocp_compile_cost_") as cache:
                cpu0 = _children_cpu()
                timing = measure(lambda: compiled(f, flags, cache), warmup=0, repeat=1)
                _, info = timing["last"]
                row[level] = dict(compile_s=info["compiler_seconds"], cpu_s=_children_cpu() - cpu0,
                                  wall_s=timing["median_s"])
                if "c_mb" not in row:
                    row["c_mb"] = _c_size(f)
        rows[name] = row
        print(f"{problem_spec} {name}: {row['instructions']} instructions, {row['c_mb']:.2f} MB of C, "
              f"-O0 {row['O0']['compile_s']:.1f} s, -O1 {row['O1']['compile_s']:.1f} s "
              f"({row['O1']['cpu_s']:.1f} s of CPU)", flush=True)
    return dict(n=problem.n, libraries=rows,
                largest_O1_s=max(r["O1"]["compile_s"] for r in rows.values()),
                total_O1_cpu_s=sum(r["O1"]["cpu_s"] for r in rows.values()))


def _c_size(f) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        here = os.getcwd()
        os.chdir(tmp)
        try:
            path = f.generate(f"{f.name()}.c", {"with_header": False})
            return os.path.getsize(path) / 1e6
        finally:
            os.chdir(here)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--problems", default=",".join(PROBLEMS), help=f"comma-separated (default {','.join(PROBLEMS)})")
    args = ap.parse_args(argv)
    out = {}
    for spec in [p.strip() for p in args.problems.split(",") if p.strip()]:
        t0 = time.strftime("%H:%M:%S", time.gmtime())
        out[spec] = dict(library_costs(spec), started_utc=t0)
    path = write_results("compile_cost", out)
    print(f"wrote {path}")
    return out


if __name__ == "__main__":
    main()
