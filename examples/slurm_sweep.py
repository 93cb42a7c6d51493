"""A walker speed sweep on a Slurm cluster, through dask-jobqueue.

Run it on the cluster's login node, in the environment the jobs will use:

    python -m pip install ".[cluster]"      # periodic_ocp, Dask and dask-jobqueue
    python examples/slurm_sweep.py --out /shared/walker-speed

Each Slurm job is one Dask worker of one core (a solve is single-threaded); the script asks for
up to ``--jobs`` of them, runs the sweep, writes the study directory (on a file system the login
node sees) and releases the jobs. Stopped (Ctrl-C, a time limit), run it again with ``--resume``:
the finished points are not solved again.

What the workers need: the same Python environment as this script (periodic_ocp installed, at
the same version: a worker builds the problem itself from its name), and a compile cache. Point
``PERIODIC_OCP_CACHE`` at a directory on the shared file system and every worker uses the same
libraries, each compiled once by whichever worker needs it first (the others wait on its lock);
without a shared cache each machine compiles its own once, into its own ``~/.cache/periodic_ocp``.
"""

import argparse
import os

from dask_jobqueue import SLURMCluster
from distributed import Client

from periodic_ocp.studies.sweep import sweep


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the study's directory (shared file system)")
    p.add_argument("--resume", action="store_true", help="complete a stopped study")
    p.add_argument("--jobs", type=int, default=8, help="Slurm jobs (one worker each, default 8)")
    p.add_argument("--queue", default=None, help="the Slurm partition (default: the cluster's)")
    p.add_argument("--cache", default=None, help="a shared compile cache (default: $PERIODIC_OCP_CACHE)")
    args = p.parse_args()
    cache = args.cache or os.environ.get("PERIODIC_OCP_CACHE")
    prologue = [f"export PERIODIC_OCP_CACHE={cache}"] if cache else []
    cluster = SLURMCluster(cores=1, processes=1, memory="4GB", walltime="02:00:00", queue=args.queue,
                           job_script_prologue=prologue)
    cluster.adapt(minimum_jobs=1, maximum_jobs=args.jobs)
    with Client(cluster) as client:
        print("dashboard:", client.dashboard_link)
        speeds = [1.6 + 0.05 * k for k in range(17)]
        study = sweep("walker", {"speed": speeds}, chain="speed", anchors=[1.8, 2.0, 2.2],
                      scheduler=cluster.scheduler_address, out=args.out, resume=args.resume)
    cluster.close()
    print(f"{study.status}: {study.computed} points solved, {study.reused} found done; table {study.table[0]}")


if __name__ == "__main__":  # Dask starts processes: the guard keeps them from running the sweep
    main()
