"""Why value-based offline RL falls below its data on MiniGrid: the Q-network's values against exact ones.

On a BabyAI task's ``medium`` data (:mod:`sb3_bcql.datasets.minigrid`: the bot, a random action with probability
0.8) the observation is the egocentric image, and most images occur once or twice. Tabular fitted Q-iteration on
the data itself (each distinct image a state, the max over the actions the data takes there) gives the values the
data supports; each DiscreteCQL (and, with ``alpha`` 0, double DQN) is then compared with it at the data's own
(state, action) pairs: at the transitions that reach the goal (their target is the reward alone) and elsewhere.
A network whose values do not separate the two cannot rank actions whose values differ by a few percent. Each
model's normalised score (the greedy policy, on the task's image env) and DiscreteBC's stand beside it.

Images are scaled by 1/255 as SB3's networks scale image observations (as ``bench_discrete.py``). Writes
``results/minigrid_values[_<tag>].md``.

Run: ``python benchmarks/bench_minigrid_values.py [--data-steps 20000 100000] [--gammas 0.99 0.9] [--alphas 1 0]``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
from typing import Any

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from bench_discrete import task_data  # noqa: E402
from common import WORK, write_results  # noqa: E402
from family import _t_interval  # noqa: E402


def tabular_values(data: Any, gammas: list[float], sweeps: int = 300) -> dict[float, np.ndarray]:
    """Fitted Q-iteration on the data with each distinct observation a state: for each discount, ``Q(s_t, a_t)``
    for every step ``t`` (the states indexed once for all the discounts).

    The backup at a step is its reward plus, unless it ends the episode by termination, ``gamma`` times the max of
    ``Q`` over the actions the data takes at the next observation (0 at one the data never acts from)."""
    observations = np.asarray(data.step_observations).reshape(data.n_steps, -1)
    next_observations = data.next_observations.reshape(data.n_steps, -1)
    index: dict[bytes, int] = {}
    states = np.array([index.setdefault(o.tobytes(), len(index)) for o in observations])
    next_states = np.array([index.setdefault(o.tobytes(), len(index)) for o in next_observations])
    actions = data.actions.astype(np.int64).ravel()
    n_actions = int(actions.max()) + 1
    counts = np.zeros((len(index), n_actions))
    np.add.at(counts, (states, actions), 1)
    seen = counts > 0
    continues = 1.0 - data.terminations
    values = {}
    for gamma in gammas:
        q = np.zeros_like(counts)
        for _ in range(sweeps):
            value = np.where(seen, q, -np.inf).max(axis=1)
            value[~seen.any(axis=1)] = 0.0
            totals = np.zeros_like(q)
            np.add.at(totals, (states, actions), data.rewards + gamma * continues * value[next_states])
            q = np.where(seen, totals / np.maximum(counts, 1), 0.0)
        values[gamma] = q[states, actions]
    return values


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="BabyAI-GoToRedBallGrey-v0")
    parser.add_argument("--data-steps", type=int, nargs="+", default=[20_000, 100_000])
    parser.add_argument("--gammas", type=float, nargs="+", default=[0.99, 0.9])
    parser.add_argument("--alphas", type=float, nargs="+", default=[1.0], help="CQL's alpha (0: double DQN)")
    parser.add_argument("--steps", type=int, default=10_000, help="gradient steps of each model")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--tag", default="", help="suffix of the results file")
    args = parser.parse_args()

    import torch as th

    th.set_num_threads(args.threads)
    os.environ["MINARI_DATASETS_PATH"] = str(WORK / "minari")
    from sb3_bcql import DiscreteBC, DiscreteCQL, evaluate_dataset, evaluate_normalized
    from sb3_bcql.common.data import load_transitions, resolve_dataset

    def fit(cls: Any, dataset: str, seed: int, **settings: Any) -> Any:
        model = cls(
            "MlpPolicy", None, dataset=dataset, seed=seed, batch_size=64, learning_rate=1e-3,
            normalize_observations=False, policy_kwargs=dict(net_arch=list(args.hidden)), **settings,
        )  # fmt: skip
        return model.learn(args.steps)

    def score(model: Any, seed: int) -> float:
        return float(evaluate_normalized(model, n_eval_episodes=args.eval_episodes, seed=seed).mean_normalized)

    def summary(values: list[float]) -> str:
        low, high = _t_interval(values)
        return f"{np.mean(values):.1f} [{low:.1f}, {high:.1f}]"

    rows, records = [], []
    for n_steps in args.data_steps:
        dataset = task_data(args.env, "medium", n_steps)  # bench_discrete.py's at 20,000 steps
        data = load_transitions(resolve_dataset(dataset))
        goal = data.terminations.astype(bool)
        step_observations = np.asarray(data.step_observations)
        data_actions = th.as_tensor(data.actions, dtype=th.long).view(-1, 1)
        exact_values = tabular_values(data, args.gammas)
        data_score = float(evaluate_dataset(dataset).mean_normalized)
        bc = [score(fit(DiscreteBC, dataset, seed), seed) for seed in args.seeds]
        print(f"{n_steps} steps: data {data_score:.1f}, DiscreteBC {bc}", flush=True)
        records.append({"data_steps": n_steps, "data_score": data_score, "bc_scores": bc, "models": []})
        rows.append(f"| {n_steps} | data / DiscreteBC | | | | {data_score:.1f} / {summary(bc)} |")
        for gamma in args.gammas:
            exact = exact_values[gamma]
            exact_cell = f"{exact[goal].mean():.2f} / {exact[~goal].mean():.2f}"
            for alpha in args.alphas:
                at_goal, elsewhere, scores = [], [], []
                for seed in args.seeds:
                    model = fit(DiscreteCQL, dataset, seed, gamma=gamma, alpha=alpha, target_update_interval=100)
                    with th.no_grad():
                        q = model.policy.q_values(model.policy.normalize_observations(step_observations))
                        q = q.gather(1, data_actions).ravel().numpy()
                    at_goal.append(float(q[goal].mean()))
                    elsewhere.append(float(q[~goal].mean()))
                    scores.append(score(model, seed))
                    print(f"{n_steps} gamma {gamma} alpha {alpha} seed {seed}: Q {at_goal[-1]:.2f} / "
                          f"{elsewhere[-1]:.2f} (exact {exact_cell}), score {scores[-1]:.1f}", flush=True)  # fmt: skip
                name = "double DQN" if alpha == 0 else f"DiscreteCQL alpha {alpha:g}"
                network = (
                    f"{np.mean(at_goal):.2f} ± {np.std(at_goal, ddof=1):.2f} / "
                    f"{np.mean(elsewhere):.2f} ± {np.std(elsewhere, ddof=1):.2f}"
                )
                rows.append(f"| {n_steps} | {name} | {gamma:g} | {exact_cell} | {network} | {summary(scores)} |")
                records[-1]["models"].append(
                    {
                        "gamma": gamma,
                        "alpha": alpha,
                        "exact_q_goal": float(exact[goal].mean()),
                        "exact_q_elsewhere": float(exact[~goal].mean()),
                        "q_goal": at_goal,
                        "q_elsewhere": elsewhere,
                        "scores": scores,
                    }  # fmt: skip
                )
    lines = [
        f"{args.env}, `medium` data (the BabyAI bot, a random action with probability 0.8), seed 0. Each model: "
        f"{args.steps} gradient steps, hidden {args.hidden}, batch 64, learning rate 1e-3, the target copied every "
        f"100 steps, images scaled by 1/255; seeds {args.seeds}. Q columns: the mean of Q(s, a) over the data's "
        "transitions that reach the goal / over the others, exact (tabular fitted Q-iteration on the data) and the "
        "network's (mean ± std over seeds). Scores: normalised, the greedy policy over "
        f"{args.eval_episodes} episodes, mean over seeds with the 95 % t-interval.",
        "",
        "| data steps | model | gamma | exact Q: goal / elsewhere | network Q: goal / elsewhere | score |",
        "|---|---|---|---|---|---|",
        *rows,
    ]
    path = write_results(
        "minigrid_values" + (f"_{args.tag}" if args.tag else ""),
        "\n".join(lines),
        {"env": args.env, "settings": vars(args), "runs": records},
    )
    print(path.read_text())


if __name__ == "__main__":
    main()
