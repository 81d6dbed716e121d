"""Robustness: CQL vs BCQL normalised score under observation noise, initial-state noise and pushes.

The paper motivates BCQL by robustness at states the data never showed (§1, §4.1) but reports only the
unperturbed return. This is the ``robustness`` experiment of ``python -m sb3_bcql.reproduce``
(``sb3_bcql/reproduce/experiments.py``) at the budget of the options: CQL and BCQL (its reference: the CQL of the
same seed) on the same data with the same budget, evaluated with ``sb3_bcql.evaluate_robustness`` under
increasing perturbations. Writes the report's section: mean ± std over seeds, the plot, the verdict.

Run: ``python benchmarks/bench_robustness.py [--tasks InvertedPendulum-v5:medium] [--steps 3000]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import add_scale_arguments, bench_scale, results_name, run_experiment  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scale_arguments(parser, steps=3000, episodes=10)
    parser.add_argument("--obs", type=float, nargs="+", default=[0, 0.1, 0.3, 1.0], help="obs noise, dataset stds")
    parser.add_argument("--init", type=float, nargs="+", default=[0, 0.05, 0.1, 0.2], help="qpos/qvel noise")
    parser.add_argument("--push", type=float, nargs="+", default=[0, 0.5, 1.0, 2.0], help="qvel kick std")
    args = parser.parse_args()
    scale = bench_scale(
        args, "robustness", obs_noise=tuple(args.obs), init_noise=tuple(args.init), pushes=tuple(args.push)
    )
    intro = [
        f"CQL and BCQL (reference: that seed's CQL, lambda 1, beta_G 1, K {scale.generator_steps}) under random "
        "perturbations, with `evaluate_robustness`."
    ]
    run_experiment(results_name("robustness", args), scale, intro)


if __name__ == "__main__":
    main()
