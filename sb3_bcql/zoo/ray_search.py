"""``-optimize`` on a Ray cluster: ``python -m sb3_bcql.train ... -optimize --ray-workers N [--ray-address ADDR]``.

The way rl_zoo3 spreads a search over machines, placed by Ray: each of ``N`` Ray tasks runs the same command
without the Ray flags, in a process of its own, and all of them sample, train and prune trials of one Optuna study
kept in ``--storage``, until the study holds ``--n-trials`` trials (rl_zoo3's ``--max-total-trials``, counted over
every worker). The pruner, the sampler, the objective (``--objective ope`` needs no env) and the outputs of each
worker are those of a run on one machine; the driver then prints the study's best trial.

The study is kept where ``--storage`` says: an RDB URL (``sqlite:///study.db`` on one machine, a PostgreSQL or
MySQL server for a cluster) or a journal file (a path ending in ``.log``, on a folder every node shares). Without
it, a journal file ``<log folder>/<algo>/<study name>.log``. Without ``--study-name``, a new study named after
the algorithm, the env and the time; give the name again to continue it.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import socket
import subprocess
import sys
import time
from typing import Any

from sb3_bcql.common.ray_cluster import RayClusterError, check_address, connect

#: set in a search worker's environment (``host:pid`` of its Ray task): each trial it runs records it as its
#: ``worker`` user attribute
WORKER_ENV = "SB3_BCQL_RAY_WORKER"


def split_ray_flags(argv: list[str]) -> tuple[dict[str, Any] | None, list[str]]:
    """Take the Ray flags out of a ``sb3_bcql.train`` command line: ``(their values, the rest)``; ``None`` where
    ``--ray-workers`` is not given (the search runs here, as rl_zoo3's)."""
    parser = argparse.ArgumentParser(prog="sb3-bcql-train", add_help=False, allow_abbrev=False)
    parser.add_argument("--ray-workers", type=int, default=None)
    parser.add_argument("--ray-address", default=None)
    parser.add_argument("--ray-cpus-per-worker", type=float, default=1.0)
    parser.add_argument("--ray-gpus-per-worker", type=float, default=0.0)
    known, rest = parser.parse_known_args(argv)
    if known.ray_workers is None:
        if known.ray_address is not None:
            parser.error("--ray-address needs --ray-workers N (the number of search workers)")
        return None, rest
    return vars(known), rest


def _zoo_flags(rest: list[str]) -> argparse.Namespace:
    """The rl_zoo3 flags of ``rest`` that a search on Ray reads (the others pass through to the workers)."""
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("-optimize", "--optimize-hyperparameters", action="store_true", dest="optimize")
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("-f", "--log-folder", default="logs")
    parser.add_argument("--n-trials", type=int, default=500)
    parser.add_argument("--max-total-trials", type=int, default=None)
    parser.add_argument("--storage", default=None)
    parser.add_argument("--study-name", default=None)
    parser.add_argument("--seed", type=int, default=-1)
    return parser.parse_known_args(rest)[0]


def _without(argv: list[str], flags: tuple[str, ...]) -> list[str]:
    """``argv`` without ``flags`` and the value after each."""
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg in flags:
            skip = True
        elif not any(arg.startswith(f"{flag}=") for flag in flags):
            out.append(arg)
    return out


def _storage(storage: str) -> Any:
    """``--storage`` as Optuna takes it (a journal file for a path ending in ``.log``, as rl_zoo3 reads it)."""
    import optuna

    if storage.endswith(".log"):
        pathlib.Path(storage).parent.mkdir(parents=True, exist_ok=True)
        return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))  # type: ignore[attr-defined]
    return storage


def _search_worker(argv: list[str], cwd: str, threads: int) -> int:
    """A Ray task: one search worker, ``python -m sb3_bcql.train <argv>`` in a process of its own (its output goes to
    the task's log, which Ray shows on the driver); its exit status."""
    env = {**os.environ, WORKER_ENV: f"{socket.gethostname()}:{os.getpid()}", "OMP_NUM_THREADS": str(threads)}
    command = [sys.executable, "-m", "sb3_bcql.train", *argv]
    return subprocess.run(command, cwd=cwd if os.path.isdir(cwd) else None, env=env, check=False).returncode


def run_search_on_ray(argv: list[str], ray_flags: dict[str, Any]) -> None:
    """Run ``-optimize``'s trials of the ``sb3_bcql.train`` command line ``argv`` (Ray flags taken out) on
    ``ray_flags["ray_workers"]`` Ray tasks, then print the study's outcome.

    :raises RayClusterError: before any trial, where the command is no search, the flags are out of range or Ray
        cannot start
    """
    import optuna

    zoo = _zoo_flags(argv)
    workers = ray_flags["ray_workers"]
    if not zoo.optimize:
        raise RayClusterError(
            "--ray-workers spreads -optimize's trials over Ray: add -optimize, or drop --ray-workers."
        )
    if workers < 1 or ray_flags["ray_cpus_per_worker"] <= 0 or ray_flags["ray_gpus_per_worker"] < 0:
        raise RayClusterError(
            "--ray-workers must be 1 or more, --ray-cpus-per-worker more than 0 and --ray-gpus-per-worker 0 or more "
            f"(got {workers}, {ray_flags['ray_cpus_per_worker']:g}, {ray_flags['ray_gpus_per_worker']:g})"
        )
    total = zoo.max_total_trials if zoo.max_total_trials is not None else zoo.n_trials
    if total < 1:
        raise RayClusterError(f"the search needs 1 trial or more (--n-trials / --max-total-trials gives {total})")
    if ray_flags["ray_address"] is not None:
        check_address(ray_flags["ray_address"], "--ray-address")
    name = zoo.study_name or f"{zoo.algo}-{zoo.env}-{time.strftime('%Y%m%d-%H%M%S')}"
    storage = zoo.storage or str(pathlib.Path(zoo.log_folder, zoo.algo, f"{name}.log"))
    if "://" not in storage:  # a journal file: the workers may start elsewhere
        storage = str(pathlib.Path(storage).absolute())
    study = optuna.create_study(storage=_storage(storage), study_name=name, direction="maximize", load_if_exists=True)
    print(f"search {name!r} in {storage}: {total} trials on {workers} Ray workers", flush=True)
    passed = _without(argv, ("--storage", "--study-name", "--max-total-trials", "--seed"))
    kept = [arg for arg in passed if arg != "--no-optim-plots"]
    kept += ["--storage", storage, "--study-name", name, "--max-total-trials", str(total), "--no-optim-plots"]
    # a seed given: worker k takes seed + k, so that the workers' samplers do not draw the same trials
    seeds = [[] if zoo.seed < 0 else ["--seed", str(zoo.seed + k)] for k in range(workers)]

    started = connect(ray_flags["ray_address"], "--ray-address")
    import ray

    try:
        task = ray.remote(
            num_cpus=ray_flags["ray_cpus_per_worker"], num_gpus=ray_flags["ray_gpus_per_worker"], max_retries=1
        )(_search_worker).options(name="search")
        threads = max(1, int(ray_flags["ray_cpus_per_worker"]))
        refs = [task.remote([*kept, *seed], os.getcwd(), threads) for seed in seeds]
        codes = ray.get(refs)
    finally:
        if started:
            ray.shutdown()
    trials = study.get_trials(deepcopy=False)
    states: dict[str, int] = {}
    for trial in trials:
        states[trial.state.name.lower()] = states.get(trial.state.name.lower(), 0) + 1
    print(f"{len(trials)} trials ({', '.join(f'{n} {s}' for s, n in sorted(states.items()))})", flush=True)
    if any(trial.state == optuna.trial.TrialState.COMPLETE for trial in trials):
        best = study.best_trial
        print(f"best trial {best.number}: value {best.value}, params {best.params}", flush=True)
    failed = [code for code in codes if code != 0]
    if failed:
        print(f"error: {len(failed)} of {workers} search workers failed (exit status {failed})", file=sys.stderr)
        raise SystemExit(1)
