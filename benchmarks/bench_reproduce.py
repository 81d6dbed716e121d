"""The paper's claims at a scale, as benchmark results: every job of ``python -m sb3_bcql.reproduce``, its report.

Runs the scale's jobs one at a time, experiment by experiment in the order main, estimators, ood, coverage, attacks,
robustness, lambda, beta (the checks of what the boundary term does and of the states off the data first, right after
the models they need, so that an interrupted run has them).
Datasets and trained models live under ``benchmarks/_work/``; each finished job's record (a small JSON file) is
also copied to ``results/reproduce_<scale>_jobs/``, which is kept in the repository: a later run, on this machine
or another, starts from those records and runs only the jobs that have none (the models the remaining jobs need
are trained again, with the same seeds). ``--hours`` stops starting jobs after that long, so that a run can be
spread over several sittings; ``--tasks`` runs some tasks' jobs only, and reports on those tasks alone;
``--experiments`` runs some experiments' jobs only (their records kept, no report).

When every job it was asked for has a record, it writes the report as ``results/reproduce_<scale>.md`` (with the
machine, the command and when the jobs finished), its plots as ``results/reproduce_<scale>_<plot>.png`` and every
job's record in ``results/reproduce_<scale>.json``.

``--verify`` checks, before resuming on another machine, that it trains the models the kept records describe: it
retrains each task's first CQL and compares it with its record (minutes per task; a dataset's fingerprint alone
says the data agree, not that training takes the same floating-point paths).

Run: ``python benchmarks/bench_reproduce.py [--scale cpu] [--hours H] [--tasks Hopper-v5-medium] [--experiments beta]
[--verify]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import pathlib
import re
import shutil
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import RESULTS, WORK, scale_tasks, write_results  # noqa: E402

ORDER = ("main", "estimators", "ood", "coverage", "attacks", "robustness", "lambda", "beta")


def warn_of_other_builds(scale, out: pathlib.Path, tasks: list[tuple[str, str]]) -> None:
    """Build the missing datasets of ``tasks`` and say which of their finished records trained on another build of
    their task's data than the one here (a dataset rebuilt on another machine may differ): the report flags such
    tasks."""
    from collections import Counter, defaultdict

    from sb3_bcql.reproduce.jobs import dataset_identity, jobs, prepare, read_record, recorded_fingerprint

    prepare(scale, tasks)
    here = {task: dataset_identity(scale, *task)["fingerprint"] for task in tasks}
    others: dict[tuple[str, str], Counter[str | None]] = defaultdict(Counter)
    for job in jobs(scale):
        task = (job.env_id, job.level)
        record = read_record(job, out) if task in here else None
        if record is not None and recorded_fingerprint(record) != here[task]:
            others[task][recorded_fingerprint(record)] += 1
    for (env_id, level), counts in others.items():
        found = {"not recorded" if f is None else f: n for f, n in counts.items()}
        print(
            f"warning: {sum(counts.values())} finished records of {env_id}-{level} trained on another build of "
            f"its data ({found}) than this one ({here[(env_id, level)]}); the report flags the task. To redo them on "
            "this build, delete their files from the kept records.",
            flush=True,
        )


def verify(scale, kept: pathlib.Path, tasks: list[tuple[str, str]]) -> bool:
    """Retrain each of ``tasks``' ``main/<task>/cql/seed0`` here, into a scratch folder, and compare what it measures
    with its kept record, value for value: kept records made on another machine describe the models this one trains
    only where both the data and the training's floating-point paths agree. Says, per task, which values differ;
    ``True`` when none does."""
    import tempfile

    from sb3_bcql.reproduce.jobs import jobs, measure, prepare, read_record

    prepare(scale, tasks)
    agree = True
    for job in jobs(scale):
        if (job.experiment, job.variant, job.seed) != ("main", "cql", 0) or (job.env_id, job.level) not in tasks:
            continue
        record = read_record(job, kept)
        if record is None:
            print(f"{job.name}: no kept record to compare with", flush=True)
            continue
        with tempfile.TemporaryDirectory(dir=WORK) as scratch:
            here = json.loads(json.dumps(measure(scale, job, pathlib.Path(scratch))))
        differ = sorted(key for key, value in here.items() if record.get(key) != value)
        agree = agree and not differ
        if differ:
            print(f"{job.name}: differs from its kept record in {differ}", flush=True)
            for key in differ:
                print(f"  {key}: kept {record.get(key)!r}, here {here[key]!r}", flush=True)
        else:
            print(f"{job.name}: reproduces its kept record ({', '.join(sorted(here))})", flush=True)
    return agree


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scale", default="cpu", choices=["tiny", "cpu", "paper"])
    parser.add_argument("--hours", type=float, default=None, help="start no job after this many hours")
    parser.add_argument("--tasks", nargs="+", default=None, help="run only these tasks' jobs (<env id>-<level>)")
    parser.add_argument(
        "--experiments",
        nargs="+",
        choices=ORDER,
        default=None,
        help="run only these experiments' jobs (no report: that takes every experiment)",
    )
    parser.add_argument("--report-only", action="store_true", help="write the report of the records there are")
    parser.add_argument(
        "--verify",
        action="store_true",
        help="retrain each task's main/<task>/cql/seed0 and check it reproduces its kept record, then stop",
    )
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql.reproduce import jobs, run_jobs
    from sb3_bcql.reproduce.jobs import check_results_folder, read_record
    from sb3_bcql.reproduce.report import load_results, write_report
    from sb3_bcql.reproduce.scales import SCALES

    th.set_num_threads(2)
    scale = SCALES[args.scale]
    selected_tasks = scale_tasks(scale, args.tasks)
    out = WORK / f"reproduce-{args.scale}"
    kept = RESULTS / f"reproduce_{args.scale}_jobs"
    check_results_folder(scale, kept, record=False)  # the kept records are of these settings, or there are none
    if args.verify:
        sys.exit(0 if verify(scale, kept, selected_tasks) else 1)
    for record in kept.rglob("*.json"):  # resume from the kept records
        target = out / record.relative_to(kept)
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(record, target)
    check_results_folder(scale, out)
    kept.mkdir(parents=True, exist_ok=True)
    if not args.report_only:
        warn_of_other_builds(scale, out, selected_tasks)
    shutil.copyfile(out / "scale.json", kept / "scale.json")

    start = time.perf_counter()
    selected = [
        job
        for job in jobs(scale)
        if (args.tasks is None or job.task in args.tasks)
        and (args.experiments is None or job.experiment in args.experiments)
    ]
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
    if args.experiments is not None:
        print("the selected experiments' jobs have their records; a run of every experiment writes the report")
        return

    # the report of the selected tasks (all of them by default): a task not run yet leaves the others' judged
    reported = (
        scale if args.tasks is None else dataclasses.replace(
            scale, tasks=tuple(selected_tasks),
            task_settings={t: v for t, v in scale.task_settings.items() if t in args.tasks},
            coverage_cut={t: v for t, v in scale.coverage_cut.items() if t in args.tasks},
        )
    )  # fmt: skip
    report = write_report(reported, out)
    records, _ = load_results(reported, out)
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
