"""Policies of DiscreteBCQ: SB3's DQN policy with an imitation network that restricts the greedy action."""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import QNetwork

from sb3_bcql.discrete_cql.policies import DiscreteQPolicy


class DiscreteBCQPolicy(DiscreteQPolicy):
    """SB3's ``DQNPolicy`` plus an imitation network ``G(a|s)`` (an SB3 ``QNetwork`` of the same architecture,
    whose outputs are the logits of the data's action): discrete BCQ's (Fujimoto et al., 2019).

    ``predict()`` takes the greedy action among those the data makes likely enough,
    ``argmax_{a: G(a|s) / max_b G(b|s) > threshold} Q(s, a)`` (:meth:`allowed_actions`). One optimiser steps both
    networks. Takes every argument of :class:`~sb3_bcql.discrete_cql.policies.DiscreteQPolicy`, plus

    :param threshold: the relative probability below which an action is not taken (BCQ's tau; 0: DQN's greedy
        action, 1: the most likely action of the data)
    """

    imitation_net: QNetwork

    def __init__(self, *args: Any, threshold: float = 0.3, **kwargs: Any):
        self.threshold = threshold
        super().__init__(*args, **kwargs)

    def _build(self, lr_schedule: Schedule) -> None:
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        self.imitation_net = self.make_q_net()  # the same layers, read as the logits of G(.|s)
        parameters = [*self.q_net.parameters(), *self.imitation_net.parameters()]
        self.optimizer = self.optimizer_class(parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def imitation_logits(self, obs: th.Tensor) -> th.Tensor:
        """The logits of ``G(.|s)``, ``(B, n_actions)``."""
        return self.imitation_net(obs)

    def allowed_actions(self, obs: th.Tensor, logits: th.Tensor | None = None) -> th.Tensor:
        """``G(a|s) / max_b G(b|s) > threshold``, ``(B, n_actions)`` booleans (the most likely action is always
        allowed)."""
        logits = self.imitation_logits(obs) if logits is None else logits
        # log(G(a|s) / max_b G(b|s)): the softmax's normaliser cancels, leaving the logits' gap to their largest
        log_ratio = logits - logits.max(dim=1, keepdim=True).values
        allowed = log_ratio.exp() > self.threshold
        return allowed | (log_ratio == 0)

    def _predict(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        assert isinstance(obs, th.Tensor), "Box observations"
        q_values = self.q_net(obs).masked_fill(~self.allowed_actions(obs), -th.inf)
        return q_values.argmax(dim=1).reshape(-1)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.imitation_net.set_training_mode(mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["threshold"] = self.threshold
        return data


MlpPolicy = DiscreteBCQPolicy

__all__ = ["DiscreteBCQPolicy", "MlpPolicy"]
