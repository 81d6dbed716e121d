"""How good the BabyAI bot's data is when it takes a random action with probability p: what sets MiniGrid's levels.

For each p, the normalised score of the episodes of :mod:`sb3_bcql.datasets.minigrid`'s bot chooser (0: uniform
random actions, 100: the bot, each over 100 episodes as the datasets' references), on the image task of a BabyAI
env. ``noisy-expert`` is p = 0.3 and ``medium`` p = 0.8. Writes ``results/minigrid_levels.md``.

Run: ``python benchmarks/bench_minigrid_levels.py [--env BabyAI-GoToRedBallGrey-v0] [--episodes 200]``.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).parent))
from common import write_results  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="BabyAI-GoToRedBallGrey-v0")
    parser.add_argument("--noise", type=float, nargs="+", default=[0.3, 0.5, 0.7, 0.8, 0.9])
    parser.add_argument("--episodes", type=int, default=200)
    args = parser.parse_args()
    import gymnasium as gym

    from sb3_bcql.datasets.minigrid import REFERENCE_EPISODES, _bot_chooser, _random_chooser, roll_out
    from sb3_bcql.envs import image_env_id

    env = gym.make(image_env_id(args.env))

    def mean_return(chooser, episodes: int, seed: int) -> float:  # type: ignore[no-untyped-def]
        return float(np.mean([e.rewards.sum() for e in roll_out(env, chooser, None, episodes, seed)]))

    low = mean_return(_random_chooser, REFERENCE_EPISODES, 1)
    high = mean_return(_bot_chooser(0.0), REFERENCE_EPISODES, 2)
    scores = {p: 100 * (mean_return(_bot_chooser(p), args.episodes, 3) - low) / (high - low) for p in args.noise}
    lines = [
        f"{args.env} (image task), {args.episodes} episodes a probability; references over {REFERENCE_EPISODES} "
        f"episodes: random actions {low:.3f}, the bot {high:.3f}.",
        "",
        "| random-action probability | normalised score |",
        "|---|---|",
        *[f"| {p:g} | {score:.1f} |" for p, score in scores.items()],
    ]
    print(write_results("minigrid_levels", "\n".join(lines), {"references": [low, high], "scores": scores}))


if __name__ == "__main__":
    main()
