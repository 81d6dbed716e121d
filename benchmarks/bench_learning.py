"""Learning: normalised score of CQL, BCQL and d3rlpy's CQL on locally built MuJoCo datasets.

Builds (once, under ``benchmarks/_work/minari``) D4RL-style datasets with a CPU-sized SAC behaviour
learner, then trains each algorithm for the same number of gradient steps with several seeds,
evaluating the D4RL normalised score every ``--eval-every`` steps. BCQL uses the CQL of the same
seed as its reference policy (the paper's "pretrained CQL"). Writes a table (final score, mean ±
std over seeds) and a learning-curve plot into ``benchmarks/results/``.

Run: ``python benchmarks/bench_learning.py --env Hopper-v5 --level medium [--steps 8000] [--seeds 0 1 2]``.
The budget here is far below the papers' 1M steps: the numbers compare implementations at equal
budget of a small CPU machine, not against the published scores.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

import numpy as np


class D3rlpyPolicy:
    """d3rlpy's algorithm behind SB3's ``predict`` signature, for ``evaluate_policy``."""

    def __init__(self, algo):  # type: ignore[no-untyped-def]
        self.algo = algo

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
        return self.algo.predict(np.asarray(obs, dtype=np.float32)), state


def evaluate(policy, env_id: str, ref: tuple[float, float], episodes: int, seed: int) -> float:  # type: ignore[no-untyped-def]
    from sb3_bcql import evaluate_normalized

    return float(
        evaluate_normalized(policy, env_id, n_eval_episodes=episodes, ref_scores=ref, seed=seed).mean_normalized
    )


def run_ours(algo: str, dataset_id: str, args, seed: int, env_id: str, ref, reference=None):  # type: ignore[no-untyped-def]
    from sb3_bcql import BCQL, CQL

    common = dict(policy_kwargs=dict(net_arch=args.hidden), batch_size=256, cql_n_actions=10, seed=seed)
    if algo in ("cql", "cql-bf16"):
        model = CQL("MlpPolicy", None, dataset=dataset_id, use_bf16=algo == "cql-bf16", **common)
    else:
        model = BCQL(
            "MlpPolicy", None, dataset=dataset_id, reference_policy=reference, reference_steps=args.steps,
            generator_steps=args.generator_steps,
            boundary_weight=args.boundary_weight, generator_kwargs=dict(entropy_weight=args.beta, net_arch=args.hidden),
            **common,
        )  # fmt: skip
    curve, start = [], time.perf_counter()
    while model.num_timesteps < args.steps:
        model.learn(args.eval_every, reset_num_timesteps=False)
        curve.append((model.num_timesteps, evaluate(model, env_id, ref, args.eval_episodes, 1000 + seed)))
        print(f"  {algo} seed {seed} step {model.num_timesteps}: {curve[-1][1]:.1f}", flush=True)
    return model, curve, time.perf_counter() - start


def run_d3rlpy(dataset_id: str, args, seed: int, env_id: str, ref, normalize: bool = False):  # type: ignore[no-untyped-def]
    """d3rlpy's CQL at its defaults; ``normalize``: with its ``StandardObservationScaler`` on the data's
    observation mean and std (ours normalises by default, d3rlpy does not)."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    from sb3_bcql.common.data import load_transitions, resolve_dataset

    data = load_transitions(resolve_dataset(dataset_id))
    mdp = d3rlpy.dataset.MDPDataset(
        data.step_observations, data.actions, data.rewards, data.terminations, timeouts=data.truncations
    )
    d3rlpy.seed(seed)
    scaler = None
    if normalize:
        observations = np.asarray(data.step_observations)
        scaler = d3rlpy.preprocessing.StandardObservationScaler(mean=observations.mean(0), std=observations.std(0))
    algo = d3rlpy.algos.CQLConfig(
        batch_size=256, n_action_samples=10, observation_scaler=scaler,
        actor_encoder_factory=VectorEncoderFactory(args.hidden),
        critic_encoder_factory=VectorEncoderFactory(args.hidden),
    ).create(device="cpu:0")  # fmt: skip
    algo.build_with_dataset(mdp)
    curve, start, step = [], time.perf_counter(), 0
    while step < args.steps:
        for _ in range(args.eval_every):
            algo.update(mdp.sample_transition_batch(256))
        step += args.eval_every
        curve.append((step, evaluate(D3rlpyPolicy(algo), env_id, ref, args.eval_episodes, 1000 + seed)))
        print(f"  d3rlpy{'-norm' if normalize else ''} seed {seed} step {step}: {curve[-1][1]:.1f}", flush=True)
    return curve, time.perf_counter() - start


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from common import RESULTS, WORK, write_results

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
    parser.add_argument("--boundary-weight", type=float, default=1.0)
    parser.add_argument("--beta", type=float, default=1.0, help="beta_G of the generator")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tag", default="", help="suffix of the results files (e.g. a lambda sweep point)")
    args = parser.parse_args()
    import torch as th

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    import minari

    from sb3_bcql.common.data import resolve_dataset
    from sb3_bcql.common.reference_scores import reference_scores
    from sb3_bcql.datasets import build_datasets, env_short_name

    namespace = f"cpu-sac{args.sac_steps // 1000}k"
    dataset_id = f"{namespace}/{env_short_name(args.env)}/{args.level}-v0"
    if dataset_id not in minari.list_local_datasets():
        print(f"building {dataset_id}", flush=True)
        start = time.perf_counter()
        build_datasets(
            args.env, [args.level], n_steps=args.data_steps, sac_timesteps=args.sac_steps, namespace=namespace,
            progress=False,
        )  # fmt: skip
        print(f"built in {time.perf_counter() - start:.0f} s", flush=True)
    dataset = resolve_dataset(dataset_id)
    ref = reference_scores(dataset)
    description = dataset.storage.metadata.get("description", "")

    curves: dict[str, dict[int, list]] = {algo: {} for algo in args.algos}
    times: dict[str, list[float]] = {algo: [] for algo in args.algos}
    for seed in args.seeds:
        cql_model = None
        for algo in args.algos:
            if algo in ("d3rlpy", "d3rlpy-norm"):
                curve, seconds = run_d3rlpy(dataset_id, args, seed, args.env, ref, normalize=algo == "d3rlpy-norm")
            elif algo == "bcql":
                reference = cql_model if cql_model is not None else "cql"
                _, curve, seconds = run_ours("bcql", dataset_id, args, seed, args.env, ref, reference)
            elif algo == "cql-bf16":
                _, curve, seconds = run_ours("cql-bf16", dataset_id, args, seed, args.env, ref)
            else:
                cql_model, curve, seconds = run_ours("cql", dataset_id, args, seed, args.env, ref)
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
        ax.set_title(dataset_id)
        ax.legend()
        RESULTS.mkdir(exist_ok=True)
        fig.savefig(plot, dpi=100, bbox_inches="tight")
    except ImportError:
        plot = None
    table = "\n".join(
        [
            f"Dataset `{dataset_id}` ({dataset.total_steps} steps): {description}",
            f"Reference scores {ref[0]:.1f} / {ref[1]:.1f}. {args.steps} gradient steps, hidden {args.hidden}, "
            f"batch 256, 10 sampled actions, seeds {args.seeds}, {args.eval_episodes} evaluation episodes every "
            f"{args.eval_every} "
            f"steps. Each library at its defaults otherwise (ours: fixed alpha 5, observation normalisation"
            + (
                "; d3rlpy: conservative weight 5 with its Lagrange alpha, no normalisation"
                if {"d3rlpy", "d3rlpy-norm"} & set(args.algos)
                else ""
            )
            + (
                "; d3rlpy-norm: the same with its StandardObservationScaler on the data's mean and std"
                if "d3rlpy-norm" in args.algos
                else ""
            )
            + ("; cql-bf16: ours with use_bf16=True" if "cql-bf16" in args.algos else "")
            + ")."
            + (
                f" BCQL: lambda {args.boundary_weight}, beta_G {args.beta}, K {args.generator_steps}, "
                "reference = the CQL of the same seed."
                if "bcql" in args.algos
                else ""
            ),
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
    print(json.dumps({a: [c[-1][1] for c in curves[a].values()] for a in args.algos}))


if __name__ == "__main__":
    main()
