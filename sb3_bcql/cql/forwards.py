"""The forwards of CQL's networks: the one interface through which its update runs the actor and the critics."""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

import torch as th
from stable_baselines3.sac.policies import SACPolicy

#: ``(obs, actions) -> Q`` of every critic at once, ``actions`` of shape ``(K, B, A)``: ``(n_critics, K, B)``
ManyActionsQ = Callable[[th.Tensor, th.Tensor], th.Tensor]


class NetworkForwards:
    """The actor's and the critics' forwards of a SAC-style policy, as CQL's update calls them.

    As built here it runs SB3's own forwards under autograd. The speed modes of :mod:`sb3_bcql.accel`
    (plug-ins, applied by :func:`~sb3_bcql.accel.apply_speed_options`) replace its parts:
    :attr:`autocast_dtype`, the three forwards, :attr:`many_actions_q` and :attr:`step_hooks`. Whatever runs
    inside, every method returns float32 tensors with the values and gradients of SB3's forwards, up to float
    rounding.

    :param policy: the policy whose ``actor``, ``critic`` and ``critic_target`` are evaluated
    :param device: the device the policy lives on
    """

    def __init__(self, policy: SACPolicy, device: th.device):
        self.critic = policy.critic
        self.device_type = device.type
        #: the autocast dtype of every forward (``None``: no autocast)
        self.autocast_dtype: th.dtype | None = None
        #: ``obs -> (mean, log_std, kwargs)`` of the actor's pre-tanh Gaussian
        self.actor_forward: Callable = policy.actor.get_action_dist_params
        #: ``(obs, actions) -> tuple of (B, 1)`` per critic, for the critics and for their targets
        self.critic_forward: Callable = policy.critic.forward
        self.target_forward: Callable = policy.critic_target.forward
        #: the critics (not the targets) on many actions per state; ``None``: :attr:`critic_forward` on
        #: the states repeated once per action
        self.many_actions_q: ManyActionsQ | None = None
        #: called at the start of every gradient step
        self.step_hooks: list[Callable[[], object]] = []

    def autocast(self) -> AbstractContextManager:
        """The autocast context every forward runs in."""
        if self.autocast_dtype is None:
            return nullcontext()
        return th.autocast(device_type=self.device_type, dtype=self.autocast_dtype)

    def begin_step(self) -> None:
        """Mark the start of a gradient step (the previous step's outputs are dead)."""
        for hook in self.step_hooks:
            hook()

    def actor_params(self, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The actor's pre-tanh Gaussian at ``obs``: ``(mean, log_std)``, each ``(B, A)``."""
        with self.autocast():
            mean, log_std, _ = self.actor_forward(obs)
        return mean.float(), log_std.float()

    def q_values(self, obs: th.Tensor, actions: th.Tensor, target: bool = False) -> th.Tensor:
        """``Q_i(s_b, a_b)`` of every critic (or target critic): ``(n_critics, B)``."""
        forward = self.target_forward if target else self.critic_forward
        with self.autocast():
            q = th.stack(forward(obs, actions)).squeeze(-1)
        return q.float()

    def q_values_many(self, obs: th.Tensor, actions: th.Tensor, target: bool = False) -> th.Tensor:
        """``Q_i(s_b, a_kb)`` for ``actions`` of shape ``(K, B, A)``: ``(n_critics, K, B)``."""
        with self.autocast():
            if self.many_actions_q is not None and not target:
                q = self.many_actions_q(obs, actions)
            else:
                q = repeated_states_q(self.target_forward if target else self.critic_forward, obs, actions)
        return q.float()


def repeated_states_q(critic_forward: Callable, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """``Q_i(s_b, a_kb)`` with one forward on each state repeated ``K`` times: ``(n_critics, K, B)``."""
    n_samples, n_obs = actions.shape[0], actions.shape[1]
    obs_rep = obs.unsqueeze(0).expand(n_samples, *obs.shape).reshape(n_samples * n_obs, *obs.shape[1:])
    q = critic_forward(obs_rep, actions.reshape(n_samples * n_obs, -1))
    return th.stack(q).reshape(len(q), n_samples, n_obs)
