"""TD3+BC (Fujimoto and Gu, 2021), with ReBRAC's additions as options (Tarasov et al., 2023)."""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import get_parameters_by_name, polyak_update
from stable_baselines3.td3.policies import Actor
from torch.nn import functional as F

from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.settings import NonNegative, OneOf, OptionalRate, PositiveInt, check_own_settings
from sb3_bcql.td3bc.policies import TD3BCPolicy

SelfTD3BC = TypeVar("SelfTD3BC", bound="TD3BC")


class TD3BC(OfflineAlgorithm):
    """TD3+BC: SB3's TD3 with a behaviour-cloning term in the actor's loss and Q normalised in it.

    Paper: https://arxiv.org/abs/2106.06860. Each gradient step on a batch of ``(s, a, r, s', done)``:

    - critics (TD3): ``L_Q = sum_i E[(Q_i(s, a) - y)^2]``, ``y = r + gamma (1 - done) (min_i Q'_i(s', a') - beta_2
      ||a' - a'_data||^2)``, ``a' = clip(pi'(s') + clip(eps, -c, c), -1, 1)``, ``eps ~ N(0, sigma^2)``; the penalty
      ``beta_2 = critic_bc_weight`` is ReBRAC's (0, off, in TD3+BC; ``a'_data`` is the data's next action, and an
      episode's last step has no penalty);
    - actor, every ``policy_delay`` steps (Eq. 3): ``L_pi = -alpha E[Q(s, pi(s))] / E|Q(s, pi(s))| + w
      E[||pi(s) - a||^2] / dim(A)``, with ``Q`` the first critic (``actor_q="first"``, TD3+BC's) or the smallest
      (``"min"``, ReBRAC's); the mean ``E|Q|`` is detached;
    - then the targets of the actor and the critics follow by Polyak averaging.

    ``done`` is the termination flag only. With ``alpha=2.5`` and ``actor_bc_weight=1`` the actor's loss is the
    paper's ``-lambda Q + (pi(s) - a)^2``, ``lambda = alpha / E|Q|``. ReBRAC's actor loss ``E[beta_1 ||pi(s) -
    a||^2 - Q / E|Q|]`` is ``alpha=1``, ``actor_bc_weight = beta_1 * dim(A)``, ``actor_q="min"``; its LayerNorm
    critics are ``policy_kwargs=dict(critic_layer_norm=True)``, its batch 1024 ``batch_size=1024``.

    :param policy: the policy model to use (``"MlpPolicy"`` or a :class:`~sb3_bcql.td3bc.policies.TD3BCPolicy`
        subclass)
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None`` to take the
        spaces from the dataset
    :param dataset: the offline dataset: a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate of the critics (a constant or a schedule of the remaining progress)
    :param actor_learning_rate: learning rate of the actor; ``None`` uses ``learning_rate``
    :param batch_size: minibatch size of each gradient step (ReBRAC: 1024)
    :param tau: soft update coefficient of the target networks
    :param gamma: discount factor
    :param alpha: weight of the normalised Q-value in the actor's loss (the paper's alpha; 0: behaviour cloning)
    :param actor_bc_weight: weight of the actor's behaviour-cloning term, the squared distance to the data's
        action averaged over the action's dimensions
    :param critic_bc_weight: ReBRAC's ``beta_2``: the target's penalty of the squared distance (summed over the
        dimensions) between the next action and the data's
    :param actor_q: the critic in the actor's loss: ``"first"`` (TD3's ``Q_1``) or ``"min"`` (the smallest)
    :param policy_delay: update the actor and the targets once every ``policy_delay`` critic updates
    :param target_policy_noise: std ``sigma`` of the Gaussian noise added to the target's next action
    :param target_noise_clip: the target noise is clipped to ``[-c, c]``
    :param normalize_observations: normalise observations with the dataset's mean and std (the paper's); saved
        with the policy and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param clip_actions: clip dataset actions outside the action space's bounds into them, with a warning;
        ``False`` (default) refuses such a dataset
    :param finite_check_freq: check every ``finite_check_freq`` steps that the losses are finite (see
        :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: arguments of the policy (``net_arch``, ``n_critics``, ``critic_layer_norm``, ...)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": TD3BCPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "actor_bc_weight"
    _saved_state_dicts: ClassVar[tuple[str, ...]] = ("policy", "actor.optimizer", "critic.optimizer")
    _unsaved: ClassVar[tuple[str, ...]] = (
        *OfflineAlgorithm._unsaved, "actor", "actor_target", "critic", "critic_target",
    )  # fmt: skip
    policy: TD3BCPolicy
    actor: Actor
    actor_target: Actor
    critic: ContinuousCritic
    critic_target: ContinuousCritic

    def __init__(
        self,
        policy: str | type[TD3BCPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 3e-4,
        actor_learning_rate: OptionalRate = None,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        alpha: NonNegative = 2.5,
        actor_bc_weight: NonNegative = 1.0,
        critic_bc_weight: NonNegative = 0.0,
        actor_q: Annotated[str, OneOf(("first", "min"))] = "first",
        policy_delay: PositiveInt = 2,
        target_policy_noise: NonNegative = 0.2,
        target_noise_clip: NonNegative = 0.5,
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
        check_own_settings(TD3BC, locals())  # each against the range its annotation declares
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.actor_learning_rate = actor_learning_rate
        self.alpha = alpha
        self.actor_bc_weight = actor_bc_weight
        self.critic_bc_weight = critic_bc_weight
        self.actor_q = actor_q
        self.policy_delay = policy_delay
        self.target_policy_noise = target_policy_noise
        self.target_noise_clip = target_noise_clip
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        self.actor = self.policy.actor
        self.actor_target = self.policy.actor_target
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target
        self.actor_batch_norm_stats = get_parameters_by_name(self.actor, ["running_"])
        self.critic_batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.actor_batch_norm_stats_target = get_parameters_by_name(self.actor_target, ["running_"])
        self.critic_batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self.actor_lr_schedule = self._actor_schedule(self.actor.optimizer, self.actor_learning_rate)
        self._setup_finite_check((self.actor.optimizer, self.critic.optimizer))

    def _needs_next_actions(self) -> bool:
        return self.critic_bc_weight > 0

    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        actor_lr = self.actor_lr_schedule(self._current_progress_remaining)
        self._set_learning_rates([self.critic.optimizer], self.actor.optimizer, actor_lr)
        for _ in range(gradient_steps):
            self._accumulate(self._update(self._sample_batch(batch_size)))

    @th.no_grad()
    def _bellman_target(self, batch: OfflineSamples) -> tuple[th.Tensor, th.Tensor | None]:
        """``y = r + gamma (1 - done) (min_i Q'_i(s', a') - beta_2 ||a' - a'_data||^2)``, ``(B,)``, and the
        penalty's mean (``None`` where off), with TD3's smoothed next action ``a'``."""
        next_obs = batch.next_observations
        noise = (th.randn_like(batch.actions) * self.target_policy_noise).clamp(
            -self.target_noise_clip, self.target_noise_clip
        )
        next_actions = (self.actor_target(next_obs) + noise).clamp(-1.0, 1.0)
        next_q = th.cat(self.critic_target(next_obs, next_actions), dim=1).min(dim=1).values
        penalty = None
        if self.critic_bc_weight > 0:
            assert batch.next_actions is not None and batch.has_next_action is not None, "kept by the buffer"
            distance = (next_actions - batch.next_actions).pow(2).sum(-1) * batch.has_next_action.reshape(-1)
            next_q = next_q - self.critic_bc_weight * distance
            penalty = distance.mean()
        target = batch.rewards.reshape(-1) + self.gamma * (1.0 - batch.dones.reshape(-1)) * next_q
        return target, penalty

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of TD3+BC on ``batch``: the critics; every ``policy_delay`` steps the actor and the
        targets. Returns the step's losses and statistics (on the device: the base logs their means)."""
        obs, actions = batch.observations, batch.actions
        metrics: dict[str, th.Tensor] = {}

        # critics (TD3): sum_i E[(Q_i(s, a) - y)^2]
        target_q, penalty = self._bellman_target(batch)
        q_data = [q.squeeze(-1) for q in self.critic(obs, actions)]
        critic_loss = sum(F.mse_loss(q, target_q) for q in q_data)
        assert isinstance(critic_loss, th.Tensor)
        metrics.update({"train/critic_loss": critic_loss, "train/q_data": th.stack(q_data).detach().mean()})
        if penalty is not None:
            metrics["train/critic_bc_penalty"] = penalty
        self._check_finite(critic_loss=critic_loss)
        self._optimize(self.critic.optimizer, critic_loss)
        self._n_updates += 1

        if self._n_updates % self.policy_delay == 0:
            # actor (Eq. 3): -alpha E[Q(s, pi(s))] / E|Q(s, pi(s))| + w E[||pi(s) - a||^2] / dim(A)
            actions_pi = self.actor(obs)
            if self.actor_q == "first":
                q_pi = self.critic.q1_forward(obs, actions_pi).squeeze(-1)
            else:
                q_pi = th.cat(self.critic(obs, actions_pi), dim=1).min(dim=1).values
            q_scale = q_pi.abs().mean().detach()
            bc_loss = F.mse_loss(actions_pi, actions)
            actor_loss = -self.alpha * q_pi.mean() / q_scale + self.actor_bc_weight * bc_loss
            metrics.update({"train/actor_loss": actor_loss, "train/bc_loss": bc_loss, "train/q_scale": q_scale})
            self._check_finite(actor_loss=actor_loss)
            self._optimize(self.actor.optimizer, actor_loss, inputs=list(self.actor.parameters()))

            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
            polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
            polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)
        return metrics
