"""The runs behind the paper's claims as independent jobs: listing them, preparing their data, running one.

A job is one (experiment, task, variant, seed). It writes one JSON file into the results folder, needs no
other job's output (it trains any model it needs that is not saved yet, see
:mod:`sb3_bcql.reproduce.experiments`), and is skipped when its file exists; so any scheduler (a SLURM job array,
a Ray cluster, a shell loop) can run them in any order, on any number of machines sharing the folder. The
``main`` jobs come first: run before the others, they save the models the others reuse.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import pathlib
import time
import warnings
from typing import Any

from sb3_bcql.common.save_util import write_json
from sb3_bcql.reproduce.registry import REGISTRY
from sb3_bcql.reproduce.scales import Scale, dataset_id


@dataclasses.dataclass(frozen=True)
class Job:
    """One run: its result file is ``<results>/<name>.json``."""

    experiment: str
    env_id: str
    level: str
    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.experiment}/{self.task}/{self.variant}/seed{self.seed}"

    @property
    def task(self) -> str:
        return f"{self.env_id}-{self.level}"

    def path(self, results: pathlib.Path) -> pathlib.Path:
        return results / f"{self.name}.json"


def jobs(scale: Scale) -> list[Job]:
    """Every job of ``scale``, in a fixed order (``--job K`` is the K-th): experiment by experiment, ``main``
    first, then task by task (the tasks the experiment runs on), seed by seed (the experiment's seeds)."""
    return [
        Job(experiment, env_id, level, variant, seed)
        for experiment in scale.experiments
        for env_id, level in scale.tasks
        if REGISTRY[experiment].runs_on(scale, f"{env_id}-{level}")
        for seed in REGISTRY[experiment].seeds(scale)
        for variant in REGISTRY[experiment].variants(scale)
    ]


def prepare(scale: Scale, tasks: list[tuple[str, str]] | None = None) -> list[str]:
    """Build the datasets of ``scale`` that are missing (run once before spreading jobs over machines); ``tasks``:
    only those ``(env id, level)`` tasks' (a job builds its own task's data only).

    Safe when several jobs call it at once: each dataset is checked and built under its lock
    (:func:`~sb3_bcql.common.data.dataset_lock`), so the first job builds it and the others wait, then find it.

    :return: the ids this call built
    """
    import minari

    from sb3_bcql.common.data import dataset_lock
    from sb3_bcql.datasets import build_datasets, cut_coverage_hole
    from sb3_bcql.reproduce.experiments import HOLE_SUFFIX

    built = []
    for env_id, level in scale.tasks if tasks is None else tasks:
        task = scale.for_task(env_id, level)
        levels = [level]
        if "ood" in scale.experiments and task.ood_level != level:  # another policy's states
            levels.append(task.ood_level)
        for data_level in levels:
            dataset = dataset_id(task, env_id, data_level)
            with dataset_lock(dataset):
                if dataset in minari.list_local_datasets():
                    continue
                build_datasets(
                    env_id,
                    [data_level],
                    n_steps=task.data_steps,
                    sac_timesteps=task.sac_steps,
                    namespace=task.namespace,
                    progress=False,
                    medium_score=task.medium_score,
                )
            built.append(dataset)
        if "coverage" in scale.experiments and f"{env_id}-{level}" in task.coverage_cut:
            hole = dataset_id(task, env_id, f"{level}{HOLE_SUFFIX}")
            with dataset_lock(hole):
                if hole not in minari.list_local_datasets():
                    dimension, _, side = task.coverage_cut[f"{env_id}-{level}"]
                    source = dataset_id(task, env_id, level)
                    cut_coverage_hole(source, hole, dimension, task.coverage_percentile, side)
                    built.append(hole)
    return built


def measure(scale: Scale, job: Job, results: pathlib.Path) -> dict[str, Any]:
    """What ``job`` measures (its experiment's ``run``, :mod:`sb3_bcql.reproduce.registry`), without writing it."""
    experiment = REGISTRY[job.experiment]
    value = experiment.variants(scale)[job.variant]
    return experiment.run(scale.for_task(job.env_id, job.level), results, job.env_id, job.level, value, job.seed)


def dataset_identity(scale: Scale, env_id: str, level: str) -> dict[str, str]:
    """The id of the dataset a task of ``scale`` trains on and its :func:`~sb3_bcql.common.data.dataset_fingerprint`,
    kept in each job's record: a report can then tell records trained on different builds of a task's data apart."""
    from sb3_bcql.common.data import dataset_fingerprint

    dataset = dataset_id(scale.for_task(env_id, level), env_id, level)
    return {"id": dataset, "fingerprint": dataset_fingerprint(dataset)}


def recorded_fingerprint(record: dict[str, Any]) -> str | None:
    """The fingerprint of the data a job's record trained on, ``None`` for a record made before records kept it."""
    return (record.get("dataset") or {}).get("fingerprint")


def run_job(scale: Scale, job: Job, results: pathlib.Path, write: bool = True) -> dict[str, Any]:
    """Run ``job`` and write its result file (written whole, under a temporary name first); ``write=False``: only
    return the record (a scheduler that gathers records writes them where it keeps them)."""
    import torch as th

    prepare(scale, [(job.env_id, job.level)])
    start = time.perf_counter()
    record: dict[str, Any] = {"job": job.name, **dataclasses.asdict(job), "scale": scale.name}
    record.update(measure(scale, job, results))
    record["dataset"] = dataset_identity(scale, job.env_id, job.level)
    record["seconds"] = time.perf_counter() - start
    record["finished"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    record["torch_threads"] = th.get_num_threads()
    if write:
        write_json(job.path(results), record)
    return record


def read_record(job: Job, results: pathlib.Path) -> dict[str, Any] | None:
    """The record of ``job`` in ``results``, or ``None`` where there is none or it is unusable: a file that is no
    JSON object, or whose ``job`` is not the one its path names, gets a warning naming it and counts as not
    done (a run repairs it, a report lists it as missing)."""
    path = job.path(results)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        warnings.warn(f"The record {path} cannot be read ({error}): job {job.name} counts as not done.", stacklevel=2)
        return None
    problem = record_problem(job, record, f"The record {path}")
    if problem is not None:
        warnings.warn(problem, stacklevel=2)
        return None
    return record


def record_problem(job: Job, record: Any, what: str) -> str | None:
    """Why ``record`` (a record's JSON, described as ``what`` in the message) is not a usable record of ``job``,
    ``None`` where it is: the checks of :func:`read_record`, applied as well to a record that a job run elsewhere
    sends back before it is written."""
    if not isinstance(record, dict) or record.get("job") != job.name:
        found = record.get("job") if isinstance(record, dict) else type(record).__name__
        return f"{what} is not job {job.name}'s (it says {found!r}): the job counts as not done."
    for field, value in dataclasses.asdict(job).items():
        if record.get(field) != value or type(record.get(field)) is not type(value):
            return (
                f"{what} says {field} {record.get(field)!r}, but it should be job {job.name}'s ({field} {value!r}): "
                "the record is malformed, and the job counts as not done."
            )
    bad = _unusable_number(record)
    if bad is not None:
        return (
            f"{what} holds {bad[1]!r} at {bad[0]}: a result must be a finite number of magnitude below "
            f"{MAX_RECORD_MAGNITUDE:g}. The record is malformed, and job {job.name} counts as not done."
        )
    return None


#: the largest magnitude of a number in a record (returns, scores, seconds): a larger one is a broken run or an
#: edited file, and would overflow the report's means to inf
MAX_RECORD_MAGNITUDE = 1e12


def _unusable_number(value: Any, where: str = "the top level") -> tuple[str, Any] | None:
    """The first number in ``value`` (a record's JSON) that is NaN, infinite or beyond
    :data:`MAX_RECORD_MAGNITUDE`, as ``(where, number)``; ``None`` where there is none."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return None if math.isfinite(value) and abs(value) <= MAX_RECORD_MAGNITUDE else (where, value)
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, item in items:
        found = _unusable_number(item, f"{where} > {key}" if where != "the top level" else str(key))
        if found is not None:
            return found
    return None


class ResultsFolderError(ValueError):
    """A results folder holds the results of other settings than the scale's."""


def _settings_by_task(settings: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each task's settings, the shared ones with its ``task_settings`` applied, from a scale's settings as
    ``scale.json`` keeps them. The list of tasks is not among them: adding a task changes no other task's results."""
    shared = {key: value for key, value in settings.items() if key not in ("tasks", "task_settings", "experiments")}
    overrides = settings.get("task_settings") or {}
    tasks = settings.get("tasks") or []
    return {f"{env_id}-{level}": {**shared, **overrides.get(f"{env_id}-{level}", {})} for env_id, level in tasks}


def _task_folders(results: pathlib.Path, task: str) -> list[pathlib.Path]:
    """The folders of ``results`` that hold something of ``task``: its records per experiment, its models."""
    if not results.is_dir():
        return []
    from sb3_bcql.reproduce.experiments import HOLE_SUFFIX

    return sorted(
        folder / name
        for folder in results.iterdir()
        for name in (task, f"{task}{HOLE_SUFFIX}")  # its records, its models and those trained on its data's hole
        if (folder / name).is_dir() and any((folder / name).iterdir())
    )


def check_results_folder(scale: Scale, results: pathlib.Path, record: bool = True) -> None:
    """Refuse a results folder that holds results of a task made with other settings than the scale's (a job
    whose file exists would be skipped, its stale result reported as this scale's; a saved model would be reused);
    record the settings in ``<results>/scale.json`` where there are none yet or where they changed only for tasks
    the folder holds nothing of (a task added to the scale, or one whose results were removed to redo it).
    Which experiments run is not a setting: ``--experiments`` may select a different part on every call.
    ``record=False``: only check."""
    settings = {k: v for k, v in json.loads(json.dumps(dataclasses.asdict(scale))).items() if k != "experiments"}
    path = results / "scale.json"
    if path.is_file():
        try:
            saved = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            raise ResultsFolderError(
                f"{path} cannot be read ({error}): give another --out, or remove that folder to start again."
            ) from None
        if saved == settings:
            return
        try:
            before = _settings_by_task(saved)
        except (TypeError, ValueError, AttributeError):  # not a dict, or not a scale's fields
            raise ResultsFolderError(f"{path} holds no settings: give another --out, or remove that folder.") from None
        now = _settings_by_task(settings)
        dropped = {task: found for task in before if task not in now and (found := _task_folders(results, task))}
        if dropped:  # recording this scale's settings would lose theirs
            remove = ", ".join(str(folder) for folders in dropped.values() for folder in folders)
            raise ResultsFolderError(
                f"The results folder {results} holds results of {', '.join(dropped)}, which the {scale.name} scale "
                f"does not run (it runs {', '.join(now)}): give another --out, or remove {remove}."
            )
        for task, task_settings in now.items():
            folders = [] if task_settings == before.get(task) else _task_folders(results, task)
            if not folders:
                continue
            remove = ", ".join(str(folder) for folder in folders)
            if task not in before:
                raise ResultsFolderError(
                    f"The results folder {results} holds results of {task} but not the settings they were made with "
                    f"({path} does not list the task): remove {remove} to run that task with these settings, or "
                    "give another --out."
                )
            old = before[task]
            differing = sorted(
                key for key in task_settings.keys() | old.keys() if task_settings.get(key) != old.get(key)
            )
            raise ResultsFolderError(
                f"The results folder {results} holds results of other settings for {task} ({', '.join(differing)} "
                f"differ, e.g. {differing[0]} {old.get(differing[0])!r} there, {task_settings.get(differing[0])!r} "
                f"here): remove {remove} (its records and models) to redo that task with these settings, or give "
                "another --out."
            )
    if record:
        write_json(path, settings)


def run_jobs(scale: Scale, results: pathlib.Path, selected: list[Job] | None = None, log: Any = print) -> None:
    """Run ``selected`` (default: every job of ``scale``), skipping those whose result file exists."""
    check_results_folder(scale, results)
    for job in jobs(scale) if selected is None else selected:
        if read_record(job, results) is not None:
            log(f"skip {job.name} (done)")
            continue
        record = run_job(scale, job, results)
        log(f"done {job.name} in {record['seconds']:.0f} s")
