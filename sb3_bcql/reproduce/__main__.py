"""``python -m sb3_bcql.reproduce``: run the paper's experiments at a scale and write the report.

    python -m sb3_bcql.reproduce --scale tiny                 # every job, then the report (seconds)
    python -m sb3_bcql.reproduce --scale cpu --out results/cpu
    python -m sb3_bcql.reproduce --scale cpu --experiments main lambda   # some experiments only
    python -m sb3_bcql.reproduce --scale paper --list         # the jobs, one per line, numbered
    python -m sb3_bcql.reproduce --scale paper --prepare      # build the datasets once, before spreading jobs
    python -m sb3_bcql.reproduce --scale paper --job 17       # one job (e.g. $SLURM_ARRAY_TASK_ID)
    python -m sb3_bcql.reproduce --scale paper --report       # merge whatever has finished into the report
    python -m sb3_bcql.reproduce --scale paper --executor ray --address HEAD:6379 --resources main=4,1
                                                              # every job as a task of a Ray cluster

Every job writes ``<out>/<experiment>/<task>/<variant>/seed<k>.json``; a job whose file exists is skipped. The
models the jobs share are saved under ``<out>/models/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib

from sb3_bcql.common.cli import refuse
from sb3_bcql.reproduce.jobs import ResultsFolderError, check_results_folder, jobs, prepare, read_record, run_jobs
from sb3_bcql.reproduce.report import write_report
from sb3_bcql.reproduce.scales import EXPERIMENTS, SCALES


def check_writable(folder: pathlib.Path) -> None:
    """Make the results folder (where missing) and check that a file can be written in it, before any job runs.

    :raises ResultsFolderError: with the folder and the reason
    """
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-check.{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as error:
        raise ResultsFolderError(
            f"The results folder {folder} cannot be made or written ({error.strerror or error}): pick another --out."
        ) from None


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.reproduce", description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=sorted(SCALES), default="tiny")
    parser.add_argument("--out", default=None, help="the results folder (default: reproduce-<scale>)")
    parser.add_argument(
        "--experiments",
        nargs="+",
        choices=EXPERIMENTS,
        default=None,
        help="run and report only these (the job numbers of --list and --job follow the selection)",
    )
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--list", action="store_true", help="list the jobs and whether each has finished")
    what.add_argument("--job", type=int, default=None, help="run only the job of this number (see --list)")
    what.add_argument("--prepare", action="store_true", help="build the scale's missing datasets, then stop")
    what.add_argument("--report", action="store_true", help="write the report from the finished jobs only")
    parser.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local: the jobs one after another in this process; ray: as tasks of a Ray cluster",
    )
    parser.add_argument("--address", default=None, help="with --executor ray: the cluster's HOST:PORT (default: a "
                        "local instance bound to the loopback address)")  # fmt: skip
    parser.add_argument("--resources", nargs="+", default=[], metavar="KIND=CPUS[,GPUS]",
                        help="with --executor ray: what one job of a kind (build or an experiment) asks (default 1 "
                        "CPU, no GPU), e.g. main=4,1 robustness=2,0.25")  # fmt: skip
    parser.add_argument("--retries", type=int, default=2, help="with --executor ray: how many times a failed job is "
                        "started again before it is listed as failed (default 2)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.executor == "local" and (args.address or args.resources):
        parser.error("--address and --resources are options of --executor ray")
    scale = SCALES[args.scale]
    if args.experiments:
        scale = dataclasses.replace(scale, experiments=tuple(e for e in EXPERIMENTS if e in args.experiments))
    results = pathlib.Path(args.out or f"reproduce-{scale.name}")
    if args.executor == "ray":
        from sb3_bcql.common.ray_cluster import RayClusterError, check_address
        from sb3_bcql.reproduce.ray_executor import Resources, check_settings

        try:
            resources = dict(Resources.parse(text) for text in args.resources)
            check_settings(resources, args.retries)
            if args.address is not None:
                check_address(args.address)  # before any job, also for --list and --report
        except RayClusterError as error:
            refuse(f"{error}")
    try:
        check_results_folder(scale, results, record=False)  # before any work
        if not (args.list or args.report):
            check_writable(results)
    except ResultsFolderError as error:
        refuse(f"{error}")
    every = jobs(scale)
    if args.list:
        for number, job in enumerate(every):
            print(f"{number}\t{job.name}\t{'done' if read_record(job, results) is not None else 'to run'}")
        return
    if args.prepare:
        built = prepare(scale)
        print(f"built {', '.join(built)}" if built else "every dataset is there")
        return
    if args.job is not None:
        if not 0 <= args.job < len(every):
            refuse(f"--job must be in 0..{len(every) - 1} at the {scale.name} scale (see --list)")
        selected = [every[args.job]]
    elif args.report:
        print(f"report: {write_report(scale, results)}")
        return
    else:
        selected = every
    failed: list[tuple[str, str]] = []
    if args.executor == "local":
        run_jobs(scale, results, selected)
    else:
        from sb3_bcql.common.ray_cluster import RayClusterError
        from sb3_bcql.reproduce.ray_executor import run_jobs_on_ray

        try:
            failed = run_jobs_on_ray(scale, results, selected, args.address, resources, args.retries)
        except RayClusterError as error:
            refuse(f"{error}")
        if failed:
            print(f"{len(failed)} jobs failed after {args.retries} retries (a rerun tries them again):")
            for name, reason in failed:
                print(f"  {name}: {reason}")
    if args.job is None:
        print(f"report: {write_report(scale, results)}")
    if failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
