"""Online fine-tuning of an offline model: SB3's own off-policy loop, fed into a buffer of its own.

:class:`FinetuningMixin`, placed before :class:`~sb3_bcql.common.offline.OfflineAlgorithm` in the bases of the
algorithms whose papers fine-tune (CQL and Cal-QL, BCQL, IQL), gives them :meth:`~FinetuningMixin.finetune`
(SB3's ``OffPolicyAlgorithm.learn`` on an env, each batch mixing the dataset's rows with the online ones), a
:attr:`~FinetuningMixin.phase` that changes, and the online buffer's save and load.
"""

from __future__ import annotations

import io
import os
import pathlib
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar

import torch as th
from stable_baselines3.common.base_class import maybe_make_env
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.save_util import load_from_pkl, save_to_pkl
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, RolloutReturn, TrainFreq, TrainFrequencyUnit
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_bcql.common.buffers import (
    NoClosedEpisodeError,
    OfflineReplayBuffer,
    OfflineSamples,
    OnlineReplayBuffer,
    concatenate_samples,
)
from sb3_bcql.common.data import DatasetError, mismatched_space
from sb3_bcql.common.save_util import atomic_write
from sb3_bcql.common.validation import check_flag, check_integer, check_number

SelfFinetuning = TypeVar("SelfFinetuning", bound="FinetuningMixin")

if TYPE_CHECKING:  # the mixin's host, for the type checker: the offline base on SB3's loop, whose attributes it reads
    from sb3_bcql.common.offline import OfflineAlgorithm as _Host
else:
    _Host = object


class FinetuningMixin(_Host):
    """Online fine-tuning for an :class:`~sb3_bcql.common.offline.OfflineAlgorithm` (placed before it in the
    algorithm's bases; it uses and adapts SB3's ``OffPolicyAlgorithm`` loop, rollouts and action sampling)."""

    #: the RNG states saved with the model, with the env steps' own stream
    _rng_variables: ClassVar[tuple[str, ...]] = ("rng_state", "sampler_rng_state", "collect_rng_state")

    # the mixin's own state (set by _setup_finetuning)
    _phase: str
    online_buffer: OnlineReplayBuffer | None
    offline_fraction: float
    wait_for_episode_end: bool
    _finetune_source: Any
    finetune_start_timesteps: int | None

    def finetune(
        self: SelfFinetuning,
        env: GymEnv | str,
        total_timesteps: int,
        *,
        offline_fraction: float = 0.5,
        learning_starts: int = 0,
        train_freq: int = 1,
        gradient_steps: int = 1,
        buffer_size: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = False,
        progress_bar: bool = False,
        seed: int | None = None,
        wait_for_episode_end: bool | None = None,
    ) -> SelfFinetuning:
        """Keep training online: SB3's off-policy loop (``OffPolicyAlgorithm.learn``) on ``env``.

        Here a timestep is an **env step**, as in SB3's online ``learn()`` (callbacks, ``eval_freq``, the logs
        and the progress bar count env steps; with several envs, one step of the VecEnv counts ``n_envs``).
        Every ``train_freq`` env steps the model takes ``gradient_steps`` gradient steps (``-1``: as many as
        env steps), each on a batch whose ``offline_fraction`` of rows comes from the dataset
        (``model.replay_buffer``, untouched) and the rest from :attr:`online_buffer`, where the new
        transitions go (symmetric sampling, RLPD's default 0.5; ``0``: online rows only, ``1``: offline only).
        Online rows are normalised with the model's saved observation statistics and reward scale, as the
        dataset's are. The actions of the env steps are drawn from a random stream of their own (saved with
        the model), so on CPU the training draws are those offline training would make.

        :param env: an env id, a Gym env or a VecEnv (several envs work as in SB3); its spaces must be the
            model's (the dataset's). Passing the same env object (or VecEnv) as the last call continues its
            episodes where they stand; another env (an id always makes a new one) is reset, and the episodes
            in progress are closed as truncated on their recorded steps (their returns-to-go never include
            another episode's rewards)
        :param total_timesteps: env steps to take
        :param offline_fraction: the fraction of each batch drawn from the dataset, in ``[0, 1]``
        :param learning_starts: env steps (of this call) before the first gradient step; the policy acts from
            the first step (no uniform warm-up: it is trained already)
        :param train_freq: train every ``train_freq`` env steps (of each env)
        :param gradient_steps: gradient steps per training (``-1``: as many as the env steps since the last)
        :param buffer_size: capacity of :attr:`online_buffer` when it is created; when full, new steps write
            over the oldest. Default: every transition kept, the buffer growing with each call as needed
        :param callback: callback(s) called after every env step (SB3's)
        :param log_interval: write the logs every ``log_interval`` episodes (SB3's online convention)
        :param tb_log_name: the name of the run for TensorBoard logging (default: ``<class>_finetune``)
        :param reset_num_timesteps: start counting timesteps at 0 (default: continue from the offline phase)
        :param progress_bar: show a progress bar of the env steps
        :param seed: seed of a new env's first reset. Default: the model's seed at the first fine-tuning, the
            model's seed plus the timestep count for a new env later (so that a later call's first episode does
            not repeat the first call's); an env continued from the last call is not reset
        :param wait_for_episode_end: train on an online row only once its episode has closed, so that every
            online row has its return-to-go (Cal-QL's lower bound; the rule of Cal-QL's reference code, which
            collects whole episodes before training on them): until an episode closes, the batches take their
            rows from the dataset. ``False``: train on every row, the rows of open episodes without a bound.
            Default: ``True`` for a calibrated model (``cql_calibrated=True``), ``False`` otherwise
        :return: the fine-tuned model
        """
        check_integer("total_timesteps", total_timesteps, low=0)
        check_number("offline_fraction", offline_fraction, low=0.0, high=1.0)
        check_integer("learning_starts", learning_starts, low=0)
        check_integer("train_freq", train_freq)
        check_integer("gradient_steps", gradient_steps, low=-1)
        check_integer("buffer_size", buffer_size, allow_none=True)
        check_integer("log_interval", log_interval, allow_none=True)
        check_flag("reset_num_timesteps", reset_num_timesteps)
        check_integer("seed", seed, low=0, allow_none=True)
        if wait_for_episode_end is not None:
            check_flag("wait_for_episode_end", wait_for_episode_end)
        if offline_fraction > 0 and not isinstance(self.replay_buffer, OfflineReplayBuffer):
            raise DatasetError(
                f"`offline_fraction={offline_fraction}` draws rows from the dataset, but this "
                f"{type(self).__name__} has none attached (a loaded model keeps only its id, {self.dataset_id!r}). "
                "Attach it with `model.set_dataset(...)`, or fine-tune on online data only with "
                "`offline_fraction=0`."
            )
        vec_env = self._finetune_env(env)
        n_envs = vec_env.num_envs
        if self.online_buffer is not None and self.online_buffer.n_envs != n_envs:
            raise ValueError(
                f"The online buffer holds the steps of {self.online_buffer.n_envs} envs, and the env has {n_envs}: "
                "fine-tune with as many envs, or start a new buffer (`model.online_buffer = None`)."
            )
        if vec_env is not self.env:
            first = self.finetune_start_timesteps is None
            self.env, self.n_envs, self._last_obs = vec_env, n_envs, None
            self._vec_normalize_env = None
            if seed is None and self.seed is not None:
                seed = self.seed if first else self.seed + self.num_timesteps
        if seed is not None:
            vec_env.seed(seed)
            vec_env.action_space.seed(seed)
            self._last_obs = None  # a seed takes effect at a reset
        if self.online_buffer is None:
            self.online_buffer = OnlineReplayBuffer(
                buffer_size or max(total_timesteps, 1),
                self.observation_space,
                self.action_space,
                device=self.device,
                n_envs=n_envs,
                gamma=self.gamma,
                reward_scale=self.reward_scale,
                reward_bias=self.reward_bias,
                seed=self.seed,
                grows=buffer_size is None,
            )
        else:
            self.online_buffer.reserve(-(-total_timesteps // n_envs))
        if reset_num_timesteps or self._last_obs is None:
            # SB3's _setup_learn resets the env: the episodes in progress end here, cut short
            self.online_buffer.close_episodes()
        if wait_for_episode_end is None:
            wait_for_episode_end = self._returns_to_go_gamma() is not None
        self.wait_for_episode_end = wait_for_episode_end
        self.offline_fraction = offline_fraction
        # SB3 compares learning_starts with num_timesteps, which continues from the offline phase
        self.learning_starts = learning_starts + (0 if reset_num_timesteps else self.num_timesteps)
        # SB3 types train_freq as its constructor's argument and stores the converted TrainFreq in it
        self.train_freq = TrainFreq(train_freq, TrainFrequencyUnit.STEP)  # type: ignore[assignment]
        self.gradient_steps = gradient_steps
        if self.finetune_start_timesteps is None:
            self.finetune_start_timesteps = 0 if reset_num_timesteps else self.num_timesteps
        self._set_phase("finetune")
        try:
            OffPolicyAlgorithm.learn(
                self,
                total_timesteps,
                callback=callback,
                log_interval=log_interval,
                tb_log_name=f"{type(self).__name__}_finetune" if tb_log_name is None else tb_log_name,
                reset_num_timesteps=reset_num_timesteps,
                progress_bar=progress_bar,
            )
            self._raise_if_skipped_updates()
        finally:
            self._set_phase("offline")
        return self

    @property
    def phase(self) -> str:
        """``"finetune"`` while :meth:`finetune` runs, else ``"offline"``: what a timestep counts (env steps or
        gradient steps) and which settings apply (``finetune_cql_alpha``, ``finetune_boundary_weight``)."""
        return self._phase

    def _set_phase(self, phase: str) -> None:
        """Enter ``phase``; subclasses switch the settings that differ between the phases here."""
        self._phase = phase

    def _setup_model(self) -> None:
        self._setup_finetuning()
        super()._setup_model()

    def _setup_finetuning(self) -> None:
        """The fine-tuning state of a new (or loaded) model: kept where a load already set it."""
        # the stream of the actions sampled in env steps, apart from the training's draws
        collect = th.Generator()
        collect.manual_seed(self.seed + 3) if self.seed is not None else collect.seed()
        self.collect_rng_state = collect.get_state()
        self._phase = "offline"
        self.online_buffer = getattr(self, "online_buffer", None)
        self.offline_fraction = getattr(self, "offline_fraction", 0.5)
        #: train on online rows only once their episode has closed (see ``finetune``)
        self.wait_for_episode_end = getattr(self, "wait_for_episode_end", False)
        #: the env last given to ``finetune()`` (not saved): given again, its episodes continue
        self._finetune_source = None
        #: the timestep where the first fine-tuning began (``None``: never fine-tuned)
        self.finetune_start_timesteps = getattr(self, "finetune_start_timesteps", None)

    def _finetune_env(self, env: GymEnv | str) -> VecEnv:
        """``env`` as a VecEnv, refused (before any step) where its spaces are not the model's. The env of the
        last call, passed again, is the same VecEnv (its episodes continue)."""
        if env is self.env and isinstance(env, VecEnv):
            return env
        if not isinstance(env, str) and env is self._finetune_source and self.env is not None:
            return self.env
        vec_env = self._wrap_env(maybe_make_env(env, self.verbose), self.verbose)
        if unwrap_vec_normalize(vec_env) is not None:
            raise ValueError(
                "VecNormalize is not supported for fine-tuning: the model normalises observations itself, with "
                "the statistics it was trained with (`normalize_observations`)."
            )
        mismatch = mismatched_space(self.observation_space, self.action_space, vec_env)
        if mismatch is not None:
            name, ours, theirs = mismatch
            vec_env.close()
            raise DatasetError(
                f"The env's {name} space {theirs} differs from the model's {ours} (the dataset's"
                f"{' ' + repr(self.dataset_id) if self.dataset_id else ''}): fine-tune on the env the data "
                f"was recorded on ({self.eval_env_id or 'unknown'})."
            )
        self._finetune_source = env
        return vec_env

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        """Offline, the base's; while fine-tuning, SB3's online ``_setup_learn`` (env reset, counters, logger,
        callbacks), after a load's RNG restore."""
        if self.phase != "finetune":
            return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        self._metric_sums, self._metric_counts = {}, {}
        self._restore_saved_rng()
        return OffPolicyAlgorithm._setup_learn(
            self, total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )

    def collect_rollouts(
        self,
        env: VecEnv,
        callback: BaseCallback,
        train_freq: TrainFreq,
        replay_buffer: ReplayBuffer,
        action_noise: ActionNoise | None = None,
        learning_starts: int = 0,
        log_interval: int | None = None,
    ) -> RolloutReturn:
        """SB3's rollout collection, into :attr:`online_buffer` (``model.replay_buffer`` holds the dataset)."""
        assert self.phase == "finetune" and self.online_buffer is not None, "env steps are taken only by finetune()"
        return super().collect_rollouts(
            env, callback, train_freq, self.online_buffer, action_noise, learning_starts, log_interval
        )

    def _sample_action(self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1):
        """SB3's, drawing from the env steps' own torch stream (:attr:`collect_rng_state`)."""
        with th.random.fork_rng(devices=[]):
            th.set_rng_state(self.collect_rng_state.cpu())
            # the policy acts from the first env step: it is trained already (no uniform warm-up)
            actions = super()._sample_action(0, action_noise, n_envs)
            self.collect_rng_state = th.get_rng_state()
        return actions

    def _sample_batch(self, batch_size: int) -> OfflineSamples:
        """A training batch: from the dataset offline; while fine-tuning, ``offline_fraction`` of its rows from
        the dataset and the rest from the online buffer, normalised as the dataset's rows are."""
        if self.phase == "offline":
            return super()._sample_batch(batch_size)
        n_offline = round(self.offline_fraction * batch_size)
        online = None
        if n_offline < batch_size:
            assert self.online_buffer is not None
            try:
                online = self.online_buffer.sample(batch_size - n_offline, closed_only=self.wait_for_episode_end)
            except NoClosedEpisodeError:
                n_offline = batch_size  # no online episode has closed yet: the dataset's rows only
        parts = []
        if n_offline > 0:
            assert self.replay_buffer is not None, "finetune() refuses offline_fraction > 0 without a dataset"
            parts.append(self.replay_buffer.sample(n_offline))
        if online is not None:
            parts.append(self._normalized_online(online))
        return concatenate_samples(parts)

    def _normalized_online(self, batch: OfflineSamples) -> OfflineSamples:
        """Online rows as the dataset's are stored: observations normalised with the saved statistics (the
        normaliser is the identity when the model does not normalise), rewards scaled and shifted."""
        normalize = self.obs_normalizer
        rewards = batch.rewards
        if self.reward_scale != 1.0 or self.reward_bias != 0.0:
            rewards = rewards * self.reward_scale + self.reward_bias
        return batch._replace(
            observations=normalize(batch.observations),
            next_observations=normalize(batch.next_observations),
            actions=batch.actions.float(),
            rewards=rewards.float(),
            dones=batch.dones.float(),
        )

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """Save :attr:`online_buffer` (a pickle; the dataset is never saved), to continue fine-tuning later.

        Written as the model's zip is, atomically (:func:`~sb3_bcql.common.save_util.atomic_write`): a save that
        fails midway leaves an earlier file at ``path`` as it was. ``.pkl`` is added to a name without a suffix,
        as SB3 does.
        """
        if self.online_buffer is None:
            raise ValueError("There is no online buffer to save: it is made by `finetune()`.")
        if not isinstance(path, str | os.PathLike):
            save_to_pkl(path, self.online_buffer, self.verbose)
            return
        final = pathlib.Path(path)
        if final.suffix == "":
            final = final.with_suffix(".pkl")
        with atomic_write(final) as file:
            save_to_pkl(file, self.online_buffer, self.verbose)  # type: ignore[arg-type]  # a binary file object

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """Load a saved online buffer into :attr:`online_buffer` (a pickle: only from a trusted source)."""
        buffer = load_from_pkl(path, self.verbose)
        if not isinstance(buffer, OnlineReplayBuffer):
            raise TypeError(f"{path} holds a {type(buffer).__name__}, not the online buffer of `finetune()`.")
        buffer.device = self.device
        self.online_buffer = buffer
