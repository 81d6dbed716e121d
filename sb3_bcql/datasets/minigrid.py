"""Discrete datasets of MiniGrid tasks, recorded from MiniGrid's own expert, the BabyAI bot.

The BabyAI bot (``minigrid.utils.baby_ai_bot.BabyAIBot``, Chevalier-Boisvert et al., ICLR 2019) plans on the full
grid and solves a BabyAI mission in near the fewest steps. The levels, on the image-observation task of
:mod:`sb3_bcql.envs`:

- ``expert``: the bot's actions;
- ``noisy-expert``: the bot's action or, with probability 0.3, a uniform random one (the bot replans from where
  the random action took the agent), as the builder's noisy-expert level of the other envs;
- ``medium``: the same with probability :data:`MEDIUM_NOISE` (0.8) of a random action: on GoToRedBallGrey its
  episodes score about 46 (0.3 gives about 95, 0.5 about 88: the bot recovers from a few random steps), a level a
  policy can improve on;
- ``random``: uniform random actions.

The normalised score's references: 0 the mean return of uniform random actions, 100 the bot's mean return, each
over 100 episodes measured here. Run: ``python -m sb3_bcql.datasets minigrid --env BabyAI-GoToRedBallGrey-v0``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import gymnasium as gym
import numpy as np
from minari import MinariDataset
from minari.data_collector import EpisodeBuffer

from sb3_bcql.common.validation import check_integer
from sb3_bcql.datasets.builder import NOISY_EXPERT_NOISE, default_dataset_id
from sb3_bcql.datasets.writing import check_target, write_episodes
from sb3_bcql.envs import MINIGRID_TASKS, image_env_id

MINIGRID_LEVELS = ("expert", "noisy-expert", "medium", "random")
#: the probability of a uniform random action in place of the bot's at the ``medium`` level
MEDIUM_NOISE = 0.8
#: episodes of each reference return
REFERENCE_EPISODES = 100

#: chooses the action at each step: (the env, the rng, the action taken at the step before or None) → action
Chooser = Callable[[gym.Env, np.random.Generator, "int | None"], int]


def _bot_chooser(epsilon: float) -> Callable[[], Chooser]:
    """A fresh bot per episode; with probability ``epsilon`` a uniform random action instead of its own."""

    def new_episode() -> Chooser:
        from minigrid.utils.baby_ai_bot import BabyAIBot, DisappearedBoxError

        bot: list = []

        def choose(env: gym.Env, rng: np.random.Generator, taken: int | None) -> int:
            if not bot:
                bot.append(BabyAIBot(env.unwrapped))
            try:
                suggested = int(bot[0].replan(taken))
            except DisappearedBoxError:  # a random action opened a box: plan afresh from where the agent is
                bot[0] = BabyAIBot(env.unwrapped)
                suggested = int(bot[0].replan())
            return _uniform(env, rng) if rng.random() < epsilon else suggested

        return choose

    return new_episode


def _uniform(env: gym.Env, rng: np.random.Generator) -> int:
    space = env.action_space
    assert isinstance(space, gym.spaces.Discrete), "MiniGrid's actions are Discrete"
    return int(rng.integers(space.n))


def _random_chooser() -> Chooser:
    return lambda env, rng, taken: _uniform(env, rng)


def roll_out(
    env: gym.Env, new_episode: Callable[[], Chooser], n_steps: int | None, n_episodes: int | None, seed: int
) -> list[EpisodeBuffer]:
    """Episodes of the chooser, ``n_steps`` steps in all (the last episode cut at the budget) or ``n_episodes``
    whole ones; episode ``i`` is reset with ``seed + i``."""
    rng = np.random.default_rng(seed)
    episodes: list[EpisodeBuffer] = []
    total = 0
    while (n_steps is None or total < n_steps) and (n_episodes is None or len(episodes) < n_episodes):
        obs, _ = env.reset(seed=seed + len(episodes))
        choose, taken = new_episode(), None
        observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
        done = False
        while not done and (n_steps is None or total < n_steps):
            taken = choose(env, rng, taken)
            obs, reward, terminated, truncated, _ = env.step(taken)
            observations.append(obs)
            actions.append(taken)
            rewards.append(float(reward))
            terminations.append(bool(terminated))
            truncations.append(bool(truncated))
            total += 1
            done = terminated or truncated
        if not done:  # cut at the budget: a truncation
            truncations[-1] = True
        episodes.append(
            EpisodeBuffer(
                id=len(episodes),
                observations=np.asarray(observations),
                actions=np.asarray(actions, dtype=np.int64),
                rewards=np.asarray(rewards),
                terminations=np.asarray(terminations),
                truncations=np.asarray(truncations),
            )  # fmt: skip
        )
    return episodes


def build_minigrid_datasets(
    env_id: str,
    levels: Sequence[str] = ("noisy-expert",),
    n_steps: int = 100_000,
    seed: int = 0,
    namespace: str = "local",
    version: int = 0,
    overwrite: bool = False,
) -> dict[str, MinariDataset]:
    """Build ``levels`` (of :data:`MINIGRID_LEVELS`) of the BabyAI task ``env_id`` (one of
    :data:`~sb3_bcql.envs.MINIGRID_TASKS` whose id starts with ``BabyAI-``: the bot solves BabyAI missions), each
    ``n_steps`` steps, as ``{namespace}/{task}/{level}-v{version}``.

    :return: the datasets by level
    """
    if env_id not in MINIGRID_TASKS or not env_id.startswith("BabyAI-"):
        bot_tasks = ", ".join(task for task in MINIGRID_TASKS if task.startswith("BabyAI-"))
        raise ValueError(
            f"The BabyAI bot records BabyAI missions; {env_id!r} is not one of the registered BabyAI tasks "
            f"({bot_tasks}). Record another task's data from an agent of yours with record_dataset on its image "
            "task (sb3_bcql.envs.image_env_id)."
        )
    unknown = [level for level in levels if level not in MINIGRID_LEVELS]
    if unknown:
        raise ValueError(f"Unknown MiniGrid level(s) {unknown}; choose from {list(MINIGRID_LEVELS)}.")
    check_integer("n_steps", n_steps)
    check_integer("seed", seed, low=0)
    check_integer("version", version, low=0)
    image_id = image_env_id(env_id)
    ids = {level: default_dataset_id(env_id, level, namespace, version) for level in levels}
    for dataset_id in ids.values():
        check_target(dataset_id, overwrite)
    env = gym.make(image_id)
    random_episodes = roll_out(env, _random_chooser, None, REFERENCE_EPISODES, seed + 10_000)
    bot_episodes = roll_out(env, _bot_chooser(0.0), None, REFERENCE_EPISODES, seed + 20_000)
    references = tuple(float(np.mean([e.rewards.sum() for e in eps])) for eps in (random_episodes, bot_episodes))
    source = (
        f"0: uniform random actions' mean return over {REFERENCE_EPISODES} episodes; 100: the BabyAI bot's mean "
        f"return over {REFERENCE_EPISODES} episodes"
    )
    choosers = {
        "expert": _bot_chooser(0.0),
        "noisy-expert": _bot_chooser(NOISY_EXPERT_NOISE[1]),
        "medium": _bot_chooser(MEDIUM_NOISE),
        "random": _random_chooser,
    }
    how = {
        "expert": "the BabyAI bot's actions",
        "noisy-expert": f"the BabyAI bot's action or, with probability {NOISY_EXPERT_NOISE[1]}, a uniform random one",
        "medium": f"the BabyAI bot's action or, with probability {MEDIUM_NOISE}, a uniform random one",
        "random": "uniform random actions",
    }
    built = {}
    for offset, level in enumerate(levels):
        episodes = roll_out(env, choosers[level], n_steps, None, seed + 1000 * (offset + 1))
        built[level] = write_episodes(
            ids[level],
            episodes,
            env_spec=env.spec,
            observation_space=env.observation_space,
            action_space=env.action_space,
            ref_scores=(references[0], references[1]),
            ref_source=source,
            algorithm_name=f"sb3_bcql MiniGrid {level} (the BabyAI bot)",
            description=(
                f"'{level}' data on {image_id} (MiniGrid's {env_id}, image observations), {n_steps} steps, seed "
                f"{seed}, built by sb3_bcql: {how[level]}. References: random {references[0]:.3f}, bot "
                f"{references[1]:.3f}."
            ),
            overwrite=overwrite,
        )
    return built
