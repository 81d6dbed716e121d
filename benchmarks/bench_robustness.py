"""Robustness: CQL vs BCQL normalised score under observation noise, initial-state noise and pushes.

The paper motivates BCQL by robustness at states the data never showed (§1, §4.1) but reports only the
unperturbed return. This trains CQL and BCQL (BCQL's reference: the CQL of the same seed, the paper's
"pretrained CQL") on the same dataset with the same budget for several seeds, then evaluates both with
``sb3_bcql.evaluate_robustness`` under increasing perturbations. Writes a table (mean ± std over seeds
of the per-seed mean normalised score) and a plot.

Run: ``python benchmarks/bench_robustness.py [--env InvertedPendulum-v5 --level medium] [--steps 3000]``.
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import (  # noqa: E402
    RESULTS,
    SMALL_TASK_MODEL,
    add_small_task_arguments,
    small_task_dataset,
    write_results,
)


def perturbations(kind: str, strengths: list[float], std: np.ndarray, seed: int) -> dict:
    from sb3_bcql.wrappers import InitialStateNoise, ObservationNoise, RandomPush

    make = {
        "obs": lambda s: functools.partial(ObservationNoise, scale=s, std=std, seed=seed),
        "init": lambda s: functools.partial(InitialStateNoise, qpos_scale=s, seed=seed),
        "push": lambda s: functools.partial(RandomPush, scale=s, probability=0.05, seed=seed),
    }[kind]
    return {f"{kind} {s:g}": (None if s == 0 else make(s)) for s in strengths}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_small_task_arguments(parser)
    parser.add_argument("--obs", type=float, nargs="+", default=[0, 0.1, 0.3, 1.0], help="obs noise, dataset stds")
    parser.add_argument("--init", type=float, nargs="+", default=[0, 0.05, 0.1, 0.2], help="qpos/qvel noise")
    parser.add_argument("--push", type=float, nargs="+", default=[0, 0.5, 1.0, 2.0], help="qvel kick std")
    args = parser.parse_args()
    dataset = small_task_dataset(args)

    import torch as th

    from sb3_bcql import BCQL, CQL, evaluate_robustness
    from sb3_bcql.datasets.builder import env_short_name
    from sb3_bcql.wrappers import dataset_observation_std

    th.set_num_threads(2)
    std = dataset_observation_std(dataset)
    common = SMALL_TASK_MODEL
    kinds = {"obs": args.obs, "init": args.init, "push": args.push}
    scores: dict[str, dict[str, list[float]]] = {"CQL": {}, "BCQL": {}}
    start = time.perf_counter()
    for seed in args.seeds:
        cql = CQL("MlpPolicy", None, dataset=dataset, seed=seed, **common).learn(args.steps)
        bcql = BCQL(
            "MlpPolicy", None, dataset=dataset, seed=seed, reference_policy=cql, generator_steps=1000, **common
        ).learn(args.steps)
        for label, model in (("CQL", cql), ("BCQL", bcql)):
            for kind, strengths in kinds.items():
                result = evaluate_robustness(
                    model, args.env, perturbations(kind, strengths, std, seed), n_eval_episodes=args.episodes, seed=seed
                )
                for name, evaluation in result.rows.items():
                    scores[label].setdefault(name, []).append(evaluation.mean_normalized)
        print(f"seed {seed} done at {time.perf_counter() - start:.0f} s", flush=True)

    name = f"robustness_{env_short_name(args.env)}_{args.level}"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, (kind, strengths) in zip(axes, kinds.items(), strict=True):
        for label in ("CQL", "BCQL"):
            names = [f"{kind} {s:g}" for s in strengths]
            mean = np.array([np.mean(scores[label][n]) for n in names])
            std_seeds = np.array([np.std(scores[label][n]) for n in names])
            ax.errorbar(strengths, mean, yerr=std_seeds, capsize=3, marker="o", label=label)
        ax.set_xlabel({"obs": "obs noise (dataset stds)", "init": "initial qpos/qvel noise", "push": "push std"}[kind])
        ax.set_ylabel("normalised score")
        ax.legend()
    figure.suptitle(f"{args.env}, {dataset}, {args.steps} steps, {len(args.seeds)} seeds")
    figure.tight_layout()
    figure.savefig(RESULTS / f"{name}.png")

    rows = ["| perturbation | CQL | BCQL | BCQL − CQL |", "|---|---|---|---|"]
    for perturbation in scores["CQL"]:
        cql_v, bcql_v = np.array(scores["CQL"][perturbation]), np.array(scores["BCQL"][perturbation])
        rows.append(
            f"| {perturbation} | {cql_v.mean():.1f} ± {cql_v.std():.1f} | {bcql_v.mean():.1f} ± {bcql_v.std():.1f} "
            f"| {np.mean(bcql_v - cql_v):+.1f} |"
        )
    markdown = "\n".join(
        [
            f"CQL and BCQL (reference = that seed's CQL, lambda 1, beta_G 1, K 1000) on `{dataset}`, "
            f"{args.steps} gradient steps each, 2x64 nets, seeds {args.seeds}; {args.episodes} evaluation "
            "episodes per perturbation and seed. "
            "Cells: mean ± std over seeds of the per-seed mean normalised score. Perturbations: observation noise in "
            "units of the dataset's per-dimension std; initial-state noise on qpos and qvel; random velocity pushes "
            "with probability 0.05 per step.",
            "",
            *rows,
            "",
            f"Total time {time.perf_counter() - start:.0f} s.",
            "",
            f"![robustness]({name}.png)",
        ]
    )
    print(write_results(name, markdown, {"scores": scores}).read_text())


if __name__ == "__main__":
    main()
