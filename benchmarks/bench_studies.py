"""Studies on Dask against the serial path, in one run: the same study on one process
(``workers=1``) and on a two-worker local cluster, with identical results required.

Cases (``python -m benchmarks.bench_studies [oscillator|pendulum|walker ...]``, default all):

1. ``oscillator``: a 32-start multistart of the paper's oscillator;
2. ``pendulum``: the double pendulum's 16-start multistart (its distinct cycles and counts);
3. ``walker``: a 9-point speed sweep 1.6 to 2.4 m/s, chained, with one anchor (2.0, the
   problem's own speed: one chain each way) and with two (1.8 and 2.2: four chains);
4. ``receding``: 20 rollouts of the walker's receding-horizon policy (a plan every step of every
   rollout), sharded over the workers;
5. ``memory``: 100,000 rollouts of the oscillator on two workers, the resident memory of every
   process (this one, the workers, the nannies) sampled every 0.1 s, its peak summed over them.

Each parallel run is on a running two-worker ``LocalCluster`` (the study given its scheduler's
address) after a warm-up study there, as the serial runs follow a warm-up in this process, so
both measure the study and not the workers' imports; a study that starts its own cluster
(``workers=2``) is timed once besides, start and shutdown included. The walker's sweeps run once
each way without a warm-up (each a minute or more; both then build their rings in the run). Identity: every row's cost
to 1e-12 relative, status, iterations and start the same. Writes
``benchmarks/results/studies.json``.
"""

from __future__ import annotations

import json
import sys
import threading
import time

import numpy as np

from distributed import Client, LocalCluster

from benchmarks.harness import RESULTS_DIR, measure, write_results
from periodic_ocp import RingResult, load_plan, load_problem, solve
from periodic_ocp.studies.multistart import multistart
from periodic_ocp.studies.rollout_batches import simulate_rollouts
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


def same_rollouts(a, b) -> bool:
    """Every per-rollout number and rate equal (nan equal to nan: a standard error of one rollout)."""
    return (np.array_equal(a.per_rollout, b.per_rollout) and np.array_equal(a.fate, b.fate)
            and np.array_equal(a.fate_step, b.fate_step)
            and np.array_equal([a.closed_loop_rate, a.closed_loop_stderr], [b.closed_loop_rate, b.closed_loop_stderr],
                               equal_nan=True))


def receding(address: str, steps: int = 100, rollouts: int = 20) -> dict:
    """The walker's receding-horizon policy, ``rollouts`` rollouts of ``steps`` steps: the serial
    path (one run in this process, one thread, as a worker runs) against the shards on the
    cluster at ``address``."""
    problem = load_problem("walker")
    gait = RESULTS_DIR / "walker_gait.npz"  # bench_receding's gait (bench_walker writes it)
    if not gait.exists():
        from periodic_ocp.solver.recipe import solve_recipe
        solve_recipe(problem, load_plan("walker"))[0].save(gait)
    result = RingResult.load(gait)
    # 3 % of the model's noise and no neighbourhood watch, as bench_receding runs it (the receding
    # policy kept 10 of 10 walking there); under the model's own noise every rollout falls at once
    settings = dict(steps=steps, seed=3, noise_scale=0.03, neighbourhood=None,
                    policy_options=dict(horizon=20, iterations=3))
    t0 = time.perf_counter()
    one = simulate_rollouts(result, problem, "receding", rollouts=rollouts, workers=1, progress=False,
                            **settings).extra["rollouts"]
    serial_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    study = simulate_rollouts(result, problem, "receding", rollouts=rollouts, scheduler=address, progress=False,
                              shard=rollouts // 2, **settings)  # a shard a worker, as simulate's default
    parallel_s = time.perf_counter() - t0
    out = dict(steps=steps, rollouts=rollouts, serial_s=serial_s, parallel_s=parallel_s, speedup=serial_s / parallel_s,
               identical=same_rollouts(one, study.extra["rollouts"]), fates=one.summary()["fates"],
               closed_loop_rate=one.closed_loop_rate)
    print(f"walker receding: {out['speedup']:.2f}x ({serial_s:.1f} s against {parallel_s:.1f} s); "
          f"identical {out['identical']}", flush=True)
    return out


def memory(rollouts: int = 100_000, steps: int = 500) -> dict:
    """Peak resident memory, summed over every process of the study, of ``rollouts`` oscillator
    rollouts on two workers (shards of at most 5,000)."""
    import psutil

    problem = load_problem("oscillator")
    result = solve(problem, seed=0, plan=load_plan("oscillator"))
    me, peak, done = psutil.Process(), [0], threading.Event()

    def sample():
        while not done.is_set():
            total = 0
            for p in [me, *me.children(recursive=True)]:
                try:
                    total += p.memory_info().rss
                except psutil.Error:  # a process that ended between the listing and the reading
                    pass
            peak[0] = max(peak[0], total)
            time.sleep(0.1)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    t0 = time.perf_counter()
    study = simulate_rollouts(result, problem, "nearest", rollouts=rollouts, steps=steps, seed=1, workers=2,
                              progress=False, log=lambda s: None)
    seconds = time.perf_counter() - t0
    done.set()
    watcher.join()
    roll = study.extra["rollouts"]
    out = dict(rollouts=rollouts, steps=steps, shards=len(study.rows), seconds=seconds, peak_rss_bytes=peak[0],
               peak_rss_gb=peak[0] / 1e9, fates=roll.summary()["fates"], closed_loop_rate=roll.closed_loop_rate,
               closed_loop_stderr=roll.closed_loop_stderr)
    print(f"100k rollouts: peak {out['peak_rss_gb']:.3f} GB over all processes, {seconds:.1f} s", flush=True)
    return out


def main(cases) -> None:
    path = RESULTS_DIR / "studies.json"
    results = json.loads(path.read_text())["results"] if path.exists() else {}  # the cases not rerun stay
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
        if "receding" in cases:
            results["walker_receding_20_rollouts"] = receding(address)
    if "memory" in cases:
        results["oscillator_100k_rollouts_memory"] = memory()
    path = write_results("studies", results)
    print(f"wrote {path}")


if __name__ == "__main__":
    main(sys.argv[1:] or ["oscillator", "pendulum", "walker", "receding", "memory"])
