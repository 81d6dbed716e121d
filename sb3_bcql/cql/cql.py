"""Conservative Q-Learning, CQL(H) with a SAC backbone (Kumar et al., 2020)."""

from __future__ import annotations

import functools
import math
import operator
from typing import Annotated, Any, ClassVar, NamedTuple, TypeVar

import torch as th
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import (
    GymEnv,
    Schedule,
)
from stable_baselines3.common.utils import (
    FloatSchedule,
    get_parameters_by_name,
    polyak_update,
    update_learning_rate,
)
from stable_baselines3.sac.policies import Actor
from torch.nn import functional as F

from sb3_bcql.accel import apply_speed_options, make_speed_options
from sb3_bcql.common.buffers import OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.finetuning import FinetuningMixin
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.settings import (
    Flag,
    NonNegative,
    OptionalNonNegative,
    OptionalRate,
    Positive,
    PositiveInt,
    Real,
    Satisfies,
    check_own_settings,
)
from sb3_bcql.cql.forwards import NetworkForwards
from sb3_bcql.cql.policies import CQLPolicy, sample_squashed_gaussian, stepped_parameters
from sb3_bcql.cql.settings import Unbounded, check_clip_order, check_entropy_coefficient, check_target_entropy

SelfCQL = TypeVar("SelfCQL", bound="CQL")


class ConservativeLoss(NamedTuple):
    """What :meth:`CQL._conservative_loss` computes from one evaluation of the critics."""

    #: the critics' values of the data actions, ``(n_critics, B)``
    q_data: th.Tensor
    #: the conservative term of the critics' loss (``None`` where alpha is 0 and the Lagrange version is off)
    loss: th.Tensor | None
    #: the Lagrange multiplier's loss (``None`` where the Lagrange version is off)
    multiplier_loss: th.Tensor | None
    #: what to log
    logged: dict[str, th.Tensor]


class CQL(FinetuningMixin, OfflineAlgorithm):
    """Conservative Q-Learning (CQL(H)), offline, on SB3's SAC actor and critics.

    Paper: https://arxiv.org/abs/2006.04779 (Eq. 2 and the CQL(H) variant, Eq. 4 / Appendix F).
    For each critic ``Q_i`` the critic loss is

    ``L_Q = sum_i E[(Q_i(s, a) - y)^2]
    + alpha * sum_i E_s[logsumexp_j Q_i(s, a_j) - Q_i(s, a_data)]``

    where the ``a_j`` are ``cql_n_actions`` uniform actions (minus their log-density ``log 0.5^A``),
    ``cql_n_actions`` actions of ``pi(.|s)`` and ``cql_n_actions`` of ``pi(.|s')``, all evaluated at
    ``s`` (minus their detached log-probabilities), and
    ``y = r + gamma * (1 - done) * min_i Q'_i(s', a')``, ``a' ~ pi(.|s')``. ``done`` is the
    termination flag only: a truncated step bootstraps from its true next observation.
    The Bellman term is the un-halved squared error summed over critics, as in CQL's reference
    code, CORL and d3rlpy, so published ``cql_alpha`` values carry over. The actor and the entropy
    coefficient are updated as in SAC.

    :param policy: the policy model to use (``"MlpPolicy"`` or a ``CQLPolicy`` subclass)
    :param env: the env to evaluate on / check the dataset against (Gym env, id, VecEnv), or ``None``
        to take the spaces from the dataset
    :param dataset: the offline dataset: a Minari id, a dataset folder or a ``MinariDataset``
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param learning_rate: learning rate of the critics (and of the Lagrange multiplier and the
        entropy coefficient); a constant or a schedule of the remaining progress
    :param actor_learning_rate: learning rate of the actor (CORL: 3e-5, d3rlpy: 1e-4);
        ``None`` uses ``learning_rate``
    :param batch_size: minibatch size of each gradient step
    :param tau: soft update coefficient of the target critics ("Polyak update", between 0 and 1)
    :param gamma: discount factor
    :param ent_coef: entropy regularisation coefficient of SAC (temperature). ``"auto"`` learns it
        against ``target_entropy`` (``"auto_0.1"`` starts it at 0.1); a float fixes it
    :param ent_coef_learning_rate: learning rate of the entropy coefficient when ``ent_coef`` is learned;
        ``None`` uses ``learning_rate`` (SB3's SAC). CORL's CQL and Cal-QL, and Cal-QL's reference code, use the
        actor's learning rate
    :param target_update_interval: update the target critics every ``target_update_interval`` steps
    :param target_entropy: target entropy when learning ``ent_coef`` (``"auto"``: ``-dim(A)``)
    :param cql_alpha: weight ``alpha`` of the conservative term (Eq. 2). With ``cql_lagrange=True`` it
        multiplies the tuned multiplier (CORL's convention). CQL paper / d3rlpy: 5, CORL: 10
    :param cql_n_actions: number ``N`` of actions of each kind (uniform, ``pi(.|s)``, ``pi(.|s')``)
        in the logsumexp
    :param cql_temperature: temperature ``T`` of the logsumexp, ``T * logsumexp(Q / T)``
    :param cql_lagrange: tune the conservative weight by dual gradient descent so that the action
        gap ``E[logsumexp Q - Q(s, a_data)]`` approaches ``cql_target_action_gap`` (CQL paper, Eq. 30)
    :param cql_target_action_gap: the action gap ``tau`` targeted by the Lagrange version
    :param cql_clip_diff_min: lower clip of each state's gap ``T * logsumexp_j Q_i(s, a_j) / T - Q_i(s, a_data)``
        before its mean (CORL's ``cql_clip_diff_min``; its fine-tuning configs use -200); ``-inf``: no clip
    :param cql_clip_diff_max: upper clip of that gap; ``inf``: no clip
    :param cql_max_target_backup: target ``max_j min_i Q'_i(s', a'_j)`` over ``cql_n_actions`` sampled
        next actions instead of a single sample (the "max-backup" of the CQL code)
    :param finetune_cql_alpha: ``alpha`` during online fine-tuning (:meth:`finetune`); ``None`` (default) keeps
        ``cql_alpha``. Offline training always uses ``cql_alpha``
    :param backup_entropy: subtract ``ent_coef * log pi(a'|s')`` in the target (SAC's soft backup;
        off in CORL and the CQL code for MuJoCo)
    :param normalize_observations: normalise observations with the dataset's mean and std;
        saved with the policy and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param clip_actions: clip dataset actions outside the action space's bounds into them, with a warning;
        ``False`` (default) refuses such a dataset (:func:`~sb3_bcql.common.data.check_action_bounds`)
    :param finite_check_freq: check every ``finite_check_freq`` steps that the losses are finite, stopping
        before a NaN reaches the weights (``0``: never; ``None``: every step on CPU, every 1000 on other devices;
        see :class:`~sb3_bcql.common.offline.OfflineAlgorithm`)
    :param policy_kwargs: additional arguments passed to the policy on creation
        (``net_arch``, ``n_critics``, ``activation_fn``, ``optimizer_class``, ``optimizer_kwargs``, ...).
        Adam, the default, runs fused (``fused=True``) unless ``optimizer_kwargs`` say otherwise
        (:class:`~sb3_bcql.cql.policies.CQLPolicy`)
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators
    :param device: device (cpu, cuda, ...) on which the code should be run
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    :param use_bf16: run the network forwards under bf16 autocast (fast only on CPUs with AMX, and on GPUs).
        This and the next three are the speed options (:class:`~sb3_bcql.accel.SpeedOptions`, where each is
        described): how the networks are run, none changing the results beyond float rounding
    :param compile: ``torch.compile`` the actor's and the critics' forwards
    :param compile_mode: ``torch.compile``'s ``mode`` with ``compile=True`` (``None``: PyTorch's default)
    :param critic_block_rows: evaluate the critics on the sampled actions in blocks of about this many rows
        (``None``: cache-sized blocks on CPU, SB3's forward elsewhere; ``0``: always SB3's forward)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": CQLPolicy}
    _file_marker: ClassVar[str | tuple[str, ...] | None] = "cql_alpha"
    # saved: the optimisers' states, and the learned (or fixed) temperature and multiplier (see SavingMixin)
    _saved_state_dicts: ClassVar[tuple[str, ...]] = (
        "policy", "actor.optimizer", "critic.optimizer", "ent_coef_optimizer", "cql_alpha_optimizer",
    )  # fmt: skip
    _saved_tensors: ClassVar[tuple[str, ...]] = ("log_ent_coef", "ent_coef_tensor", "log_cql_alpha")
    _unsaved: ClassVar[tuple[str, ...]] = (
        *OfflineAlgorithm._unsaved, "actor", "critic", "critic_target", "_cql_alpha_tensor", "forwards",
    )  # fmt: skip
    policy: CQLPolicy
    actor: Actor
    critic: ContinuousCritic
    critic_target: ContinuousCritic

    def __init__(
        self,
        policy: str | type[CQLPolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        learning_rate: float | Schedule = 3e-4,
        actor_learning_rate: OptionalRate = 1e-4,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        ent_coef: Annotated[str | float, Satisfies(check_entropy_coefficient)] = "auto",
        ent_coef_learning_rate: OptionalRate = None,
        target_update_interval: PositiveInt = 1,
        target_entropy: Annotated[str | float, Satisfies(check_target_entropy)] = "auto",
        cql_alpha: NonNegative = 5.0,
        cql_n_actions: PositiveInt = 10,
        cql_temperature: Positive = 1.0,
        cql_lagrange: Flag = False,
        cql_target_action_gap: Real = 5.0,
        cql_clip_diff_min: Unbounded = -math.inf,
        cql_clip_diff_max: Unbounded = math.inf,
        cql_max_target_backup: Flag = False,
        finetune_cql_alpha: OptionalNonNegative = None,
        backup_entropy: Flag = False,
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
        use_bf16: bool = False,
        compile: bool = False,
        compile_mode: str | None = None,
        critic_block_rows: int | None = None,
    ):
        check_own_settings(CQL, locals())  # each against the range its annotation declares
        check_clip_order(cql_clip_diff_min, cql_clip_diff_max)
        # how the networks run (sb3_bcql.accel), refused before any work where wrong
        self.speed_options = make_speed_options(
            use_bf16=use_bf16, compile=compile, compile_mode=compile_mode, critic_block_rows=critic_block_rows
        )
        super().__init__(policy, env, dataset, **self.base_arguments(locals()))
        self.actor_learning_rate = actor_learning_rate
        self.ent_coef = ent_coef
        self.ent_coef_learning_rate = ent_coef_learning_rate
        self.target_update_interval = target_update_interval
        self.target_entropy = target_entropy
        self.cql_alpha = cql_alpha
        self.cql_n_actions = cql_n_actions
        self.cql_temperature = cql_temperature
        self.cql_lagrange = cql_lagrange
        self.cql_target_action_gap = cql_target_action_gap
        self.cql_clip_diff_min = cql_clip_diff_min
        self.cql_clip_diff_max = cql_clip_diff_max
        self.cql_max_target_backup = cql_max_target_backup
        self.finetune_cql_alpha = finetune_cql_alpha
        self.backup_entropy = backup_entropy
        self.log_ent_coef: th.Tensor | None = None
        self.ent_coef_optimizer: th.optim.Adam | None = None
        self.log_cql_alpha: th.Tensor | None = None
        self.cql_alpha_optimizer: th.optim.Adam | None = None
        if _init_setup_model:
            self._setup_model()

    # the speed options, read from the one SpeedOptions they are kept in
    use_bf16 = property(lambda self: self.speed_options.use_bf16)
    compile = property(lambda self: self.speed_options.compile)
    compile_mode = property(lambda self: self.speed_options.compile_mode)
    critic_block_rows = property(lambda self: self.speed_options.critic_block_rows)

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        super()._setup_model()
        self._create_aliases()
        self.batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self.actor_lr_schedule = self._actor_schedule(self.actor.optimizer, self.actor_learning_rate)
        self.ent_coef_lr_schedule = FloatSchedule(
            self.learning_rate if self.ent_coef_learning_rate is None else self.ent_coef_learning_rate
        )

        if self.target_entropy == "auto":
            self.target_entropy = -float(get_action_dim(self.action_space))
        else:
            self.target_entropy = float(self.target_entropy)

        if isinstance(self.ent_coef, str) and self.ent_coef.startswith("auto"):
            init_value = float(self.ent_coef.split("_")[1]) if "_" in self.ent_coef else 1.0  # checked in __init__
            self.log_ent_coef = th.log(th.ones(1, device=self.device) * init_value).requires_grad_(True)
            self.ent_coef_optimizer = th.optim.Adam([self.log_ent_coef], lr=self.ent_coef_lr_schedule(1), fused=True)
        else:
            self.ent_coef_tensor = th.tensor(float(self.ent_coef), device=self.device)

        self._cql_alpha_tensor = th.tensor(self._alpha_now, device=self.device)  # refilled by _set_phase
        if self.cql_lagrange:
            self.log_cql_alpha = th.zeros(1, device=self.device, requires_grad=True)
            self.cql_alpha_optimizer = th.optim.Adam([self.log_cql_alpha], lr=self.lr_schedule(1), fused=True)

        self.forwards = apply_speed_options(NetworkForwards(self.policy, self.device), self.speed_options)
        optimizers = (self.actor.optimizer, self.critic.optimizer, self.ent_coef_optimizer, self.cql_alpha_optimizer)
        self._setup_finite_check(optimizers)

    def _create_aliases(self) -> None:
        self.actor = self.policy.actor
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    # ------------------------------------------------------------------ the update
    def train(self, gradient_steps: int, batch_size: int = 256) -> None:
        self.policy.set_training_mode(True)
        progress = self._current_progress_remaining
        self._set_learning_rates([self.critic.optimizer], self.actor.optimizer, self.actor_lr_schedule(progress))
        if self.ent_coef_optimizer is not None:
            update_learning_rate(self.ent_coef_optimizer, self.ent_coef_lr_schedule(progress))
        for _ in range(gradient_steps):
            self._accumulate(self._update(self._sample_batch(batch_size)))

    def _update(self, batch: OfflineSamples) -> dict[str, th.Tensor]:
        """One gradient step of CQL on ``batch``: SAC's update with the conservative term in the critics' loss.
        Returns the step's losses and statistics (on the device: the base logs their means)."""
        obs, actions, next_obs = batch.observations, batch.actions, batch.next_observations
        n_obs = obs.shape[0]
        self.forwards.begin_step()

        # the actor at s and s' (one forward); a ~ pi(.|s) with gradient for the actor loss
        mean, log_std = self.forwards.actor_params(th.cat([obs, next_obs]))
        # SB3 types action_dist as any of its distributions; SAC's is the squashed Gaussian
        actions_pi, log_prob = self.actor.action_dist.log_prob_from_params(mean[:n_obs], log_std[:n_obs])  # type: ignore[call-arg]  # not gSDE's
        log_prob = log_prob.reshape(-1, 1)

        # entropy coefficient (SAC): L(alpha_ent) = -log(alpha_ent) * E[log pi(a|s) + H_target]
        ent_coef, ent_coef_loss, logged = self._entropy_coefficient(log_prob)

        # Bellman target: y = r + gamma * (1 - done) * min_i Q'_i(s', a'), a' ~ pi(.|s')
        target_q = self._bellman_target(batch, mean[n_obs:].detach(), log_std[n_obs:].detach(), ent_coef)

        # critics (Eq. 2): sum_i E[(Q_i(s, a) - y)^2] + conservative term (see _conservative_loss)
        conservative = self._conservative_loss(obs, actions, mean.detach(), log_std.detach(), batch)
        q_data, conservative_loss, cql_alpha_loss = conservative.q_data, conservative.loss, conservative.multiplier_loss
        bellman_loss = functools.reduce(operator.add, [F.mse_loss(q_i, target_q) for q_i in q_data])  # un-halved
        critic_loss = bellman_loss if conservative_loss is None else bellman_loss + conservative_loss
        logged |= conservative.logged
        logged |= {"train/bellman_loss": bellman_loss, "train/q_data": q_data.mean(), "train/critic_loss": critic_loss}

        # every loss of this stage checked before any optimiser steps (one host sync)
        self._check_finite(
            **self._present(ent_coef_loss=ent_coef_loss, cql_alpha_loss=cql_alpha_loss, critic_loss=critic_loss)
        )
        self._optimize(self.ent_coef_optimizer, ent_coef_loss)
        self._optimize(self.cql_alpha_optimizer, cql_alpha_loss)
        self._optimize(self.critic.optimizer, critic_loss)

        # actor (SAC, Eq. 6 without the boundary term): E[alpha_ent * log pi(a|s) - min_i Q_i(s, a)]
        min_q_pi = self.forwards.q_values(obs, actions_pi).min(dim=0).values.unsqueeze(1)
        actor_loss = (ent_coef * log_prob - min_q_pi).mean()
        extra, extra_logged = self._actor_regularizer(batch)  # BCQL's boundary entropy
        if extra is not None:
            actor_loss = actor_loss + extra
        logged |= extra_logged
        logged |= {"train/actor_loss": actor_loss, "train/entropy": -log_prob.mean()}
        self._check_finite(actor_loss=actor_loss)
        # into the actor's parameters only: the critics' gradients of this loss would go unused
        self._optimize(self.actor.optimizer, actor_loss, inputs=stepped_parameters(self.actor.optimizer))

        self._n_updates += 1
        if self._n_updates % self.target_update_interval == 0:
            polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
        return logged

    def _entropy_coefficient(self, log_prob: th.Tensor) -> tuple[th.Tensor, th.Tensor | None, dict[str, th.Tensor]]:
        """SAC's entropy coefficient of this step (detached), its loss (``None`` when it is fixed) and what to log."""
        if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
            ent_coef = th.exp(self.log_ent_coef.detach())
            loss = -(self.log_ent_coef * (log_prob + float(self.target_entropy)).detach()).mean()
            return ent_coef, loss, {"train/ent_coef_loss": loss, "train/ent_coef": ent_coef}
        return self.ent_coef_tensor, None, {"train/ent_coef": self.ent_coef_tensor}

    @th.no_grad()
    def _bellman_target(
        self, batch: OfflineSamples, next_mean: th.Tensor, next_log_std: th.Tensor, ent_coef: th.Tensor
    ) -> th.Tensor:
        """``y = r + gamma * (1 - done) * min_i Q'_i(s', a')`` with ``a' ~ pi(.|s')``, shape ``(B,)``; with
        ``cql_max_target_backup`` the max over ``N`` sampled ``a'_j`` of ``min_i Q'_i(s', a'_j)``; with
        ``backup_entropy`` SAC's ``- ent_coef * log pi(a'|s')``."""
        next_obs = batch.next_observations
        # SB3 types action_dist as any of its distributions; SAC's is the squashed Gaussian
        next_actions, next_log_prob = self.actor.action_dist.log_prob_from_params(next_mean, next_log_std)  # type: ignore[call-arg]  # not gSDE's
        if self.cql_max_target_backup:
            many, many_log_prob = sample_squashed_gaussian(next_mean, next_log_std, self.cql_n_actions)
            q_next, best = self.forwards.q_values_many(next_obs, many, target=True).min(dim=0).values.max(dim=0)
            next_log_prob = many_log_prob.gather(0, best.unsqueeze(0)).squeeze(0)
        else:
            q_next = self.forwards.q_values(next_obs, next_actions, target=True).min(dim=0).values
        if self.backup_entropy:
            q_next = q_next - ent_coef * next_log_prob.reshape(-1)
        return batch.rewards.reshape(-1) + (1 - batch.dones.reshape(-1)) * self.gamma * q_next

    def _conservative_loss(
        self,
        obs: th.Tensor,
        actions: th.Tensor,
        mean: th.Tensor,
        log_std: th.Tensor,
        batch: OfflineSamples,
    ) -> ConservativeLoss:
        """The critics' values of the data actions ``(n_critics, B)``, CQL(H)'s conservative loss and the
        Lagrange multiplier's loss (``None`` where off), from one evaluation of the critics, and what to log:

        ``alpha * sum_i E_s[T * logsumexp_j (Q_i(s, a_j) / T) - Q_i(s, a_data)]`` over the ``3N`` sampled actions
        (density-corrected; the policy actions' values by :meth:`_policy_values`), each state's gap clipped to
        ``[cql_clip_diff_min, cql_clip_diff_max]``; with ``cql_lagrange``, ``alpha * alpha' * (gap - tau)`` and
        dual ascent on ``alpha'``, which grows while the gap exceeds ``tau``."""
        if not (self._alpha_now > 0 or self.cql_lagrange):
            return ConservativeLoss(self.forwards.q_values(obs, actions), None, None, {})
        q_data, q_sampled, logged = self._q_data_and_sampled(obs, actions, mean, log_std, batch)
        logsumexp_q = self.cql_temperature * th.logsumexp(q_sampled / self.cql_temperature, dim=1)
        gap = logsumexp_q - q_data
        if self._clips_gap:
            gap = gap.clamp(self.cql_clip_diff_min, self.cql_clip_diff_max)  # CORL's cql_clip_diff_min/max
        action_gap = gap.mean(dim=1)  # (n_critics,)
        multiplier_loss = None
        if self.cql_lagrange:
            assert self.log_cql_alpha is not None
            multiplier = self.log_cql_alpha.exp().clamp(0.0, 1e6)
            multiplier_loss = -(multiplier * (action_gap.detach() - self.cql_target_action_gap)).mean()
            alpha = self._alpha_now * multiplier.detach()
            loss = (alpha * (action_gap - self.cql_target_action_gap)).sum()
            logged["train/cql_alpha_loss"] = multiplier_loss
        else:
            alpha = self._cql_alpha_tensor
            loss = alpha * action_gap.sum()
        logged |= {
            "train/cql_loss": loss,
            "train/cql_alpha": alpha.reshape(()),
            "train/cql_action_gap": action_gap.mean(),
            "train/q_sampled_logsumexp": logsumexp_q.mean(),
        }
        return ConservativeLoss(q_data, loss, multiplier_loss, logged)

    def _q_data_and_sampled(
        self,
        obs: th.Tensor,
        actions: th.Tensor,
        mean: th.Tensor,
        log_std: th.Tensor,
        batch: OfflineSamples | None = None,
    ) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        """Q on the data actions ``(n_critics, B)`` and the density-corrected Q of the 3N sampled
        actions ``(n_critics, 3N, B)``: uniform, ``pi(.|s)`` and ``pi(.|s')``, all at ``s``, the policy actions'
        values as :meth:`_policy_values` gives them (for ``batch``; unchanged without one), and what to log.
        """
        n_obs, n = obs.shape[0], self.cql_n_actions
        action_dim = actions.shape[-1]
        uniform = th.empty((n, n_obs, action_dim), device=obs.device).uniform_(-1.0, 1.0)
        policy_actions, policy_log_prob = sample_squashed_gaussian(mean, log_std, n)  # (N, 2B, A): s then s'
        policy_actions = policy_actions.reshape(n, 2, n_obs, action_dim).transpose(0, 1).reshape(2 * n, n_obs, -1)
        policy_log_prob = policy_log_prob.reshape(n, 2, n_obs).transpose(0, 1).reshape(2 * n, n_obs)
        all_actions = th.cat([actions.unsqueeze(0), uniform, policy_actions])  # (1 + 3N, B, A)
        q = self.forwards.q_values_many(obs, all_actions)
        q_policy = q[:, n + 1 :]
        logged: dict[str, th.Tensor] = {}
        if batch is not None:
            q_policy, logged = self._policy_values(q_policy, batch)
        uniform_log_density = action_dim * math.log(0.5)
        q_sampled = th.cat(
            [
                q[:, 1 : n + 1] - uniform_log_density,
                q_policy - policy_log_prob.detach(),
            ],
            dim=1,
        )
        return q[:, 0], q_sampled, logged

    @property
    def _clips_gap(self) -> bool:
        return math.isfinite(self.cql_clip_diff_min) or math.isfinite(self.cql_clip_diff_max)

    @property
    def _alpha_now(self) -> float:
        """The alpha of the phase: ``finetune_cql_alpha`` (when given) while fine-tuning, else ``cql_alpha``."""
        if self.phase == "finetune" and self.finetune_cql_alpha is not None:
            return float(self.finetune_cql_alpha)
        return float(self.cql_alpha)

    def _set_phase(self, phase: str) -> None:
        """The conservative weight's tensor follows the phase's alpha."""
        super()._set_phase(phase)
        self._cql_alpha_tensor.fill_(self._alpha_now)

    def _policy_values(self, q_policy: th.Tensor, batch: OfflineSamples) -> tuple[th.Tensor, dict[str, th.Tensor]]:
        """The critics' values of the ``2N`` policy actions ``(n_critics, 2N, B)`` (``pi(.|s)``'s, then
        ``pi(.|s')``'s, at ``s``) as the conservative term pushes them down, before the density correction, and what
        to log: as they are in CQL (Cal-QL bounds them below, :class:`~sb3_bcql.calql.calql.CalQL`)."""
        return q_policy, {}

    def _actor_regularizer(self, batch: OfflineSamples) -> tuple[th.Tensor | None, dict[str, th.Tensor]]:
        """Extra term of the actor loss (none in CQL; BCQL adds the boundary entropy here), and what to log."""
        return None, {}
