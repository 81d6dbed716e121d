"""The paper's claims at a scale, as benchmark results: every job of ``python -m sb3_bcql.reproduce``, its report.

Runs the scale's jobs one at a time, experiment by experiment in the order main, attacks, robustness, lambda, beta
(the attack sweep, the costliest evaluation, right after the models it needs, so that an interrupted run has it).
Datasets and trained models live under ``benchmarks/_work/``; each finished job's record (a small JSON file) is
also copied to ``results/reproduce_<scale>_jobs/``, which is kept in the repository: a later run, on this machine
or another, starts from those records and runs only the jobs that have none (the models the remaining jobs need
are trained again, with the same seeds). ``--hours`` stops starting jobs after that long, so that a run can be
spread over several sittings; ``--tasks`` runs some tasks' jobs only.

When every job it was asked for has a record, it writes the report as ``results/reproduce_<scale>.md`` (with the
machine, the command and when the jobs finished), its plots as ``results/reproduce_<scale>_<plot>.png`` and every
job's record in ``results/reproduce_<scale>.json``.

Run: ``python benchmarks/bench_reproduce.py [--scale cpu] [--hours H] [--tasks Hopper-v5-medium]``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import shutil
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import RESULTS, WORK, write_results  # noqa: E402

ORDER = ("main", "attacks", "robustness", "lambda", "beta")


def warn_of_other_builds(scale, out: pathlib.Path, tasks: list[tuple[str, str]]) -> None:
    """Build the missing datasets of ``tasks`` and say which of their finished records trained on another build of
    their task's data than the one here (a dataset rebuilt on another machine may differ): the report flags such
    tasks."""
    from collections import Counter

    from sb3_bcql.common.data import dataset_fingerprint
    from sb3_bcql.reproduce.jobs import jobs, prepare, read_record
    from sb3_bcql.reproduce.scales import dataset_id

    prepare(scale, tasks)
    for env_id, level in tasks:
        here = dataset_fingerprint(dataset_id(scale.for_task(env_id, level), env_id, level))
        others: Counter[str] = Counter()
        for job in jobs(scale):
            record = read_record(job, out) if (job.env_id, job.level) == (env_id, level) else None
            if record is not None and (record.get("dataset") or {}).get("fingerprint") != here:
                others[(record.get("dataset") or {}).get("fingerprint", "not recorded")] += 1
        if others:
            print(
                f"warning: {sum(others.values())} finished records of {env_id}-{level} trained on another build of "
                f"its data ({dict(others)}) than this one ({here}); the report flags the task. To redo them on "
                "this build, delete their files from the kept records.",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="cpu", choices=["tiny", "cpu", "paper"])
    parser.add_argument("--hours", type=float, default=None, help="start no job after this many hours")
    parser.add_argument("--tasks", nargs="+", default=None, help="run only these tasks' jobs (<env id>-<level>)")
    parser.add_argument("--report-only", action="store_true", help="write the report of the records there are")
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql.reproduce import jobs, run_jobs
    from sb3_bcql.reproduce.__main__ import main as reproduce
    from sb3_bcql.reproduce.jobs import check_results_folder, read_record
    from sb3_bcql.reproduce.report import load_results
    from sb3_bcql.reproduce.scales import SCALES

    th.set_num_threads(2)
    scale = SCALES[args.scale]
    unknown = sorted(set(args.tasks or ()) - set(scale.task_names))
    if unknown:
        sys.exit(f"error: {unknown} are not tasks of the {scale.name} scale ({', '.join(scale.task_names)})")
    out = WORK / f"reproduce-{args.scale}"
    kept = RESULTS / f"reproduce_{args.scale}_jobs"
    check_results_folder(scale, kept, record=False)  # the kept records are of these settings, or there are none
    for record in kept.rglob("*.json"):  # resume from the kept records
        target = out / record.relative_to(kept)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(record, target)
    check_results_folder(scale, out)
    kept.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        selected_tasks = [task for task in scale.tasks if args.tasks is None or "-".join(task) in args.tasks]
        warn_of_other_builds(scale, out, selected_tasks)
    shutil.copyfile(out / "scale.json", kept / "scale.json")

    start = time.perf_counter()
    selected = [job for job in jobs(scale) if args.tasks is None or job.task in args.tasks]
    ordered = sorted(selected, key=lambda job: ORDER.index(job.experiment))
    stopped = False
    for job in [] if args.report_only else ordered:
        if read_record(job, out) is not None:
            continue
        if args.hours is not None and time.perf_counter() - start > 3600 * args.hours:
            print(f"stopping after {args.hours:g} h: the next run resumes from {kept}", flush=True)
            stopped = True
            break
        run_jobs(scale, out, [job], log=lambda line: print(line, flush=True))
        target = job.path(kept)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(job.path(out), target)
    missing = [job.name for job in selected if read_record(job, out) is None]
    if stopped or (missing and not args.report_only):
        print(f"{len(missing)} jobs still to run; no report written", flush=True)
        return

    reproduce(["--scale", args.scale, "--out", str(out), "--report"])
    report = pathlib.Path(out / "report.md")
    records, _ = load_results(scale, out)
    finished = sorted(record["finished"] for record in records.values() if "finished" in record)
    when = " to ".join(
        datetime.datetime.fromisoformat(t).strftime("%Y-%m-%d %H:%M UTC") for t in (finished[0], finished[-1])
    )
    name = f"reproduce_{args.scale}"
    text = report.read_text()
    for plot in re.findall(r"\]\(([a-z_]+\.png)\)", text):
        shutil.copyfile(out / plot, RESULTS / f"{name}_{plot}")
        text = text.replace(f"]({plot})", f"]({name}_{plot})")
    text = text.replace(
        "# The paper's claims",
        f"The jobs finished from {when}; their records are kept in `{kept.name}/`.\n\n## The paper's claims",
        1,
    )
    settings = json.loads((out / "scale.json").read_text())
    path = write_results(name, text, {"scale": settings, "records": records})
    print(path)


if __name__ == "__main__":
    main()
