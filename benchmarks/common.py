"""Shared helpers of the benchmarks: machine facts and the results files."""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import os
import pathlib
import platform
import sys
from typing import Any

RESULTS = pathlib.Path(__file__).parent / "results"
#: where the benchmarks build their datasets and logs (ignored by git)
WORK = pathlib.Path(__file__).parent / "_work"
#: nets and batch of the fine-tuning benchmark
SMALL_TASK_MODEL = {"policy_kwargs": {"net_arch": [64, 64]}, "batch_size": 256}


class D3rlpyPolicy:
    """d3rlpy's algorithm behind SB3's ``predict`` signature, for ``evaluate_policy`` and ``evaluate_normalized``."""

    def __init__(self, algo: Any):
        self.algo = algo

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
        import numpy as np

        return self.algo.predict(np.asarray(obs, dtype=np.float32)), state


def d3rlpy_dataset(transitions: Any) -> Any:
    """d3rlpy's ``MDPDataset`` of a dataset's transitions (:class:`~sb3_bcql.common.data.TransitionArrays`)."""
    import d3rlpy

    return d3rlpy.dataset.MDPDataset(
        transitions.step_observations, transitions.actions, transitions.rewards, transitions.terminations,
        timeouts=transitions.truncations,
    )  # fmt: skip


def machine() -> dict:
    """What the numbers were measured on."""
    import torch

    cpu = platform.processor() or "unknown"
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
    return info


def scale_tasks(scale: Any, names: list[str] | None) -> list[tuple[str, str]]:
    """The ``(env id, level)`` tasks of a reproduce scale named ``<env id>-<level>`` in ``names``, in the scale's
    order (``None``: all of them); exits with the scale's task names where one is not a task of it."""
    unknown = sorted(set(names or ()) - set(scale.task_names))
    if unknown:
        sys.exit(f"error: {unknown} are not tasks of the {scale.name} scale ({', '.join(scale.task_names)})")
    return [task for task in scale.tasks if names is None or "-".join(task) in names]


def write_results(name: str, markdown: str, data: dict) -> pathlib.Path:
    """Write ``results/<name>.md`` (the table, the machine, the command) and ``results/<name>.json``, each
    whole (a reader never sees half of one)."""
    from sb3_bcql.common.save_util import write_json, write_text

    RESULTS.mkdir(exist_ok=True)
    command = "python " + " ".join([os.path.relpath(sys.argv[0]), *sys.argv[1:]])
    when = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    info = machine()
    header = (
        f"# {name}\n\nMeasured {when} with `{command}`.\n\n"
        f"Machine: {info['cpu']}, {info['cores']} cores, torch {info['torch']} "
        f"({info['torch_threads']} threads), Python {info['python']}"
        + (f", GPU {info['cuda']}" if info["cuda"] else "")
        + ".\n\n"
    )
    path = RESULTS / f"{name}.md"
    write_text(path, header + markdown.strip() + "\n")
    write_json(RESULTS / f"{name}.json", {"command": command, "when": when, "machine": info, **data}, indent=2)
    return path


def add_scale_arguments(
    parser: Any, tasks: tuple[str, ...] = ("InvertedPendulum-v5:medium",), steps: int = 2000, episodes: int = 5
) -> None:
    """The options of a benchmark that runs one experiment of ``sb3_bcql.reproduce``: its tasks, data, budget,
    evaluation, and the tag of its results file."""
    parser.add_argument("--tasks", nargs="+", default=list(tasks), help="ENV:LEVEL pairs, e.g. Hopper-v5:medium")
    parser.add_argument("--data-steps", type=int, default=10_000, help="steps of each built dataset")
    parser.add_argument("--sac-steps", type=int, default=10_000, help="SAC steps of the behaviour learner")
    parser.add_argument("--steps", type=int, default=steps, help="gradient steps of each CQL and BCQL")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=episodes, help="evaluation episodes per model and case")
    parser.add_argument("--generator-steps", type=int, default=1000, help="K, BCQL's generator steps")
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="hidden layers of every network")
    parser.add_argument("--tag", default="", help="suffix of the results files")


def bench_scale(args: Any, experiment: str, **fields: Any) -> Any:
    """The cpu scale of ``sb3_bcql.reproduce`` with the benchmark's options, running ``experiment`` only, with BCQL's
    default entropy estimator and no per-task settings."""
    from sb3_bcql.bcql import BCQL
    from sb3_bcql.reproduce import SCALES

    estimator = BCQL._default_boundary_term
    settings = dict(
        name=f"bench-{experiment}", tasks=tuple(tuple(task.split(":")) for task in args.tasks),
        seeds=tuple(args.seeds), steps=args.steps, reference_steps=args.steps, generator_steps=args.generator_steps,
        episodes=args.episodes, eval_every=None, data_steps=args.data_steps, sac_steps=args.sac_steps,
        net_arch=tuple(args.hidden), namespace=f"bench-sac{args.sac_steps // 1000}k-data{args.data_steps // 1000}k",
        experiments=(experiment,), estimator=estimator, compared_estimators=(), task_settings={}, medium_score=None,
    )  # fmt: skip
    return dataclasses.replace(SCALES["cpu"], **{**settings, **fields})


def results_name(base: str, args: Any) -> str:
    """``<base>[_<env>_<level> where one task][_<tag>]``: the results files' name."""
    from sb3_bcql.datasets import env_short_name

    name = base
    if len(args.tasks) == 1:
        env_id, level = args.tasks[0].split(":")
        name += f"_{env_short_name(env_id)}_{level}"
    return name + (f"_{args.tag}" if args.tag else "")


def settings_folder(name: str, scale: Any) -> pathlib.Path:
    """``_work/reproduce/<name>-<hash of the scale's settings>``: the job results of one benchmark's settings, so
    that a rerun with the same options continues and other options start a folder of their own."""
    settings = hashlib.sha1(json.dumps(dataclasses.asdict(scale), sort_keys=True).encode()).hexdigest()[:8]
    return WORK / "reproduce" / f"{name}-{settings}"


def run_experiment(name: str, scale: Any, intro: list[str]) -> pathlib.Path:
    """Run the jobs of ``scale``'s one experiment (datasets and job results under ``_work/``, in a folder of these
    settings: a rerun with the same options continues), then write its report section as ``results/<name>.md``
    (and its plot, if it has one, as ``results/<name>.png``)."""
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql.reproduce import run_jobs
    from sb3_bcql.reproduce.registry import REGISTRY
    from sb3_bcql.reproduce.report import load_results

    th.set_num_threads(2)
    folder = settings_folder(name, scale)
    run_jobs(scale, folder, log=lambda line: print(line, flush=True))
    records, _ = load_results(scale, folder)
    (experiment,) = scale.experiments
    lines, claims = REGISTRY[experiment].section(scale, list(records.values()), RESULTS, plot=f"{name}.png")
    hours = sum(record["seconds"] for record in records.values()) / 3600
    markdown = [
        *intro,
        "",
        f"Tasks {', '.join(scale.task_names)} (datasets `{scale.namespace}/...`: {scale.data_steps} steps, a "
        f"{scale.sac_steps}-step SAC behaviour learner); seeds {list(scale.seeds)}; {scale.steps} gradient steps per "
        f"model, nets {'x'.join(map(str, scale.net_arch))}, batch {scale.batch_size}; {scale.episodes} evaluation "
        f"episodes. Job results: `{folder.relative_to(WORK.parent)}/`; compute {hours:.2f} h.",
        "",
        *claims,
        "",
        *lines,
    ]
    path = write_results(name, "\n".join(markdown), {"scale": dataclasses.asdict(scale), "records": records})
    print(path.read_text())
    return path


#: the tasks of the two-task benchmarks (fine-tuning, attacks, off-policy evaluation): env id → (dataset steps,
#: SAC steps of the behaviour learner) of its locally built data
TASK_DATA = {
    "InvertedPendulum-v5": (10_000, 10_000), "Hopper-v5": (20_000, 20_000), "Pendulum-v1": (20_000, 10_000),
    # Discrete actions: the DQN behaviour learner's steps are rl-zoo's for each env
    "CartPole-v1": (20_000, 50_000), "Acrobot-v1": (20_000, 100_000), "LunarLander-v3": (50_000, 100_000),
    "BabyAI-GoToRedBallGrey-v0": (20_000, 0),  # recorded from the BabyAI bot: no behaviour learner
}  # fmt: skip
DEFAULT_TASKS = ["InvertedPendulum-v5:medium", "Hopper-v5:medium"]


def task_dataset(env_id: str, level: str) -> str:
    """The id of ``level`` data of ``env_id`` under ``_work/minari``, built there first if it is missing."""
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import minari

    from sb3_bcql.datasets import build_datasets
    from sb3_bcql.datasets.builder import default_dataset_id

    dataset = default_dataset_id(env_id, level)
    if dataset not in minari.list_local_datasets():
        data_steps, sac_steps = TASK_DATA.get(env_id, (20_000, 20_000))
        build_datasets(env_id, [level], n_steps=data_steps, sac_timesteps=sac_steps, progress=False)
    return dataset


def run_tasks(args, run_task, report) -> None:  # type: ignore[no-untyped-def]
    """``run_task(env_id, level, args)`` for each ``env:level`` of ``args.tasks`` (2 torch threads), the report
    written after each task, so that an interrupted run keeps the tasks it finished."""
    import torch as th

    th.set_num_threads(2)
    results = {}
    for task in args.tasks:
        env_id, level = task.split(":")
        results[task] = run_task(env_id, level, args)
        report(results, args)


def write_results_with_figure(name: str, lines: list[str], data: dict, fig, caption: str) -> pathlib.Path:  # type: ignore[no-untyped-def]
    """:func:`write_results` of ``lines`` with ``fig`` saved as ``results/<name>.png`` and shown below them."""
    fig.tight_layout()
    RESULTS.mkdir(exist_ok=True)
    fig.savefig(RESULTS / f"{name}.png", dpi=100)
    path = write_results(name, "\n".join([*lines, f"![{caption}]({name}.png)"]), data)
    print(path.read_text())
    return path
