"""Offline-to-online fine-tuning at a CPU budget: normalised score against env steps.

On each task (a locally built D4RL-style dataset), for each seed: SAC from scratch, and CQL, Cal-QL
(``cql_calibrated=True``) and BCQL (that seed's CQL as its reference policy) trained offline for
``--offline-steps`` gradient steps, then fine-tuned online with ``model.finetune`` (``offline_fraction=0.5``, one
gradient step per env step), all for the same ``--finetune-steps`` env steps, evaluated every ``--eval-every``
env steps (step 0 = the offline model). Reports, per method, the score at the switch, the dip right after it
(the lowest evaluation in the first quarter of fine-tuning, minus the score at the switch) and the final score,
mean ± std over seeds, with the curves as a plot.

Run: ``python benchmarks/bench_finetune.py [--tasks InvertedPendulum-v5:medium Hopper-v5:medium] [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import (  # noqa: E402
    DEFAULT_TASKS,
    SMALL_TASK_MODEL,
    run_tasks,
    task_dataset,
    write_results_with_figure,
)

METHODS = ("SAC (scratch)", "CQL", "Cal-QL", "BCQL")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--offline-steps", type=int, default=2000)
    parser.add_argument("--finetune-steps", type=int, default=2000)
    parser.add_argument("--eval-every", type=int, default=250)
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--offline-fraction", type=float, default=0.5)
    run_tasks(parser.parse_args(), run_task, report)


def run_task(env_id: str, level: str, args: argparse.Namespace) -> dict:
    import gymnasium as gym
    from stable_baselines3 import SAC

    from sb3_bcql import BCQL, CQL, evaluate_normalized

    dataset = task_dataset(env_id, level)
    checkpoints = list(range(0, args.finetune_steps + 1, args.eval_every))
    curves: dict[str, list[list[float]]] = {method: [] for method in METHODS}
    seconds: dict[str, float] = {method: 0.0 for method in METHODS}
    ref_scores = None
    for seed in args.seeds:
        common = dict(dataset=dataset, seed=seed, **SMALL_TASK_MODEL)
        start = time.perf_counter()
        cql = CQL("MlpPolicy", None, **common).learn(args.offline_steps)
        ref_scores = cql.ref_scores

        def score(model, eval_seed: int, ref_scores=ref_scores) -> float:  # type: ignore[no-untyped-def]
            result = evaluate_normalized(
                model, env_id, n_eval_episodes=args.episodes, seed=eval_seed, ref_scores=ref_scores
            )
            return float(result.mean_normalized)

        offline = {
            "CQL": cql,
            "Cal-QL": CQL("MlpPolicy", None, cql_calibrated=True, **common).learn(args.offline_steps),
            "BCQL": BCQL("MlpPolicy", None, reference_policy=cql, generator_steps=1000, **common).learn(
                args.offline_steps
            ),
        }
        offline_seconds = time.perf_counter() - start
        for method in ("CQL", "Cal-QL", "BCQL"):
            seconds[method] += offline_seconds / 3
        finetuned = offline  # BCQL holds a copy of the CQL policy: fine-tuning the CQL leaves it alone
        sac = SAC("MlpPolicy", gym.make(env_id), seed=seed, batch_size=256, policy_kwargs={"net_arch": [64, 64]})
        envs = {method: gym.make(env_id) for method in ("CQL", "Cal-QL", "BCQL")}
        models = {"SAC (scratch)": sac, **finetuned}
        runs = {method: [score(models[method], seed)] for method in METHODS}
        for step in checkpoints[1:]:
            for method in METHODS:
                start = time.perf_counter()
                if method == "SAC (scratch)":
                    sac.learn(args.eval_every, reset_num_timesteps=False)
                else:
                    finetuned[method].finetune(
                        envs[method],
                        args.eval_every,
                        offline_fraction=args.offline_fraction,
                        buffer_size=args.finetune_steps,
                    )
                seconds[method] += time.perf_counter() - start
                runs[method].append(score(models[method], seed + step))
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


def summary(curve: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per seed: the score at the switch, the dip (lowest in the first quarter, minus the switch), the end."""
    quarter = max(1, (curve.shape[1] - 1) // 4)
    switch = curve[:, 0]
    dip = curve[:, 1 : quarter + 1].min(axis=1) - switch
    return switch, dip, curve[:, -1]


def report(results: dict, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def mean_std(values: np.ndarray) -> str:
        return f"{values.mean():.1f} ± {values.std():.1f}"

    lines = [
        f"Offline {args.offline_steps} gradient steps (CQL, Cal-QL, BCQL with that seed's CQL as reference), then "
        f"{args.finetune_steps} env steps of `model.finetune` (offline_fraction={args.offline_fraction}, one "
        f"gradient step per env step); SAC from scratch for the same env steps. Nets 2x64, batch 256; "
        f"{args.episodes} evaluation episodes every {args.eval_every} env steps; seeds {args.seeds}. The dip is the "
        "lowest evaluation in the first quarter of fine-tuning minus the score at the switch (negative: unlearning).",
        "",
    ]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4), squeeze=False)
    for ax, (task, result) in zip(axes[0], results.items()):
        low_high = result["ref_scores"]
        lines += [
            f"## {task} (`{result['dataset']}`; 0 = return {low_high[0]:.1f}, 100 = return {low_high[1]:.1f})",
            "",
            "| method | at the switch | dip after it | final | seconds per seed |",
            "|---|---|---|---|---|",
        ]
        steps = np.asarray(result["env_steps"])
        for method, runs in result["curves"].items():
            curve = np.asarray(runs, dtype=np.float64)
            switch, dip, final = summary(curve)
            lines.append(
                f"| {method} | {mean_std(switch)} | {mean_std(dip)} | {mean_std(final)} | "
                f"{result['seconds_per_seed'][method]:.0f} |"
            )
            mean, std = curve.mean(axis=0), curve.std(axis=0)
            ax.plot(steps, mean, label=method)
            ax.fill_between(steps, mean - std, mean + std, alpha=0.2)
        ax.set(title=task, xlabel="env steps of fine-tuning", ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend()
        lines.append("")
    write_results_with_figure(
        "finetune", lines, {"args": vars(args), "results": results}, fig, "normalised score against env steps"
    )


if __name__ == "__main__":
    main()
