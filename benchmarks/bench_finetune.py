"""Offline-to-online fine-tuning at a CPU budget: normalised score against env steps.

On each task (a locally built D4RL-style dataset, scored from random actions' return to the builder's expert
reference), for each seed: SAC from scratch, and CQL, Cal-QL (``CalQL``), Cal-QL with the settings
of Cal-QL's reference code and CORL (max-target backup, the temperature at the actor's learning rate, the gap
clipped at -200) and BCQL (that seed's CQL as its reference policy), trained offline for ``--offline-steps``
gradient steps, then fine-tuned online with ``model.finetune`` on one env per method, continued across the calls
(``offline_fraction=0.5``, one gradient step per env step), all for the same ``--finetune-steps`` env steps,
evaluated every ``--eval-every`` env steps (step 0 = the offline model).

Per method: the score at the switch; the dip, the mean of the evaluations in the first quarter of fine-tuning minus
the score at the switch (the minimum of those evaluations minus the switch score beside it: that one is biased, the
higher a run starts the deeper it looks); the final score; mean ± std over seeds. Paired differences between
methods (same seed, same data) come with 95% bootstrap intervals over seeds. The curves go into a plot.

Run: ``python benchmarks/bench_finetune.py [--tasks InvertedPendulum-v5:medium] [--seeds 0 1 2 3 4]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import (  # noqa: E402
    SMALL_TASK_MODEL,
    run_tasks,
    task_dataset,
    write_results_with_figure,
)

METHODS = ("SAC (scratch)", "CQL", "Cal-QL", "Cal-QL (reference settings)", "BCQL")
#: the fine-tuning settings of Cal-QL's reference code and CORL's ``cal_ql.py`` that differ from this package's
REFERENCE_SETTINGS = {"cql_max_target_backup": True, "ent_coef_learning_rate": 1e-4, "cql_clip_diff_min": -200.0}
#: paired differences reported with intervals: (left, right) is left minus right
PAIRS = (("CQL", "Cal-QL"), ("Cal-QL (reference settings)", "Cal-QL"), ("BCQL", "CQL"))
BOOTSTRAP = 10_000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["InvertedPendulum-v5:medium"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--offline-steps", type=int, default=2000)
    parser.add_argument("--finetune-steps", type=int, default=2000)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--offline-fraction", type=float, default=0.5)
    run_tasks(parser.parse_args(), run_task, report)


def run_task(env_id: str, level: str, args: argparse.Namespace) -> dict:
    import gymnasium as gym
    from stable_baselines3 import SAC

    from sb3_bcql import BCQL, CQL, CalQL, evaluate_normalized

    dataset = task_dataset(env_id, level)
    checkpoints = list(range(0, args.finetune_steps + 1, args.eval_every))
    curves: dict[str, list[list[float]]] = {method: [] for method in METHODS}
    seconds: dict[str, float] = {method: 0.0 for method in METHODS}
    ref_scores = None
    for seed in args.seeds:
        common = dict(dataset=dataset, seed=seed, **SMALL_TASK_MODEL)
        models: dict = {}
        start = time.perf_counter()
        models["CQL"] = CQL("MlpPolicy", None, **common).learn(args.offline_steps)
        seconds["CQL"] += time.perf_counter() - start
        ref_scores = models["CQL"].ref_scores
        offline = {
            "Cal-QL": (CalQL, {}),
            "Cal-QL (reference settings)": (CalQL, REFERENCE_SETTINGS),
            # BCQL holds a copy of the CQL policy: fine-tuning the CQL leaves it alone
            "BCQL": (BCQL, {"reference_policy": models["CQL"], "generator_steps": 1000}),
        }
        for method, (algorithm, settings) in offline.items():
            start = time.perf_counter()
            models[method] = algorithm("MlpPolicy", None, **settings, **common).learn(args.offline_steps)
            seconds[method] += time.perf_counter() - start
        models["SAC (scratch)"] = SAC(
            "MlpPolicy", gym.make(env_id), seed=seed, batch_size=256, policy_kwargs={"net_arch": [64, 64]}
        )
        # one env per method, passed to every call: its episodes continue from one call to the next
        envs = {method: gym.make(env_id) for method in METHODS if method != "SAC (scratch)"}

        def score(model, eval_seed: int, ref_scores=ref_scores) -> float:  # type: ignore[no-untyped-def]
            result = evaluate_normalized(
                model, env_id, n_eval_episodes=args.episodes, seed=eval_seed, ref_scores=ref_scores
            )
            return float(result.mean_normalized)

        runs = {method: [score(models[method], 1000 + seed)] for method in METHODS}
        for step in checkpoints[1:]:
            for method in METHODS:
                start = time.perf_counter()
                if method == "SAC (scratch)":
                    models[method].learn(args.eval_every, reset_num_timesteps=False)
                else:
                    models[method].finetune(
                        envs[method],
                        args.eval_every,
                        offline_fraction=args.offline_fraction,
                        buffer_size=args.finetune_steps,
                    )
                seconds[method] += time.perf_counter() - start
                runs[method].append(score(models[method], 1000 + seed + step))
        for method in METHODS:
            curves[method].append(runs[method])
        print(f"{env_id} seed {seed}: " + ", ".join(f"{m} {runs[m][0]:.1f} -> {runs[m][-1]:.1f}" for m in METHODS))
    return {
        "dataset": dataset,
        "ref_scores": list(ref_scores) if ref_scores is not None else None,
        "env_steps": checkpoints,
        "curves": curves,
        "seconds_per_seed": {method: value / len(args.seeds) for method, value in seconds.items()},
    }


def summary(curve: np.ndarray) -> dict[str, np.ndarray]:
    """Per seed (rows of ``curve``): the score at the switch, the dip (mean, and minimum, of the first quarter's
    evaluations minus the switch score) and the final score."""
    quarter = max(1, (curve.shape[1] - 1) // 4)
    switch = curve[:, 0]
    first_quarter = curve[:, 1 : quarter + 1]
    return {
        "switch": switch,
        "dip": first_quarter.mean(axis=1) - switch,
        "lowest": first_quarter.min(axis=1) - switch,
        "final": curve[:, -1],
    }


def report(results: dict, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_bcql.reproduce.sections import mean_std, paired_difference_interval

    settings = ", ".join(f"`{key}={value}`" for key, value in REFERENCE_SETTINGS.items())
    lines = [
        f"Offline {args.offline_steps} gradient steps (CQL, Cal-QL, BCQL with that seed's CQL as reference), then "
        f"{args.finetune_steps} env steps of `model.finetune` on one env per method, its episodes continued across "
        f"calls (offline_fraction={args.offline_fraction}, one gradient step per env step); SAC from scratch for "
        f"the same env steps. Cal-QL (reference settings): {settings}. Nets 2x64, batch 256; {args.episodes} "
        f"evaluation episodes every {args.eval_every} env steps; seeds {args.seeds}. The dip is the mean of the "
        "evaluations in the first quarter of fine-tuning minus the score at the switch (negative: unlearning); "
        '"lowest" is their minimum minus the switch score, biased towards deeper dips for runs that start higher.',
        "",
    ]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4), squeeze=False)
    for ax, (task, result) in zip(axes[0], results.items()):
        low_high = result["ref_scores"]
        lines += [
            f"## {task} (`{result['dataset']}`; 0 = return {low_high[0]:.1f}, 100 = return {low_high[1]:.1f})",
            "",
            "| method | at the switch | dip (first-quarter mean) | lowest, first quarter | final | seconds per seed |",
            "|---|---|---|---|---|---|",
        ]
        steps = np.asarray(result["env_steps"])
        stats = {}
        for method, runs in result["curves"].items():
            curve = np.asarray(runs, dtype=np.float64)
            stats[method] = summary(curve)
            row = stats[method]
            lines.append(
                f"| {method} | {mean_std(row['switch'])} | {mean_std(row['dip'])} | {mean_std(row['lowest'])} | "
                f"{mean_std(row['final'])} | {result['seconds_per_seed'][method]:.0f} |"
            )
            mean, std = curve.mean(axis=0), curve.std(axis=0)
            ax.plot(steps, mean, label=method)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        lines += [
            "",
            "Paired differences over seeds (mean [95% bootstrap interval]):",
            "",
            "| difference | at the switch | dip | final |",
            "|---|---|---|---|",
        ]
        for left, right in PAIRS:
            if left not in stats or right not in stats:
                continue
            cells = []
            for key in ("switch", "dip", "final"):
                mean, low, high = paired_difference_interval(stats[left][key] - stats[right][key], BOOTSTRAP)
                cells.append(f"{mean:+.1f} [{low:+.1f}, {high:+.1f}]")
            lines.append(f"| {left} - {right} | " + " | ".join(cells) + " |")
        ax.set(title=task, xlabel="env steps of fine-tuning", ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend()
        lines.append("")
    write_results_with_figure(
        "finetune", lines, {"args": vars(args), "results": results}, fig, "normalised score against env steps"
    )


if __name__ == "__main__":
    main()
