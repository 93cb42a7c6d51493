"""Studies on Dask against the serial path, in one run: the same study on one process
(``workers=1``) and on a two-worker local cluster, with identical results required.

Cases (``python -m benchmarks.bench_studies [oscillator|pendulum|walker ...]``, default all):

1. ``oscillator``: a 32-start multistart of the paper's oscillator;
2. ``pendulum``: the double pendulum's 16-start multistart (its distinct cycles and counts);
3. ``walker``: a 9-point speed sweep 1.6 to 2.4 m/s, chained, with one anchor (2.0, the
   problem's own speed: one chain each way) and with two (1.8 and 2.2: four chains).

Each parallel run is on a running two-worker ``LocalCluster`` (the study given its scheduler's
address) after a warm-up study there, as the serial runs follow a warm-up in this process, so
both measure the study and not the workers' imports; a study that starts its own cluster
(``workers=2``) is timed once besides, start and shutdown included. The walker's sweeps run once
each way without a warm-up (each a minute or more; both then build their rings in the run). Identity: every row's cost
to 1e-12 relative, status, iterations and start the same. Writes
``benchmarks/results/studies.json``.
"""

from __future__ import annotations

import sys
import time

from distributed import Client, LocalCluster

from benchmarks.harness import measure, write_results
from periodic_ocp.studies.multistart import multistart
from periodic_ocp.studies.sweep import sweep

SPEEDS = [round(1.6 + 0.1 * k, 10) for k in range(9)]


def same_rows(a, b) -> bool:
    """Whether two studies' rows agree: costs to 1e-12 relative, the rest exactly."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        for k in ("status", "iterations", "start", "converged", "cycle"):
            if x.get(k) != y.get(k):
                return False
        if abs(x["cost"] - y["cost"]) > 1e-12 * abs(x["cost"]):
            return False
    return True


def compare(label: str, study, address: str, repeat: int, serial_repeat: int, warmup: int = 1,
            own_cluster: bool = True) -> dict:
    """The study serially and on the cluster at ``address``: medians, speed-up, identity; with
    ``own_cluster`` once more on a cluster of its own (start and shutdown timed)."""
    print(f"{label}: serial ...", flush=True)
    serial = measure(lambda: study(workers=1), warmup=warmup, repeat=serial_repeat)
    print(f"{label}: serial median {serial['median_s']:.2f} s; two workers ...", flush=True)
    parallel = measure(lambda: study(scheduler=address), warmup=warmup, repeat=repeat)
    own, own_s = parallel["last"], float("nan")
    if own_cluster:
        t0 = time.perf_counter()
        own = study(workers=2)
        own_s = time.perf_counter() - t0
    identical = same_rows(serial["last"].rows, parallel["last"].rows) and same_rows(serial["last"].rows, own.rows)
    out = dict(serial_median_s=serial["median_s"], serial_runs_s=serial["runs_s"],
               parallel_median_s=parallel["median_s"], parallel_runs_s=parallel["runs_s"],
               speedup=serial["median_s"] / parallel["median_s"], own_cluster_s=own_s,
               speedup_with_cluster_start=serial["median_s"] / own_s, identical=identical,
               tasks=len(serial["last"].rows), status=serial["last"].status)
    if "cycles" in serial["last"].extra:
        out["cycles"] = [dict(seeds=c["seeds"], count=c["count"], cost=c["cost"],
                              largest_multiplier=c.get("largest_multiplier")) for c in serial["last"].extra["cycles"]]
    if serial["last"].kind == "sweep":
        out["points"] = [{k: r.get(k) for k in ("speed", "start", "status", "iterations", "cost", "mean_cycle_rate",
                                                 "com_speed_mean", "worst_loaded_slide_over_step")} for r in serial["last"].rows]
    print(f"{label}: {out['speedup']:.2f}x on a running cluster ({out['parallel_median_s']:.2f} s), "
          f"{out['speedup_with_cluster_start']:.2f}x with its own cluster ({own_s:.2f} s); identical {identical}",
          flush=True)
    return out


def main(cases) -> None:
    results = {}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster):
        address = cluster.scheduler_address
        if "oscillator" in cases:
            results["oscillator_multistart_32"] = compare(
                "oscillator 32 starts", lambda **kw: multistart("oscillator", 32, progress=False, log=lambda s: None,
                                                                **kw), address, repeat=5, serial_repeat=5)
        if "pendulum" in cases:
            results["double_pendulum_multistart_16"] = compare(
                "double pendulum 16 starts", lambda **kw: multistart("double_pendulum", 16, progress=False,
                                                                     log=lambda s: None, **kw),
                address, repeat=3, serial_repeat=3)
        if "walker" in cases:
            for anchors in ([2.0], [1.8, 2.2]):
                results[f"walker_speed_sweep_9_anchors_{'_'.join(map(str, anchors))}"] = compare(
                    f"walker sweep, anchors {anchors}",
                    lambda a=anchors, **kw: sweep("walker", {"speed": SPEEDS}, chain="speed", anchors=a,
                                                  progress=False, log=lambda s: None, **kw),
                    address, repeat=1, serial_repeat=1, warmup=0, own_cluster=False)
    path = write_results("studies", results)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["oscillator", "pendulum", "walker"])
