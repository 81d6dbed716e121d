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

A MiniGrid task (``--tasks BabyAI-GoToRedBallGrey-v0:medium --tag minigrid``) takes its data from the BabyAI bot
(:mod:`sb3_bcql.datasets.minigrid`) and is evaluated on its registered image task; its image observations are
scaled by 1/255 in both libraries instead of standardised, and flattened for d3rlpy's vector encoder.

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


def is_image(dataset_id: str) -> bool:
    """Whether the dataset's observations are images (MiniGrid's): scaled by 1/255 in both libraries, not
    standardised (a pixel constant in the data would be divided by the scalers' 1e-3 wherever it changes)."""
    from stable_baselines3.common.preprocessing import is_image_space

    from sb3_bcql.common.data import resolve_dataset

    return is_image_space(resolve_dataset(dataset_id).observation_space)


def task_data(env_id: str, level: str, data_steps: int | None = None) -> str:
    """The benchmark's dataset of ``env_id`` at ``level``: MiniGrid's from the BabyAI bot (``data_steps`` steps, by
    default 20,000, in the namespace ``steps-<n>`` for another size), others' from the builder."""
    from sb3_bcql.envs import MINIGRID_TASKS

    if env_id not in MINIGRID_TASKS:
        if data_steps is not None:
            raise SystemExit(f"--data-steps sets the size of MiniGrid's data only; {env_id}'s is TASK_DATA's.")
        return task_dataset(env_id, level)
    import minari

    from sb3_bcql.datasets.builder import default_dataset_id
    from sb3_bcql.datasets.minigrid import build_minigrid_datasets

    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    default_steps = TASK_DATA.get(env_id, (20_000, 0))[0]
    n_steps = default_steps if data_steps is None else data_steps
    namespace = "local" if n_steps == default_steps else f"steps-{n_steps}"
    dataset = default_dataset_id(env_id, level, namespace)
    if dataset not in minari.list_local_datasets():
        build_minigrid_datasets(env_id, [level], n_steps=n_steps, namespace=namespace)
    return dataset


class FlatObservationPolicy(D3rlpyPolicy):
    """d3rlpy's algorithm on flattened observations (its vector encoder takes 1-D ones)."""

    def __init__(self, algo: Any, observation_shape: tuple[int, ...]):
        super().__init__(algo)
        self.observation_shape = observation_shape

    def predict(self, obs, state=None, episode_start=None, deterministic=True):  # type: ignore[no-untyped-def]
        array = np.asarray(obs, dtype=np.float32)
        single = array.shape == self.observation_shape
        actions = self.algo.predict(array.reshape(1 if single else len(array), -1))
        return (actions[0] if single else actions), state


def ours(name: str, dataset_id: str, seed: int, args: Any) -> Any:
    """Our algorithm ``name`` on ``dataset_id``, with the benchmark's shared settings."""
    import sb3_bcql

    cls = getattr(sb3_bcql, name)
    settings: dict[str, Any] = dict(
        dataset=dataset_id, seed=seed, batch_size=args.batch, learning_rate=args.lr,
        normalize_observations=not is_image(dataset_id), policy_kwargs=dict(net_arch=list(args.hidden)),
    )  # fmt: skip
    if name != "DiscreteBC":
        settings.update(gamma=args.gamma, target_update_interval=args.target_interval)
    if name == "DiscreteCQL":
        settings.update(alpha=args.alpha)
    return cls("MlpPolicy", None, **settings)


def peer(name: str, dataset_id: str, seed: int, args: Any) -> tuple[Any, Any]:
    """d3rlpy's ``name`` built on ``dataset_id``, and the ``MDPDataset`` it samples from."""
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    from sb3_bcql.common.data import load_transitions, resolve_dataset

    data = load_transitions(resolve_dataset(dataset_id))
    observations = np.asarray(data.step_observations).reshape(data.n_steps, -1)
    mdp = d3rlpy.dataset.MDPDataset(
        observations, data.actions.astype(np.int64), data.rewards, data.terminations,
        # a step both terminal and at the time limit (MiniGrid's goal reached on the last step) is terminal, as the
        # package reads it: d3rlpy refuses the two at once
        timeouts=data.truncations * (1 - data.terminations), action_space=d3rlpy.constants.ActionSpace.DISCRETE,
        action_size=int(data.actions.max()) + 1,
    )  # fmt: skip
    d3rlpy.seed(seed)
    if is_image(dataset_id):  # a 1/255 scaling, as SB3's networks scale image observations
        scaler: Any = d3rlpy.preprocessing.MinMaxObservationScaler(
            minimum=np.zeros(observations.shape[1]), maximum=np.full(observations.shape[1], 255.0)
        )
    else:
        scaler = d3rlpy.preprocessing.StandardObservationScaler(mean=observations.mean(0), std=observations.std(0))
    common = dict(
        learning_rate=args.lr, batch_size=args.batch, gamma=args.gamma, target_update_interval=args.target_interval,
        encoder_factory=VectorEncoderFactory(list(args.hidden)), observation_scaler=scaler,
    )  # fmt: skip
    config = (
        d3rlpy.algos.DiscreteCQLConfig(alpha=args.alpha, **common)
        if name == "DiscreteCQL"
        else d3rlpy.algos.DiscreteBCQConfig(**common)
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
    parser.add_argument("--gamma", type=float, default=0.99, help="the discount of every Q-learner")
    parser.add_argument("--alpha", type=float, default=1.0, help="both libraries' DiscreteCQL penalty weight")
    parser.add_argument("--data-steps", type=int, default=None, help="steps of MiniGrid's data (default 20,000)")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tag", default="", help="suffix of the results file")
    args = parser.parse_args()

    import torch as th

    from sb3_bcql import evaluate_dataset, evaluate_normalized
    from sb3_bcql.common.data import dataset_env_id, resolve_dataset
    from sb3_bcql.common.reference_scores import reference_scores

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    runs = [("ours", name) for name in OURS] + [("d3rlpy", name) for name in PEERS]
    sections, data = [], {}
    for task in args.tasks:
        env_id, level = task.split(":")
        dataset_id = task_data(env_id, level, args.data_steps)
        dataset = resolve_dataset(dataset_id)
        eval_env = dataset_env_id(dataset) or env_id  # MiniGrid's: its registered image task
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
                    policy = FlatObservationPolicy(model, dataset.observation_space.shape)
                elapsed = time.perf_counter() - start
                result = evaluate_normalized(
                    policy, eval_env, n_eval_episodes=args.eval_episodes, ref_scores=ref, seed=seed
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
            f"Dataset `{dataset_id}` ({dataset.total_steps} steps): {description} References {ref[0]:.3g} / "
            f"{ref[1]:.3g}; the data's own episodes score {data_score:.1f}.",
            "",
            "| run | normalised score [95 % CI] | minus the data's | per seed | gradient steps/s (median) |",
            "|---|---|---|---|---|",
            *rows,
            "",
        ]
        data[task] = {"scores": scores, "rates": rates, "data_score": data_score, "references": list(ref)}
        intro = (
            f"{args.steps} gradient steps per run, hidden {args.hidden}, batch {args.batch}, learning rate {args.lr}, "
            f"gamma {args.gamma}, DiscreteCQL's alpha {args.alpha}, target copied every {args.target_interval} steps, "
            f"seeds {args.seeds}, {args.eval_episodes} evaluation episodes at the end (the first reset seeded with "
            "the seed). Speed rows: ours over d3rlpy's steps per second, the median over seeds of the per-seed "
            "ratio, measured in the same run."
        )
        name = "discrete" + (f"_{args.tag}" if args.tag else "")
        path = write_results(name, "\n".join([intro, "", *sections]), {"tasks": data, "args": vars(args)})
    print(path.read_text())


if __name__ == "__main__":
    main()
