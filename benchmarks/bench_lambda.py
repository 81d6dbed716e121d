"""The lambda sweep of the paper's Table 3 on small tasks: BCQL's normalised score against lambda.

The ``lambda`` experiment of ``python -m sb3_bcql.reproduce`` (``sb3_bcql/reproduce/experiments.py``) at the
budget of the options: for each seed, one CQL is trained and is the reference policy of every BCQL of that seed
(the paper's "pretrained CQL"); lambda (``boundary_weight``, Eq. 6) = 0 is that CQL exactly. Writes the report's
Table 3 section: mean ± std over seeds per task, IQM and mean with bootstrap intervals, the verdict.

Run: ``python benchmarks/bench_lambda.py [--tasks InvertedPendulum-v5:medium] [--lambdas 0 0.5 1 1.5]``.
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
    parser.add_argument("--lambdas", type=float, nargs="+", default=[0.0, 0.5, 1.0, 1.5])
    args = parser.parse_args()
    scale = bench_scale(args, "lambda", lambdas=tuple(args.lambdas))
    intro = [
        "BCQL's normalised score against lambda (paper Table 3), beta_G 1, K "
        f"{scale.generator_steps}; each seed's reference policy is that seed's CQL (lambda 0). Paper Table 3 "
        "(D4RL, 1M steps) finds lambda = 1 a good default with small differences between lambdas on most tasks."
    ]
    run_experiment(results_name("lambda_sweep", args), scale, intro)


if __name__ == "__main__":
    main()
