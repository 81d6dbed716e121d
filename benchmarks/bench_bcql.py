"""BCQL's cost over CQL: gradient steps/s of both in the same run, and the generator's training time.

HalfCheetah shapes (obs 17, act 6), 2x256 networks, batch 256, 10 sampled actions; BCQL with
lambda = 1 and the sampled entropy estimate (1 action per boundary state). The reference policy
is an (untrained) CQL of the same shapes: its weights do not change the cost. Interleaved rounds,
the median and the best reported; batch sampling included. Then ``K`` generator steps
(``BoundaryStateGenerator``, 2x256).

Run: ``python benchmarks/bench_bcql.py [--steps 60] [--rounds 7] [--generator-steps 5000]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile
import time

import numpy as np
import torch as th


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from bench_throughput import BATCH, N, interleaved_rates, make_dataset
    from common import write_results
    from stable_baselines3.common.logger import Logger

    from sb3_bcql import BCQL, CQL

    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--generator-steps", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    dataset = make_dataset(pathlib.Path(tempfile.mkdtemp()))
    common = dict(batch_size=BATCH, cql_n_actions=N, seed=0, device="cpu", policy_kwargs=dict(net_arch=[256, 256]))
    cql = CQL("MlpPolicy", None, dataset=dataset, **common)
    bcql = BCQL(
        "MlpPolicy", None, dataset=dataset, reference_policy=cql, generator_steps=args.generator_steps, **common
    )
    for model in (cql, bcql):
        model.set_logger(Logger(folder=None, output_formats=[]))
    start = time.perf_counter()
    bcql.fit_boundary_generator()
    generator_seconds = time.perf_counter() - start

    steps = {"CQL": lambda: cql.train(1, BATCH), "BCQL": lambda: bcql.train(1, BATCH)}
    rates = interleaved_rates(steps, args.rounds, args.steps, args.warmup)
    median = {name: float(np.median(values)) for name, values in rates.items()}
    best = {name: max(values) for name, values in rates.items()}
    ratio = median["CQL"] / median["BCQL"]
    ratio_best = best["CQL"] / best["BCQL"]
    table = "\n".join(
        [
            "HalfCheetah shapes, 2x256, batch 256, 10 sampled actions, fp32 eager; "
            f"{args.rounds} interleaved rounds of {args.steps} steps (this machine is shared and noisy: the rounds "
            "of one implementation vary by up to 30%, so the median is the figure to read).",
            "",
            "| | steps/s (median) | steps/s (best) | step time vs CQL (median) | (best) |",
            "|---|---|---|---|---|",
            f"| CQL | {median['CQL']:.1f} | {best['CQL']:.1f} | 1.00x | 1.00x |",
            f"| BCQL (lambda = 1) | {median['BCQL']:.1f} | {best['BCQL']:.1f} | {ratio:.2f}x | {ratio_best:.2f}x |",
            "",
            f"Generator training (Algorithm 1 line 1), K = {args.generator_steps} steps, batch 256: "
            f"{generator_seconds:.1f} s ({args.generator_steps / generator_seconds:.0f} steps/s).",
            "",
            "Target: BCQL step cost <= 1.2x CQL's.",
        ]
    )
    path = write_results("bcql_cost", table, {"rates": rates, "generator_seconds": generator_seconds})
    print(path.read_text())


if __name__ == "__main__":
    main()
