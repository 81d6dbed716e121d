"""A read-only replay buffer that holds a whole offline dataset as torch tensors."""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_bcql.common.data import TransitionArrays


def scale_actions(actions: np.ndarray, action_space: spaces.Box) -> np.ndarray:
    """Map actions from ``[low, high]`` to ``[-1, 1]`` in place (as ``BasePolicy.scale_action``), clipped."""
    low = action_space.low.astype(np.float32)
    high = action_space.high.astype(np.float32)
    actions -= low
    actions *= 2.0 / (high - low)
    actions -= 1.0
    np.clip(actions, -1.0, 1.0, out=actions)
    return actions


class OfflineReplayBuffer(BaseBuffer):
    """The transitions of an offline dataset, on the model's device, sampled uniformly.

    Filled once from :class:`~sb3_bcql.common.data.TransitionArrays` (no per-step ``add()``).
    Every observation is stored once; a step's next observation is the row after its own
    (see :mod:`sb3_bcql.common.data`). Batch indices are drawn on the device with the
    buffer's own generator, so sampling never copies from host to device and does not touch
    the global RNG streams.

    :param transitions: the dataset's transitions; its arrays are adopted, not copied, on CPU
    :param observation_space: the model's observation space
    :param action_space: the model's action space; actions are stored scaled to ``[-1, 1]``
    :param device: where the tensors live and batches are drawn
    :param obs_mean: subtract this from every observation (observation normalisation)
    :param obs_std: divide every observation by this after subtracting ``obs_mean``
    :param reward_scale: rewards are stored as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param seed: seed of the sampling generator
    """

    def __init__(
        self,
        transitions: TransitionArrays,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        device: th.device | str = "auto",
        obs_mean: np.ndarray | None = None,
        obs_std: np.ndarray | None = None,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        seed: int | None = None,
    ):
        super().__init__(
            transitions.n_steps,
            observation_space,
            action_space,
            device=device,
            n_envs=1,
        )
        observations = transitions.observations
        if obs_mean is not None:
            observations -= obs_mean.astype(np.float32)
            observations /= obs_std.astype(np.float32)
        rewards = transitions.rewards
        if reward_scale != 1.0 or reward_bias != 0.0:
            rewards *= reward_scale
            rewards += reward_bias
        actions = scale_actions(transitions.actions, action_space)

        def to_device(array: np.ndarray) -> th.Tensor:
            return th.from_numpy(array).to(self.device)

        self.observations = to_device(observations)
        self.obs_index = to_device(transitions.obs_index)
        self.actions = to_device(actions)
        self.rewards = to_device(rewards).unsqueeze(1)
        self.dones = to_device(transitions.terminations).unsqueeze(1)
        self.truncations = to_device(transitions.truncations).unsqueeze(1)
        self.pos = transitions.n_steps
        self.full = True
        self.generator = th.Generator(device=self.device)
        if seed is not None:
            self.generator.manual_seed(seed)
        else:
            self.generator.seed()

    def size(self) -> int:
        return self.buffer_size

    def add(self, *args, **kwargs) -> None:
        raise NotImplementedError("An offline buffer is read-only: it is filled once from a dataset.")

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """Draw ``batch_size`` transitions uniformly, with replacement."""
        if env is not None:
            raise ValueError("Offline buffers normalise observations themselves; VecNormalize is not supported.")
        indices = th.randint(
            self.buffer_size,
            (batch_size,),
            device=self.device,
            generator=self.generator,
        )
        return self._get_samples(indices)

    def _get_samples(self, batch_inds: th.Tensor, env: VecNormalize | None = None) -> ReplayBufferSamples:
        rows = self.obs_index[batch_inds]
        return ReplayBufferSamples(
            observations=self.observations[rows],
            actions=self.actions[batch_inds],
            next_observations=self.observations[rows + 1],
            dones=self.dones[batch_inds],
            rewards=self.rewards[batch_inds],
        )

    def all_observations(self) -> th.Tensor:
        """Observation of every step (as the policy sees it), ``(n_steps, *obs_shape)``."""
        return self.observations[self.obs_index]
