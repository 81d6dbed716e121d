"""The seed paper's boundary term as a component: a reference policy, a boundary-state generator and the actor's
entropy term at the generated states, on any backbone whose actor is a stochastic policy of state-dependent spread.

:class:`BoundaryTermMixin`, placed before a backbone algorithm in the bases (``BCQL(BoundaryTermMixin, CQL)``,
``BIQL(BoundaryTermMixin, IQL)``), declares the boundary settings, obtains and freezes the reference, fits the
generator at the start of the first ``learn()``, and gives the backbone's ``_actor_regularizer`` hook the term of
Eq. 6. What depends on the backbone's actor (its distribution's parameters and entropy, the reference it trains
first, the actors a given reference may have) is a small set of methods and class attributes the algorithm sets.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Annotated, Any, ClassVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_flattened_obs_dim
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import ConstantSchedule, configure_logger
from torch.nn import functional as F

from sb3_bcql.bcql.generators import (
    BOUNDARY_TERMS,
    BaseBoundaryGenerator,
    BoundaryStateGenerator,
    check_entropy_weight,
    gaussian_kl,
)
from sb3_bcql.bcql.reference import check_reference_spaces, check_reference_spec, given_policy, train_reference
from sb3_bcql.common.behaviour_cloning import train_bc
from sb3_bcql.common.buffers import OfflineReplayBuffer, OfflineSamples
from sb3_bcql.common.data import DatasetLike
from sb3_bcql.common.offline import OfflineAlgorithm
from sb3_bcql.common.policies import NormalizedObservationMixin, constructor_arguments
from sb3_bcql.common.rng import preserved_rng
from sb3_bcql.common.settings import (
    Integer,
    NonNegative,
    OneOf,
    OptionalNonNegative,
    Positive,
    PositiveInt,
    Real,
    Satisfies,
    check_own_settings,
)
from sb3_bcql.registry import algorithm_classes

if TYPE_CHECKING:  # the mixin's host, for the type checker: an offline algorithm that fine-tunes (CQL, IQL)
    from sb3_bcql.common.finetuning import FinetuningMixin as _Host
else:
    _Host = object


def check_kwargs(name: str, value: Any) -> None:
    """Refuse keyword arguments that are not a dict (or ``None``)."""
    if value is not None and not isinstance(value, dict):
        raise TypeError(f"`{name}` must be a dict of keyword arguments or None, got {type(value).__name__}.")


def check_generator_kwargs(name: str, value: Any) -> None:
    """Keyword arguments of the generator, with beta_G in its range where given."""
    check_kwargs(name, value)
    if value and "entropy_weight" in value:
        check_entropy_weight(f"{name}['entropy_weight'] (beta_G)", value["entropy_weight"])


def check_generator_class(name: str, value: Any) -> None:
    """Refuse a generator class that is not a :class:`~sb3_bcql.bcql.generators.BaseBoundaryGenerator`."""
    if not (isinstance(value, type) and issubclass(value, BaseBoundaryGenerator)):
        raise TypeError(f"`{name}` must subclass BaseBoundaryGenerator, got {value!r}.")


class BoundaryTermMixin(_Host):
    """The boundary term of the seed paper (Shen, Jiang, Tan, 2023, Algorithm 1) on a backbone algorithm.

    1. obtain a reference policy ``pi_pre`` (``reference_policy``);
    2. train the boundary-state generator ``G`` for ``generator_steps`` steps with Eq. 4 (a conditional GAN whose
       generator also raises ``pi_pre``'s entropy, weighted by ``beta_G``); then freeze it;
    3. train the backbone with the boundary term of Eq. 6 added to its actor's loss: ``-lambda * H[pi(.|s_hat)]``,
       ``s_hat = G(z, s)`` drawn afresh for each batch (``"sampled"``), or ``lambda * E[relu(H_ref(s_hat) + margin
       - H_pi(s_hat))]`` (``"matched"``): the policy as uncertain as the reference at the boundary states, and no
       more.

    Steps 1 and 2 run at the start of the first ``learn()`` and use their own RNG streams, so that
    ``boundary_weight=0`` reproduces the backbone with the same seed exactly. The entropies are those of the
    distribution the backbone's actor samples (:meth:`_entropy`).

    :param reference_policy: ``pi_pre``: ``None`` (default), the backbone algorithm trained first on the dataset
        for ``reference_steps`` steps with this model's settings (the paper's choice: ``"cql"`` for BCQL,
        ``"iql"`` for BIQL, which name it too); ``"bc"``, the empirical behaviour policy fitted by maximum
        likelihood for ``reference_steps`` steps; a trained model whose actor is of the backbone's kind, or a path
        to a saved one. Its spaces must be the dataset's
    :param reference_steps: training steps of a reference trained here
    :param reference_learning_rate: learning rate of the ``"bc"`` reference
    :param reference_kwargs: overrides for the backbone reference, which otherwise takes every setting of this
        model's backbone (each parameter of its constructor, the speed options included), the seed ``seed + 1``
        and this model's device. The reference logs to this model's logger under ``reference/``
        (``reference/train/critic_loss``, ...)
    :param boundary_weight: ``lambda`` of Eq. 6, the weight of the new policy's entropy at boundary states (paper
        default 1.0; 0 is the backbone alone, paper Table 3)
    :param finetune_boundary_weight: ``lambda`` during online fine-tuning (:meth:`finetune`); ``None`` (default)
        keeps ``boundary_weight``. The generator stays frozen while fine-tuning. The paper is about offline learning
        only and says nothing about fine-tuning
    :param boundary_entropy_estimator: the form of the boundary term of Eq. 6 (the generator's own estimator of
        Eq. 4 is ``generator_kwargs["entropy_estimator"]``, the reference's true entropy by default, whatever this
        is); ``None`` (default): the backbone's default, ``"sampled"`` for BCQL, ``"matched"`` for BIQL.
        ``"sampled"``: ``-lambda * H``, ``H = -mean_m log pi(a_m|s_hat)`` over reparameterised
        actions, the paper's term read literally; maximised without a target, it pulls a squashed policy's mean
        toward 0 and its entropy at the boundary states past the reference's. ``"matched"``: the hinge
        ``lambda * relu(H_ref(s_hat) + boundary_entropy_margin - H_pi(s_hat))`` on the exact entropies
        (:meth:`_entropy`), its gradient reaching the policy's mean and spread: the policy is made as uncertain as
        the frozen reference at the same boundary state, and no more. The estimators of a squashed actor (BCQL):
        ``"quadrature"``: ``-lambda * H`` with the squashed entropy by quadrature (no sampling noise); ``"spread"``,
        ``"squashed"``: the sampled and quadrature estimates with the mean tensor held fixed (SB3's actor shares
        its trunk between the mean and the log std, so the mean still moves); ``"gaussian"``: the pre-tanh
        entropy, unbounded, for comparison only (see :func:`~sb3_bcql.bcql.generators.policy_entropy`). A
        Gaussian actor (BIQL) takes ``"matched"``, ``"sampled"`` and ``"gaussian"`` (its closed-form entropy)
    :param boundary_entropy_samples: actions per boundary state of the sampled estimators
    :param boundary_entropy_margin: ``margin`` of the ``"matched"`` term, in nats (0: exactly the reference's
        entropy; ignored by the other forms)
    :param generator_class: the boundary-state generator (a
        :class:`~sb3_bcql.bcql.generators.BaseBoundaryGenerator`); ``GaussianNoiseGenerator`` is the "is the GAN
        needed?" ablation
    :param generator_kwargs: arguments of ``generator_class`` (for ``BoundaryStateGenerator``: ``entropy_weight``
        = ``beta_G`` of Eq. 4, ``net_arch``, ``learning_rate``, ``entropy_estimator``, ...)
    :param generator_steps: ``K``, training steps of the generator before the RL loop (paper: 5000)
    :param generator_batch_size: origin states per generator step
    """

    #: the backbone algorithm: the one a default reference is trained as
    _backbone: ClassVar[type[OfflineAlgorithm]]
    #: the registry's kind of the backbone's actor (:data:`~sb3_bcql.registry.ACTOR_KINDS`): a given reference
    #: must have one of this kind, since the two entropies are compared
    _actor_kind: ClassVar[str]
    #: the policy class of the ``"bc"`` reference (an actor of the backbone's kind, fitted by maximum likelihood)
    _bc_policy_class: ClassVar[type[BasePolicy]]
    #: the forms of the boundary term the backbone's actor takes
    _boundary_terms: ClassVar[tuple[str, ...]] = BOUNDARY_TERMS
    #: the form ``boundary_entropy_estimator=None`` takes (set by the figures of each backbone)
    _default_boundary_term: ClassVar[str] = "sampled"
    #: defaults of ``generator_kwargs`` for the generators that take them (the estimator of the reference's entropy)
    _generator_defaults: ClassVar[dict[str, Any]] = {}
    #: show progress bars while the reference and the generator are fitted (set by each fit)
    _fit_progress: bool = False
    generator: BaseBoundaryGenerator
    if TYPE_CHECKING:  # the backbone's actor (SB3's SAC actor or IQL's Gaussian): both give their parameters
        actor: Any

    def __init__(
        self,
        policy: Any,
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        reference_policy: str | BaseAlgorithm | None = None,
        reference_steps: PositiveInt = 100_000,
        reference_learning_rate: Positive = 1e-4,
        reference_kwargs: Annotated[dict[str, Any] | None, Satisfies(check_kwargs)] = None,
        boundary_weight: NonNegative = 1.0,
        finetune_boundary_weight: OptionalNonNegative = None,
        boundary_entropy_estimator: Annotated[str | None, OneOf((None, *BOUNDARY_TERMS))] = None,
        boundary_entropy_samples: PositiveInt = 1,
        boundary_entropy_margin: Real = 0.0,
        generator_class: Annotated[type[BaseBoundaryGenerator], Satisfies(check_generator_class)] = (
            BoundaryStateGenerator
        ),
        generator_kwargs: Annotated[dict[str, Any] | None, Satisfies(check_generator_kwargs)] = None,
        generator_steps: Annotated[int, Integer(low=0)] = 5000,
        generator_batch_size: PositiveInt = 256,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ):
        check_own_settings(BoundaryTermMixin, locals())  # each against the range its annotation declares
        if boundary_entropy_estimator is None:
            boundary_entropy_estimator = self._default_boundary_term
        if boundary_entropy_estimator not in self._boundary_terms:
            raise ValueError(
                f"`boundary_entropy_estimator={boundary_entropy_estimator!r}` is not a form the actor of "
                f"{type(self).__name__} takes; use one of {', '.join(map(repr, self._boundary_terms))}."
            )
        policy_kwargs = kwargs.get("policy_kwargs")
        if isinstance(policy_kwargs, dict):  # anything else is refused by the base, with its own message
            self._check_actor_settings(policy_kwargs)
        if reference_policy is None:
            reference_policy = self._backbone.__name__.lower()
        if _init_setup_model:
            check_reference_spec(reference_policy, self._reference_kinds(), self._actor_kind)
        self.reference_policy_spec = reference_policy
        self.reference_policy_name = (
            reference_policy if isinstance(reference_policy, str) else type(reference_policy).__name__
        )
        self.reference_steps = reference_steps
        self.reference_learning_rate = reference_learning_rate
        self.reference_kwargs = dict(reference_kwargs or {})
        self.boundary_weight = boundary_weight
        self.finetune_boundary_weight = finetune_boundary_weight
        self.boundary_entropy_estimator = boundary_entropy_estimator
        self.boundary_entropy_samples = boundary_entropy_samples
        self.boundary_entropy_margin = boundary_entropy_margin
        self.generator_class = generator_class
        self.generator_kwargs = dict(generator_kwargs or {})
        self.generator_steps = generator_steps
        self.generator_batch_size = generator_batch_size
        self.reference_network: BasePolicy | None = None
        #: the final entropy coefficient of a reference trained here or given (``None``: a reference without one)
        self.reference_ent_coef: float | None = None
        self._reference_arch: tuple[type[BasePolicy], dict[str, Any]] | None = None
        super().__init__(policy, env, dataset, _init_setup_model=_init_setup_model, **kwargs)
        if _init_setup_model and isinstance(reference_policy, BaseAlgorithm):
            self._set_reference(self._obtain_reference())  # a given model: check its spaces now

    @classmethod
    def _reference_kinds(cls) -> tuple[str, ...]:
        """The names ``reference_policy`` takes: the backbone's and ``"bc"``."""
        return (cls._backbone.__name__.lower(), "bc")

    # ------------------------------------------------------------------ what the backbone's actor decides
    @classmethod
    def _check_actor_settings(cls, policy_kwargs: dict[str, Any]) -> None:
        """Refuse, before any work, policy settings under which the actor's entropy could not vary by state."""

    def _boundary_actor_params(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """The trained actor's distribution parameters (mean, log std) at ``states``, with their gradient."""
        raise NotImplementedError

    def _entropy(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        """The exact entropy of the distribution the actor samples, at each row, ``(batch,)``."""
        raise NotImplementedError

    def _entropy_estimate(self, mean: th.Tensor, log_std: th.Tensor) -> th.Tensor:
        """The entropy by ``boundary_entropy_estimator`` (not ``"matched"``), at each row, ``(batch,)``."""
        raise NotImplementedError

    def _mean_action(self, mean: th.Tensor) -> th.Tensor:
        """The deterministic action (in ``[-1, 1]``) of the distribution parameter ``mean``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ the references trained here
    def _behaviour_cloning_reference(self, seed: int) -> BasePolicy:
        """The ``"bc"`` reference: a policy of ``_bc_policy_class`` with this model's architecture, its actor fitted to
        the data's actions by maximum likelihood (:func:`~sb3_bcql.common.behaviour_cloning.train_bc`), on this
        model's observation normalisation: the empirical behaviour policy, in the backbone's actor's family."""
        assert isinstance(self.replay_buffer, OfflineReplayBuffer)
        lr_schedule = ConstantSchedule(self.reference_learning_rate)
        policy: Any = self._bc_policy_class(
            self.observation_space, self.action_space, lr_schedule, **self.policy_kwargs
        )
        policy = policy.to(self.device)
        own: Any = self.policy  # a policy of this package: it normalises observations
        policy.obs_normalizer.load_state_dict(own.obs_normalizer.state_dict())
        steps, batch_size = self.reference_steps, self.batch_size
        return train_bc(policy, self.replay_buffer, steps, batch_size, seed, self.logger, self._fit_progress)

    def _train_backbone_reference(self, seed: int | None) -> tuple[BasePolicy, float | None]:
        """The default reference: the backbone trained first on the dataset with every backbone setting of this
        model (its policy class included), then ``reference_kwargs``; and its final entropy coefficient where it
        has one."""
        assert self.dataset is not None
        settings = self._backbone_reference_settings(seed)
        return train_reference(
            self._backbone, self.dataset, self.reference_steps, settings, self.logger, self._fit_progress
        )

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        super()._setup_model()
        obs_dim = get_flattened_obs_dim(self.observation_space)
        seed = None if self.seed is None else self.seed + 2
        accepted = inspect.signature(self.generator_class).parameters
        defaults = {key: value for key, value in self._generator_defaults.items() if key in accepted}
        kwargs = {"seed": seed, **defaults, **self.generator_kwargs}
        with preserved_rng():
            self.generator = self.generator_class(obs_dim, **kwargs).to(self.device)
            if self._reference_arch is not None:  # loading: rebuild the architecture, the weights follow
                policy_class, policy_kwargs = self._reference_arch
                reference = policy_class(
                    self.observation_space, self.action_space, ConstantSchedule(0.0), **policy_kwargs
                )
                self._set_reference(reference.to(self.device))

    def _set_reference(self, policy: BasePolicy) -> None:
        policy.set_training_mode(False)
        for parameter in policy.parameters():
            parameter.requires_grad_(False)
        self.reference_network = policy
        self._reference_arch = (type(policy), constructor_arguments(policy))

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        total_timesteps, callback = super()._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        if not bool(self.generator.fitted):
            self.fit_boundary_generator(progress=progress_bar or self.verbose >= 1)
        return total_timesteps, callback

    def fit_boundary_generator(self, progress: bool | None = None) -> dict[str, Any]:
        """Algorithm 1 before the loop: obtain ``pi_pre`` (if needed), then train ``G`` for ``K`` steps.

        Runs on its own RNG streams; called by the first ``learn()``, with progress bars of the reference's and the
        generator's training where ``learn(progress_bar=True)`` or ``verbose >= 1``.

        :param progress: show progress bars (default: where ``verbose >= 1``)
        """
        self._fit_progress = self.verbose >= 1 if progress is None else progress
        buffer = self.replay_buffer
        if not isinstance(buffer, OfflineReplayBuffer):
            raise RuntimeError("Fitting the boundary generator needs the dataset: attach one with set_dataset().")
        if not hasattr(self, "_logger"):  # called before any learn(): SB3's default logger
            self._logger = configure_logger(self.verbose, self.tensorboard_log, type(self).__name__)
        name = type(self).__name__
        with preserved_rng():
            # seeded here, so that the fit does not depend on what ran before it in the process
            th.manual_seed(
                np.random.SeedSequence(self.seed).generate_state(1)[0] if self.seed is not None else th.seed()
            )
            if self.reference_network is None:
                if self._fit_progress:
                    print(f"{name}: obtaining the reference policy ({self.reference_policy_name})")
                self._set_reference(self._obtain_reference())
            if self._fit_progress:
                print(f"{name}: training the boundary generator for {self.generator_steps} steps")
            stats = self.generator.fit(
                buffer.all_observations(),
                self._reference_distribution,
                self.generator_steps,
                batch_size=self.generator_batch_size,
                logger=self.logger,
                progress=self._fit_progress,
            )
        self.generator.requires_grad_(False)
        return stats

    # ------------------------------------------------------------------ the reference policy
    def _obtain_reference(self) -> BasePolicy:
        """``pi_pre`` from ``reference_policy`` (:meth:`_set_reference` freezes it)."""
        spec = self.reference_policy_spec
        kind = None if isinstance(spec, BaseAlgorithm) else str(spec)
        seed = None if self.seed is None else self.seed + 1
        policy: BasePolicy
        if kind == "bc":
            policy = self._behaviour_cloning_reference(0 if seed is None else seed)
        elif kind == self._backbone.__name__.lower():
            policy, self.reference_ent_coef = self._train_backbone_reference(seed)
        else:
            classes: list[type[BaseAlgorithm]] = [*algorithm_classes(actors=(self._actor_kind,))]
            if self._actor_kind == "squashed_gaussian":
                from stable_baselines3 import SAC

                classes.append(SAC)
            policy, self.reference_ent_coef = given_policy(spec, self.device, classes, self._actor_kind)
        check_reference_spaces(policy, self.observation_space, self.action_space)
        return policy

    def _backbone_reference_settings(self, seed: int | None) -> dict[str, Any]:
        """Every setting of this model's backbone (its constructor's parameters), the policy class, ``seed`` and the
        device, then ``reference_kwargs``: the keyword arguments of the default reference."""
        from sb3_bcql.bcql.reference import backbone_settings

        settings = {
            **backbone_settings(self, self._backbone), "policy": self.policy_class, "seed": seed, "device": self.device,
        }  # fmt: skip
        settings.update(self.reference_kwargs)
        return settings

    def _reference_distribution(self, states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """``pi_pre``'s distribution parameters (mean, log std) at states given as this model's policy sees them."""
        assert self.reference_network is not None
        normalizer = self.obs_normalizer
        raw = states * normalizer.std + normalizer.mean
        reference: Any = self.reference_network  # a policy with an actor of this kind (checked when obtained)
        inputs = reference.obs_normalizer(raw) if isinstance(reference, NormalizedObservationMixin) else raw
        mean, log_std, _ = reference.actor.get_action_dist_params(inputs)
        return mean, log_std

    # ------------------------------------------------------------------ the boundary term of Eq. 6
    def _actor_regularizer(self, batch: OfflineSamples) -> tuple[th.Tensor | None, dict[str, th.Tensor]]:
        """The boundary term of Eq. 6 at ``s_hat = G(z, s)`` for the batch's states: ``-lambda * H[pi(.|s_hat)]``, or
        ``lambda * relu(H_ref(s_hat) + margin - H_pi(s_hat))`` for ``"matched"``; and what to log."""
        if self._boundary_weight_now == 0:
            return None, {}
        boundary_states = self.generator.sample(batch.observations)
        mean, log_std = self._boundary_actor_params(boundary_states)
        if self.boundary_entropy_estimator == "matched":
            with th.no_grad():
                reference_entropy = self._entropy(*self._reference_distribution(boundary_states))
            entropy = self._entropy(mean, log_std)
            gap = F.relu(reference_entropy + self.boundary_entropy_margin - entropy)
            logged = {
                "train/boundary_entropy": entropy.mean(),
                "train/boundary_ref_entropy": reference_entropy.mean(),
                "train/boundary_entropy_gap": gap.mean(),
            }
            return self._boundary_weight_now * gap.mean(), logged
        estimate = self._entropy_estimate(mean, log_std).mean()
        return -self._boundary_weight_now * estimate, {"train/boundary_entropy": estimate}

    @property
    def _boundary_weight_now(self) -> float:
        """lambda of the phase: ``finetune_boundary_weight`` (when given) while fine-tuning, else
        ``boundary_weight``."""
        if self.phase == "finetune" and self.finetune_boundary_weight is not None:
            return float(self.finetune_boundary_weight)
        return float(self.boundary_weight)

    # ------------------------------------------------------------------ diagnostics (paper Sec. 5.3-5.4)
    @th.no_grad()
    def boundary_diagnostics(self, n_states: int = 2048, seed: int = 0) -> dict[str, float]:
        """What the generator does, on ``n_states`` data states and their boundary states.

        Entropies are those of the distributions the policies sample, exact (:meth:`_entropy`: the squashed
        distribution's by quadrature for a SAC-style actor, the Gaussian's closed form for IQL's), whatever the
        estimator of the training terms.

        :return: ``kl`` (Gaussian KL between generated and data states, paper Table 2),
            ``ref_entropy_generated`` / ``ref_entropy_data`` (``pi_pre``'s entropy, paper Fig. 5),
            ``policy_entropy_generated`` / ``policy_entropy_data`` (the new policy's),
            ``policy_entropy_gap_generated`` (the mean of ``relu(H_ref - H_pi)`` at the boundary states: 0 when the
            policy is at least as uncertain as the reference at every one), ``policy_entropy_excess_generated``
            (the mean of ``H_pi - H_ref`` there: above 0, the policy is less certain than the reference),
            ``entropy_weight`` (the beta_G the generator was fitted with, where it records one), ``mean_distance``
            (of the boundary states to their data states), ``policy_abs_action_data`` / ``policy_abs_action_generated``
            (the new policy's mean absolute deterministic action, scaled to [-1, 1]: an entropy term that pulls the
            mean toward 0 shrinks them), ``discriminator_accuracy`` when the generator has a
            discriminator, and ``ref_ent_coef``, the entropy coefficient of the reference at the end of its
            training, where the reference is a SAC-style model trained here or given (its uncertainty is partly
            SAC's entropy bonus: the larger, the more)
        """
        buffer = self.replay_buffer
        if not isinstance(buffer, OfflineReplayBuffer):
            raise RuntimeError("Diagnostics need the dataset: attach one with set_dataset().")
        if self.reference_network is None:
            raise RuntimeError("The reference policy is not there yet: call learn() or fit_boundary_generator().")
        with preserved_rng():
            th.manual_seed(seed)
            rows = buffer.obs_index[th.randint(buffer.size(), (n_states,), device=self.device)]
            data = buffer.observations[rows]
            generated = self.generator.sample(data)

            def entropy(params: tuple[th.Tensor, th.Tensor]) -> float:
                return float(self._entropy(*params).mean())

            def policy_params(states: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
                mean, log_std, _ = self.actor.get_action_dist_params(states)
                return mean, log_std

            on_generated, on_data = policy_params(generated), policy_params(data)
            reference_generated = self._entropy(*self._reference_distribution(generated))
            policy_generated = self._entropy(*on_generated)
            result = {
                "kl": gaussian_kl(generated, data),
                "ref_entropy_generated": entropy(self._reference_distribution(generated)),
                "ref_entropy_data": entropy(self._reference_distribution(data)),
                "policy_entropy_generated": entropy(on_generated),
                "policy_entropy_data": entropy(on_data),
                "policy_entropy_gap_generated": float((reference_generated - policy_generated).clamp(min=0).mean()),
                "policy_entropy_excess_generated": float((policy_generated - reference_generated).mean()),
                "mean_distance": float((generated - data).norm(dim=1).mean()),
                "policy_abs_action_data": float(self._mean_action(on_data[0]).abs().mean()),
                "policy_abs_action_generated": float(self._mean_action(on_generated[0]).abs().mean()),
            }
            if self.reference_ent_coef is not None:
                result["ref_ent_coef"] = self.reference_ent_coef
            chosen = getattr(self.generator, "chosen_entropy_weight", None)
            if chosen is not None:
                result["entropy_weight"] = float(chosen)
            # a generator with a critic of states
            discriminator: Any = getattr(self.generator, "discriminator_logits", None)
            if discriminator is not None:
                real = (discriminator(data) > 0).float().mean()
                fake = (discriminator(generated) < 0).float().mean()
                result["discriminator_accuracy"] = float(0.5 * (real + fake))
        return result
