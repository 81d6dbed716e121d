"""The offline base for Discrete actions, and the pieces its Q-learning algorithms share (DQN's target and updates)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import ClassVar

import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update
from torch import nn

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.offline import OfflineAlgorithm


class DiscreteOfflineAlgorithm(OfflineAlgorithm):
    """Base of the offline algorithms for Discrete actions (SB3's DQN family): the dataset's actions are the indices
    ``0`` to ``n - 1``, held by the buffer as ``(n_steps, 1)`` int64 (SB3's layout), and ``predict()`` returns
    indices. Everything else is :class:`~sb3_bcql.common.offline.OfflineAlgorithm`'s: ``learn()`` counts gradient
    steps, callbacks, loggers, ``save``/``load``."""

    action_space_kinds: ClassVar[tuple[type[spaces.Space], ...]] = (spaces.Discrete,)
    action_space: spaces.Discrete  # type: ignore[assignment]  # the base declares Box, its default kind

    @property
    def n_actions(self) -> int:
        """The number of actions of the action space."""
        return int(self.action_space.n)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._setup_finite_check((self.policy.optimizer,))  # one optimiser steps every network of the policy

    def train(self, gradient_steps: int, batch_size: int = 32) -> None:
        """``gradient_steps`` updates (:meth:`_update`) on batches of ``batch_size``, at this step's learning rate."""
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        for _ in range(gradient_steps):
            self._accumulate(self._update(self._sample_batch(batch_size)))

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step on ``batch``; returns what it logs (tensors on the device: the base logs their means)."""
        raise NotImplementedError


def greedy_next_action(next_q_online: th.Tensor, allowed: th.Tensor | None = None) -> th.Tensor:
    """The action of largest Q-value at each next state, ``(B, 1)`` (``allowed``, a ``(B, n)`` boolean mask: the
    largest among the allowed actions only; BCQ's restriction)."""
    if allowed is not None:
        next_q_online = next_q_online.masked_fill(~allowed, -th.inf)
    return next_q_online.argmax(dim=1, keepdim=True)


def bellman_target(rewards: th.Tensor, dones: th.Tensor, next_values: th.Tensor, gamma: float) -> th.Tensor:
    """``y = r + gamma (1 - done) V(s')``, with ``rewards`` and ``dones`` ``(B, 1)`` and ``next_values`` ``(B, 1)`` or
    ``(B, N)`` (quantiles): the same shape as ``next_values``."""
    return rewards + gamma * (1.0 - dones) * next_values


def clip_and_step(
    optimizer: th.optim.Optimizer, loss: th.Tensor, parameters: Iterable[nn.Parameter], max_grad_norm: float
) -> th.Tensor:
    """One optimiser step of ``loss`` with the gradients of ``parameters`` clipped to ``max_grad_norm`` in norm (SB3's
    DQN does the same); returns the norm before clipping."""
    optimizer.zero_grad()
    loss.backward()
    norm = th.nn.utils.clip_grad_norm_(list(parameters), max_grad_norm)
    optimizer.step()
    return norm


def batch_norm_pairs(online: nn.Module, target: nn.Module) -> tuple[list[th.Tensor], list[th.Tensor]]:
    """The running statistics of ``online``'s and ``target``'s batch norms (none without them), which
    :func:`update_target` copies: found once, at set-up, not at each update."""
    return get_parameters_by_name(online, ["running_"]), get_parameters_by_name(target, ["running_"])


def update_target(
    online: nn.Module, target: nn.Module, tau: float, n_updates: int, interval: int, batch_norm_stats: tuple = ()
) -> None:
    """DQN's target network: every ``interval`` updates, ``target <- tau * online + (1 - tau) * target`` (``tau=1``:
    a copy, as DQN and d3rlpy's discrete algorithms do); the batch-norm statistics (``(online, target)`` lists) are
    copied."""
    if n_updates % interval:
        return
    polyak_update(online.parameters(), target.parameters(), tau)
    if batch_norm_stats:
        polyak_update(batch_norm_stats[0], batch_norm_stats[1], 1.0)
