"""The main job, end to end and offline: ``python -m sb3_bcql.quickstart``.

What offline RL is for: learning from the data of a mediocre behaviour policy a policy better than it.
Builds a small D4RL-style ``medium`` dataset if it is missing (a SAC behaviour learner stopped at about a
third of its final return, then its episodes), reports the behaviour policy's own score (the returns of the
dataset's episodes, normalised), trains CQL on the data, then BCQL with that CQL as its reference policy,
evaluates both on the same normalised scale, prints BCQL's boundary-state diagnostics and a table of the
three, and saves the models. Most of its time is the SAC behaviour learner that builds the data.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import minari

from sb3_bcql import BCQL, CQL, evaluate_dataset, evaluate_normalized
from sb3_bcql.common.evaluation import EvaluationResult
from sb3_bcql.datasets import build_datasets, default_dataset_id


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The job's options (``python -m sb3_bcql.quickstart --help``)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.quickstart", description=__doc__)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="env of the dataset")
    parser.add_argument("--level", default="medium", help="dataset level (see python -m sb3_bcql.datasets)")
    parser.add_argument("--data-steps", type=int, default=10_000, help="steps in the dataset, if it is built")
    parser.add_argument("--sac-steps", type=int, default=10_000, help="steps of the SAC behaviour learner, if built")
    parser.add_argument("--steps", type=int, default=3000, help="gradient steps of CQL and of BCQL")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="runs/quickstart", help="where the models are saved")
    parser.add_argument("--no-bcql", dest="bcql", action="store_false", help="train CQL only")
    parser.add_argument("--generator-steps", type=int, default=1000, help="BCQL's generator steps K")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    results = run(parse_args(argv))
    print()
    print(summary_table(results))


def run(args: argparse.Namespace) -> dict[str, EvaluationResult]:
    """The job: the behaviour policy's, CQL's and BCQL's evaluations, by name, in that order."""
    dataset_id = default_dataset_id(args.env, args.level)
    if dataset_id not in minari.list_local_datasets():
        print(
            f"building {dataset_id} ({args.data_steps} steps, a {args.sac_steps}-step SAC behaviour learner) "
            f"under {minari.storage.get_dataset_path()}"
        )
        build_datasets(args.env, [args.level], n_steps=args.data_steps, sac_timesteps=args.sac_steps, seed=args.seed)
    else:
        print(f"using {dataset_id} from {minari.storage.get_dataset_path()}")
    results = {"behaviour policy (the data)": evaluate_dataset(dataset_id)}
    print(f"behaviour policy (the data): {results['behaviour policy (the data)']}")

    common = dict(policy_kwargs=dict(net_arch=[64, 64]), batch_size=256, seed=args.seed)  # otherwise CQL's defaults
    out = pathlib.Path(args.out)
    cql = CQL("MlpPolicy", None, dataset=dataset_id, **common)
    results["CQL"] = _train_and_report("CQL", cql, args, out / "cql")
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
        results["BCQL"] = _train_and_report("BCQL", bcql, args, out / "bcql")
        diagnostics = bcql.boundary_diagnostics()
        print(
            "BCQL boundary states: KL to the data {kl:.3f}; reference-policy entropy {ref_entropy_generated:.3f} "
            "on them vs {ref_entropy_data:.3f} on data states; BCQL's own {policy_entropy_generated:.3f} vs "
            "{policy_entropy_data:.3f}".format(**diagnostics)
        )
    return results


def _train_and_report(name: str, model: CQL, args: argparse.Namespace, path: pathlib.Path) -> EvaluationResult:
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    elapsed = time.perf_counter() - start
    result = evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=args.seed + 1000)
    model.save(path)
    print(f"{name}: {args.steps} gradient steps in {elapsed:.0f} s on {model.dataset_id}")
    print(f"{name}: {result}")
    print(f"{name}: model saved to {path.with_suffix('.zip').resolve()}")
    return result


def summary_table(results: dict[str, EvaluationResult]) -> str:
    """A markdown table: each policy's normalised score and return (mean ± std), and the references."""
    lines = ["| policy | normalised score | return | episodes |", "|---|---|---|---|"]
    for name, result in results.items():
        score = "n/a" if result.normalized is None else f"{result.mean_normalized:.1f} ± {result.std_normalized:.1f}"
        lines.append(
            f"| {name} | {score} | {result.mean_return:.1f} ± {result.std_return:.1f} | {len(result.returns)} |"
        )
    first = next(iter(results.values()))
    if first.ref_scores is not None:
        low, high = first.ref_scores
        lines += ["", f"Normalised: 0 = return {low:.1f}, 100 = return {high:.1f} ({first.ref_source})."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
