"""Gymnasium wrappers for the D4RL habits users bring to offline RL."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sb3_bcql.common.data import (
    DatasetLike,
    dataset_env_id,
    load_transitions,
    make_dataset_env,
    normalized_score,
    resolve_dataset,
)
from sb3_bcql.common.reference_scores import reference_scores


class OfflineEnv(gym.Wrapper):
    """The evaluation env of a dataset, with D4RL's ``get_dataset()`` and ``get_normalized_score()``.

    ``OfflineEnv("local/hopper/medium-v0")`` behaves like ``d4rl``'s ``gym.make("hopper-medium-v2")``.

    :param dataset: a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a missing id from the Minari hub (needs a network)
    :param env_kwargs: extra arguments for ``gym.make`` of the dataset's evaluation env
    """

    def __init__(self, dataset: DatasetLike, download: bool = False, **env_kwargs: Any):
        self.dataset = resolve_dataset(dataset, download=download)
        if dataset_env_id(self.dataset) is None:
            raise ValueError(f"Dataset '{self.dataset.id}' records no env: it cannot be turned into an OfflineEnv.")
        super().__init__(make_dataset_env(self.dataset, **env_kwargs))  # from the registered id only
        self.ref_scores = reference_scores(self.dataset)

    def get_dataset(self) -> dict[str, np.ndarray]:
        """D4RL's dict of flat arrays: observations, actions, rewards, next_observations, terminals, timeouts."""
        data = load_transitions(self.dataset)
        return {
            "observations": data.step_observations,
            "actions": data.actions,
            "rewards": data.rewards,
            "next_observations": data.next_observations,
            "terminals": data.terminations.astype(bool),
            "timeouts": data.truncations.astype(bool),
        }

    def get_normalized_score(self, returns: float | np.ndarray) -> np.ndarray:
        """D4RL's normalised score in percent: ``100 * (R - R_random) / (R_expert - R_random)``."""
        if self.ref_scores is None:
            raise ValueError(f"Dataset '{self.dataset.id}' has no reference scores (ref_min_score/ref_max_score).")
        return normalized_score(returns, self.ref_scores)


class NormalizedScoreInfo(gym.Wrapper):
    """Puts ``normalized_score`` (percent) into ``info`` at the end of each episode.

    Put it inside ``Monitor`` and pass ``info_keywords=("normalized_score",)`` to have the
    score in the monitor logs.

    :param env: the env to wrap
    :param ref_scores: ``(random return, expert return)``
    """

    def __init__(self, env: gym.Env, ref_scores: tuple[float, float]):
        super().__init__(env)
        low, high = ref_scores
        if high == low:
            raise ValueError(f"Reference scores must differ, got {ref_scores}.")
        self.ref_scores = (float(low), float(high))
        self._return = 0.0

    def reset(self, **kwargs: Any):
        self._return = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._return += float(reward)
        if terminated or truncated:
            info = dict(info)
            info["normalized_score"] = float(normalized_score(self._return, self.ref_scores))
        return obs, reward, terminated, truncated, info
