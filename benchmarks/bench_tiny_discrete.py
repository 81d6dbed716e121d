"""The discrete learning test's margins: each Discrete algorithm on the tiny task of ``tests/test_discrete.py``.

The test trains each algorithm for 2000 steps on 5000 CartPole-v1 steps of a hand-made controller that acts at
random half the time, and asks for a return of 300 over 5 evaluation episodes; it runs seed 0. This runs the same
settings (read from the test module) on seeds 0, 1 and 2: ``results/tiny_discrete.md``.

Run: ``python benchmarks/bench_tiny_discrete.py [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "tests"))
from common import WORK, write_results  # noqa: E402

BAR = 300.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(1)  # as the tests run
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import minari
    from conftest import cartpole_controller
    from test_discrete import DISCRETE, DISCRETE_LEARNING, OWN

    from sb3_bcql import evaluate_dataset, evaluate_normalized
    from sb3_bcql.datasets import record_dataset

    dataset_id = "learn/cartpole/noisy-v0"
    if dataset_id not in minari.list_local_datasets():  # as the test's fixture records it
        record_dataset(cartpole_controller, "CartPole-v1", 5000, dataset_id, epsilon=0.5, seed=0, progress=False)
    data_return = float(evaluate_dataset(dataset_id).mean_return)
    rows, returns = [], {}
    for entry in DISCRETE:
        values = []
        for seed in args.seeds:
            settings = dict(DISCRETE_LEARNING, seed=seed, **OWN.get(entry.name, {}))
            model = entry.load()("MlpPolicy", None, dataset=dataset_id, **settings).learn(2000)
            values.append(float(evaluate_normalized(model, n_eval_episodes=5, seed=0).mean_return))
            print(f"{entry.name} seed {seed}: {values[-1]:.1f}", flush=True)
        returns[entry.name] = values
        rows.append(f"| {entry.name} | {', '.join(f'{v:.1f}' for v in values)} | {min(values) - BAR:+.1f} |")
    table = "\n".join(
        [
            f"The data's episodes return {data_return:.1f}; the bar is a return of {BAR:g} (5 episodes), seeds "
            f"{args.seeds}, 2000 gradient steps, the test's settings.",
            "",
            "| algorithm | return per seed | least margin over the bar |",
            "|---|---|---|",
            *rows,
        ]
    )
    path = write_results("tiny_discrete", table, {"returns": returns, "data_return": data_return, "bar": BAR})
    print(path.read_text())


if __name__ == "__main__":
    main()
