"""The networks of fitted Q evaluation: a Q-function of the evaluated policy, and that policy, frozen."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_bcql.common.policies import NormalizedObservationMixin


class FQEPolicy(NormalizedObservationMixin, BasePolicy):
    """``Q^pi(s, a)`` as SB3's :class:`~stable_baselines3.common.policies.ContinuousCritic` (its target network
    beside it), and the evaluated policy ``pi``, rebuilt from its class and constructor arguments and frozen.

    ``predict()`` gives the evaluated policy's actions; the Q-networks take observations as the FQE's buffer
    stores them (normalised when it normalises) and actions scaled to ``[-1, 1]``. For a Discrete action space the
    actions are indices, ``(batch, 1)``, and the critic reads them one-hot (SB3's critic over a Box of ``n``
    dimensions), so one network serves both kinds.

    :param observation_space: the dataset's observation space
    :param action_space: the dataset's action space
    :param lr_schedule: learning-rate schedule of the Q-networks' optimiser
    :param evaluated_class: the evaluated policy's class (an SB3 ``BasePolicy`` subclass)
    :param evaluated_kwargs: the arguments it was built with (spaces apart; a learning-rate schedule, which only
        sets up its optimiser, a constant)
    :param net_arch: hidden layers of each Q-network (default ``[256, 256]``)
    :param n_critics: number of Q-networks; the target is the mean of their target networks' values
    :param activation_fn: activation of the Q-networks
    :param optimizer_class: optimiser of the Q-networks
    :param optimizer_kwargs: its keyword arguments
    :param prior_scale: add ``prior_scale`` times a fixed, randomly initialised network of the same shape to each
        Q-network (and its target), as randomised prior functions (Osband et al., NeurIPS 2018) do: the trained
        network learns the difference, so on the data the sum fits the targets, and away from it each member of
        an ensemble keeps its own prior's shape, where bootstrapping alone lets members agree. In the units of
        the values; ``0``: no prior
    """

    action_space: spaces.Box | spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box | spaces.Discrete,
        lr_schedule: Schedule,
        evaluated_class: type[BasePolicy],
        evaluated_kwargs: dict[str, Any],
        net_arch: list[int] | None = None,
        n_critics: int = 1,
        activation_fn: type[nn.Module] = nn.ReLU,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        prior_scale: float = 0.0,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class=FlattenExtractor,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,  # _predict gives actions in [-1, 1]; predict() maps them to the bounds
        )
        self.net_arch = [256, 256] if net_arch is None else list(net_arch)
        self.n_critics = n_critics
        self.activation_fn = activation_fn
        self.prior_scale = float(prior_scale)
        self.evaluated_class = evaluated_class
        self.evaluated_kwargs = dict(evaluated_kwargs)
        self.q_net = self._make_q_net()
        self.q_net_target = self._make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        self.prior = self._make_q_net() if self.prior_scale else None
        if self.prior is not None:
            self.prior.requires_grad_(False)
            self.prior.set_training_mode(False)
        # as SB3's policies build theirs (its type says Optimizer, which takes no lr)
        optimizer = self.optimizer_class(self.q_net.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        self.q_net.optimizer = optimizer
        self.evaluated = evaluated_class(observation_space, action_space, **self.evaluated_kwargs)
        self.evaluated.set_training_mode(False)
        self.evaluated.requires_grad_(False)
        self._build_normalizer(observation_space)
        self._bounds = (
            (th.zeros(1), th.ones(1))
            if isinstance(action_space, spaces.Discrete)
            else (th.as_tensor(action_space.low, dtype=th.float32), th.as_tensor(action_space.high, dtype=th.float32))
        )

    @property
    def discrete(self) -> bool:
        """Whether the actions are the indices of a Discrete space (read one-hot by the critic)."""
        return isinstance(self.action_space, spaces.Discrete)

    def _critic_inputs(self, actions: th.Tensor) -> th.Tensor:
        """The critic's action input: ``actions`` as they are (Box), or one-hot of the indices (Discrete)."""
        if not isinstance(self.action_space, spaces.Discrete):
            return actions
        return F.one_hot(actions.long().reshape(-1), int(self.action_space.n)).float()

    def _make_q_net(self) -> ContinuousCritic:
        features_extractor = self.make_features_extractor()
        critic_actions = self.action_space
        if isinstance(critic_actions, spaces.Discrete):  # one-hot actions
            critic_actions = spaces.Box(0.0, 1.0, (int(critic_actions.n),), dtype=np.float32)
        return ContinuousCritic(
            self.observation_space,
            critic_actions,
            net_arch=self.net_arch,
            features_extractor=features_extractor,
            features_dim=features_extractor.features_dim,
            activation_fn=self.activation_fn,
            n_critics=self.n_critics,
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            evaluated_class=self.evaluated_class,
            evaluated_kwargs=self.evaluated_kwargs,
            net_arch=self.net_arch,
            n_critics=self.n_critics,
            activation_fn=self.activation_fn,
            prior_scale=self.prior_scale,
        )
        return data

    def set_training_mode(self, mode: bool) -> None:
        """Only the online Q-networks train; the evaluated policy stays in eval mode."""
        self.q_net.set_training_mode(mode)
        self.training = mode

    def evaluated_actions(self, obs: th.Tensor, deterministic: bool) -> th.Tensor:
        """``pi(s)`` in ``[-1, 1]`` for observations as the buffer stores them.

        The observations are taken back to the env's units (the FQE's normalisation undone) and given to the
        evaluated policy as ``predict()`` would give them (through its own normaliser where it has one). A
        policy that does not squash its actions (PPO's Gaussian) has them clipped to the bounds, as SB3's
        ``predict()`` clips them, before they are scaled."""
        raw = obs * self.obs_normalizer.std + self.obs_normalizer.mean
        policy = self.evaluated
        inputs = policy.obs_normalizer(raw) if isinstance(policy, NormalizedObservationMixin) else raw
        actions = policy._predict(inputs, deterministic=deterministic).float()
        if self.discrete:  # action indices
            return actions.reshape(obs.shape[0], 1)
        if not policy.squash_output:
            low, high = (bound.to(actions.device) for bound in self._bounds)
            actions = 2.0 * (th.clamp(actions, low, high) - low) / (high - low) - 1.0
        return actions.reshape(obs.shape[0], -1)

    def q_estimates(self, obs: th.Tensor, actions: th.Tensor, target: bool = False) -> list[th.Tensor]:
        """Each Q-network's ``Q(s, a)`` (its prior added), ``(batch, 1)`` each."""
        q_net = self.q_net_target if target else self.q_net
        actions = self._critic_inputs(actions)
        values = list(q_net(obs, actions))
        if self.prior is not None:
            with th.no_grad():
                priors = self.prior(obs, actions)
            values = [value + self.prior_scale * prior for value, prior in zip(values, priors)]
        return values

    def q_value(self, obs: th.Tensor, actions: th.Tensor, target: bool = False) -> th.Tensor:
        """The mean over the Q-networks of ``Q(s, a)``, ``(batch, 1)``."""
        return th.cat(self.q_estimates(obs, actions, target), dim=1).mean(dim=1, keepdim=True)

    def forward(self, obs: th.Tensor, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        assert isinstance(observation, th.Tensor), "FQE takes Box observations"
        actions = self.evaluated_actions(observation, deterministic)
        return actions.long().reshape(-1) if self.discrete else actions
