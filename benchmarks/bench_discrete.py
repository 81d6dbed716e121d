"""Discrete offline RL against d3rlpy: DiscreteCQL, DiscreteBCQ and DiscreteBC beside d3rlpy's DiscreteCQL and
DiscreteBCQ on the same locally built data, and their gradient steps per second.

Each task's data is built by the package's builder (SB3's DQN as the behaviour learner, rl-zoo's settings) under
``_work/minari``. Both libraries get the same data, networks, batch, learning rate, target interval, discount and
observation standardisation (each library's own scaler); everything else is each library's defaults (the BCQ
threshold 0.3 in both; the imitation logits' penalty 0.01 here, the authors', 0.5 in d3rlpy; d3rlpy's BCQ shares its
encoder between the Q and imitation heads, ours has two networks). Scores are normalised on the data's references
(0: uniform random actions; 100: CartPole's maximum, else the DQN expert's return), mean over seeds with the 95 %
t-interval, the differences paired by seed. Speed: gradient steps per second over each run's training (batch
sampling included), ours over d3rlpy's for the same algorithm in the same run.

Run: ``python benchmarks/bench_discrete.py [--tasks CartPole-v1:noisy-expert ...] [--steps N] [--seeds 0 1 2]``.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
from common import TASK_DATA, WORK, D3rlpyPolicy, task_dataset, write_results
from family import _t_interval

OURS = ("DiscreteCQL", "DiscreteBCQ", "DiscreteBC")
PEERS = ("DiscreteCQL", "DiscreteBCQ")
DEFAULT_TASKS = ["CartPole-v1:noisy-expert", "Acrobot-v1:noisy-expert", "LunarLander-v3:noisy-expert"]


def ours(name: str, dataset_id: str, seed: int, args: Any) -> Any:
    """Our algorithm ``name`` on ``dataset_id``, with the benchmark's shared settings."""
    import sb3_bcql

    cls = getattr(sb3_bcql, name)
    settings: dict[str, Any] = dict(
        dataset=dataset_id, seed=seed, batch_size=args.batch, learning_rate=args.lr, normalize_observations=True,
        policy_kwargs=dict(net_arch=list(args.hidden)),
    )  # fmt: skip
    if name != "DiscreteBC":
        settings.update(gamma=0.99, target_update_interval=args.target_interval)
    return cls("MlpPolicy", None, **settings)


def peer(name: str, dataset_id: str, seed: int, args: Any) -> tuple[Any, Any]:
    """d3rlpy's ``name`` built on ``dataset_id``, and the ``MDPDataset`` it samples from."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    from sb3_bcql.common.data import load_transitions, resolve_dataset

    data = load_transitions(resolve_dataset(dataset_id))
    mdp = d3rlpy.dataset.MDPDataset(
        data.step_observations, data.actions.astype(np.int64), data.rewards, data.terminations,
        timeouts=data.truncations, action_space=d3rlpy.constants.ActionSpace.DISCRETE,
        action_size=int(data.actions.max()) + 1,
    )  # fmt: skip
    d3rlpy.seed(seed)
    observations = np.asarray(data.step_observations)
    scaler = d3rlpy.preprocessing.StandardObservationScaler(mean=observations.mean(0), std=observations.std(0))
    common = dict(
        learning_rate=args.lr, batch_size=args.batch, gamma=0.99, target_update_interval=args.target_interval,
        encoder_factory=VectorEncoderFactory(list(args.hidden)), observation_scaler=scaler,
    )  # fmt: skip
    config = (
        d3rlpy.algos.DiscreteCQLConfig(**common) if name == "DiscreteCQL" else d3rlpy.algos.DiscreteBCQConfig(**common)
    )
    model = config.create(device="cpu:0")
    model.build_with_dataset(mdp)
    return model, mdp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS, help="ENV:LEVEL pairs")
    parser.add_argument("--steps", type=int, default=10_000, help="gradient steps of each run")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--lr", type=float, default=1e-3)
    parser.add_argument("--target-interval", type=int, default=100)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tag", default="", help="suffix of the results file")
    args = parser.parse_args()

    import torch as th

    from sb3_bcql import evaluate_dataset, evaluate_normalized
    from sb3_bcql.common.data import resolve_dataset
    from sb3_bcql.common.reference_scores import reference_scores

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    runs = [("ours", name) for name in OURS] + [("d3rlpy", name) for name in PEERS]
    sections, data = [], {}
    for task in args.tasks:
        env_id, level = task.split(":")
        dataset_id = task_dataset(env_id, level)
        dataset = resolve_dataset(dataset_id)
        ref = reference_scores(dataset)
        data_score = float(evaluate_dataset(dataset).mean_normalized)
        scores: dict[str, list[float]] = {f"{lib} {name}": [] for lib, name in runs}
        rates: dict[str, list[float]] = {f"{lib} {name}": [] for lib, name in runs}
        for seed in args.seeds:
            for library, name in runs:
                if library == "ours":
                    model = ours(name, dataset_id, seed, args)
                    start = time.perf_counter()
                    model.learn(args.steps)
                    policy: Any = model
                else:
                    model, mdp = peer(name, dataset_id, seed, args)
                    start = time.perf_counter()
                    for _ in range(args.steps):
                        model.update(mdp.sample_transition_batch(args.batch))
                    policy = D3rlpyPolicy(model)
                elapsed = time.perf_counter() - start
                result = evaluate_normalized(
                    policy, env_id, n_eval_episodes=args.eval_episodes, ref_scores=ref, seed=seed
                )
                key = f"{library} {name}"
                scores[key].append(float(result.mean_normalized))
                rates[key].append(args.steps / elapsed)
                print(f"{task} {key} seed {seed}: {result.mean_normalized:.1f} ({args.steps / elapsed:.0f} steps/s)")
        rows = []
        for key in scores:
            values = scores[key]
            low, high = _t_interval(values)
            rows.append(
                f"| {key} | {np.mean(values):.1f} [{low:.1f}, {high:.1f}] | {np.mean(values) - data_score:+.1f} | "
                f"{', '.join(f'{v:.1f}' for v in values)} | {np.median(rates[key]):.0f} |"
            )
        for name in PEERS:
            difference = list(np.subtract(scores[f"ours {name}"], scores[f"d3rlpy {name}"]))
            low, high = _t_interval(difference)
            verdict = "below d3rlpy" if high < 0 else ("above d3rlpy" if low > 0 else "within the interval")
            ratio = np.median(np.divide(rates[f"ours {name}"], rates[f"d3rlpy {name}"]))
            rows.append(
                f"| ours - d3rlpy, {name} | {np.mean(difference):+.1f} [{low:+.1f}, {high:+.1f}] ({verdict}) | | "
                f"{', '.join(f'{v:+.1f}' for v in difference)} | {ratio:.2f}x |"
            )
        for name in ("DiscreteCQL", "DiscreteBCQ"):
            difference = list(np.subtract(scores[f"ours {name}"], scores["ours DiscreteBC"]))
            low, high = _t_interval(difference)
            rows.append(
                f"| ours {name} - DiscreteBC | {np.mean(difference):+.1f} [{low:+.1f}, {high:+.1f}] | | "
                f"{', '.join(f'{v:+.1f}' for v in difference)} | |"
            )
        description = dataset.storage.metadata.get("description", "")
        sections += [
            f"## {task}",
            "",
            f"Dataset `{dataset_id}` ({dataset.total_steps} steps, {TASK_DATA.get(env_id, ('?', '?'))[1]} DQN steps "
            f"behind it): {description} References {ref[0]:.1f} / {ref[1]:.1f}; the data's own episodes score "
            f"{data_score:.1f}.",
            "",
            "| run | normalised score [95 % CI] | minus the data's | per seed | gradient steps/s (median) |",
            "|---|---|---|---|---|",
            *rows,
            "",
        ]
        data[task] = {"scores": scores, "rates": rates, "data_score": data_score, "references": list(ref)}
        intro = (
            f"{args.steps} gradient steps per run, hidden {args.hidden}, batch {args.batch}, learning rate {args.lr}, "
            f"target copied every {args.target_interval} steps, seeds {args.seeds}, {args.eval_episodes} evaluation "
            "episodes at the end (the first reset seeded with the seed). Speed rows: ours over d3rlpy's steps per "
            "second, the median over seeds of the per-seed ratio, measured in the same run."
        )
        name = "discrete" + (f"_{args.tag}" if args.tag else "")
        path = write_results(name, "\n".join([intro, "", *sections]), {"tasks": data, "args": vars(args)})
    print(path.read_text())


if __name__ == "__main__":
    main()
