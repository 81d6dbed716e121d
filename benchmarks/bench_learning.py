"""Learning: normalised score of CQL, BCQL and d3rlpy's CQL on locally built MuJoCo datasets.

Our CQL and BCQL are the ``main`` experiment of ``python -m sb3_bcql.reproduce``
(``sb3_bcql/reproduce/experiments.py``) at the budget of the options: D4RL-style datasets built once under
``benchmarks/_work/minari`` with a CPU-sized SAC behaviour learner, then each algorithm trained for the same
number of gradient steps with several seeds, the D4RL normalised score evaluated every ``--eval-every`` steps;
BCQL's reference policy is the CQL of the same seed (the paper's "pretrained CQL"). The peer, d3rlpy's CQL, runs
here with the same nets, batch, data and evaluation. Writes a table (final score, mean ± std over seeds) and a
learning-curve plot into ``benchmarks/results/``.

Run: ``python benchmarks/bench_learning.py --env Hopper-v5 --level medium [--steps 8000] [--seeds 0 1 2]``.
``--family`` runs IQL and TD3+BC beside d3rlpy's instead (``benchmarks/family.py``):
``python benchmarks/bench_learning.py --family [--tasks Hopper-v5:medium InvertedDoublePendulum-v5:medium]
[--steps 10000] [--hidden 256 256]``.
The budget here is far below the papers' 1M steps: the numbers compare implementations at equal
budget of a small CPU machine, not against the published scores.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import (  # noqa: E402
    RESULTS,
    WORK,
    D3rlpyPolicy,
    bench_scale,
    d3rlpy_dataset,
    settings_folder,
    write_results,
)


def run_d3rlpy(scale, dataset_id: str, seed: int, env_id: str, ref, normalize: bool = False):  # type: ignore[no-untyped-def]
    """d3rlpy's CQL at its defaults with the scale's nets and batch; ``normalize``: with its
    ``StandardObservationScaler`` on the data's observation mean and std (ours normalises by default, d3rlpy does
    not). Evaluated as ours: ``scale.episodes`` episodes every ``scale.eval_every`` steps, first reset ``seed``."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    from sb3_bcql import evaluate_normalized
    from sb3_bcql.common.data import load_transitions, resolve_dataset

    data = load_transitions(resolve_dataset(dataset_id))
    mdp = d3rlpy_dataset(data)
    d3rlpy.seed(seed)
    scaler = None
    if normalize:
        observations = np.asarray(data.step_observations)
        scaler = d3rlpy.preprocessing.StandardObservationScaler(mean=observations.mean(0), std=observations.std(0))
    algo = d3rlpy.algos.CQLConfig(
        batch_size=scale.batch_size, n_action_samples=10, observation_scaler=scaler,
        actor_encoder_factory=VectorEncoderFactory(list(scale.net_arch)),
        critic_encoder_factory=VectorEncoderFactory(list(scale.net_arch)),
    ).create(device="cpu:0")  # fmt: skip
    algo.build_with_dataset(mdp)
    curve, start, step = [], time.perf_counter(), 0
    while step < scale.steps:
        for _ in range(scale.eval_every):
            algo.update(mdp.sample_transition_batch(scale.batch_size))
        step += scale.eval_every
        score = evaluate_normalized(
            D3rlpyPolicy(algo), env_id, n_eval_episodes=scale.episodes, ref_scores=ref, seed=seed
        ).mean_normalized
        curve.append((step, float(score)))
        print(f"  d3rlpy{'-norm' if normalize else ''} seed {seed} step {step}: {score:.1f}", flush=True)
    return curve, time.perf_counter() - start


def run_cql_bf16(scale, seed: int):  # type: ignore[no-untyped-def]
    """Our CQL with ``use_bf16=True``, trained and evaluated as the main experiment's CQL."""
    from sb3_bcql import CQL
    from sb3_bcql.reproduce.experiments import model_settings, train_with_curve

    env_id, level = scale.tasks[0]
    start = time.perf_counter()
    model = CQL("MlpPolicy", None, use_bf16=True, **model_settings(scale, env_id, level, seed))
    return train_with_curve(model, scale, scale.steps, seed), time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--level", default="medium")
    parser.add_argument("--sac-steps", type=int, default=20_000, help="SAC steps of the behaviour learner")
    parser.add_argument("--data-steps", type=int, default=50_000)
    parser.add_argument("--steps", type=int, default=8000, help="gradient steps per run")
    parser.add_argument("--eval-every", type=int, default=2000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["cql", "bcql", "d3rlpy"],
        choices=["cql", "cql-bf16", "bcql", "d3rlpy", "d3rlpy-norm"],
        help="d3rlpy-norm: d3rlpy's CQL with observation normalisation; cql-bf16: our CQL with use_bf16=True",
    )
    parser.add_argument("--generator-steps", type=int, default=5000)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tag", default="", help="suffix of the results files")
    parser.add_argument(
        "--family", action="store_true", help="IQL and TD3+BC beside d3rlpy's IQL and TD3+BC (benchmarks/family.py)"
    )
    parser.add_argument(
        "--tasks",
        nargs="+",
        default=["Hopper-v5:medium", "InvertedDoublePendulum-v5:medium"],
        help="ENV:LEVEL pairs of --family",
    )
    parser.add_argument("--batch", type=int, default=256, help="batch size of --family")
    args = parser.parse_args()
    if args.family:
        import family

        family.run_learning(args)
        return
    import torch as th

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    from sb3_bcql.common.data import resolve_dataset
    from sb3_bcql.common.reference_scores import reference_scores
    from sb3_bcql.datasets import env_short_name
    from sb3_bcql.reproduce import jobs, prepare, run_jobs
    from sb3_bcql.reproduce.report import load_results
    from sb3_bcql.reproduce.scales import dataset_id

    scale = bench_scale(
        argparse.Namespace(**{**vars(args), "tasks": [f"{args.env}:{args.level}"], "episodes": args.eval_episodes}),
        "main", name="bench-learning", eval_every=args.eval_every, namespace=f"cpu-sac{args.sac_steps // 1000}k",
    )  # fmt: skip
    prepare(scale)
    data_id = dataset_id(scale, args.env, args.level)
    dataset = resolve_dataset(data_id)
    ref = reference_scores(dataset)
    folder = settings_folder("learning", scale)
    ours = [job for job in jobs(scale) if job.variant in args.algos]
    run_jobs(scale, folder, ours, log=lambda line: print(line, flush=True))
    records, _ = load_results(scale, folder)

    curves: dict[str, dict[int, list]] = {algo: {} for algo in args.algos}
    times: dict[str, list[float]] = {algo: [] for algo in args.algos}
    for job in ours:
        curves[job.variant][job.seed] = records[job.name]["curve"]
        times[job.variant].append(records[job.name]["seconds"])
    for seed in args.seeds:
        for algo in set(args.algos) & {"d3rlpy", "d3rlpy-norm", "cql-bf16"}:
            if algo == "cql-bf16":
                curve, seconds = run_cql_bf16(scale, seed)
            else:
                curve, seconds = run_d3rlpy(scale, data_id, seed, args.env, ref, normalize=algo == "d3rlpy-norm")
            curves[algo][seed] = curve
            times[algo].append(seconds)

    rows = []
    for algo in args.algos:
        finals = [curves[algo][s][-1][1] for s in args.seeds]
        best = [max(v for _, v in curves[algo][s]) for s in args.seeds]
        rows.append(
            f"| {algo} | {np.mean(finals):.1f} ± {np.std(finals):.1f} | {np.mean(best):.1f} ± {np.std(best):.1f} | "
            f"{', '.join(f'{v:.1f}' for v in finals)} | {np.mean(times[algo]):.0f} |"
        )
    name = f"learning_{env_short_name(args.env)}_{args.level}" + (f"_{args.tag}" if args.tag else "")
    plot = RESULTS / f"{name}.png"
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for algo in args.algos:
            steps = [t for t, _ in curves[algo][args.seeds[0]]]
            values = np.array([[v for _, v in curves[algo][s]] for s in args.seeds])
            ax.plot(steps, values.mean(0), label=algo)
            ax.fill_between(steps, values.mean(0) - values.std(0), values.mean(0) + values.std(0), alpha=0.2)
        ax.set_xlabel("gradient steps")
        ax.set_ylabel("normalised score")
        ax.set_title(data_id)
        ax.legend()
        RESULTS.mkdir(exist_ok=True)
        fig.savefig(plot, dpi=100, bbox_inches="tight")
    except ImportError:
        plot = None
    description = dataset.storage.metadata.get("description", "")
    others = [
        "; d3rlpy: conservative weight 5 with its Lagrange alpha, no normalisation"
        if {"d3rlpy", "d3rlpy-norm"} & set(args.algos)
        else "",
        "; d3rlpy-norm: the same with its StandardObservationScaler on the data's mean and std"
        if "d3rlpy-norm" in args.algos
        else "",
        "; cql-bf16: ours with use_bf16=True" if "cql-bf16" in args.algos else "",
    ]
    table = "\n".join(
        [
            f"Dataset `{data_id}` ({dataset.total_steps} steps): {description}",
            f"Reference scores {ref[0]:.1f} / {ref[1]:.1f}. {args.steps} gradient steps, hidden {args.hidden}, "
            f"batch {scale.batch_size}, 10 sampled actions, seeds {args.seeds}, {args.eval_episodes} evaluation "
            f"episodes every {args.eval_every} steps. Each library at its defaults otherwise (ours: fixed alpha 5, "
            f"observation normalisation{''.join(others)})."
            + (
                f" BCQL: lambda 1, beta_G 1, K {args.generator_steps}, reference = the CQL of the same seed."
                if "bcql" in args.algos
                else ""
            )
            + f" Our runs' job results: `{folder.relative_to(WORK.parent)}/`.",
            "",
            "| algorithm | final score (mean ± std) | best evaluation (mean ± std) | final per seed | s per run |",
            "|---|---|---|---|---|",
            *rows,
            "",
            f"Learning curves: `{plot.name}`." if plot else "",
        ]
    )
    path = write_results(name, table, {"curves": curves, "times": times, "args": vars(args)})
    print(path.read_text())


if __name__ == "__main__":
    main()
