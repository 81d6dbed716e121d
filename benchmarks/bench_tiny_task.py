"""The learning tests' margins: every registered algorithm on the tiny task of ``tests/test_algorithms.py``.

The test trains each algorithm for its steps on 5000 random-policy steps of InvertedPendulum-v5 and asks for 3x the
random policy's return from 10 evaluation episodes; it runs seed 0. This runs the same settings (read from the test
module) on seeds 0, 1 and 2 and writes each return and the least margin over the bar: ``results/tiny_task.md``.

``--algorithms`` runs only those and keeps the other rows of the last results.

Run: ``python benchmarks/bench_tiny_task.py [--seeds 0 1 2] [--algorithms CalQL]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).parent))
sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "tests"))
from common import RESULTS, WORK, write_results  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algorithms", nargs="+", default=None, help="run these only (registry names)")
    args = parser.parse_args()
    import numpy as np
    import torch as th

    th.set_num_threads(1)  # as the tests run
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import minari
    from test_algorithms import LEARNING, LEARNING_DEFAULT

    from sb3_bcql import evaluate_normalized
    from sb3_bcql.datasets import build_datasets
    from sb3_bcql.registry import ALGORITHMS

    dataset_id = "learn/invertedpendulum/random-v0"
    if dataset_id not in minari.list_local_datasets():
        build_datasets("InvertedPendulum-v5", ["random"], n_steps=5000, namespace="learn", progress=False)
    dataset = minari.load_dataset(dataset_id)
    random_return = float(np.mean(dataset.storage.metadata["ref_min_score"]))
    kept: dict[str, str] = {}
    sources: dict[str, str] = {}
    if args.algorithms is not None:  # the other algorithms' rows of the last run, as they were
        import json

        last = json.loads((RESULTS / "tiny_task.json").read_text())
        if last["seeds"] != args.seeds:
            sys.exit(f"error: the last run used seeds {last['seeds']}; run every algorithm with --seeds {args.seeds}")
        rows_by_name = {row.split("|")[1].strip(): row for row in last["rows"]}
        kept = {name: row for name, row in rows_by_name.items() if name not in args.algorithms}
        last_run = f"`{last['command']}`, {last['when']}"
        sources = {name: last.get("row_sources", {}).get(name, last_run) for name in kept}
    rows = []
    for entry in ALGORITHMS:
        if args.algorithms is not None and entry.name not in args.algorithms:
            if entry.name in kept:
                rows.append(kept[entry.name])
            continue
        settings, steps = LEARNING.get(entry.name, LEARNING_DEFAULT)
        returns = []
        for seed in args.seeds:
            model = entry.load()(
                "MlpPolicy", None, dataset=dataset_id, policy_kwargs=dict(net_arch=[64, 64]), seed=seed, **settings
            ).learn(steps)
            returns.append(float(evaluate_normalized(model, n_eval_episodes=10, seed=100).mean_return))
            print(f"{entry.name} seed {seed}: {returns[-1]:.1f}", flush=True)
        rows.append(
            f"| {entry.name} | {', '.join(f'{r:.1f}' for r in returns)} | {min(returns) / (3 * random_return):.1f}x |"
        )
    table = "\n".join(
        [
            f"The random policy returns {random_return:.1f} an episode; the bar is 3x that. Each algorithm with the "
            f"test's settings, seeds {args.seeds}, 10 evaluation episodes from seed 100, 1 torch thread.",
            *[f"The row of {name} is kept from {source}." for name, source in sources.items()],
            "",
            "| algorithm | returns per seed | the least over the bar |",
            "|---|---|---|",
            *rows,
        ]
    )
    command = "python " + " ".join([os.path.relpath(sys.argv[0]), *sys.argv[1:]])
    import datetime

    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    row_sources = {
        entry.name: sources.get(entry.name, f"`{command}`, {now}") for entry in ALGORITHMS
        if entry.name in sources or args.algorithms is None or entry.name in args.algorithms
    }  # fmt: skip
    data = {"rows": rows, "random_return": random_return, "seeds": args.seeds, "row_sources": row_sources}
    path = write_results("tiny_task", table, data)
    print(path.read_text())


if __name__ == "__main__":
    main()
