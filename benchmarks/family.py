"""IQL and TD3+BC against d3rlpy's IQL and TD3+BC: learning on locally built data, and gradient steps per second.

Both libraries get the same data, networks, batch and preprocessing: observations standardised with the data's
mean and std (each library's own scaler), and for IQL the rewards scaled by ``1000 / (max - min)`` of the episode
returns (CORL's and d3rlpy's IQL reproduction; ours ``returns_reward_scale``, d3rlpy's ``ReturnBasedRewardScaler``)
and its actor's learning rate annealed along a cosine over the run (ours ``cosine_actor_schedule``, d3rlpy's
``CosineAnnealingLRFactory``). Everything else is each library's defaults, which are the papers' (expectile 0.7,
beta 3, weight clip 100; alpha 2.5, policy delay 2, target noise 0.2 clipped at 0.5).

Run from ``bench_learning.py --family`` and ``bench_throughput.py --family``.
"""

from __future__ import annotations

import os
import pathlib
import tempfile
import time
from typing import Any

import numpy as np
from common import WORK, D3rlpyPolicy, d3rlpy_dataset, task_dataset, write_results

FAMILY = ("iql", "td3bc")
LIBRARIES = ("ours", "d3rlpy")


def _transitions(dataset_id: str) -> Any:
    from sb3_bcql.common.data import load_transitions, resolve_dataset

    return load_transitions(resolve_dataset(dataset_id))


def ours(algo: str, dataset_id: str, seed: int, hidden: list[int], batch: int) -> Any:
    """Our IQL or TD3+BC on ``dataset_id`` (a model whose ``learn()`` trains it)."""
    from sb3_bcql import IQL, TD3BC, returns_reward_scale

    common = dict(dataset=dataset_id, seed=seed, batch_size=batch, policy_kwargs=dict(net_arch=list(hidden)))
    if algo == "iql":
        return IQL("MlpPolicy", None, reward_scale=returns_reward_scale(dataset_id), **common)
    return TD3BC("MlpPolicy", None, **common)


def d3rlpy_algo(algo: str, dataset_id: str, seed: int, hidden: list[int], batch: int, steps: int) -> tuple[Any, Any]:
    """d3rlpy's IQL or TD3+BC, built on ``dataset_id``, and the ``MDPDataset`` it samples from."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    data = _transitions(dataset_id)
    mdp = d3rlpy_dataset(data)
    d3rlpy.seed(seed)
    observations = np.asarray(data.step_observations)
    scaler = d3rlpy.preprocessing.StandardObservationScaler(mean=observations.mean(0), std=observations.std(0))
    encoder = VectorEncoderFactory(list(hidden))
    if algo == "iql":
        returns = data.episode_returns
        config = d3rlpy.algos.IQLConfig(
            batch_size=batch, observation_scaler=scaler,
            reward_scaler=d3rlpy.preprocessing.ReturnBasedRewardScaler(
                return_max=float(returns.max()), return_min=float(returns.min()), multiplier=1000.0
            ),
            actor_optim_factory=d3rlpy.optimizers.AdamFactory(
                lr_scheduler_factory=d3rlpy.optimizers.CosineAnnealingLRFactory(T_max=steps)
            ),
            actor_encoder_factory=encoder, critic_encoder_factory=encoder, value_encoder_factory=encoder,
        )  # fmt: skip
    else:
        config = d3rlpy.algos.TD3PlusBCConfig(
            batch_size=batch, observation_scaler=scaler, actor_encoder_factory=encoder, critic_encoder_factory=encoder
        )
    model = config.create(device="cpu:0")
    model.build_with_dataset(mdp)
    return model, mdp


def _t_interval(values: list[float]) -> tuple[float, float]:
    """The 95 % Student-t interval of the mean of ``values``."""
    from scipy import stats

    array = np.asarray(values, dtype=np.float64)
    half = stats.t.ppf(0.975, len(array) - 1) * array.std(ddof=1) / np.sqrt(len(array))
    return float(array.mean() - half), float(array.mean() + half)


def run_learning(args: Any) -> None:
    """Each (task, algorithm, library, seed): ``args.steps`` gradient steps, then ``args.eval_episodes`` evaluation
    episodes (the first reset seeded with the seed); a table per task of the normalised scores with their 95 %
    t-intervals, and of ours minus d3rlpy's, paired by seed."""
    import torch as th

    from sb3_bcql import evaluate_normalized
    from sb3_bcql.common.data import resolve_dataset
    from sb3_bcql.common.reference_scores import reference_scores

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    for task in args.tasks:
        env_id, level = task.split(":")
        dataset_id = task_dataset(env_id, level)
        dataset = resolve_dataset(dataset_id)
        ref = reference_scores(dataset)
        scores: dict[str, dict[str, list[float]]] = {algo: {lib: [] for lib in LIBRARIES} for algo in FAMILY}
        seconds: dict[str, dict[str, list[float]]] = {algo: {lib: [] for lib in LIBRARIES} for algo in FAMILY}
        for seed in args.seeds:
            for algo in FAMILY:
                for library in LIBRARIES:
                    start = time.perf_counter()
                    if library == "ours":
                        policy: Any = ours(algo, dataset_id, seed, args.hidden, args.batch).learn(args.steps)
                    else:
                        model, mdp = d3rlpy_algo(algo, dataset_id, seed, args.hidden, args.batch, args.steps)
                        for _ in range(args.steps):
                            model.update(mdp.sample_transition_batch(args.batch))
                        policy = D3rlpyPolicy(model)
                    elapsed = time.perf_counter() - start
                    result = evaluate_normalized(
                        policy, env_id, n_eval_episodes=args.eval_episodes, ref_scores=ref, seed=seed
                    )
                    scores[algo][library].append(float(result.mean_normalized))
                    seconds[algo][library].append(elapsed)
                    print(f"{task} {algo} {library} seed {seed}: {result.mean_normalized:.1f} ({elapsed:.0f} s)")
        rows = []
        for algo in FAMILY:
            for library in LIBRARIES:
                values = scores[algo][library]
                low, high = _t_interval(values)
                rows.append(
                    f"| {algo} | {library} | {np.mean(values):.1f} [{low:.1f}, {high:.1f}] | "
                    f"{', '.join(f'{v:.1f}' for v in values)} | {np.mean(seconds[algo][library]):.0f} |"
                )
            difference = list(np.subtract(scores[algo]["ours"], scores[algo]["d3rlpy"]))
            low, high = _t_interval(difference)
            verdict = "below d3rlpy" if high < 0 else ("above d3rlpy" if low > 0 else "within the interval")
            rows.append(
                f"| {algo} | ours - d3rlpy | {np.mean(difference):+.1f} [{low:+.1f}, {high:+.1f}] ({verdict}) | "
                f"{', '.join(f'{v:+.1f}' for v in difference)} | |"
            )
        description = dataset.storage.metadata.get("description", "")
        table = "\n".join(
            [
                f"Dataset `{dataset_id}` ({dataset.total_steps} steps): {description} Reference scores "
                f"{ref[0]:.1f} / {ref[1]:.1f}.",
                "",
                f"{args.steps} gradient steps per run, hidden {args.hidden}, batch {args.batch}, seeds {args.seeds}, "
                f"{args.eval_episodes} evaluation episodes at the end. Scores: D4RL-normalised, mean over seeds with "
                "the 95 % t-interval; the difference is paired by seed. The seconds include building the model "
                "(and, for ours, reading the dataset), not the evaluation.",
                "",
                "| algorithm | library | normalised score [95 % CI] | per seed | s per run |",
                "|---|---|---|---|---|",
                *rows,
            ]
        )
        name = f"learning_family_{env_id.split('-')[0].lower()}_{level}" + (f"_{args.tag}" if args.tag else "")
        path = write_results(name, table, {"scores": scores, "seconds": seconds, "args": vars(args)})
        print(path.read_text())


def run_throughput(args: Any) -> None:
    """Gradient steps per second of ours and d3rlpy's, for each algorithm, batch sampling included, in interleaved
    rounds (the median over rounds), on HalfCheetah shapes (17-dim observations, 6-dim actions)."""
    import torch as th
    from bench_throughput import make_dataset
    from stable_baselines3.common.logger import Logger

    th.set_num_threads(args.threads)
    root = tempfile.mkdtemp(prefix="family-throughput-")
    dataset = make_dataset(pathlib.Path(root))
    steps: dict[str, Any] = {}
    for algo in FAMILY:
        model = ours(algo, dataset.id, 0, args.hidden, args.batch)
        model.set_logger(Logger(folder=None, output_formats=[]))
        model._current_progress_remaining = 1.0
        steps[f"{algo} ours"] = lambda model=model: model.train(1, args.batch)
        peer, mdp = d3rlpy_algo(algo, dataset.id, 0, args.hidden, args.batch, 10**6)
        steps[f"{algo} d3rlpy"] = lambda peer=peer, mdp=mdp: peer.update(mdp.sample_transition_batch(args.batch))
    for step in steps.values():
        for _ in range(args.warmup):
            step()
    rates: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(args.rounds):
        for name, step in steps.items():
            start = time.perf_counter()
            for _ in range(args.steps):
                step()
            rates[name].append(args.steps / (time.perf_counter() - start))
    rows = []
    for algo in FAMILY:
        mine, theirs = np.median(rates[f"{algo} ours"]), np.median(rates[f"{algo} d3rlpy"])
        per_round = np.divide(rates[f"{algo} ours"], rates[f"{algo} d3rlpy"])
        rows.append(
            f"| {algo} | {mine:.0f} | {theirs:.0f} | {mine / theirs:.2f}x | "
            f"{per_round.min():.2f}x - {per_round.max():.2f}x |"
        )
    table = "\n".join(
        [
            f"Gradient steps per second (median of {args.rounds} interleaved rounds of {args.steps} steps, after "
            f"{args.warmup} untimed), batch {args.batch}, hidden {args.hidden}, HalfCheetah shapes (observations 17, "
            "actions 6), batch sampling included, fp32 eager.",
            "",
            "| algorithm | ours (steps/s) | d3rlpy (steps/s) | ratio of medians | ratio per round (min - max) |",
            "|---|---|---|---|---|",
            *rows,
        ]
    )
    name = "throughput_family" + (f"_{args.tag}" if args.tag else "")
    path = write_results(name, table, {"rates": rates, "args": vars(args)})
    print(path.read_text())
