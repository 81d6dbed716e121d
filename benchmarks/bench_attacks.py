"""Adversarial observation attacks at a CPU budget: CQL vs BCQL under RORL's three attacks across epsilon.

On each task (a locally built D4RL-style dataset), for each seed: CQL and BCQL (that seed's CQL as its reference
policy, the paper's "pretrained CQL") with the same budget, then both evaluated under ``attack_sweep`` (random,
action-diff and min-Q, first-order, ``epsilon`` in dataset standard deviations) with **one shared attacker**: a
CQL trained separately on the same data (its own seed), whose critic judges both models' fooled actions, the fair
comparison. Writes a table (mean ± std over seeds of the per-seed mean normalised score) per task and a plot.

Run: ``python benchmarks/bench_attacks.py [--tasks InvertedPendulum-v5:medium Hopper-v5:medium] [--seeds 0 1 2]
[--tag NAME]``.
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

ATTACKER_SEED = 1000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=2000, help="gradient steps of each CQL and BCQL")
    parser.add_argument("--epsilons", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3])
    parser.add_argument("--attack-steps", type=int, default=5, help="projected gradient steps of each attack")
    parser.add_argument("--episodes", type=int, default=3, help="evaluation episodes per seed and perturbation")
    parser.add_argument("--tag", default="", help="write results/attacks_<tag>.md (default: attacks.md)")
    run_tasks(parser.parse_args(), run_task, report)


def run_task(env_id: str, level: str, args: argparse.Namespace) -> dict:
    from sb3_bcql import BCQL, CQL, evaluate_robustness
    from sb3_bcql.wrappers import attack_sweep, dataset_observation_std

    dataset = task_dataset(env_id, level)
    std = dataset_observation_std(dataset)
    start = time.perf_counter()
    attacker = CQL("MlpPolicy", None, dataset=dataset, seed=ATTACKER_SEED, **SMALL_TASK_MODEL).learn(args.steps)
    scores: dict[str, dict[str, list[float]]] = {"CQL": {}, "BCQL": {}}
    ref_scores = attacker.ref_scores
    for seed in args.seeds:
        common = dict(dataset=dataset, seed=seed, **SMALL_TASK_MODEL)
        cql = CQL("MlpPolicy", None, **common).learn(args.steps)
        bcql = BCQL("MlpPolicy", None, reference_policy=cql, generator_steps=1000, **common).learn(args.steps)
        sweep = attack_sweep(epsilons=args.epsilons, attacker=attacker, std=std, seed=seed, steps=args.attack_steps)
        for name, model in (("CQL", cql), ("BCQL", bcql)):
            result = evaluate_robustness(model, env_id, sweep, n_eval_episodes=args.episodes, seed=seed)
            for perturbation, row in result.rows.items():
                scores[name].setdefault(perturbation, []).append(float(row.mean_normalized))
        print(
            f"{env_id} seed {seed}: "
            + ", ".join(f"{name} none {scores[name]['none'][-1]:.1f}" for name in scores)
            + f" ({time.perf_counter() - start:.0f} s)"
        )
    return {
        "dataset": dataset,
        "ref_scores": list(ref_scores) if ref_scores is not None else None,
        "scores": scores,
        "seconds": time.perf_counter() - start,
    }


def report(results: dict, args: argparse.Namespace) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_bcql.common.attacks import sweep_curves

    lines = [
        f"CQL and BCQL (BCQL's reference: the CQL of its seed), {args.steps} gradient steps each, nets 2x64, batch "
        f"256; seeds {args.seeds}. Attacks: `attack_sweep` with one shared attacker (a CQL of seed {ATTACKER_SEED} "
        f"on the same data), first-order ({args.attack_steps} projected sign-gradient steps), epsilon in dataset "
        f"standard deviations; {args.episodes} evaluation episodes per seed and perturbation. Scores: mean ± std "
        "over seeds of each seed's mean normalised score.",
        "",
    ]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4), squeeze=False)
    for ax, (task, result) in zip(axes[0], results.items()):
        low, high = result["ref_scores"]
        lines += [
            f"## {task} (`{result['dataset']}`; 0 = return {low:.1f}, 100 = return {high:.1f}; "
            f"{result['seconds']:.0f} s)",
            "",
            "| attack | epsilon | CQL | BCQL | BCQL - CQL |",
            "|---|---|---|---|---|",
        ]
        names = list(result["scores"]["CQL"])
        for attack, points in sweep_curves(names).items():
            for epsilon, name in points:
                cql, bcql = (np.asarray(result["scores"][model][name]) for model in ("CQL", "BCQL"))
                lines.append(
                    f"| {attack} | {epsilon:g} | {cql.mean():.1f} ± {cql.std():.1f} | {bcql.mean():.1f} ± "
                    f"{bcql.std():.1f} | {np.mean(bcql - cql):+.1f} ± {np.std(bcql - cql):.1f} |"
                )
            for model, style in (("CQL", "-"), ("BCQL", "--")):
                x = [epsilon for epsilon, _ in points]
                y = [np.mean(result["scores"][model][name]) for _, name in points]
                ax.plot(x, y, style, marker="o", label=f"{model} {attack}")
        ax.set(title=task, xlabel="epsilon (dataset standard deviations)", ylabel="normalised score")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        lines.append("")
    name = f"attacks_{args.tag}" if args.tag else "attacks"
    write_results_with_figure(
        name, lines, {"args": vars(args), "results": results}, fig, "normalised score against epsilon"
    )


if __name__ == "__main__":
    main()
