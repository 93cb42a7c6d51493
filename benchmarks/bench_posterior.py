"""Benchmark of the posterior-covariance step: factorize + selected inversion of the ring Hessian.

Times :func:`periodic_ocp.linalg.blocks.selected_inverse` (block LDL^T plus Takahashi's recursion) on
random SPD block-cyclic-tridiagonal matrices for several ring sizes N at block sizes k = 2 and
k = 20, fits the log-log slope of time vs N (the algorithm is O(N k^3), so ~1), and compares the
BLAS-single-threaded loop against the default threading at one size.

Run from the repository root::

    python -m benchmarks.bench_posterior           # full sweep -> benchmarks/results/posterior.json
    python -m benchmarks.bench_posterior --quick    # smaller sweep, same file
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys

import numpy as np
from threadpoolctl import threadpool_info

from benchmarks.harness import measure, write_results
from periodic_ocp.linalg.blocks import dense_from_blocks, factorize, selected_inverse

FULL_N = (100, 300, 1000, 3000, 10000)
QUICK_N = (100, 300, 1000)
BLOCK_SIZES = (2, 20)


def random_spd_blocks(n: int, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random SPD block-cyclic matrix. The dense eigenvalues are out of reach at N k = 2e5, so
    SPD-ness comes from a Gershgorin shift; the timing does not depend on the values."""
    rng = np.random.default_rng(seed)
    d = rng.standard_normal((n, k, k))
    d = d + d.transpose(0, 2, 1)
    s = rng.standard_normal((n, k, k))
    # Row sums of |A| off the diagonal: own block, sub[i] (A[i+1, i]) and sub[i-1]^T (A[i-1, i]).
    off = (np.abs(d).sum(axis=2) - np.abs(np.diagonal(d, axis1=1, axis2=2))
           + np.abs(s).sum(axis=1) + np.abs(np.roll(s, 1, axis=0)).sum(axis=2))
    d += (off.max() + 1.0 - np.diagonal(d, axis1=1, axis2=2).min()) * np.eye(k)
    return d, s


def accuracy(k: int) -> float:
    """Max error of the selected inverse vs the dense inverse (relative to its max-abs), N = 100."""
    d, s = random_spd_blocks(100, k, seed=1)
    z = np.linalg.inv(dense_from_blocks(d, s))
    s_diag, s_sub = selected_inverse(d, s)
    n = d.shape[0]
    err = 0.0
    for i in range(n):
        j = (i + 1) % n
        err = max(err, np.abs(s_diag[i] - z[i * k:(i + 1) * k, i * k:(i + 1) * k]).max(),
                  np.abs(s_sub[i] - z[j * k:(j + 1) * k, i * k:(i + 1) * k]).max())
    return float(err / np.abs(z).max())


def loglog_slope(ns, ts) -> float:
    return float(np.polyfit(np.log(ns), np.log(ts), 1)[0])


def compare_threading(n: int, repeat: int, label: str = "") -> dict:
    """selected_inverse with BLAS limited to one thread vs BLAS's default thread count."""
    out = {}
    for k in BLOCK_SIZES:
        d, s = random_spd_blocks(n, k)
        fns = {True: lambda: selected_inverse(d, s, single_thread=True),
               False: lambda: selected_inverse(d, s, single_thread=False)}
        for fn in fns.values():
            fn()  # warm-up
        # Alternate the two variants run by run, so drifting load on the machine hits both alike.
        runs = {True: [], False: []}
        for _ in range(repeat):
            for key, fn in fns.items():
                runs[key] += measure(fn, warmup=0, repeat=1)["runs_s"]
        one, dflt = ({"median_s": statistics.median(r), "min_s": min(r), "max_s": max(r),
                      "runs_s": r} for r in (runs[True], runs[False]))
        out[f"k={k}"] = {"N": n, "k": k, "single_thread": one, "default_threads": dflt,
                         "speedup_of_single_thread": dflt["median_s"] / one["median_s"]}
        print(f"k={k:3d} N={n}{' (' + label + ')' if label else ''}: threadpool_limits(1) "
              f"{one['median_s']:.4f} s, default BLAS threads {dflt['median_s']:.4f} s "
              f"(x{dflt['median_s'] / one['median_s']:.2f})")
    return out


class busy_core:
    """Context running one busy-looping Python process (ours, ended on exit)."""

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc):
        self.proc.terminate()
        self.proc.wait()


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N up to 1000, 3 runs each")
    args = ap.parse_args(argv)
    load_start = os.getloadavg()
    ns = QUICK_N if args.quick else FULL_N
    repeat = 3 if args.quick else 5
    thread_n = 1000 if args.quick else 3000

    sweep = {}
    for k in BLOCK_SIZES:
        rows = []
        for n in ns:
            d, s = random_spd_blocks(n, k)
            # Small sizes are cheap and the most sensitive to a noisy machine: more runs there.
            reps = repeat if n > 1000 else 3 * repeat
            full = measure(lambda: selected_inverse(d, s), warmup=1, repeat=reps)
            fact = measure(lambda: factorize(d, s), warmup=1, repeat=reps)
            assert np.all(np.isfinite(full["last"][0])), "selected inverse produced non-finite"
            rows.append({"N": n, "k": k, "selected_inverse": full, "factorize": fact,
                         "median_s": full["median_s"],
                         "median_s_per_node": full["median_s"] / n})
            print(f"k={k:3d} N={n:6d}  factorize+selinv {full['median_s']:.4f} s "
                  f"({1e6 * full['median_s'] / n:6.1f} us/node)   "
                  f"factorize alone {fact['median_s']:.4f} s")
        t = [r["median_s"] for r in rows]
        big = [(r["N"], r["median_s"]) for r in rows if r["N"] >= 1000]
        sweep[f"k={k}"] = {
            "rows": rows,
            "loglog_slope": loglog_slope(ns, t),
            "loglog_slope_N_ge_1000": loglog_slope(*zip(*big)) if len(big) >= 2 else None,
            "accuracy_vs_dense_N100": accuracy(k),
        }
        res = sweep[f"k={k}"]
        print(f"k={k:3d} log-log slope of time vs N: {res['loglog_slope']:.3f}"
              f"   max rel error vs dense at N=100: {res['accuracy_vs_dense_N100']:.1e}")

    threads = compare_threading(thread_n, repeat=9)
    # Multi-threaded BLAS on tiny blocks suffers most when the cores are shared (parallel jobs,
    # a test runner, another solve): repeat the comparison with one core kept busy.
    with busy_core():
        threads_busy = compare_threading(QUICK_N[-1] if args.quick else 1000, repeat=5,
                                         label="one core busy")

    results = {
        # Other processes on the machine distort the threaded-BLAS timings most of all.
        # (1/5/15-minute load averages; this benchmark itself adds ~1 by the end).
        "load_average_at_start": list(load_start),
        "load_average_at_end": list(os.getloadavg()),
        "what": "selected_inverse(diag, sub) = factorize + Takahashi selected inversion, "
                "random SPD block-cyclic matrices; median of timed runs",
        "quick": args.quick,
        "repeat": f"{repeat} runs for N > 1000, {3 * repeat} for N <= 1000",
        "blas": [{key: lib.get(key) for key in ("internal_api", "num_threads", "version")}
                 for lib in threadpool_info() if lib.get("user_api") == "blas"],
        "sweep": sweep,
        "threadpool_limits_1_vs_default": threads,
        "threadpool_limits_1_vs_default_one_core_busy": threads_busy,
    }
    path = write_results("posterior", results, paper={
        "note": "the paper gives no timings for this step; the expected cost is O(N k^3), "
                "i.e. a log-log slope of ~1 in N"})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
