"""Pieces shared by the offline policies."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


class ObservationNormalizer(nn.Module):
    """``(obs - mean) / std`` with the statistics kept as buffers, so they are saved with the policy.

    Identity (mean 0, std 1) until :meth:`set_statistics` is called.
    """

    mean: th.Tensor
    std: th.Tensor

    def __init__(self, observation_space: spaces.Box):
        super().__init__()
        shape = observation_space.shape
        self.register_buffer("mean", th.zeros(shape, dtype=th.float32))
        self.register_buffer("std", th.ones(shape, dtype=th.float32))

    def set_statistics(self, mean: np.ndarray, std: np.ndarray) -> None:
        self.mean.copy_(th.as_tensor(mean, dtype=th.float32))
        self.std.copy_(th.as_tensor(std, dtype=th.float32))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        return (obs.float() - self.mean) / self.std


class NormalizedObservationMixin:
    """Mixin for SB3 policies: raw env observations given to ``predict()`` are normalised.

    The offline buffer stores observations already normalised, so training never pays for it;
    only the observations that come from an env (``predict``, evaluation) go through the
    normaliser. Call :meth:`_build_normalizer` at the end of the policy's ``__init__``.
    """

    obs_normalizer: ObservationNormalizer

    def _build_normalizer(self, observation_space: spaces.Box) -> None:
        self.obs_normalizer = ObservationNormalizer(observation_space)

    def obs_to_tensor(self, observation):
        obs_tensor, vectorized_env = super().obs_to_tensor(observation)
        return self.obs_normalizer(obs_tensor), vectorized_env

    def normalize_observations(self, observation: np.ndarray | th.Tensor) -> th.Tensor:
        """Raw observations → what the networks see, as a float32 tensor on the policy's device."""
        obs = th.as_tensor(observation, device=self.obs_normalizer.mean.device)
        return self.obs_normalizer(obs)


class LayerNormCritic(ContinuousCritic):
    """SB3's ``ContinuousCritic`` with a LayerNorm after every hidden linear layer, before its activation (ReBRAC,
    Tarasov et al. 2023, after Ball et al.'s RLPD: it bounds the Q-values' extrapolation to unseen actions).

    Takes the arguments of ``ContinuousCritic``.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        net_arch, activation_fn = kwargs["net_arch"], kwargs.get("activation_fn", nn.ReLU)
        features_dim = kwargs["features_dim"]
        self.q_networks = []
        for idx in range(self.n_critics):
            layers = create_mlp(
                features_dim + get_action_dim(self.action_space), 1, net_arch, activation_fn,
                post_linear_modules=[nn.LayerNorm],
            )  # fmt: skip
            q_net = nn.Sequential(*layers)
            self.add_module(f"qf{idx}", q_net)  # replaces ContinuousCritic's network of that name
            self.q_networks.append(q_net)


def constructor_arguments(policy: BasePolicy) -> dict[str, Any]:
    """What rebuilds an SB3 policy's architecture: its constructor's arguments less the spaces and the learning
    rate schedule (which only sets up its optimiser), so ``type(policy)(obs_space, action_space, schedule,
    **arguments)`` builds the same networks."""
    data = policy._get_constructor_parameters()
    for key in ("observation_space", "action_space", "lr_schedule"):
        data.pop(key, None)
    return data
