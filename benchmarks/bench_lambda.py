"""The lambda sweep of the paper's Table 3 at a CPU budget: BCQL's normalised score against lambda.

lambda (``boundary_weight``, Eq. 6) = 0 is plain CQL. For each seed, one CQL is trained and used as the
reference policy of every BCQL run of that seed (the paper's "pretrained CQL"); every run has the same
budget and evaluation seeds. Writes a table (mean ± std over seeds of the final normalised score).

Run: ``python benchmarks/bench_lambda.py [--env InvertedPendulum-v5 --level medium] [--lambdas 0 0.5 1 1.5]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import SMALL_TASK_MODEL, add_small_task_arguments, small_task_dataset, write_results  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_small_task_arguments(parser)
    parser.add_argument("--lambdas", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5])
    parser.add_argument("--beta", type=float, default=1.0)
    parser.add_argument("--generator-steps", type=int, default=1000)
    args = parser.parse_args()
    dataset = small_task_dataset(args)

    import torch as th

    from sb3_bcql import BCQL, CQL, evaluate_normalized
    from sb3_bcql.datasets.builder import env_short_name

    th.set_num_threads(2)
    common = SMALL_TASK_MODEL
    scores: dict[float, list[float]] = {lam: [] for lam in args.lambdas}
    reference_scores = []
    start = time.perf_counter()
    for seed in args.seeds:
        reference = CQL("MlpPolicy", None, dataset=dataset, seed=seed, **common).learn(args.steps)
        reference_scores.append(
            evaluate_normalized(reference, n_eval_episodes=args.episodes, seed=seed).mean_normalized
        )
        for lam in args.lambdas:
            model = BCQL(
                "MlpPolicy", None, dataset=dataset, seed=seed, reference_policy=reference, boundary_weight=lam,
                generator_kwargs=dict(entropy_weight=args.beta), generator_steps=args.generator_steps, **common,
            ).learn(args.steps)  # fmt: skip
            scores[lam].append(evaluate_normalized(model, n_eval_episodes=args.episodes, seed=seed).mean_normalized)
        print(
            f"seed {seed}: {[round(scores[lam][-1], 1) for lam in args.lambdas]} ({time.perf_counter() - start:.0f} s)"
        )

    rows = ["| lambda | normalised score (mean ± std over seeds) | per seed |", "|---|---|---|"]
    for lam, values in scores.items():
        label = f"{lam:g}" + (" (CQL)" if lam == 0 else "")
        per_seed = ", ".join(f"{v:.1f}" for v in values)
        rows.append(f"| {label} | {np.mean(values):.1f} ± {np.std(values):.1f} | {per_seed} |")
    ref = np.array(reference_scores)
    markdown = "\n".join(
        [
            f"BCQL on `{dataset}` for lambda in {args.lambdas}: {args.steps} gradient steps, 2x64 nets, beta_G "
            f"{args.beta}, K {args.generator_steps}, seeds {args.seeds}, {args.episodes} evaluation episodes. The "
            f"reference policy of each seed is a CQL trained {args.steps} steps (its own score: {ref.mean():.1f} ± "
            f"{ref.std():.1f}). lambda = 0 is CQL exactly (the same seed gives the same weights; tested).",
            "",
            *rows,
            "",
            f"Total time {time.perf_counter() - start:.0f} s. Paper Table 3 (D4RL, 1M steps) finds lambda = 1 a good "
            "default with small differences between lambdas on most tasks.",
        ]
    )
    data = {"scores": {str(k): v for k, v in scores.items()}, "reference": reference_scores}
    print(write_results(f"lambda_sweep_{env_short_name(args.env)}_{args.level}", markdown, data).read_text())


if __name__ == "__main__":
    main()
