"""Does an FQE ensemble's lower bound rank a policy off the data's support below one of equal value on it?

The constructed case of ``tests/test_ope_ensemble.py``: the linear-quadratic task of the tests (its values known
in closed form), data of ``a = -0.6 s + N(0, 0.05^2)`` (5000 steps, 100 episodes), and two linear policies of the
same true value with the actions clipped to the bounds: ``a = -0.6 s``, on the data, and ``a = -3.22 s``, which
saturates where the data never acts. For each ensemble seed and prior scale, an
:class:`~sb3_bcql.evaluation.ope.ensemble.FQEEnsemble` of each policy: its mean, spread and 90 % lower bound, and
whether the lower bound ranks the in-support policy first.

Run: ``python benchmarks/bench_ope_ensemble.py [--seeds 0 10 20] [--prior-scales 0 10] [--members 8]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
sys.path.insert(0, str(pathlib.Path(__file__).parent.parent / "tests"))  # the linear-quadratic task
from common import write_results  # noqa: E402

GAINS = {"in support": -0.6, "off support": -3.22}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 10, 20])
    parser.add_argument("--prior-scales", type=float, nargs="+", default=[0.0, 10.0])
    parser.add_argument("--members", type=int, default=8)
    parser.add_argument("--steps", type=int, default=3000)
    args = parser.parse_args()
    os.environ["MINARI_DATASETS_PATH"] = tempfile.mkdtemp(prefix="bench_ope_ensemble_")

    import linear_quadratic as lq

    from sb3_bcql.datasets import record_dataset
    from sb3_bcql.evaluation.ope import FQEEnsemble

    lq.register()
    env = lq.LinearQuadratic()
    rng = np.random.default_rng(0)

    def behaviour(observations: np.ndarray) -> np.ndarray:
        noise = rng.normal(0.0, 0.05, observations.shape)
        return np.clip(GAINS["in support"] * observations + noise, -1, 1).astype(np.float32)

    dataset = record_dataset(behaviour, lq.ENV_ID, 5000, "bench/lq/narrow-v0", seed=0, progress=False)
    settings = {"learning_rate": 1e-3, "gamma": 0.9, "batch_size": 64, "policy_kwargs": {"net_arch": [32, 32]}}
    rows = []
    for prior_scale in args.prior_scales:
        for seed in args.seeds:
            row: dict = {"prior_scale": prior_scale, "seed": seed}
            for name, gain in GAINS.items():
                policy = lq.LinearPolicy(env.observation_space, env.action_space, gain=gain)
                ensemble = FQEEnsemble(policy, dataset, args.members, seed, prior_scale, **settings)
                estimate = ensemble.learn(args.steps).estimate(confidence=0.9)
                row[name] = {"mean": estimate.initial_value, "spread": estimate.spread, "lower": estimate.lower_bound}
            row["in support first"] = row["in support"]["lower"] > row["off support"]["lower"]
            rows.append(row)
            print(row, flush=True)
    lines = [
        f"{args.members} members a policy, {args.steps} steps each (nets 32x32, batch 64, lr 1e-3, gamma 0.9); "
        "the two policies' true values from uniform start states are -0.5114 and -0.5115.",
        "",
        "| prior scale | seed | in support: mean / spread / lower bound | off support: mean / spread / lower bound "
        "| spread ratio | lower bound ranks in-support first |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        cells = [f"{row[n]['mean']:.3f} / {row[n]['spread']:.3f} / {row[n]['lower']:.3f}" for n in GAINS]
        ratio = row["off support"]["spread"] / row["in support"]["spread"]
        lines.append(
            f"| {row['prior_scale']:g} | {row['seed']} | {cells[0]} | {cells[1]} | {ratio:.1f} "
            f"| {'yes' if row['in support first'] else 'no'} |"
        )
    print(write_results("ope_ensemble", "\n".join(lines), {"rows": rows, "args": vars(args)}).read_text())


if __name__ == "__main__":
    main()
