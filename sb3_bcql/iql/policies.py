"""Policies of IQL: a Gaussian actor with a tanh mean, SB3's critics and their targets, and a state-value network."""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.sac.policies import SACPolicy
from torch import nn
from torch.distributions import Normal

from sb3_bcql.common.policies import NormalizedObservationMixin
from sb3_bcql.cql.policies import fused_adam_kwargs

#: the log std of IQL's Gaussian is clamped to ``[LOG_STD_MIN, LOG_STD_MAX]`` (CORL's IQL)
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class GaussianActor(BasePolicy):
    """IQL's actor: a Gaussian of mean ``tanh(mu(s))`` and std ``exp(log_std)``, its actions clipped to ``[-1, 1]``.

    The density is of the Gaussian itself, not of a squashed sample, so that the log-likelihood of the data's
    actions (IQL's advantage-weighted regression) needs no ``atanh`` of actions at the bounds, as in the paper's
    code, CORL and d3rlpy. The deterministic action is the mean.

    :param state_dependent_std: the log std is a head of the network (one per state) instead of one learned
        vector (the paper's)
    :param log_std_init: initial log std of the learned vector (``state_dependent_std=False``)

    Other parameters: SB3's SAC ``Actor``.
    """

    action_space: spaces.Box

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        state_dependent_std: bool = False,
        log_std_init: float = 0.0,
        normalize_images: bool = True,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
            squash_output=True,  # actions in [-1, 1]; predict() maps them to the bounds
        )
        self.net_arch = net_arch
        self.features_dim = features_dim
        self.activation_fn = activation_fn
        self.state_dependent_std = state_dependent_std
        self.log_std_init = log_std_init
        action_dim = get_action_dim(self.action_space)
        self.latent_pi = nn.Sequential(*create_mlp(features_dim, -1, net_arch, activation_fn))
        last_layer_dim = net_arch[-1] if len(net_arch) > 0 else features_dim
        self.mu = nn.Linear(last_layer_dim, action_dim)
        self.log_std: nn.Module | nn.Parameter
        if state_dependent_std:
            self.log_std = nn.Linear(last_layer_dim, action_dim)
        else:
            self.log_std = nn.Parameter(th.full((action_dim,), float(log_std_init)))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                activation_fn=self.activation_fn,
                state_dependent_std=self.state_dependent_std,
                log_std_init=self.log_std_init,
                features_extractor=self.features_extractor,
            )
        )
        return data

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """The Gaussian at ``obs``: its mean ``tanh(mu(s))``, its clamped log std ``(B, A)`` each, and no kwargs."""
        latent = self.latent_pi(self.extract_features(obs, self.features_extractor))
        mean = th.tanh(self.mu(latent))
        if isinstance(self.log_std, nn.Parameter):
            log_std = self.log_std.expand_as(mean)
        else:
            log_std = self.log_std(latent)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX), {}

    def log_prob(self, obs: PyTorchObs, actions: th.Tensor) -> th.Tensor:
        """``log pi(a|s)`` of the Gaussian at each row: ``(B,)``."""
        mean, log_std, _ = self.get_action_dist_params(obs)
        return Normal(mean, log_std.exp(), validate_args=False).log_prob(actions).sum(-1)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        mean, log_std, _ = self.get_action_dist_params(obs)
        if deterministic:
            return mean
        return (mean + log_std.exp() * th.randn_like(mean)).clamp(-1.0, 1.0)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self(observation, deterministic)


class IQLPolicy(NormalizedObservationMixin, SACPolicy):
    """IQL's networks: the :class:`GaussianActor`, SB3's ``n_critics`` Q-networks and their targets (as SAC's),
    and a state-value network ``V(s)`` (``value``, with the critics' architecture and an optimiser of its own).

    Takes the arguments of :class:`stable_baselines3.sac.policies.SACPolicy` that apply (``net_arch`` as a list
    or ``dict(pi=[...], qf=[...])``, ``n_critics``, ``activation_fn``, ``optimizer_class``, ``optimizer_kwargs``,
    the features extractor), plus the actor's ``state_dependent_std`` and ``log_std_init``. Observations given
    to ``predict()`` are normalised with the saved statistics; the networks see normalised observations. Adam
    runs fused unless ``optimizer_kwargs`` say otherwise.
    """

    actor: GaussianActor  # type: ignore[assignment]  # SAC's Actor in SB3's declaration

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        state_dependent_std: bool = False,
        log_std_init: float = 0.0,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ):
        self.state_dependent_std = state_dependent_std
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch,
            activation_fn=activation_fn,
            log_std_init=log_std_init,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=fused_adam_kwargs(optimizer_class, optimizer_kwargs),
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )
        assert isinstance(self.observation_space, spaces.Box), "the offline algorithms take Box observations"
        self._build_normalizer(self.observation_space)

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        self.value = self.make_value()
        self.value.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.value.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> GaussianActor:  # type: ignore[override]
        kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        for name in ("use_sde", "use_expln", "clip_mean"):  # SAC's gSDE options: not IQL's
            kwargs.pop(name, None)
        return GaussianActor(state_dependent_std=self.state_dependent_std, **kwargs).to(self.device)

    def make_value(self) -> StateValue:
        """``V(s)``: an MLP of the critics' architecture on its own features extractor."""
        kwargs = self._update_features_extractor(self.critic_kwargs, None)
        return StateValue(
            kwargs["observation_space"],
            kwargs["action_space"],
            net_arch=kwargs["net_arch"],
            features_extractor=kwargs["features_extractor"],
            features_dim=kwargs["features_dim"],
            activation_fn=kwargs["activation_fn"],
            normalize_images=kwargs["normalize_images"],
        ).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        for name in ("use_sde", "use_expln", "clip_mean"):
            data.pop(name, None)
        data["state_dependent_std"] = self.state_dependent_std
        return data

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.value.set_training_mode(mode)


class StateValue(BasePolicy):
    """A state-value network ``V(s)``: ``(B,)`` per batch of observations."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ):
        super().__init__(observation_space, action_space, features_extractor=features_extractor,
                         normalize_images=normalize_images)  # fmt: skip
        self.v_net = nn.Sequential(*create_mlp(features_dim, 1, net_arch, activation_fn))

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        return self.v_net(self.extract_features(obs, self.features_extractor)).squeeze(-1)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        raise NotImplementedError("A value network gives values, not actions.")


MlpPolicy = IQLPolicy

__all__ = ["GaussianActor", "IQLPolicy", "MlpPolicy", "StateValue"]
