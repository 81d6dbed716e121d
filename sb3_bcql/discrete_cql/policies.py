"""Policies of DiscreteCQL: SB3's DQN policy and sb3-contrib's QR-DQN policy, with observation normalisation."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.qrdqn.policies import QRDQNPolicy
from stable_baselines3.dqn.policies import DQNPolicy

from sb3_bcql.common.policies import NormalizedObservationMixin
from sb3_bcql.cql.policies import fused_adam_kwargs


class DiscreteQPolicy(NormalizedObservationMixin, DQNPolicy):
    """SB3's ``DQNPolicy`` (a Q-network with one output per action, and its target) for offline data.

    Takes every argument of :class:`stable_baselines3.dqn.policies.DQNPolicy`. Observations given to ``predict()``
    are normalised with the saved statistics; the networks see normalised observations. Adam runs fused unless
    ``optimizer_kwargs`` say otherwise. ``predict()`` is greedy, deterministic or not (DQN explores with epsilon in
    its algorithm, not in its policy).
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs["optimizer_kwargs"] = fused_adam_kwargs(kwargs.get("optimizer_class"), kwargs.get("optimizer_kwargs"))
        super().__init__(*args, **kwargs)
        assert isinstance(self.observation_space, spaces.Box), "the offline algorithms take Box observations"
        self._build_normalizer(self.observation_space)

    def q_values(self, obs: th.Tensor) -> th.Tensor:
        """``Q(s, .)``, ``(B, n_actions)``, of normalised observations."""
        return self.q_net(obs)

    def target_q_values(self, obs: th.Tensor) -> th.Tensor:
        """The target network's ``Q'(s, .)``, ``(B, n_actions)``."""
        return self.q_net_target(obs)


class QuantileQPolicy(NormalizedObservationMixin, QRDQNPolicy):
    """sb3-contrib's ``QRDQNPolicy`` (a network of ``n_quantiles`` quantiles of the return per action, and its
    target) for offline data: the CQL paper's variant for Atari (Kumar et al., 2020, Sec. 6.2).

    Takes every argument of :class:`sb3_contrib.qrdqn.policies.QRDQNPolicy` (``n_quantiles``, default 200).
    ``Q(s, a)`` is the mean of the quantiles; ``predict()`` is greedy on it.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs["optimizer_kwargs"] = fused_adam_kwargs(kwargs.get("optimizer_class"), kwargs.get("optimizer_kwargs"))
        super().__init__(*args, **kwargs)
        assert isinstance(self.observation_space, spaces.Box), "the offline algorithms take Box observations"
        self._build_normalizer(self.observation_space)

    def quantiles(self, obs: th.Tensor) -> th.Tensor:
        """The quantiles of ``Z(s, .)``, ``(B, n_quantiles, n_actions)``."""
        return self.quantile_net(obs)

    def target_quantiles(self, obs: th.Tensor) -> th.Tensor:
        """The target network's quantiles, ``(B, n_quantiles, n_actions)``."""
        return self.quantile_net_target(obs)

    def q_values(self, obs: th.Tensor) -> th.Tensor:
        """``Q(s, .) = E[Z(s, .)]``, ``(B, n_actions)``."""
        return self.quantile_net(obs).mean(dim=1)


MlpPolicy = DiscreteQPolicy
QRMlpPolicy = QuantileQPolicy

__all__ = ["DiscreteQPolicy", "MlpPolicy", "QRMlpPolicy", "QuantileQPolicy"]
