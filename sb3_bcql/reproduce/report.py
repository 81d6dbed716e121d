"""The report of the paper's claims, from whatever job results exist: each experiment's section in the registry's
order (:mod:`sb3_bcql.reproduce.sections`), the verdicts of the claims first."""

from __future__ import annotations

import pathlib
from collections import Counter, defaultdict
from typing import Any

from sb3_bcql.common.save_util import write_text
from sb3_bcql.reproduce.jobs import check_results_folder, jobs, read_record, recorded_fingerprint
from sb3_bcql.reproduce.registry import REGISTRY
from sb3_bcql.reproduce.scales import Scale
from sb3_bcql.reproduce.sections import BOOTSTRAP_REPS


def load_results(scale: Scale, results: pathlib.Path) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """The records of the finished jobs of ``scale`` by job name, and the names of the missing ones."""
    check_results_folder(scale, results, record=False)
    found, missing = {}, []
    for job in jobs(scale):
        record = read_record(job, results)
        if record is not None:
            found[job.name] = record
        else:
            missing.append(job.name)
    return found, missing


def _setting(value: Any) -> str:
    """A task setting as the report's header writes it: ``64x64`` for layers, ``40`` for ``40.0``."""
    if isinstance(value, (list, tuple)):
        return "x".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)


def datasets_paragraph(records: dict[str, dict[str, Any]]) -> list[str]:
    """Which build of each task's dataset its records trained on, by the fingerprint of its transitions (a record
    made before records kept it counts as not recorded); a task whose records span several builds is flagged, since
    its figures then pool models trained on different data."""
    builds: dict[str, Counter[str | None]] = defaultdict(Counter)
    for record in records.values():
        builds[f"{record['env_id']}-{record['level']}"][recorded_fingerprint(record)] += 1
    if not builds:
        return []
    parts, mixed = [], []
    for task, counts in builds.items():
        found = ", ".join(
            f"{'not recorded' if f is None else f'`{f}`'} ({n} record{'' if n == 1 else 's'})"
            for f, n in counts.most_common()
        )
        parts.append(f"{task}: {found}")
        if len(counts) > 1:
            mixed.append(task)
    line = "Data each task's records trained on, by the fingerprint of its transitions: " + "; ".join(parts) + "."
    if mixed:
        line += (
            f" **{', '.join(mixed)}: records from more than one build of the data** (or some made before records "
            "kept the fingerprint); their figures pool models trained on data that may differ."
        )
    return [line, ""]


def write_report(scale: Scale, results: pathlib.Path) -> pathlib.Path:
    """Write ``<results>/report.md`` (and its plots) from the finished jobs; return its path."""
    records, missing = load_results(scale, results)
    lines = [
        f"# The paper's claims at the `{scale.name}` scale",
        "",
        f"{len(records)} of {len(records) + len(missing)} jobs finished"
        + (f" (missing: {', '.join(missing[:10])}{' ...' if len(missing) > 10 else ''})" if missing else "")
        + f". Tasks: {', '.join(scale.task_names)}; seeds {list(scale.seeds)}; {scale.steps} gradient steps per "
        f"model, nets {'x'.join(map(str, scale.net_arch))}, {scale.episodes} evaluation episodes"
        + "".join(
            f"; {task}: " + ", ".join(f"{key.replace('_', ' ')} {_setting(value)}" for key, value in settings.items())
            for task, settings in scale.task_settings.items()
        )
        + f". BCQL's boundary term: `{scale.estimator}`"
        + (
            f" (compared: {', '.join(f'`{e}`' for e in scale.compared_estimators)})"
            if scale.compared_estimators
            else ""
        )
        + ". Scores are D4RL-normalised; ± is the sample standard deviation over seeds (ddof=1); aggregates are "
        f"over tasks and seeds, with 95% stratified-bootstrap intervals ({BOOTSTRAP_REPS} replications); each claim "
        "is judged on the paired differences, one per (task, seed), their mean's 95% bootstrap interval against 0.",
        "",
        *datasets_paragraph(records),
    ]
    claims: list[str] = []
    by_kind: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for record in records.values():
        by_kind[record["experiment"]].append(record)
    body = []
    for experiment in scale.experiments:  # the registry's order
        section, verdicts = REGISTRY[experiment].section(scale, by_kind[experiment], results)
        body += section
        claims += verdicts
    seconds = sum(record["seconds"] for record in records.values())
    lines += ["## The claims", "", *claims, "", *body, f"Compute: {seconds / 3600:.2f} h over the finished jobs.", ""]
    path = results / "report.md"
    write_text(path, "\n".join(lines))
    return path
