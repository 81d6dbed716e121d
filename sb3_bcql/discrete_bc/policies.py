"""The policy of discrete behaviour cloning: a classifier of the data's actions, with observation normalisation."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import QNetwork
from torch import nn

from sb3_bcql.common.policies import NormalizedObservationMixin
from sb3_bcql.cql.policies import fused_adam_kwargs


class CategoricalPolicy(NormalizedObservationMixin, BasePolicy):
    """A categorical distribution over the actions, ``pi(.|s) = softmax(l(s))``, its logits ``l`` an MLP on SB3's
    features extractor (an SB3 ``QNetwork``'s layers, read as logits).

    ``predict(deterministic=True)`` is the most likely action, otherwise a sample. Observations given to
    ``predict()`` are normalised with the saved statistics. Adam runs fused unless ``optimizer_kwargs`` say otherwise.

    :param observation_space: the observation space (Box)
    :param action_space: the action space (Discrete)
    :param lr_schedule: the learning-rate schedule (its first value sets up the optimiser)
    :param net_arch: the hidden layers of the logits network (default ``[64, 64]``)
    :param activation_fn: the activation between them
    :param features_extractor_class: SB3's features extractor
    :param features_extractor_kwargs: its arguments
    :param normalize_images: SB3's image scaling of image observations
    :param optimizer_class: the optimiser
    :param optimizer_kwargs: its arguments, the learning rate apart
    """

    logits_net: QNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=fused_adam_kwargs(optimizer_class, optimizer_kwargs),
            normalize_images=normalize_images,
        )
        self.net_arch = [64, 64] if net_arch is None else net_arch
        self.activation_fn = activation_fn
        net_args: dict[str, Any] = dict(
            observation_space=self.observation_space, action_space=self.action_space, net_arch=self.net_arch,
            activation_fn=activation_fn, normalize_images=normalize_images,
        )  # fmt: skip
        net_args = self._update_features_extractor(net_args, features_extractor=None)
        self.logits_net = QNetwork(**net_args)
        self.optimizer = self.optimizer_class(self.logits_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        assert isinstance(self.observation_space, spaces.Box), "the offline algorithms take Box observations"
        self._build_normalizer(self.observation_space)

    def logits(self, obs: th.Tensor) -> th.Tensor:
        """``l(s)``, ``(B, n_actions)``, of normalised observations."""
        return self.logits_net(obs)

    def distribution(self, obs: th.Tensor) -> th.distributions.Categorical:
        """``pi(.|s)`` of normalised observations."""
        return th.distributions.Categorical(logits=self.logits(obs))

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        assert isinstance(obs, th.Tensor), "Box observations"
        logits = self.logits(obs)
        if deterministic:
            return logits.argmax(dim=1)
        return th.distributions.Categorical(logits=logits).sample()

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            lr_schedule=self._dummy_schedule,
            optimizer_class=self.optimizer_class,
            optimizer_kwargs=self.optimizer_kwargs,
            features_extractor_class=self.features_extractor_class,
            features_extractor_kwargs=self.features_extractor_kwargs,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        self.logits_net.set_training_mode(mode)
        self.training = mode


MlpPolicy = CategoricalPolicy

__all__ = ["CategoricalPolicy", "MlpPolicy"]
