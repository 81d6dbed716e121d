"""The main job, end to end and offline: ``python -m sb3_bcql.quickstart``.

Builds a small local dataset if it is missing, trains CQL on it, then BCQL with that CQL as its
reference policy, evaluates both with the normalised score and saves the models. Runs in about a
minute on 2 CPU cores.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import minari

from sb3_bcql import BCQL, CQL, evaluate_normalized
from sb3_bcql.datasets import build_datasets, default_dataset_id


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.quickstart", description=__doc__)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="env of the dataset")
    parser.add_argument("--level", default="random", help="dataset level (see python -m sb3_bcql.datasets)")
    parser.add_argument("--data-steps", type=int, default=5000, help="steps in the dataset, if it is built")
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps of CQL")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="runs/quickstart", help="where the models are saved")
    parser.add_argument("--no-bcql", dest="bcql", action="store_false", help="train CQL only")
    parser.add_argument("--generator-steps", type=int, default=1000, help="BCQL's generator steps K")
    args = parser.parse_args(argv)

    dataset_id = default_dataset_id(args.env, args.level)
    if dataset_id not in minari.list_local_datasets():
        print(f"building {dataset_id} ({args.data_steps} steps) under {minari.storage.get_dataset_path()}")
        build_datasets(args.env, [args.level], n_steps=args.data_steps, seed=args.seed)
    else:
        print(f"using {dataset_id} from {minari.storage.get_dataset_path()}")

    common = dict(
        learning_rate=1e-3,
        actor_learning_rate=1e-3,
        batch_size=128,
        cql_n_actions=4,
        policy_kwargs=dict(net_arch=[64, 64]),
        seed=args.seed,
    )
    out = pathlib.Path(args.out)
    cql = CQL("MlpPolicy", None, dataset=dataset_id, **common)
    _train_and_report("CQL", cql, args, out / "cql")
    if args.bcql:
        # BCQL with the CQL just trained as its reference policy pi_pre (the paper's choice)
        bcql = BCQL(
            "MlpPolicy",
            None,
            dataset=dataset_id,
            reference_policy=cql,
            boundary_weight=1.0,
            generator_steps=args.generator_steps,
            generator_kwargs=dict(entropy_weight=1.0, net_arch=[64, 64]),
            **common,
        )
        _train_and_report("BCQL", bcql, args, out / "bcql")
        diagnostics = bcql.boundary_diagnostics()
        print(
            "BCQL boundary states: KL to the data {kl:.3f}; reference-policy entropy {ref_entropy_generated:.3f} "
            "on them vs {ref_entropy_data:.3f} on data states".format(**diagnostics)
        )


def _train_and_report(name: str, model: CQL, args: argparse.Namespace, path: pathlib.Path) -> None:
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    elapsed = time.perf_counter() - start
    result = evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=args.seed + 1000)
    model.save(path)
    print(f"{name}: {args.steps} gradient steps in {elapsed:.0f} s on {model.dataset_id}")
    print(f"{name}: {result}")
    if model.ref_scores is not None:
        low, high = model.ref_scores
        print(f"  (normalised score: 0 = the random policy's return {low:.1f}, 100 = the expert's {high:.1f})")
    print(f"{name}: model saved to {path.with_suffix('.zip').resolve()}")


if __name__ == "__main__":
    main()
