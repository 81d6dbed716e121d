"""The main job, end to end and offline: ``python -m sb3_bcql.quickstart``.

What offline RL is for, and what it adds to imitation: from data that scores poorly, a policy better than the data
and better than behaviour cloning. The job builds, if it is missing, a ``full-replay`` dataset of ``Pendulum-v1``:
a small SB3 SAC learns the swing-up online for 5,000 steps, and the data is everything it collected while it
learned, converted from its replay buffer. Its first episodes swing the pendulum about, worse than random actions;
its later ones swing it up. Behaviour cloning (BC) imitates all of them alike. The offline methods learn values from
the data's rewards and can tell the good actions from the bad ones.

The job reports the behaviour policy's score (the returns of the data's episodes), trains BC, CQL, IQL, TD3+BC and
BCQL (with that CQL as its reference policy, lambda 0.5; CQL and BCQL with ``cql_alpha`` 10), evaluates them on one
normalised scale (0: uniform random actions, 100: the SAC's return at the end of its training), prints BCQL's
boundary-state diagnostics and a table of all with their training times, and saves the models.
"""

from __future__ import annotations

import argparse
import pathlib
import time
from typing import Any

import gymnasium as gym
import minari
from stable_baselines3.common.logger import Logger

from sb3_bcql.bcql import BCQL
from sb3_bcql.common.behaviour_cloning import train_bc
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.reference_scores import check_reference_returns
from sb3_bcql.common.save_util import write_json
from sb3_bcql.common.validation import check_integer, check_number
from sb3_bcql.cql import CQL
from sb3_bcql.datasets.builder import LEVELS, build_datasets, default_dataset_id
from sb3_bcql.evaluation.scores import EvaluationResult, evaluate_dataset, evaluate_normalized
from sb3_bcql.iql import IQL
from sb3_bcql.td3bc import TD3BC

#: the SAC behaviour learner of the job's dataset: small networks and a larger learning rate than SAC's
#: defaults swing Pendulum up within 5,000 steps (and solve InvertedPendulum in 10,000-15,000)
BEHAVIOUR_SAC: dict[str, Any] = dict(
    policy_kwargs=dict(net_arch=[64, 64]), learning_rate=1e-3, train_freq=8, gradient_steps=8
)
#: the networks and batch of the job's learners (otherwise each algorithm's defaults)
MODEL_SETTINGS: dict[str, Any] = dict(policy_kwargs=dict(net_arch=[64, 64]), batch_size=256)
#: CQL's and BCQL's conservative weight in the job: CORL's 10 for Gym-MuJoCo, twice the package's default, which
#: let CQL fall below BC on some seeds' replay data (``benchmarks/README.md``, the main job's margins)
CQL_SETTINGS: dict[str, Any] = dict(cql_alpha=10.0)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The job's options (``python -m sb3_bcql.quickstart --help``)."""
    parser = argparse.ArgumentParser(prog="python -m sb3_bcql.quickstart", description=__doc__)
    parser.add_argument("--env", default="Pendulum-v1", help="env of the dataset")
    parser.add_argument("--level", default="full-replay", help="dataset level (see python -m sb3_bcql.datasets)")
    parser.add_argument(
        "--data-steps", type=int, default=10_000, help="steps in the dataset, if it is built (not the replay levels)"
    )
    parser.add_argument(
        "--sac-steps",
        type=int,
        default=5000,
        help="the most steps of the SAC behaviour learner, if the dataset is built (it stops at a known maximum)",
    )
    parser.add_argument(
        "--ref-min",
        type=float,
        default=None,
        help="the return that scores 0, if the dataset is built (default: the builder's)",
    )
    parser.add_argument(
        "--ref-max",
        type=float,
        default=None,
        help="the return that scores 100, if the dataset is built (default: the builder's)",
    )
    parser.add_argument("--steps", type=int, default=5000, help="gradient steps of each learner")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--out", default="runs/quickstart", help="where the models are saved")
    parser.add_argument("--no-bcql", dest="bcql", action="store_false", help="train BC, CQL, IQL and TD3+BC only")
    parser.add_argument("--generator-steps", type=int, default=1000, help="BCQL's generator steps K")
    parser.add_argument(
        "--boundary-weight",
        type=float,
        default=0.5,
        help="BCQL's lambda (the paper's default is 1; it picks lambda per task from 0.5, 1 and 1.5)",
    )
    args = parser.parse_args(argv)
    try:
        check_arguments(args)
    except (ValueError, TypeError, gym.error.Error) as error:
        parser.error(str(error))  # one "error:" line and exit status 2, before anything is built or trained
    return args


def check_arguments(args: argparse.Namespace) -> None:
    """Every option checked before the job builds or trains anything (a bad ``--steps`` is not found after a
    dataset build of minutes)."""
    if (args.ref_min is None) != (args.ref_max is None):
        raise ValueError("give both --ref-min and --ref-max, or neither")
    if args.ref_min is not None:
        check_reference_returns((args.ref_min, args.ref_max), "--ref-min / --ref-max")
    if args.level not in LEVELS:
        raise ValueError(f"--level {args.level!r} is not a dataset level; choose from {', '.join(LEVELS)}")
    gym.spec(args.env)  # an unknown env id: gymnasium's own error, which names close ids
    for name in ("data_steps", "sac_steps", "steps", "eval_episodes", "generator_steps"):
        check_integer(f"--{name.replace('_', '-')}", getattr(args, name))
    check_integer("--seed", args.seed, low=0)
    check_number("--boundary-weight", args.boundary_weight, low=0.0)


def main(argv: list[str] | None = None) -> None:
    start = time.perf_counter()
    args = parse_args(argv)
    results, times = run(args)
    seconds = time.perf_counter() - start
    print()
    print(summary_table(results, times))
    path = write_summary(pathlib.Path(args.out) / "results.json", results, seconds, times)
    print(f"\nThe job took {seconds:.0f} s; its scores are in {path.resolve()}.")


def run(args: argparse.Namespace) -> tuple[dict[str, EvaluationResult], dict[str, float]]:
    """The job: the behaviour policy's, BC's, CQL's, IQL's, TD3+BC's and BCQL's evaluations, by name, in that
    order, and each learner's training time in seconds."""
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
            ref_scores=None if args.ref_min is None else (args.ref_min, args.ref_max),
        )
    else:
        print(f"using {dataset_id} from {minari.storage.get_dataset_path()}")
    results = {"behaviour policy (the data)": evaluate_dataset(dataset_id)}
    print(f"behaviour policy (the data): {results['behaviour policy (the data)']}")

    out = pathlib.Path(args.out)
    times: dict[str, float] = {}
    start = time.perf_counter()
    bc = behaviour_cloning(dataset_id, args.steps, args.seed)
    times["BC"] = time.perf_counter() - start
    results["BC"] = _evaluate("BC", bc, args)
    cql = CQL("MlpPolicy", None, dataset=dataset_id, seed=args.seed, **MODEL_SETTINGS, **CQL_SETTINGS)
    results["CQL"], times["CQL"] = _train_and_report("CQL", cql, args, out / "cql")
    for name, algorithm in (("IQL", IQL), ("TD3+BC", TD3BC)):
        model = algorithm("MlpPolicy", None, dataset=dataset_id, seed=args.seed, **MODEL_SETTINGS)
        results[name], times[name] = _train_and_report(name, model, args, out / algorithm.__name__.lower())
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
            **CQL_SETTINGS,
        )
        results["BCQL"], times["BCQL"] = _train_and_report("BCQL", bcql, args, out / "bcql")
        diagnostics = bcql.boundary_diagnostics()
        print(
            "BCQL boundary states: KL to the data {kl:.3f}; reference-policy entropy {ref_entropy_generated:.3f} "
            "on them vs {ref_entropy_data:.3f} on data states; BCQL's own {policy_entropy_generated:.3f} vs "
            "{policy_entropy_data:.3f}".format(**diagnostics)
        )
    return results, times


def behaviour_cloning(dataset_id: str, n_steps: int, seed: int) -> CQL:
    """Plain imitation of the data: a CQL model whose actor is fitted by maximum likelihood to the data's
    actions for ``n_steps`` steps (BCQL's ``"bc"`` reference policy,
    :func:`~sb3_bcql.common.behaviour_cloning.train_bc`) and whose critics are never trained. Its deterministic
    action is the fitted policy's mean."""
    model = CQL("MlpPolicy", None, dataset=dataset_id, seed=seed, **MODEL_SETTINGS)
    start = time.perf_counter()
    assert model.replay_buffer is not None
    train_bc(model.policy, model.replay_buffer, n_steps, model.batch_size, seed, Logger(None, []), progress=True)
    print(f"BC: {n_steps} gradient steps in {time.perf_counter() - start:.0f} s on {dataset_id}")
    return model


def _evaluate(name: str, model: OfflineAlgorithm, args: argparse.Namespace) -> EvaluationResult:
    result = evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=args.seed + 1000)
    print(f"{name}: {result}", flush=True)
    return result


def _train_and_report(
    name: str, model: OfflineAlgorithm, args: argparse.Namespace, path: pathlib.Path
) -> tuple[EvaluationResult, float]:
    """``model`` trained for ``args.steps`` steps (BCQL: its generator first), evaluated and saved; the training
    time, all of what ``learn`` did, in seconds."""
    start = time.perf_counter()
    model.learn(args.steps, progress_bar=True)
    seconds = time.perf_counter() - start
    print(f"{name}: {args.steps} gradient steps in {seconds:.0f} s on {model.dataset_id}")
    result = _evaluate(name, model, args)
    model.save(path)
    print(f"{name}: model saved to {path.with_suffix('.zip').resolve()}")
    return result, seconds


def write_summary(
    path: pathlib.Path, results: dict[str, EvaluationResult], seconds: float, times: dict[str, float] | None = None
) -> pathlib.Path:
    """The job's scores as JSON: each policy's returns and normalised scores, the references, each learner's
    training time and the job's."""
    first = next(iter(results.values()))
    summary = {
        "policies": {
            name: {
                "returns": [float(x) for x in result.returns],
                "normalized": None if result.normalized is None else [float(x) for x in result.normalized],
                "mean_normalized": result.mean_normalized,
                "mean_return": result.mean_return,
                "train_seconds": (times or {}).get(name),
            }
            for name, result in results.items()
        },
        "ref_scores": None if first.ref_scores is None else [float(x) for x in first.ref_scores],
        "ref_source": first.ref_source,
        "seconds": seconds,
    }
    write_json(path, summary, indent=2)
    return path


def summary_table(results: dict[str, EvaluationResult], times: dict[str, float] | None = None) -> str:
    """A markdown table: each policy's normalised score and return (mean ± std), its training time, and the
    references."""
    lines = ["| policy | normalised score | return | episodes | training time |", "|---|---|---|---|---|"]
    for name, result in results.items():
        score = "n/a" if result.normalized is None else f"{result.mean_normalized:.1f} ± {result.std_normalized:.1f}"
        seconds = (times or {}).get(name)
        took = "" if seconds is None else f"{seconds:.0f} s"
        lines.append(
            f"| {name} | {score} | {result.mean_return:.1f} ± {result.std_return:.1f} | {len(result.returns)} "
            f"| {took} |"
        )
    first = next(iter(results.values()))
    if first.ref_scores is not None:
        low, high = first.ref_scores
        lines += ["", f"Normalised: 0 = return {low:.1f}, 100 = return {high:.1f} ({first.ref_source})."]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
