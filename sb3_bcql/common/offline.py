"""SB3's off-policy loop without env steps: the base class of the offline algorithms."""

from __future__ import annotations

import functools
import inspect
import time
from collections import deque
from collections.abc import Iterable
from typing import Annotated, Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from minari import MinariDataset
from stable_baselines3.common.callbacks import (
    BaseCallback,
    CallbackList,
    ConvertCallback,
    ProgressBarCallback,
)
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    Schedule,
)
from stable_baselines3.common.utils import FloatSchedule, configure_logger, update_learning_rate

from sb3_bcql.common.buffers import OfflineReplayBuffer, OfflineSamples
from sb3_bcql.common.data import (
    DatasetError,
    DatasetLike,
    TransitionArrays,
    check_action_bounds,
    check_discrete_actions,
    check_spaces,
    dataset_env_id,
    dataset_env_spec,
    load_transitions,
    make_dataset_env,
    resolve_dataset,
)
from sb3_bcql.common.finite_checks import FiniteChecks
from sb3_bcql.common.policies import NormalizedObservationMixin, ObservationNormalizer
from sb3_bcql.common.reference_scores import reference_scores_and_source
from sb3_bcql.common.saving import SavingMixin
from sb3_bcql.common.settings import Flag, Integer, Number, Rate, Satisfies, check_own_settings
from sb3_bcql.common.validation import (
    MAX_BATCH_SIZE,
    MAX_REWARD_SCALE,
    MAX_SCALED_REWARD,
    check_flag,
    check_integer,
    check_policy_kwargs_argument,
)

SelfOfflineAlgorithm = TypeVar("SelfOfflineAlgorithm", bound="OfflineAlgorithm")

#: added to the per-dimension std of the observations when normalising (as CORL does)
OBS_STD_EPS = 1e-3


@functools.cache
def _base_keywords() -> tuple[str, ...]:
    """The keyword-only parameters of :class:`OfflineAlgorithm`'s constructor (read once)."""
    parameters = inspect.signature(OfflineAlgorithm.__init__).parameters
    return tuple(name for name, p in parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY)


class OfflineProgressBarCallback(ProgressBarCallback):
    """SB3's progress bar, labelled with what it counts: gradient steps offline (one per call: there is no
    training env to count envs of), env steps while fine-tuning (``num_envs`` per call, as SB3's)."""

    def __init__(self, env_steps: bool = False):
        super().__init__()
        self.env_steps = env_steps

    def _on_training_start(self) -> None:
        super()._on_training_start()
        self.pbar.set_description("env steps" if self.env_steps else "gradient steps")

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs if self.env_steps else 1)
        return True


class SpacesOnlyEnv(gym.Env):
    """Stands in for the env of a dataset that records none: it has the spaces, and cannot be stepped."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        raise RuntimeError("The dataset records no env: pass `env=` to the model to evaluate it.")

    def step(self, action):
        raise RuntimeError("The dataset records no env: pass `env=` to the model to evaluate it.")


class OfflineAlgorithm(SavingMixin, OffPolicyAlgorithm):
    """Base of the offline algorithms: ``learn()`` runs gradient steps on a fixed dataset.

    One timestep is one gradient step, so ``learn(total_timesteps)``, ``EvalCallback.eval_freq``,
    ``CheckpointCallback.save_freq`` and the progress bar all count gradient steps. Callbacks
    are called after each gradient step. The dataset is read once into an
    :class:`~sb3_bcql.common.buffers.OfflineReplayBuffer`; it is never saved with the model
    (its id is), and a loaded model predicts without it.

    :param policy: the policy model to use
    :param env: the env (Gym env, env id, VecEnv) used for evaluation and to check the
        dataset's spaces; ``None`` takes the spaces from the dataset
    :param dataset: a Minari dataset id (looked up under ``MINARI_DATASETS_PATH``), a path to a
        dataset folder, or a ``MinariDataset``. May be ``None`` only when the model is loaded.
    :param download: fetch a dataset id that is not on disk from the Minari hub (needs a network)
    :param normalize_observations: normalise observations with the dataset's per-dimension mean
        and std (+1e-3); the statistics are saved with the policy and applied in ``predict()``
    :param reward_scale: rewards are trained on as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param clip_actions: clip dataset actions that lie outside the action space's bounds into them,
        with a warning that counts them. ``False`` (default): such a dataset is refused, with the count,
        the largest value and the bounds (training on clipped actions trains on pairs that are not the data)
    :param learning_rate: learning rate (a constant or a schedule of the remaining progress)
    :param batch_size: minibatch size of each gradient step
    :param tau: soft update coefficient of the target networks
    :param gamma: discount factor
    :param finite_check_freq: check every ``finite_check_freq`` gradient steps that the losses are
        finite, and stop with :class:`~sb3_bcql.common.finite_checks.NonFiniteLossError` before the optimiser
        step if not (one host sync per check: free on a CPU, a wait for the device on a GPU). In between, when the
        optimisers are fused Adam (the default), the steps are guarded on the device without a sync:
        from the first non-finite loss on every update is skipped, so NaN never reaches the weights,
        and the next check (or log dump, or the end of ``learn()``) raises, naming that step. With
        other optimisers only the checked steps are guarded. ``0`` disables checks and guards.
        ``None`` (default): every step on CPU, and on other devices every ``DEVICE_CHECK_FREQ`` (1000,
        ``learn()``'s default log interval) steps when the optimisers are guarded, else every step
    :param policy_kwargs: additional arguments passed to the policy on creation
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param verbose: 0 no output, 1 info messages, 2 debug messages
    :param seed: seed of the pseudo random generators (networks, sampled actions, batches)
    :param device: device on which the code should run (``"auto"``: CUDA if available)
    :param _init_setup_model: whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {}
    #: a saved attribute that only this algorithm's files (and its subclasses') hold, or a tuple of attributes that
    #: only they hold all of: how ``load()`` tells the algorithm of a file (SB3's zips do not record it) and
    #: refuses another one's with a clear error
    _file_marker: ClassVar[str | tuple[str, ...] | None] = None
    #: RNG states saved with the model, so that a loaded model continues a run exactly
    _rng_variables: ClassVar[tuple[str, ...]] = ("rng_state", "sampler_rng_state")
    #: the kinds of action space the algorithm takes (SB3's ``supported_action_spaces``): Box, or Discrete for the
    #: algorithms of :class:`~sb3_bcql.common.discrete.DiscreteOfflineAlgorithm` (FQE takes both)
    action_space_kinds: ClassVar[tuple[type[spaces.Space], ...]] = (spaces.Box,)
    # narrower than SB3's declarations: the offline algorithms take Box observations and hold the dataset's buffer
    observation_space: spaces.Box
    action_space: spaces.Box
    replay_buffer: OfflineReplayBuffer | None  # type: ignore[assignment]  # SB3: ReplayBuffer, ours subclasses it

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: Flag = False,
        normalize_observations: Flag = False,
        reward_scale: Annotated[float, Number(low=-MAX_REWARD_SCALE, high=MAX_REWARD_SCALE)] = 1.0,
        reward_bias: Annotated[float, Number(low=-MAX_SCALED_REWARD, high=MAX_SCALED_REWARD)] = 0.0,
        clip_actions: Flag = False,
        learning_rate: Annotated[float | Schedule, Rate()] = 3e-4,
        batch_size: Annotated[int, Integer(high=MAX_BATCH_SIZE)] = 256,
        tau: Annotated[float, Number(low=0.0, high=1.0, low_open=True)] = 0.005,
        gamma: Annotated[float, Number(low=0.0, high=1.0)] = 0.99,
        finite_check_freq: Annotated[int | None, Integer(low=0, allow_none=True)] = None,
        policy_kwargs: Annotated[dict[str, Any] | None, Satisfies(check_policy_kwargs_argument)] = None,
        tensorboard_log: str | None = None,
        verbose: Annotated[int, Integer(low=0)] = 0,
        seed: Annotated[int | None, Integer(low=0, allow_none=True)] = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if _init_setup_model and dataset is None:
            raise DatasetError(
                f"{type(self).__name__} learns offline and needs `dataset=` (a Minari dataset id, a dataset "
                "folder or a MinariDataset). Only `load()` builds a model without one."
            )
        check_own_settings(OfflineAlgorithm, locals())  # each against the range its annotation declares
        if dataset is not None:
            dataset = resolve_dataset(dataset, download=download)
            self._check_action_kind(dataset)
        self.dataset: MinariDataset | None = None
        self.dataset_id: str | None = None
        self.eval_env_id: str | None = None
        self.ref_scores: tuple[float, float] | None = None
        self.ref_scores_source: str | None = None
        if dataset is not None:
            self._adopt_dataset(resolve_dataset(dataset, download=download))
        self.download = download
        self.normalize_observations = normalize_observations
        self.reward_scale = reward_scale
        self.reward_bias = reward_bias
        self.clip_actions = clip_actions
        self.finite_check_freq = finite_check_freq
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]  # SB3 types it as required; None (no env) works, as in SB3's load
            learning_rate,
            buffer_size=0 if self.dataset is None else self.dataset.total_steps,
            learning_starts=0,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=1,
            gradient_steps=1,
            policy_kwargs=policy_kwargs,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=self.action_space_kinds,
        )
        if self.dataset is not None:
            if self.env is None:
                self.observation_space = self.dataset.observation_space
                self.action_space = self.dataset.action_space
            check_spaces(self.dataset, self.observation_space, self.action_space)
        self._metric_sums: dict[str, th.Tensor] = {}
        self._metric_counts: dict[str, int] = {}

    # ------------------------------------------------------------------ model and data
    def _setup_model(self) -> None:
        """Build the policy and, when a dataset is attached, the buffer (no SB3 replay buffer)."""
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space,
            self.action_space,
            self.lr_schedule,
            **self.policy_kwargs,
        )
        self.policy = self.policy.to(self.device)
        self._convert_train_freq()
        self._metric_sums, self._metric_counts = {}, {}
        #: the finite checks of the losses (set up by subclasses with _setup_finite_check, for their optimisers)
        self.finite_checks = FiniteChecks(self.finite_check_freq, type(self).__name__)
        self.rng_state = th.get_rng_state()
        self.sampler_rng_state = th.zeros(0, dtype=th.uint8)
        self._restore_rng_on_learn = False
        if self.dataset is not None:
            self._fill_buffer(self._read_transitions(self.dataset))

    @property
    def phase(self) -> str:
        """What a timestep counts: ``"offline"``, gradient steps on the dataset (the algorithms that fine-tune,
        :class:`~sb3_bcql.common.finetuning.FinetuningMixin`, are in ``"finetune"`` while they take env steps)."""
        return "offline"

    @property
    def obs_normalizer(self) -> ObservationNormalizer:
        """The policy's observation normaliser (the identity when observations are not normalised)."""
        assert isinstance(self.policy, NormalizedObservationMixin), "offline policies normalise observations"
        return self.policy.obs_normalizer

    @classmethod
    def _check_action_kind(cls, dataset: MinariDataset) -> None:
        """Refuse, before any work, a dataset whose actions are not of the kind this algorithm takes, saying where
        the algorithms that take them are listed."""
        if isinstance(dataset.action_space, cls.action_space_kinds):
            return
        discrete = isinstance(dataset.action_space, spaces.Discrete)
        kinds = " or ".join(kind.__name__ for kind in cls.action_space_kinds)
        raise DatasetError(
            f"{cls.__name__} takes {kinds} actions, but dataset '{dataset.id}' has the "
            f"action space {dataset.action_space}. Train an algorithm for {'Discrete' if discrete else 'Box'} actions "
            f"on it: those of sb3_bcql.registry.ALGORITHMS whose `discrete` is {discrete} (each algorithm's docs "
            "page says which actions it takes)."
        )

    def _read_transitions(self, dataset: MinariDataset) -> TransitionArrays:
        """Read and check every transition of ``dataset`` (its values, its actions against the bounds or, for
        Discrete actions, that each is an index of the space)."""
        transitions = load_transitions(dataset)
        if isinstance(self.action_space, spaces.Discrete):
            check_discrete_actions(transitions, self.action_space, dataset.id)
        else:
            check_action_bounds(transitions, self.action_space, dataset.id, clip=self.clip_actions)
        return transitions

    def _fill_buffer(
        self, transitions: TransitionArrays, obs_stats: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None:
        """Put ``transitions`` into a new buffer; set the normalisation statistics on the policy.

        :param obs_stats: normalise with these ``(mean, std)`` instead of the dataset's own
        """
        obs_mean = obs_std = None
        if self.normalize_observations:
            if obs_stats is None:
                obs_mean = transitions.observations.mean(axis=0, dtype=np.float64)
                obs_std = transitions.observations.std(axis=0, dtype=np.float64) + OBS_STD_EPS
            else:
                obs_mean, obs_std = obs_stats
            self.obs_normalizer.set_statistics(obs_mean, obs_std)
        buffer = OfflineReplayBuffer(
            transitions,
            self.observation_space,
            self.action_space,
            device=self.device,
            obs_mean=obs_mean,
            obs_std=obs_std,
            reward_scale=self.reward_scale,
            reward_bias=self.reward_bias,
            seed=self.seed,
            returns_to_go_gamma=self._returns_to_go_gamma(),
            next_actions=self._needs_next_actions(),
        )
        self.replay_buffer = buffer

    def _returns_to_go_gamma(self) -> float | None:
        """The discount of the returns-to-go the buffer keeps for the algorithm (``None``: it needs none)."""
        return None

    def _needs_next_actions(self) -> bool:
        """Whether the algorithm's batches need the data's next actions (``OfflineSamples.next_actions``)."""
        return False

    def _actor_schedule(
        self, actor_optimizer: th.optim.Optimizer, actor_learning_rate: float | Schedule | None
    ) -> Schedule:
        """The actor's learning-rate schedule (``actor_learning_rate``; ``None``: ``learning_rate``'s), its first
        value set on ``actor_optimizer``."""
        schedule = FloatSchedule(self.learning_rate if actor_learning_rate is None else actor_learning_rate)
        update_learning_rate(actor_optimizer, schedule(1.0))
        return schedule

    def _set_learning_rates(
        self, critic_optimizers: Iterable[th.optim.Optimizer], actor_optimizer: th.optim.Optimizer, actor_lr: float
    ) -> None:
        """This step's learning rates, logged: ``learning_rate``'s schedule on ``critic_optimizers`` (the critics and
        what learns at their rate), ``actor_lr`` on the actor's."""
        critic_lr = self.lr_schedule(self._current_progress_remaining)
        for optimizer in critic_optimizers:
            update_learning_rate(optimizer, critic_lr)
        update_learning_rate(actor_optimizer, actor_lr)
        self.logger.record("train/learning_rate", critic_lr)
        self.logger.record("train/actor_learning_rate", actor_lr)

    @classmethod
    def base_arguments(cls, arguments: dict[str, Any]) -> dict[str, Any]:
        """The keyword arguments of this base's constructor out of a subclass constructor's ``locals()``: a subclass
        declares the base's settings in its own signature (documented, typed, as SB3's algorithms do) and passes
        them on with ``super().__init__(policy, env, dataset, **self.base_arguments(locals()))``."""
        return {name: arguments[name] for name in _base_keywords() if name in arguments}

    @classmethod
    def check_settings(cls, policy: str | type[BasePolicy] = "MlpPolicy", **settings: Any) -> None:
        """Run the constructor's checks of ``settings`` (its keyword arguments, the dataset apart) without
        building anything: no networks, no dataset opened.

        :raises ValueError: a value the constructor refuses
        :raises TypeError: a name that is not one of its settings (named, with the class), or a value of the
            wrong type that a check refuses
        """
        unknown = sorted(set(settings) - cls.setting_names())
        if unknown:
            raise TypeError(
                f"{', '.join(f'`{name}`' for name in unknown)} {'is' if len(unknown) == 1 else 'are'} not "
                f"{'a hyperparameter' if len(unknown) == 1 else 'hyperparameters'} of {cls.__name__}: see its "
                "docstring for the settings it takes."
            )
        cls(policy, None, None, _init_setup_model=False, **settings)

    @classmethod
    def setting_names(cls) -> set[str]:
        """The names of the constructor's keyword arguments (those of the parents it passes ``**kwargs`` on to
        included), the policy, the dataset's place and private ones apart."""
        names: set[str] = set()
        for klass in cls.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            parameters = inspect.signature(init).parameters.values()
            names |= {p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
            if not any(p.kind == p.VAR_KEYWORD for p in parameters):
                break
        return {name for name in names if not name.startswith("_")} - {"self", "policy", "env"}

    def set_dataset(self, dataset: DatasetLike, download: bool = False) -> None:
        """Attach a dataset to a (loaded) model so that ``learn()`` can continue.

        A model that normalises keeps the statistics it was trained with. The dataset is opened and
        checked (its spaces, every value, its actions against the bounds) before anything of the model
        changes: a refused dataset leaves the model as it was.
        """
        check_flag("download", download)
        resolved = resolve_dataset(dataset, download=download)
        self._check_action_kind(resolved)
        dataset_env_spec(resolved)  # a stored env that differs from the registry's is refused first
        check_spaces(resolved, self.observation_space, self.action_space)
        transitions = self._read_transitions(resolved)
        normalizer = self.obs_normalizer
        stats = (normalizer.mean.cpu().numpy().copy(), normalizer.std.cpu().numpy().copy())
        self._fill_buffer(transitions, stats if self.normalize_observations else None)
        self._adopt_dataset(resolved)

    def _adopt_dataset(self, dataset: MinariDataset) -> None:
        """Keep the dataset and what is saved of it: its id, reference scores (and where they come from)
        and evaluation env."""
        self.dataset, self.dataset_id = dataset, dataset.id
        self.ref_scores, self.ref_scores_source = reference_scores_and_source(dataset)
        self.eval_env_id = dataset_env_id(dataset)

    # ------------------------------------------------------------------ the offline loop
    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, OfflineProgressBarCallback(env_steps=self.phase == "finetune")])
        callback.init_callback(self)
        return callback

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        check_integer("total_timesteps", total_timesteps, low=0)
        if self.replay_buffer is None:
            raise DatasetError(
                f"This {type(self).__name__} has no dataset to learn from (a loaded model keeps only the "
                f"id, {self.dataset_id!r}). Attach one with `model.set_dataset(...)` or "
                f"`{type(self).__name__}.load(path, dataset=...)`."
            )
        if self.env is None:
            # callbacks read `training_env`: give them the dataset's env (it is never stepped here)
            self.env = self._wrap_env(self._dataset_env(), self.verbose)
        # BaseAlgorithm._setup_learn, less the env reset: offline learning steps no env.
        self.start_time = time.time_ns()
        if self.ep_info_buffer is None or reset_num_timesteps:
            self.ep_info_buffer = deque(maxlen=self._stats_window_size)
            self.ep_success_buffer = deque(maxlen=self._stats_window_size)
        if reset_num_timesteps:
            self.num_timesteps = 0
            self._episode_num = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        self._metric_sums, self._metric_counts = {}, {}
        self._restore_saved_rng()
        if total_timesteps > 0:  # the progress of the step about to run (a run resumed from a checkpoint schedules
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)  # as the straight run)
        if not self._custom_logger:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        return total_timesteps, self._init_callback(callback, progress_bar)

    def _restore_saved_rng(self) -> None:
        """After a load: continue exactly where the saved model stopped (the global torch RNG and the batch
        sampler; the env steps' stream is restored with the other saved tensors)."""
        if not self._restore_rng_on_learn:
            return
        th.set_rng_state(self.rng_state.cpu())
        if isinstance(self.replay_buffer, OfflineReplayBuffer):
            if self.sampler_rng_state.numel() > 0 and self.replay_buffer.generator.device.type == "cpu":
                self.replay_buffer.generator.set_state(self.sampler_rng_state.cpu())
        self._restore_rng_on_learn = False

    def _dataset_env(self) -> gym.Env:
        """The dataset's evaluation env, or an env with only its spaces when it records none."""
        if self.dataset is not None and dataset_env_id(self.dataset) is not None:
            return make_dataset_env(self.dataset)
        return SpacesOnlyEnv(self.observation_space, self.action_space)

    def learn(
        self: SelfOfflineAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfOfflineAlgorithm:
        """Run ``total_timesteps`` gradient steps on the dataset.

        :param total_timesteps: number of gradient steps
        :param callback: callback(s) called after every gradient step
        :param log_interval: write the logs every ``log_interval`` gradient steps (``None``: never)
        :param tb_log_name: the name of the run for TensorBoard logging (default: the class name)
        :param reset_num_timesteps: whether to reset the step counter (``False`` continues a run)
        :param progress_bar: show a progress bar of the gradient steps (tqdm and rich)
        :return: the trained model
        """
        check_integer("log_interval", log_interval, allow_none=True)
        tb_log_name = type(self).__name__ if tb_log_name is None else tb_log_name
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        callback.on_rollout_start()
        while self.num_timesteps < total_timesteps:
            self.train(gradient_steps=1, batch_size=self.batch_size)
            self.num_timesteps += 1
            num_envs = 1  # read by callbacks that count env steps  # noqa: F841
            callback.update_locals(locals())
            if not callback.on_step():
                break
            self._update_current_progress_remaining(self.num_timesteps, self._total_timesteps)
            self._on_step()
            if log_interval is not None and self.num_timesteps % log_interval == 0:
                self.dump_logs()
        self._raise_if_skipped_updates()
        callback.on_rollout_end()
        callback.on_training_end()
        return self

    def _sample_batch(self, batch_size: int) -> OfflineSamples:
        """A training batch of the dataset's rows."""
        assert self.replay_buffer is not None, "_setup_learn refuses a model without a dataset"
        return self.replay_buffer.sample(batch_size)

    # ------------------------------------------------------------------ logging and checks
    def _accumulate(self, metrics: dict[str, th.Tensor]) -> None:
        """Add this step's metrics (detached tensors, no host sync) to the running sums."""
        for name, value in metrics.items():
            value = value.detach().float().mean()
            if name in self._metric_sums:
                self._metric_sums[name] += value
                self._metric_counts[name] += 1
            else:
                self._metric_sums[name] = value.clone()
                self._metric_counts[name] = 1

    @staticmethod
    def _optimize(optimizer: th.optim.Optimizer | None, loss: th.Tensor | None, **backward: Any) -> None:
        """One optimiser step of ``loss`` (none when either is ``None``: a setting that is off)."""
        if optimizer is None or loss is None:
            return
        optimizer.zero_grad()
        loss.backward(**backward)
        optimizer.step()

    @staticmethod
    def _present(**losses: th.Tensor | None) -> dict[str, th.Tensor]:
        return {name: loss for name, loss in losses.items() if loss is not None}

    def _setup_finite_check(self, optimizers: Iterable[th.optim.Optimizer | None]) -> None:
        """Set up the finite checks of the losses that ``optimizers`` step (see ``finite_check_freq``)."""
        self.finite_checks.setup(optimizers, self.device)

    def _check_finite(self, **losses: th.Tensor) -> None:
        """Before the optimiser steps of ``losses``: :meth:`~sb3_bcql.common.finite_checks.FiniteChecks.check`."""
        self.finite_checks.check(losses, self._n_updates, self.num_timesteps)

    def _raise_if_skipped_updates(self) -> None:
        """Raise :class:`~sb3_bcql.common.finite_checks.NonFiniteLossError` if the device-side guard skipped
        updates since the last check."""
        self.finite_checks.raise_if_skipped(self._n_updates)

    def dump_logs(self) -> None:
        """Record the means of the metrics since the last dump (one host sync), then write the logs."""
        self._raise_if_skipped_updates()
        if self._metric_sums:
            names = list(self._metric_sums)
            means = th.stack([self._metric_sums[n] / self._metric_counts[n] for n in names]).cpu().tolist()
            for name, value in zip(names, means):
                self.logger.record(name, value)
            self._metric_sums, self._metric_counts = {}, {}
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        # what time/total_timesteps counts: gradient steps offline, env steps while fine-tuning
        unit = "env steps" if self.phase == "finetune" else "gradient steps"
        self.logger.record("time/timestep_unit", unit, exclude="tensorboard")
        super().dump_logs()
