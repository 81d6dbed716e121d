"""Adversarial observation attacks: CQL vs BCQL under RORL's three attacks across epsilon.

The ``attacks`` experiment of ``python -m sb3_bcql.reproduce`` (``sb3_bcql/reproduce/experiments.py``) at the
budget of the options: on each task, for each seed, CQL and BCQL (that seed's CQL as its reference policy) with
the same budget, both evaluated under ``attack_sweep`` (random, action-diff and min-Q, first-order, epsilon in
dataset standard deviations) with **one shared attacker**, a CQL of seed ``seed + 1000`` whose critic judges both
models' fooled actions: the fair comparison. Writes the report's section: mean ± std over seeds, the plot, the
verdict.

Run: ``python benchmarks/bench_attacks.py [--tasks InvertedPendulum-v5:medium Hopper-v5:medium] [--tag NAME]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import DEFAULT_TASKS, add_scale_arguments, bench_scale, results_name, run_experiment  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_scale_arguments(parser, tasks=tuple(DEFAULT_TASKS), episodes=3)
    parser.add_argument("--epsilons", type=float, nargs="+", default=[0.0, 0.1, 0.2, 0.3])
    parser.add_argument("--attack-steps", type=int, default=5, help="projected gradient steps of each attack")
    args = parser.parse_args()
    scale = bench_scale(args, "attacks", epsilons=tuple(args.epsilons), attack_steps=args.attack_steps)
    intro = [f"CQL and BCQL under RORL's attacks, {scale.attack_steps} projected gradient steps each."]
    run_experiment(results_name("attacks", args), scale, intro)


if __name__ == "__main__":
    main()
