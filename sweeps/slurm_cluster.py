"""A Dask cluster on SLURM for `ccdt sweep --scheduler`, through dask-jobqueue.

    pip install dask-jobqueue
    python sweeps/slurm_cluster.py --jobs 32 --queue compute --account myproject
    ccdt sweep sweeps/example2_mc100k.toml --scheduler tcp://HOST:8786 --out /shared/mc100k

Each SLURM job runs one single-threaded Dask worker (the engine's layout: one device,
one task thread); `--out` must be on a filesystem that the jobs see.
"""

from __future__ import annotations

import argparse


def make_cluster(*, jobs: int = 32, queue: str = "compute", account: str | None = None,
                 memory: str = "4GB", walltime: str = "02:00:00"):
    """The SLURMCluster, scaled to `jobs` workers (one per job; 0 submits nothing)."""
    from dask_jobqueue import SLURMCluster

    cluster = SLURMCluster(
        queue=queue, account=account, cores=1, processes=1, memory=memory,
        walltime=walltime, job_extra_directives=["--cpus-per-task=1"],
        worker_extra_args=["--nthreads", "1"],
        job_script_prologue=["export JAX_PLATFORMS=cpu"],
    )
    if jobs:
        cluster.scale(jobs=jobs)
    return cluster


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=32)
    parser.add_argument("--queue", default="compute")
    parser.add_argument("--account")
    parser.add_argument("--memory", default="4GB")
    parser.add_argument("--walltime", default="02:00:00")
    args = parser.parse_args()
    cluster = make_cluster(jobs=args.jobs, queue=args.queue, account=args.account,
                           memory=args.memory, walltime=args.walltime)
    print(cluster.job_script())
    print(f"scheduler: {cluster.scheduler_address}", flush=True)
    input("the cluster runs until you press Enter\n")
    cluster.close()


if __name__ == "__main__":
    main()
