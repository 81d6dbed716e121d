"""Policies of TD3+BC: SB3's TD3 policy, with observation normalisation and optional LayerNorm critics."""

from __future__ import annotations

from typing import Any

from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.td3.policies import TD3Policy

from sb3_bcql.common.policies import LayerNormCritic, NormalizedObservationMixin
from sb3_bcql.cql.policies import fused_adam_kwargs


class TD3BCPolicy(NormalizedObservationMixin, TD3Policy):
    """SB3's ``TD3Policy`` (a deterministic tanh actor, ``n_critics`` Q-networks, targets of both) for offline data.

    Takes every argument of :class:`stable_baselines3.td3.policies.TD3Policy`, plus

    :param critic_layer_norm: a LayerNorm after each hidden layer of the critics
        (:class:`~sb3_bcql.common.policies.LayerNormCritic`, ReBRAC's critics)

    Observations given to ``predict()`` are normalised with the saved statistics; the networks see normalised
    observations. Adam runs fused unless ``optimizer_kwargs`` say otherwise.
    """

    def __init__(self, *args: Any, critic_layer_norm: bool = False, **kwargs: Any):
        self.critic_layer_norm = critic_layer_norm
        kwargs["optimizer_kwargs"] = fused_adam_kwargs(kwargs.get("optimizer_class"), kwargs.get("optimizer_kwargs"))
        super().__init__(*args, **kwargs)
        assert isinstance(self.observation_space, spaces.Box), "the offline algorithms take Box observations"
        self._build_normalizer(self.observation_space)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        if not self.critic_layer_norm:
            return super().make_critic(features_extractor)
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return LayerNormCritic(**critic_kwargs).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["critic_layer_norm"] = self.critic_layer_norm
        return data


MlpPolicy = TD3BCPolicy

__all__ = ["MlpPolicy", "TD3BCPolicy"]
