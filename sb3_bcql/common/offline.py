"""SB3's off-policy loop without env steps: the base class of the offline algorithms."""

from __future__ import annotations

import io
import os
import pathlib
import tempfile
import time
from collections import deque
from collections.abc import Iterable
from typing import Any, ClassVar, TypeVar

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
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import configure_logger

from sb3_bcql.accel.nonfinite_guard import NonFiniteGuard, guardable
from sb3_bcql.common.buffers import OfflineReplayBuffer
from sb3_bcql.common.data import (
    DatasetError,
    DatasetLike,
    check_spaces,
    dataset_env_id,
    load_transitions,
    resolve_dataset,
)
from sb3_bcql.common.reference_scores import reference_scores_and_source

SelfOfflineAlgorithm = TypeVar("SelfOfflineAlgorithm", bound="OfflineAlgorithm")

#: added to the per-dimension std of the observations when normalising (as CORL does)
OBS_STD_EPS = 1e-3
#: ``finite_check_freq=None``'s period off the CPU, where a check waits for the device: the default log interval
DEVICE_CHECK_FREQ = 1000


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or inf; training stopped before the weights were updated with it."""


class OfflineProgressBarCallback(ProgressBarCallback):
    """SB3's progress bar, counting gradient steps (there is no training env to count envs of)."""

    def _on_step(self) -> bool:
        self.pbar.update(1)
        return True


class SpacesOnlyEnv(gym.Env):
    """Stands in for the env of a dataset that records none: it has the spaces, and cannot be stepped."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space):
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):  # type: ignore[override]
        raise RuntimeError("The dataset records no env: pass `env=` to the model to evaluate it.")

    def step(self, action):  # type: ignore[no-untyped-def]
        raise RuntimeError("The dataset records no env: pass `env=` to the model to evaluate it.")


class OfflineAlgorithm(OffPolicyAlgorithm):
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
    :param learning_rate: learning rate (a constant or a schedule of the remaining progress)
    :param batch_size: minibatch size of each gradient step
    :param tau: soft update coefficient of the target networks
    :param gamma: discount factor
    :param finite_check_freq: check every ``finite_check_freq`` gradient steps that the losses are
        finite, and stop with :class:`NonFiniteLossError` before the optimiser step if not (one host
        sync per check: free on a CPU, a wait for the device on a GPU). In between, when the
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
    #: RNG states saved with the model, so that a loaded model continues a run exactly
    _rng_variables: ClassVar[tuple[str, ...]] = ("rng_state", "sampler_rng_state")

    def __init__(
        self,
        policy: str | type[BasePolicy],
        env: GymEnv | str | None,
        dataset: DatasetLike | None = None,
        *,
        download: bool = False,
        normalize_observations: bool = False,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        learning_rate: float | Schedule = 3e-4,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        finite_check_freq: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if _init_setup_model and dataset is None:
            raise DatasetError(
                f"{type(self).__name__} learns offline and needs `dataset=` (a Minari dataset id, a dataset "
                "folder or a MinariDataset). Only `load()` builds a model without one."
            )
        if batch_size <= 0:
            raise ValueError(f"`batch_size` must be positive, got {batch_size}.")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"`gamma` must be in [0, 1], got {gamma}.")
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"`tau` must be in (0, 1], got {tau}.")
        if finite_check_freq is not None and finite_check_freq < 0:
            raise ValueError(f"`finite_check_freq` must be >= 0, got {finite_check_freq}.")
        self.dataset, self.dataset_id, self.eval_env_id = None, None, None
        self.ref_scores: tuple[float, float] | None = None
        self.ref_scores_source: str | None = None
        if dataset is not None:
            self._adopt_dataset(resolve_dataset(dataset, download=download))
        self.download = download
        self.normalize_observations = normalize_observations
        self.reward_scale = reward_scale
        self.reward_bias = reward_bias
        self.finite_check_freq = finite_check_freq
        super().__init__(
            policy,
            env,  # type: ignore[arg-type]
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
            supported_action_spaces=(spaces.Box,),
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
        self._nonfinite: NonFiniteGuard | None = None  # set up by subclasses with _setup_finite_check
        # finite_check_freq resolved (None: by _setup_finite_check, for the device and the optimisers)
        self._check_every: int = 1 if self.finite_check_freq is None else self.finite_check_freq
        self.rng_state = th.get_rng_state()
        self.sampler_rng_state = th.zeros(0, dtype=th.uint8)
        self._restore_rng_on_learn = False
        if self.dataset is not None:
            self._fill_buffer()

    def _fill_buffer(self, obs_stats: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Read the dataset once into the buffer; set the normalisation statistics on the policy.

        :param obs_stats: normalise with these ``(mean, std)`` instead of the dataset's own
        """
        assert self.dataset is not None
        transitions = load_transitions(self.dataset)
        obs_mean = obs_std = None
        if self.normalize_observations:
            if obs_stats is None:
                obs_mean = transitions.observations.mean(axis=0, dtype=np.float64)
                obs_std = transitions.observations.std(axis=0, dtype=np.float64) + OBS_STD_EPS
            else:
                obs_mean, obs_std = obs_stats
            self.policy.obs_normalizer.set_statistics(obs_mean, obs_std)
        self.replay_buffer = OfflineReplayBuffer(
            transitions,
            self.observation_space,  # type: ignore[arg-type]
            self.action_space,  # type: ignore[arg-type]
            device=self.device,
            obs_mean=obs_mean,
            obs_std=obs_std,
            reward_scale=self.reward_scale,
            reward_bias=self.reward_bias,
            seed=self.seed,
        )

    def set_dataset(self, dataset: DatasetLike, download: bool = False) -> None:
        """Attach a dataset to a (loaded) model so that ``learn()`` can continue.

        A model that normalises keeps the statistics it was trained with.
        """
        resolved = resolve_dataset(dataset, download=download)
        check_spaces(resolved, self.observation_space, self.action_space)
        self._adopt_dataset(resolved)
        normalizer = self.policy.obs_normalizer
        stats = (normalizer.mean.cpu().numpy().copy(), normalizer.std.cpu().numpy().copy())
        self._fill_buffer(stats if self.normalize_observations else None)

    def _adopt_dataset(self, dataset: MinariDataset) -> None:
        """Keep the dataset and what is saved of it: its id, reference scores (and where they come from)
        and evaluation env."""
        self.dataset, self.dataset_id = dataset, dataset.id
        self.ref_scores, self.ref_scores_source = reference_scores_and_source(dataset)
        self.eval_env_id = dataset_env_id(dataset)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "dataset",
            "_metric_sums",
            "_metric_counts",
            "_nonfinite",
            "_check_every",
        ]

    # ------------------------------------------------------------------ the offline loop
    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        if isinstance(callback, list):
            callback = CallbackList(callback)
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, OfflineProgressBarCallback()])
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
        if self.replay_buffer is None:
            raise DatasetError(
                f"This {type(self).__name__} has no dataset to learn from (a loaded model keeps only the "
                f"id, {self.dataset_id!r}). Attach one with `model.set_dataset(...)` or "
                f"`{type(self).__name__}.load(path, dataset=...)`."
            )
        if total_timesteps < 0:
            raise ValueError(f"`total_timesteps` must be >= 0, got {total_timesteps}.")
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
        if self._restore_rng_on_learn:
            # continue exactly where the saved model stopped (global torch RNG and batch sampler)
            th.set_rng_state(self.rng_state.cpu())
            assert isinstance(self.replay_buffer, OfflineReplayBuffer)
            if self.sampler_rng_state.numel() > 0 and self.replay_buffer.generator.device.type == "cpu":
                self.replay_buffer.generator.set_state(self.sampler_rng_state.cpu())
            self._restore_rng_on_learn = False
        if not self._custom_logger:
            self._logger = configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        return total_timesteps, self._init_callback(callback, progress_bar)

    def _dataset_env(self) -> gym.Env:
        """The dataset's evaluation env, or an env with only its spaces when it records none."""
        if self.dataset is not None and dataset_env_id(self.dataset) is not None:
            return self.dataset.recover_environment(eval_env=True)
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

    def _setup_finite_check(self, optimizers: Iterable[th.optim.Optimizer | None]) -> None:
        """Set up the finite checks of the losses that ``optimizers`` step (see ``finite_check_freq``).

        Resolves ``finite_check_freq=None`` for the device and the optimisers, and when every optimiser is
        fused Adam lets the steps between host checks be guarded on the device
        (:class:`~sb3_bcql.accel.NonFiniteGuard`).
        """
        optimizers = [optimizer for optimizer in optimizers if optimizer is not None]
        fused = guardable(optimizers)
        if self.finite_check_freq is None:
            self._check_every = DEVICE_CHECK_FREQ if fused and self.device.type != "cpu" else 1
        if self._check_every == 0 or not fused:
            return
        self._nonfinite = NonFiniteGuard(optimizers, self.device)

    def _check_finite(self, **losses: th.Tensor) -> None:
        """Before the optimiser steps of ``losses``: raise :class:`NonFiniteLossError` naming the step
        and the loss if one is not finite (every ``finite_check_freq`` steps, a host sync); in between,
        with guarded optimisers, record it on the device, which skips the updates (no sync)."""
        if self._check_every == 0:
            return
        check_now = self._n_updates % self._check_every == 0
        if not check_now and self._nonfinite is None:
            return
        values = th.stack([loss.detach().float().reshape(()) for loss in losses.values()])
        if not check_now:
            assert self._nonfinite is not None
            self._nonfinite.record(losses, values, self._n_updates + 1)
            return
        self._raise_if_skipped_updates()
        if not bool(th.isfinite(values).all()):
            bad = [name for name, v in zip(losses, values.tolist()) if not np.isfinite(v)]
            raise NonFiniteLossError(
                f"{type(self).__name__}: non-finite {', '.join(bad)} at gradient step {self._n_updates + 1} "
                f"(timestep {self.num_timesteps + 1}); training stopped before the weights were updated. "
                "Lower the learning rates, normalise observations, or scale the rewards."
            )

    def _raise_if_skipped_updates(self) -> None:
        """Raise :class:`NonFiniteLossError` if the device-side guard has skipped updates (a host sync,
        only when it guarded steps since the last check)."""
        skipped = None if self._nonfinite is None else self._nonfinite.first_skipped()
        if skipped is None:
            return
        step, bad = skipped
        raise NonFiniteLossError(
            f"{type(self).__name__}: non-finite {', '.join(bad)} at gradient step {step}; the updates from that "
            f"step on (to step {self._n_updates}) were skipped, so the networks hold the weights of step "
            f"{step - 1} (the target networks kept averaging toward them). Lower the learning rates, "
            "normalise observations, or scale the rewards."
        )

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
        super().dump_logs()

    # ------------------------------------------------------------------ saving
    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Iterable[str] | None = None,
        include: Iterable[str] | None = None,
    ) -> None:
        """Save the model as SB3 does, atomically: an interrupted save leaves an existing file intact."""
        if not isinstance(path, (str, os.PathLike)):
            super().save(path, exclude=exclude, include=include)
            return
        self.rng_state = th.get_rng_state()
        if isinstance(self.replay_buffer, OfflineReplayBuffer) and self.replay_buffer.generator.device.type == "cpu":
            self.sampler_rng_state = self.replay_buffer.generator.get_state()
        final = pathlib.Path(path)
        if final.suffix == "":
            final = final.with_suffix(".zip")
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent)
        os.close(fd)
        try:
            with open(tmp_name, "wb") as file:
                super().save(file, exclude=exclude, include=include)  # type: ignore[arg-type]
            os.replace(tmp_name, final)
        except BaseException:
            if os.path.exists(tmp_name):
                os.remove(tmp_name)
            raise

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfOfflineAlgorithm],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        dataset: DatasetLike | None = None,
        download: bool = False,
        **kwargs: Any,
    ) -> SelfOfflineAlgorithm:
        """Load a saved model (SB3's ``load``); no dataset is needed to ``predict()``.

        :param dataset: attach this dataset, to continue training with ``learn()``
        :param download: fetch a missing ``dataset`` id from the Minari hub

        Other parameters: see SB3's ``BaseAlgorithm.load``. A model zip holds pickled objects: load only
        files from a trusted source.
        """
        model = super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)
        if model.ref_scores is not None:  # SB3's JSON gives the saved tuple back as a list
            model.ref_scores = (float(model.ref_scores[0]), float(model.ref_scores[1]))
        model._restore_rng_on_learn = True
        if dataset is not None:
            model.set_dataset(dataset, download=download)
        return model
