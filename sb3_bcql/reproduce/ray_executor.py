"""The jobs of a scale as Ray tasks: ``python -m sb3_bcql.reproduce --executor ray [--address ADDR]``.

The driver (the process that runs the command) schedules; Ray's workers, on this machine or on a cluster's nodes,
run the jobs. Per task of the scale, the data build runs first, then the ``main`` jobs (they save the models the
others reuse), then the task's other jobs, as :func:`~sb3_bcql.reproduce.jobs.run_jobs` orders them on one
machine. A worker sends its job's record back; the driver checks it like a record read from disk
(:func:`~sb3_bcql.reproduce.jobs.record_problem`) and writes it whole into the results folder, so the records need
no folder shared between the nodes and a job killed midway leaves none half-written. A job that raises, or whose
worker dies, is run again up to ``retries`` times, then listed as failed; the others go on. A rerun skips the jobs
that have a record.

What a node needs: the package installed, the datasets' root at the driver's ``MINARI_DATASETS_PATH`` (passed to
the workers; a job builds a missing dataset itself, under a lock, and the builder gives the same data on every
CPU) and the results folder's path writable for the models the jobs save. Shared between the nodes (NFS), that
folder lets later jobs load the ``main`` jobs' models instead of training them again.

A local instance (no address) is bound to the loopback address (:func:`~sb3_bcql.common.ray_cluster.connect`).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import socket
import time
from collections.abc import Callable
from typing import Any

from sb3_bcql.common.ray_cluster import RayClusterError, connect
from sb3_bcql.common.save_util import write_json
from sb3_bcql.reproduce.jobs import Job, check_results_folder, jobs, prepare, read_record, record_problem, run_job
from sb3_bcql.reproduce.scales import Scale

#: the job kinds whose resources ``--resources`` sets: ``build`` (a task's datasets: a SAC behaviour learner and
#: its rollouts) and each experiment's jobs
BUILD = "build"

#: the folder of the results folder where a worker notes each start of a job (host, process, time); the driver
#: removes a job's note when it writes its record, so what is left names the jobs running or lost
STARTS = ".starts"


class RayExecutorError(RayClusterError):
    """The Ray executor cannot start: Ray missing, an address that answers no Ray cluster, bad resources."""


@dataclasses.dataclass(frozen=True)
class Resources:
    """What one job of a kind asks of a node: Ray places it where they are free.

    :param cpus: CPU cores (also the job's torch threads)
    :param gpus: GPUs, a fraction to share one between jobs (``0.25``: four jobs a GPU)
    """

    cpus: float = 1.0
    gpus: float = 0.0

    @classmethod
    def parse(cls, text: str) -> tuple[str, Resources]:
        """``KIND=CPUS[,GPUS]`` (``main=4,1``) as ``(kind, resources)``.

        :raises RayExecutorError: where the text is not of that form
        """
        kind, _, amounts = text.partition("=")
        parts = amounts.split(",")
        try:
            numbers = [float(part) for part in parts]
        except ValueError:
            numbers = []
        if not kind or not 1 <= len(numbers) <= 2 or any(n < 0 for n in numbers) or numbers[0] <= 0:
            raise RayExecutorError(
                f"--resources {text!r} is not KIND=CPUS[,GPUS] with CPUS > 0 and GPUS >= 0 (e.g. main=4,1 or "
                "build=2): KIND is build or an experiment."
            )
        return kind, cls(*numbers)


def check_settings(resources: dict[str, Resources], retries: int) -> None:
    """Refuse a job kind of ``resources`` that is none (:data:`BUILD` or an experiment) and negative ``retries``.

    :raises RayExecutorError: saying which
    """
    from sb3_bcql.reproduce.registry import REGISTRY

    unknown = sorted(set(resources) - {BUILD, *REGISTRY})
    if unknown:
        raise RayExecutorError(
            f"--resources names {', '.join(unknown)}, which is no job kind: the kinds are {BUILD}, "
            f"{', '.join(REGISTRY)}."
        )
    if retries < 0:
        raise RayExecutorError(f"--retries must be 0 or more, not {retries}")


def accept_record(job: Job, record: Any, results: pathlib.Path) -> str | None:
    """Check the record a worker sent back for ``job`` as one read from disk is checked
    (:func:`~sb3_bcql.reproduce.jobs.record_problem`) and write it whole into ``results``, its start note removed.

    :return: what is wrong with it (then nothing is written), or ``None``
    """
    problem = record_problem(job, record, f"The record job {job.name} sent back")
    if problem is None:
        write_json(job.path(results), record)
        _start_note(results, job).unlink(missing_ok=True)
    return problem


def _start_note(results: pathlib.Path, job: Job) -> pathlib.Path:
    return results / STARTS / f"{job.name.replace('/', '__')}.log"


def _build(scale: Scale, task: tuple[str, str], threads: int) -> list[str]:
    """A Ray task: build ``task``'s missing datasets."""
    import torch as th

    th.set_num_threads(threads)
    return prepare(scale, [task])


def _run(scale: Scale, job: Job, results: str, threads: int) -> dict[str, Any]:
    """A Ray task: run ``job`` (noting its start) and return its record, with where and on which attempt it ran."""
    import torch as th

    th.set_num_threads(threads)
    note = _start_note(pathlib.Path(results), job)
    note.parent.mkdir(parents=True, exist_ok=True)
    with open(note, "a") as file:  # one line a start: a rerun after a worker died reads the earlier lines
        file.write(f"{socket.gethostname()} {os.getpid()} {time.time():.3f}\n")
    attempt = len(note.read_text().splitlines())
    record = run_job(scale, job, pathlib.Path(results), write=False)
    record["executor"] = {"name": "ray", "host": socket.gethostname(), "pid": os.getpid(), "attempt": attempt}
    return record


def run_jobs_on_ray(
    scale: Scale,
    results: pathlib.Path,
    selected: list[Job] | None = None,
    address: str | None = None,
    resources: dict[str, Resources] | None = None,
    retries: int = 2,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> list[tuple[str, str]]:
    """Run ``selected`` (default: every job of ``scale``) that have no record on the Ray cluster at ``address`` (a
    local instance where ``None``), writing each record into ``results`` as it comes back.

    :param resources: per job kind (:data:`BUILD` or an experiment), what one job asks; a kind not given asks
        :class:`Resources`' defaults (1 CPU, no GPU)
    :param retries: how many times a job that raised, or whose worker died, is started again before it is listed
        as failed
    :param progress: show a progress bar over the jobs
    :return: the failed jobs, as ``(name, the error's last line)``
    :raises RayExecutorError: before any job, where Ray cannot start or a kind of ``resources`` is unknown
    """
    resources = dict(resources or {})
    check_settings(resources, retries)
    results = results.absolute()
    check_results_folder(scale, results)
    todo = [job for job in (jobs(scale) if selected is None else selected) if read_record(job, results) is None]
    if not todo:
        return []
    started = connect(address)
    import ray
    from tqdm.auto import tqdm

    def remote(function: Callable[..., Any], kind: str) -> Any:
        asked = resources.get(kind, Resources())
        return ray.remote(num_cpus=asked.cpus, num_gpus=asked.gpus, max_retries=retries, retry_exceptions=True)(
            function
        ).options(name=kind)

    def threads(kind: str) -> int:
        return max(1, int(resources.get(kind, Resources()).cpus))

    tasks = list(dict.fromkeys((job.env_id, job.level) for job in todo))
    main = {task: [j for j in todo if (j.env_id, j.level) == task and j.experiment == "main"] for task in tasks}
    rest = {task: [j for j in todo if (j.env_id, j.level) == task and j.experiment != "main"] for task in tasks}
    mains_left = {task: len(main[task]) for task in tasks}  # a task's other jobs start when it reaches 0
    pending: dict[Any, tuple[tuple[str, str], Job | None]] = {}
    failed: list[tuple[str, str]] = []
    bar = tqdm(total=len(todo), desc="jobs", unit="job", disable=not progress)

    def submit(task: tuple[str, str], batch: list[Job]) -> None:
        for job in batch:
            ref = remote(_run, job.experiment).remote(scale, job, str(results), threads(job.experiment))
            pending[ref] = (task, job)

    def fail(name: str, error: str) -> None:
        failed.append((name, error))
        log(f"failed {name}: {error}")
        bar.update(1)
        bar.set_postfix(failed=len(failed))

    try:
        for task in tasks:
            pending[remote(_build, BUILD).remote(scale, task, threads(BUILD))] = (task, None)
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            task, job = pending.pop(ref)
            try:
                value = ray.get(ref)
            except ray.exceptions.RayError as error:  # raised in the task (its last line), or its worker lost
                message = str(error).strip().splitlines()[-1] if str(error).strip() else type(error).__name__
                if job is None:  # the data build: its jobs would fail on it too
                    for lost in main[task] + rest[task]:
                        fail(lost.name, f"building {task[0]}-{task[1]}'s data failed: {message}")
                    continue
                fail(job.name, message)
            else:
                if job is None:
                    if value:
                        log(f"built {', '.join(value)}")
                    submit(task, main[task])
                    if not mains_left[task]:
                        submit(task, rest[task])
                    continue
                problem = accept_record(job, value, results)
                if problem is not None:
                    fail(job.name, problem)
                else:
                    bar.update(1)
                    log(f"done {job.name} in {value['seconds']:.0f} s on {value['executor']['host']}")
            if job is not None and job.experiment == "main":  # done or failed: once all are, the others start
                mains_left[task] -= 1
                if not mains_left[task]:
                    submit(task, rest[task])
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return failed
