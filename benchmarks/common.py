"""Shared helpers of the benchmarks: machine facts and the results files."""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import sys

RESULTS = pathlib.Path(__file__).parent / "results"
#: where the benchmarks build their datasets and logs (ignored by git)
WORK = pathlib.Path(__file__).parent / "_work"
#: nets and batch of the small-task benchmarks (lambda sweep, robustness)
SMALL_TASK_MODEL = {"policy_kwargs": {"net_arch": [64, 64]}, "batch_size": 256}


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


def write_results(name: str, markdown: str, data: dict) -> pathlib.Path:
    """Write ``results/<name>.md`` (the table, the machine, the command) and ``results/<name>.json``."""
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
    path.write_text(header + markdown.strip() + "\n")
    (RESULTS / f"{name}.json").write_text(
        json.dumps({"command": command, "when": when, "machine": info, **data}, indent=2)
    )
    return path


def add_small_task_arguments(parser) -> None:  # type: ignore[no-untyped-def]
    """The task, budget and evaluation arguments of the small-task benchmarks, with their defaults."""
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--level", default="medium")
    parser.add_argument("--data-steps", type=int, default=10000)
    parser.add_argument("--sac-steps", type=int, default=10000)
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps of each CQL and BCQL run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per seed (and perturbation)")


def small_task_dataset(args) -> str:  # type: ignore[no-untyped-def]
    """Point Minari at ``_work/minari``, build the task's dataset there if it is missing, return its id."""
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import minari

    from sb3_bcql.datasets import build_datasets
    from sb3_bcql.datasets.builder import default_dataset_id

    dataset = default_dataset_id(args.env, args.level)
    if dataset not in minari.list_local_datasets():
        build_datasets(args.env, [args.level], n_steps=args.data_steps, sac_timesteps=args.sac_steps, progress=False)
    return dataset


#: the tasks of the two-task benchmarks (fine-tuning, attacks): env id → (dataset steps, SAC steps of the
#: behaviour learner) of its locally built data
TASK_DATA = {"InvertedPendulum-v5": (10_000, 10_000), "Hopper-v5": (20_000, 20_000)}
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
