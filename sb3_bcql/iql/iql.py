"""Implicit Q-Learning (Kostrikov, Nair and Levine, 2021)."""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.finetuning import FinetuningMixin
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.settings import (
    Flag,
    NonNegative,
    Number,
    OptionalRate,
    Positive,
    PositiveInt,
    check_own_settings,
)
from sb3_bcql.iql.policies import GaussianActor, IQLPolicy, StateValue

SelfIQL = TypeVar("SelfIQL", bound="IQL")


def expectile_loss(diff: th.Tensor, expectile: float) -> th.Tensor:
    """``E[|tau - 1(u < 0)| * u^2]`` of the differences ``u = Q(s, a) - V(s)`` (IQL, Eq. 5): above ``tau = 0.5``
    it weighs the positive differences more, so ``V`` approaches an upper expectile of ``Q`` over the data's
    actions."""
    weight = th.where(diff < 0, 1.0 - expectile, expectile)
    return (weight * diff.pow(2)).mean()


class IQL(FinetuningMixin, OfflineAlgorithm):
    """Implicit Q-Learning (IQL): Q-learning that never queries an action outside the data.

    Paper: https://arxiv.org/abs/2110.06169. Each gradient step on a batch of ``(s, a, r, s', done)``:

    - value (Eq. 5): ``L_V = E[|tau - 1(u < 0)| u^2]``, ``u = min_i Q'_i(s, a) - V(s)``, an upper expectile of the
      target critics over the data's actions;
    - critics (Eq. 6): ``L_Q = (1/n) sum_i E[(Q_i(s, a) - r - gamma (1 - done) V(s'))^2]``;
    - actor (Eq. 7, advantage-weighted regression): ``L_pi = -E[min(exp(beta (min_i Q'_i(s, a) - V(s))), w_max)
      log pi(a|s)]`` with the advantage of the value before this step's update, as CORL's IQL;
    - the target critics follow the critics by Polyak averaging.

    ``done`` is the termination flag only: a truncated step bootstraps. The defaults are CORL's for the D4RL
    locomotion tasks (expectile 0.7, beta 3); its AntMaze settings are expectile 0.9, beta 10. Fine-tuning
    (:meth:`finetune`) continues the same updates on mixed offline and online batches, as the paper fine-tunes.

    :param policy: the policy model to use (``"MlpPolicy"`` or an :class:`~sb3_bcql.iql.policies.IQLPolicy`
        subclass)
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None`` to take the
        spaces from the dataset
    :param dataset: the offline dataset: a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate of the critics and the value network (a constant or a schedule of the
        remaining progress)
    :param actor_learning_rate: learning rate of the actor; ``None`` uses ``learning_rate``
    :param cosine_actor_schedule: anneal the actor's learning rate along a cosine, from its value to 0 over each
        ``learn()`` call (CORL's ``CosineAnnealingLR`` over the run)
    :param batch_size: minibatch size of each gradient step
    :param tau: soft update coefficient of the target critics
    :param gamma: discount factor
    :param expectile: ``tau`` of the value's expectile loss, in ``(0, 1)``: 0.5 is the mean (SARSA's value of
        the data's policy), towards 1 the best action in the data
    :param beta: inverse temperature of the actor's advantage weights (0: behaviour cloning)
    :param max_weight: the advantage weights are clipped at this (CORL: 100)
    :param target_update_interval: update the target critics every ``target_update_interval`` steps
    :param normalize_observations: normalise observations with the dataset's mean and std; saved with the policy
        and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias`` (CORL scales the
        locomotion rewards by ``1000 / (max return - min return)`` of the dataset's episodes)
    :param reward_bias: see ``reward_scale`` (CORL's AntMaze setting: -1)
    :param clip_actions: clip dataset actions outside the action space's bounds into them, with a warning;
        ``False`` (default) refuses such a dataset
    :param finite_check_freq: check every ``finite_check_freq`` steps that the losses are finite (see
        :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: arguments of the policy (``net_arch``, ``n_critics``, ``state_dependent_std``, ...)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": IQLPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "expectile"
    _saved_state_dicts: ClassVar[tuple[str, ...]] = (
        "policy", "actor.optimizer", "critic.optimizer", "value.optimizer",
    )  # fmt: skip
    _unsaved: ClassVar[tuple[str, ...]] = (*OfflineAlgorithm._unsaved, "actor", "critic", "critic_target", "value")
    policy: IQLPolicy
    actor: GaussianActor
    critic: ContinuousCritic
    critic_target: ContinuousCritic
    value: StateValue

    def __init__(
        self,
        policy: str | type[IQLPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 3e-4,
        actor_learning_rate: OptionalRate = None,
        cosine_actor_schedule: Flag = True,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        expectile: Annotated[float, Number(low=0.0, high=1.0, low_open=True, high_open=True)] = 0.7,
        beta: NonNegative = 3.0,
        max_weight: Positive = 100.0,
        target_update_interval: PositiveInt = 1,
        normalize_observations: bool = True,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        clip_actions: bool = False,
        finite_check_freq: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        check_own_settings(IQL, locals())  # each against the range its annotation declares
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.actor_learning_rate = actor_learning_rate
        self.cosine_actor_schedule = cosine_actor_schedule
        self.expectile = expectile
        self.beta = beta
        self.max_weight = max_weight
        self.target_update_interval = target_update_interval
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.value = self.policy.value
        self.actor_lr_schedule = self._actor_schedule(self.actor.optimizer, self.actor_learning_rate)
        self._setup_finite_check((self.actor.optimizer, self.critic.optimizer, self.value.optimizer))

    def _actor_lr(self, progress_remaining: float) -> float:
        lr = self.actor_lr_schedule(progress_remaining)
        if self.cosine_actor_schedule:
            lr *= 0.5 * (1.0 + math.cos(math.pi * (1.0 - progress_remaining)))
        return lr

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        critics = [self.critic.optimizer, self.value.optimizer]
        self._set_learning_rates(critics, self.actor.optimizer, self._actor_lr(self._current_progress_remaining))
        for _ in range(gradient_steps):
            self._accumulate(self._update(self._sample_batch(batch_size)))

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of IQL on ``batch``: the value, the critics, the actor, then the targets. Returns the
        step's losses and statistics (detached, on the device: the base logs their means)."""
        obs, actions = batch.observations, batch.actions
        with th.no_grad():
            target_q = th.stack(self.critic_target(obs, actions)).min(dim=0).values.squeeze(-1)
            next_v = self.value(batch.next_observations)

        # value (Eq. 5): E[|tau - 1(u < 0)| u^2], u = min_i Q'_i(s, a) - V(s)
        v = self.value(obs)
        advantage = target_q - v
        value_loss = expectile_loss(advantage, self.expectile)

        # critics (Eq. 6): (1/n) sum_i E[(Q_i(s, a) - r - gamma (1 - done) V(s'))^2]
        q_target = batch.rewards.reshape(-1) + self.gamma * (1.0 - batch.dones.reshape(-1)) * next_v
        q_data = [q.squeeze(-1) for q in self.critic(obs, actions)]
        critic_loss = sum(F.mse_loss(q, q_target) for q in q_data) / len(q_data)

        # actor (Eq. 7): -E[min(exp(beta * A(s, a)), w_max) log pi(a|s)], A of the value before its update
        weights = th.exp(self.beta * advantage.detach()).clamp(max=self.max_weight)
        log_prob = self.actor.log_prob(obs, actions)
        actor_loss = -(weights * log_prob).mean()
        extra, extra_logged = self._actor_regularizer(batch)  # BIQL's boundary entropy
        if extra is not None:
            actor_loss = actor_loss + extra

        assert isinstance(critic_loss, th.Tensor)
        self._check_finite(value_loss=value_loss, critic_loss=critic_loss, actor_loss=actor_loss)
        self._optimize(self.value.optimizer, value_loss)
        self._optimize(self.critic.optimizer, critic_loss)
        self._optimize(self.actor.optimizer, actor_loss)

        self._n_updates += 1
        if self._n_updates % self.target_update_interval == 0:
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
        return {
            "train/value_loss": value_loss,
            "train/critic_loss": critic_loss,
            "train/actor_loss": actor_loss,
            "train/v": v.detach().mean(),
            "train/q_data": th.stack(q_data).detach().mean(),
            "train/advantage_weight": weights.mean(),
            "train/log_prob": log_prob.detach().mean(),
            **extra_logged,
        }

    def _actor_regularizer(self, batch: OfflineSamples) -> tuple[th.Tensor | None, dict[str, th.Tensor]]:
        """Extra term of the actor loss (none in IQL; BIQL adds the boundary entropy here), and what to log."""
        return None, {}
