"""The main job, end to end and offline: ``python -m sb3_bcql.quickstart``.

What offline RL is for: learning, from data that scores poorly, a policy better than the data. The job builds
a small ``noisy-expert`` dataset of ``InvertedPendulum-v5`` if it is missing: a SAC expert is trained until it
balances the pole for the whole episode (the env's maximum return, 1000), then collects the data with heavy
noise on its actions (the "imperfect demonstrations" of the BCQ paper: Gaussian noise of std 0.3 and, three
times in ten, a uniform random action), so that the pole falls within a few dozen steps and the data's own
episodes score near 0. It reports the behaviour policy's score (the returns of the dataset's episodes), trains
behaviour cloning (BC), CQL, and BCQL with that CQL as its reference policy (lambda 0.5, of the paper's
0.5 / 1 / 1.5: at 1, its default, BCQL trailed CQL further on this task), evaluates them on the same
normalised scale (0: uniform random actions, 100: the env's maximum return), prints BCQL's boundary-state
diagnostics and a table of the four, and saves the CQL and BCQL models.
"""

from __future__ import annotations

import argparse
import pathlib
import time
from typing import Any

import minari
from stable_baselines3.common.logger import Logger

from sb3_bcql.bcql import BCQL
from sb3_bcql.bcql.reference import train_bc
from sb3_bcql.common.save_util import write_json
from sb3_bcql.cql import CQL
from sb3_bcql.datasets.builder import build_datasets, default_dataset_id
from sb3_bcql.evaluation.scores import EvaluationResult, evaluate_dataset, evaluate_normalized

#: the SAC behaviour learner of the job's dataset: small networks and a larger learning rate than SAC's
#: defaults solve InvertedPendulum in 10,000-15,000 steps (its training stops once it reaches the maximum)
BEHAVIOUR_SAC: dict[str, Any] = dict(
    policy_kwargs=dict(net_arch=[64, 64]), learning_rate=1e-3, train_freq=8, gradient_steps=8
)
#: the networks and batch of the job's CQL, BCQL and BC (otherwise CQL's defaults)
MODEL_SETTINGS: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[64, 64]), batch_size=256)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The job's options (``python -m sb3_bcql.quickstart --help``)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.quickstart", description=__doc__)
    parser.add_argument("--env", default="InvertedPendulum-v5", help="env of the dataset")
    parser.add_argument("--level", default="noisy-expert", help="dataset level (see python -m sb3_bcql.datasets)")
    parser.add_argument("--data-steps", type=int, default=10_000, help="steps in the dataset, if it is built")
    parser.add_argument(
        "--sac-steps",
        type=int,
        default=30_000,
        help="the most steps of the SAC behaviour learner, if the dataset is built (it stops at the env's maximum)",
    )
    parser.add_argument("--steps", type=int, default=5000, help="gradient steps of BC, CQL and BCQL")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="runs/quickstart", help="where the models are saved")
    parser.add_argument("--no-bcql", dest="bcql", action="store_false", help="train BC and CQL only")
    parser.add_argument("--generator-steps", type=int, default=1000, help="BCQL's generator steps K")
    parser.add_argument(
        "--boundary-weight",
        type=float,
        default=0.5,
        help="BCQL's lambda (the paper's default is 1; it picks lambda per task from 0.5, 1 and 1.5)",
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    args = parse_args(argv)
    results = run(args)
    seconds = time.perf_counter() - start
    print()
    print(summary_table(results))
    path = write_summary(pathlib.Path(args.out) / "results.json", results, seconds)
    print(f"\nThe job took {seconds:.0f} s; its scores are in {path.resolve()}.")


def run(args: argparse.Namespace) -> dict[str, EvaluationResult]:
    """The job: the behaviour policy's, BC's, CQL's and BCQL's evaluations, by name, in that order."""
    dataset_id = default_dataset_id(args.env, args.level)
    if dataset_id not in minari.list_local_datasets():
        print(
            f"building {dataset_id} ({args.data_steps} steps; a SAC behaviour learner of at most {args.sac_steps} "
            f"steps) under {minari.storage.get_dataset_path()}",
            flush=True,
        )
        build_datasets(
            args.env,
            [args.level],
            n_steps=args.data_steps,
            sac_timesteps=args.sac_steps,
            seed=args.seed,
            sac_kwargs=BEHAVIOUR_SAC,
        )
    else:
        print(f"using {dataset_id} from {minari.storage.get_dataset_path()}")
    results = {"behaviour policy (the data)": evaluate_dataset(dataset_id)}
    print(f"behaviour policy (the data): {results['behaviour policy (the data)']}")

    out = pathlib.Path(args.out)
    bc = behaviour_cloning(dataset_id, args.steps, args.seed)
    results["BC"] = _evaluate("BC", bc, args)
    cql = CQL("MlpPolicy", None, dataset=dataset_id, seed=args.seed, **MODEL_SETTINGS)
    results["CQL"] = _train_and_report("CQL", cql, args, out / "cql")
    if args.bcql:
        # BCQL with the CQL just trained as its reference policy pi_pre (the paper's choice)
        bcql = BCQL(
            "MlpPolicy",
            None,
            dataset=dataset_id,
            seed=args.seed,
            reference_policy=cql,
            boundary_weight=args.boundary_weight,
            generator_steps=args.generator_steps,
            generator_kwargs=dict(entropy_weight=1.0, net_arch=[64, 64]),
            **MODEL_SETTINGS,
        )
        results["BCQL"] = _train_and_report("BCQL", bcql, args, out / "bcql")
        diagnostics = bcql.boundary_diagnostics()
        print(
            "BCQL boundary states: KL to the data {kl:.3f}; reference-policy entropy {ref_entropy_generated:.3f} "
            "on them vs {ref_entropy_data:.3f} on data states; BCQL's own {policy_entropy_generated:.3f} vs "
            "{policy_entropy_data:.3f}".format(**diagnostics)
        )
    return results


def behaviour_cloning(dataset_id: str, n_steps: int, seed: int) -> CQL:
    """Plain imitation of the data: a CQL model whose actor is fitted by maximum likelihood to the data's
    actions for ``n_steps`` steps (BCQL's ``"bc"`` reference policy, :func:`~sb3_bcql.bcql.reference.train_bc`)
    and whose critics are never trained. Its deterministic action is the fitted policy's mean."""
    model = CQL("MlpPolicy", None, dataset=dataset_id, seed=seed, **MODEL_SETTINGS)
    start = time.perf_counter()
    assert model.replay_buffer is not None
    train_bc(model.policy, model.replay_buffer, n_steps, model.batch_size, seed, Logger(None, []))
    print(f"BC: {n_steps} gradient steps in {time.perf_counter() - start:.0f} s on {dataset_id}")
    return model


def _evaluate(name: str, model: CQL, args: argparse.Namespace) -> EvaluationResult:
    result = evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=args.seed + 1000)
    print(f"{name}: {result}", flush=True)
    return result


def _train_and_report(name: str, model: CQL, args: argparse.Namespace, path: pathlib.Path) -> EvaluationResult:
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    print(f"{name}: {args.steps} gradient steps in {time.perf_counter() - start:.0f} s on {model.dataset_id}")
    result = _evaluate(name, model, args)
    model.save(path)
    print(f"{name}: model saved to {path.with_suffix('.zip').resolve()}")
    return result


def write_summary(path: pathlib.Path, results: dict[str, EvaluationResult], seconds: float) -> pathlib.Path:
    """The job's scores as JSON: each policy's returns and normalised scores, the references and the time."""
    first = next(iter(results.values()))
    summary = {
        "policies": {
            name: {
                "returns": [float(x) for x in result.returns],
                "normalized": None if result.normalized is None else [float(x) for x in result.normalized],
                "mean_normalized": result.mean_normalized,
                "mean_return": result.mean_return,
            }
            for name, result in results.items()
        },
        "ref_scores": None if first.ref_scores is None else [float(x) for x in first.ref_scores],
        "ref_source": first.ref_source,
        "seconds": seconds,
    }
    write_json(path, summary, indent=2)
    return path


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
