"""CQL at this package's defaults against CORL's settings, offline, at the budgets of the ``cpu`` reproduction.

Each task asked for runs as ``python -m sb3_bcql.reproduce --scale cpu`` runs it (its dataset, gradient steps,
nets, batch and evaluation), for each seed: the ``main`` experiment's CQL (the class defaults; a model that job
saved under ``benchmarks/_work/reproduce-cpu`` is loaded, not trained again) and CQL with CORL's settings where
ours differ: the temperature at the actor's learning rate (CORL ties the two), and CORL's ``cql_alpha`` of 10,
actor learning rate 3e-5 and temperature at that rate together. Writes, per task and setting, the final
D4RL-normalised score (mean ± std over seeds), the final entropy coefficient, and the paired difference against
the defaults over tasks and seeds with its 95% bootstrap interval, into ``results/corl_settings.md``.

CORL's network init (orthogonal, a learned log-std offset) and its 3x256 critics are not compared: SB3's policy
classes set the init, and 256-wide nets are too slow for this budget on 2 cores.

Run: ``python benchmarks/bench_corl_settings.py [--tasks InvertedPendulum-v5-medium ...] [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import WORK, scale_tasks, write_results  # noqa: E402

#: the settings compared with the defaults, by the name the report gives them
SETTINGS: dict[str, dict[str, float]] = {
    "temperature at the actor's rate (1e-4)": {"ent_coef_learning_rate": 1e-4},
    "CORL: alpha 10, actor and temperature 3e-5": {
        "cql_alpha": 10.0,
        "actor_learning_rate": 3e-5,
        "ent_coef_learning_rate": 3e-5,
    },
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=["InvertedPendulum-v5-medium", "InvertedDoublePendulum-v5-medium"],
        help="tasks of the cpu scale (<env id>-<level>)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import torch as th

    from sb3_bcql import CQL
    from sb3_bcql.bcql.reference import final_ent_coef
    from sb3_bcql.reproduce.experiments import cql_model, model_settings, train_with_curve
    from sb3_bcql.reproduce.jobs import prepare
    from sb3_bcql.reproduce.scales import SCALES
    from sb3_bcql.reproduce.sections import mean_std, paired_difference_interval

    th.set_num_threads(2)
    scale = SCALES["cpu"]
    tasks = scale_tasks(scale, args.tasks)
    prepare(scale, tasks)
    results = WORK / "reproduce-cpu"
    names = ["defaults", *SETTINGS]
    runs: dict[str, dict[str, list[dict[str, float]]]] = {}
    for env_id, level in tasks:
        task, task_scale = f"{env_id}-{level}", scale.for_task(env_id, level)
        runs[task] = {name: [] for name in names}
        for seed in args.seeds:
            model, curve = cql_model(task_scale, results, env_id, level, seed)
            runs[task]["defaults"].append({"seed": seed, "score": curve[-1][1], "ent_coef": final_ent_coef(model)})
            for name, overrides in SETTINGS.items():
                model = CQL("MlpPolicy", None, **model_settings(task_scale, env_id, level, seed), **overrides)
                curve = train_with_curve(model, task_scale, task_scale.steps, seed)
                row = {"seed": seed, "score": curve[-1][1], "ent_coef": final_ent_coef(model)}
                runs[task][name].append(row)
                print(task, name, row, flush=True)

    lines = [
        "CQL at the `cpu` reproduction's budget per task (its data, steps, 2x64 nets, batch 256, 5 evaluation "
        f"episodes), seeds {args.seeds}: final D4RL-normalised score and final entropy coefficient (from 1), "
        "mean ± std over seeds.",
        "",
        "| task | setting | score | entropy coefficient |",
        "|---|---|---|---|",
    ]
    for task, by_setting in runs.items():
        for name in names:
            rows = by_setting[name]
            coefs = [row["ent_coef"] for row in rows]
            lines.append(f"| {task} | {name} | {mean_std([r['score'] for r in rows])} | {mean_std(coefs, 3)} |")
    lines += ["", "Paired differences against the defaults (per task and seed), mean [95% bootstrap interval]:", ""]
    for name in SETTINGS:
        differences = [
            row["score"] - default["score"]
            for by_setting in runs.values()
            for row, default in zip(by_setting[name], by_setting["defaults"])
        ]
        mean, low, high = paired_difference_interval(differences)
        lines.append(f"- {name} - defaults: {mean:+.1f} [{low:+.1f}, {high:+.1f}]")
    print(write_results("corl_settings", "\n".join(lines), {"settings": SETTINGS, "runs": runs}))


if __name__ == "__main__":
    main()
