"""``python -m sb3_bcql.reproduce``: run the paper's experiments at a scale and write the report.

    python -m sb3_bcql.reproduce --scale tiny                 # every job, then the report (seconds)
    python -m sb3_bcql.reproduce --scale cpu --out results/cpu
    python -m sb3_bcql.reproduce --scale paper --list         # the jobs, one per line, numbered
    python -m sb3_bcql.reproduce --scale paper --prepare      # build the datasets once, before spreading jobs
    python -m sb3_bcql.reproduce --scale paper --job 17       # one job (e.g. $SLURM_ARRAY_TASK_ID)
    python -m sb3_bcql.reproduce --scale paper --report       # merge whatever has finished into the report

Every job writes ``<out>/<experiment>/<task>/<variant>/seed<k>.json``; a job whose file exists is skipped.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from sb3_bcql.reproduce.jobs import SCALES, jobs, prepare, run_job
from sb3_bcql.reproduce.report import write_report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.reproduce", description=__doc__.splitlines()[0])
    parser.add_argument("--scale", choices=sorted(SCALES), default="tiny")
    parser.add_argument("--out", default=None, help="the results folder (default: reproduce-<scale>)")
    what = parser.add_mutually_exclusive_group()
    what.add_argument("--list", action="store_true", help="list the jobs and whether each has finished")
    what.add_argument("--job", type=int, default=None, help="run only the job of this number (see --list)")
    what.add_argument("--prepare", action="store_true", help="build the scale's missing datasets, then stop")
    what.add_argument("--report", action="store_true", help="write the report from the finished jobs only")
    args = parser.parse_args(argv)
    scale = SCALES[args.scale]
    results = pathlib.Path(args.out or f"reproduce-{scale.name}")
    every = jobs(scale)
    if args.list:
        for number, job in enumerate(every):
            print(f"{number}\t{job.name}\t{'done' if job.path(results).is_file() else 'to run'}")
        return
    if args.prepare:
        built = prepare(scale)
        print(f"built {', '.join(built)}" if built else "every dataset is there")
        return
    if args.job is not None:
        if not 0 <= args.job < len(every):
            sys.exit(f"error: --job must be in 0..{len(every) - 1} at the {scale.name} scale (see --list)")
        selected = [every[args.job]]
    elif args.report:
        selected = []
    else:
        selected = every
    for job in selected:
        if job.path(results).is_file():
            print(f"skip {job.name} (done)")
            continue
        record = run_job(scale, job, results)
        print(f"done {job.name} in {record['seconds']:.0f} s")
    if args.job is None:
        print(f"report: {write_report(scale, results)}")


if __name__ == "__main__":
    main()
