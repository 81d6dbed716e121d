"""The main job, end to end and offline: ``python -m sb3_bcql.quickstart``.

Builds a small local dataset if it is missing, trains CQL on it, evaluates the policy with
the normalised score and saves the model. Runs in a couple of minutes on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import minari
import torch as th

from sb3_bcql import CQL, evaluate_normalized
from sb3_bcql.datasets import build_datasets, default_dataset_id


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.quickstart", description=__doc__)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="env of the dataset")
    parser.add_argument("--level", default="random", help="dataset level (see python -m sb3_bcql.datasets)")
    parser.add_argument("--data-steps", type=int, default=5000, help="steps in the dataset, if it is built")
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps of CQL")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="runs/quickstart", help="where the model is saved")
    args = parser.parse_args(argv)
    th.set_num_threads(max(1, th.get_num_threads()))

    dataset_id = default_dataset_id(args.env, args.level)
    if dataset_id not in minari.list_local_datasets():
        print(f"building {dataset_id} ({args.data_steps} steps) under {minari.storage.get_dataset_path()}")
        build_datasets(args.env, [args.level], n_steps=args.data_steps, seed=args.seed)
    else:
        print(f"using {dataset_id} from {minari.storage.get_dataset_path()}")

    model = CQL(
        "MlpPolicy",
        None,
        dataset=dataset_id,
        learning_rate=1e-3,
        actor_learning_rate=1e-3,
        batch_size=128,
        cql_n_actions=4,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=args.seed,
        verbose=0,
    )
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    elapsed = time.perf_counter() - start
    result = evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=args.seed + 1000)
    out = pathlib.Path(args.out)
    model.save(out / "cql")
    print(f"CQL, {args.steps} gradient steps in {elapsed:.0f} s ({args.steps / elapsed:.0f} steps/s) on {dataset_id}")
    print(f"CQL: {result}")
    if model.ref_scores is not None:
        low, high = model.ref_scores
        print(f"(normalised score: 0 = the random policy's return {low:.1f}, 100 = the expert's {high:.1f})")
    print(f"model saved to {(out / 'cql.zip').resolve()}")


if __name__ == "__main__":
    main()
