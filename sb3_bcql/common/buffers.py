"""The buffers of the offline algorithms: the dataset as torch tensors (read-only), and the online buffer of
fine-tuning (SB3's ``ReplayBuffer`` plus the returns-to-go of finished episodes)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_bcql.common.data import TransitionArrays
from sb3_bcql.common.validation import MAX_SCALED_REWARD


class OfflineSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` (the same fields, in the same order: ``discounts`` is ``None``, one-step
    returns), plus each row's discounted return-to-go in its episode: Cal-QL's lower bound (``None`` where not
    computed; ``-inf`` for a row whose episode has not finished yet)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    returns_to_go: th.Tensor | None = None
    #: the data's action at the next step, where the buffer keeps them (ReBRAC's critic penalty); zeros at the
    #: last step of an episode, where ``has_next_action`` is 0
    next_actions: th.Tensor | None = None
    has_next_action: th.Tensor | None = None


def concatenate_samples(parts: list[OfflineSamples]) -> OfflineSamples:
    """One batch of the rows of ``parts``, in order (``returns_to_go`` kept only where every part has it)."""
    if len(parts) == 1:
        return parts[0]
    returns = [part.returns_to_go for part in parts]
    return OfflineSamples(
        observations=th.cat([part.observations for part in parts]),
        actions=th.cat([part.actions for part in parts]),
        next_observations=th.cat([part.next_observations for part in parts]),
        dones=th.cat([part.dones for part in parts]),
        rewards=th.cat([part.rewards for part in parts]),
        returns_to_go=None if any(r is None for r in returns) else th.cat([r for r in returns if r is not None]),
        next_actions=_cat_or_none([part.next_actions for part in parts]),
        has_next_action=_cat_or_none([part.has_next_action for part in parts]),
    )


def _cat_or_none(tensors: list[th.Tensor | None]) -> th.Tensor | None:
    """The rows of ``tensors`` in one, or ``None`` where a part lacks them."""
    present = [t for t in tensors if t is not None]
    return th.cat(present) if len(present) == len(tensors) else None


def discounted_returns_to_go(rewards: np.ndarray, episode_ends: np.ndarray, gamma: float) -> np.ndarray:
    """``G_t = r_t + gamma * G_{t+1}`` within each episode, ``0`` after its last step.

    A truncated episode's return-to-go counts only its recorded steps (the rewards after the cut are
    unknown), as Cal-QL's code does.

    :param rewards: the steps' rewards, episode after episode
    :param episode_ends: ``True`` at the last step of each episode
    """
    returns = np.empty(len(rewards), dtype=np.float64)
    following = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        if episode_ends[t]:
            following = 0.0
        following = float(rewards[t]) + gamma * following
        returns[t] = following
    return returns.astype(np.float32)


def scale_actions(actions: np.ndarray, action_space: spaces.Box) -> np.ndarray:
    """Map actions from ``[low, high]`` to ``[-1, 1]`` in place (as ``BasePolicy.scale_action``), clipped."""
    low = action_space.low.astype(np.float32)
    high = action_space.high.astype(np.float32)
    actions -= low
    actions *= 2.0 / (high - low)
    actions -= 1.0
    np.clip(actions, -1.0, 1.0, out=actions)
    return actions


def check_scaled_rewards(rewards: np.ndarray, reward_scale: float, reward_bias: float) -> None:
    """Refuse ``reward_scale`` and ``reward_bias`` that take the dataset's rewards beyond :data:`MAX_SCALED_REWARD`
    (checked before the buffer is filled: a refused setting changes nothing).

    :raises ValueError: naming both settings and the largest scaled reward
    """
    if not len(rewards):
        return
    largest = float(np.abs(rewards.astype(np.float64)).max()) * abs(reward_scale) + abs(reward_bias)
    if not largest <= MAX_SCALED_REWARD:
        raise ValueError(
            f"`reward_scale` {reward_scale:g} and `reward_bias` {reward_bias:g} make rewards of magnitude up to "
            f"{largest:.3g}, beyond {MAX_SCALED_REWARD:g}: the critics' float32 targets would overflow. Choose a "
            "smaller scale (returns_reward_scale() gives the usual one)."
        )


class OfflineReplayBuffer(BaseBuffer):
    """The transitions of an offline dataset, on the model's device, sampled uniformly.

    Filled once from :class:`~sb3_bcql.common.data.TransitionArrays` (no per-step ``add()``).
    Every observation is stored once; a step's next observation is the row after its own
    (see :mod:`sb3_bcql.common.data`). Batch indices are drawn on the device with the
    buffer's own generator, so sampling never copies from host to device and does not touch
    the global RNG streams.

    :param transitions: the dataset's transitions; its arrays are adopted, not copied, on CPU
    :param observation_space: the model's observation space
    :param action_space: the model's action space; Box actions are stored scaled to ``[-1, 1]``, Discrete ones as
        ``(n, 1)`` int64 indices (SB3's layout)
    :param device: where the tensors live and batches are drawn
    :param obs_mean: subtract this from every observation (observation normalisation)
    :param obs_std: divide every observation by this after subtracting ``obs_mean``
    :param reward_scale: rewards are stored as ``reward * reward_scale + reward_bias``
    :param reward_bias: see ``reward_scale``
    :param seed: seed of the sampling generator
    :param returns_to_go_gamma: also keep each step's discounted return-to-go (of the stored rewards, with
        this discount; Cal-QL's lower bound), returned with the samples
    :param next_actions: also return each step's next action in the data (``next_actions``, with
        ``has_next_action`` 0 at the last step of an episode)
    """

    def __init__(
        self,
        transitions: TransitionArrays,
        observation_space: spaces.Box,
        action_space: spaces.Box | spaces.Discrete,
        device: th.device | str = "auto",
        obs_mean: np.ndarray | None = None,
        obs_std: np.ndarray | None = None,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        seed: int | None = None,
        returns_to_go_gamma: float | None = None,
        next_actions: bool = False,
    ):
        super().__init__(
            transitions.n_steps,
            observation_space,
            action_space,
            device=device,
            n_envs=1,
        )
        check_scaled_rewards(transitions.rewards, reward_scale, reward_bias)
        observations = transitions.observations
        if obs_mean is not None:
            assert obs_std is not None, "obs_mean and obs_std are given together"
            observations -= obs_mean.astype(np.float32)
            observations /= obs_std.astype(np.float32)
        rewards = transitions.rewards
        if reward_scale != 1.0 or reward_bias != 0.0:
            rewards *= reward_scale
            rewards += reward_bias
        if isinstance(action_space, spaces.Discrete):  # indices, (n, 1) int64: what SB3's DQN gathers Q-values by
            actions = transitions.actions.astype(np.int64).reshape(-1, 1)
        else:
            actions = scale_actions(transitions.actions, action_space)

        def to_device(array: np.ndarray) -> th.Tensor:
            return th.from_numpy(array).to(self.device)

        self.observations = to_device(observations)
        self.obs_index = to_device(transitions.obs_index)
        self.actions = to_device(actions)
        self.rewards = to_device(rewards).unsqueeze(1)
        self.dones = to_device(transitions.terminations).unsqueeze(1)
        self.truncations = to_device(transitions.truncations).unsqueeze(1)
        ends = np.zeros(transitions.n_steps, dtype=bool)
        ends[transitions.episode_starts[1:] - 1] = True
        ends[-1] = True
        self.returns_to_go: th.Tensor | None = None
        if returns_to_go_gamma is not None:
            self.returns_to_go = to_device(discounted_returns_to_go(rewards, ends, returns_to_go_gamma))
        #: per step, the row of the next step's action (its own at an episode's end) and whether there is one
        self.next_step: th.Tensor | None = None
        self.has_next_action: th.Tensor | None = None
        if next_actions:
            steps = np.arange(transitions.n_steps)
            self.next_step = to_device(np.where(ends, steps, steps + 1))
            self.has_next_action = to_device((~ends).astype(np.float32)).unsqueeze(1)
        self.pos = transitions.n_steps
        self.full = True
        self.generator = th.Generator(device=self.device)
        if seed is not None:
            self.generator.manual_seed(seed)
        else:
            self.generator.seed()

    def size(self) -> int:
        return self.buffer_size

    def add(self, *args, **kwargs) -> None:
        raise NotImplementedError("An offline buffer is read-only: it is filled once from a dataset.")

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> OfflineSamples:
        """Draw ``batch_size`` transitions uniformly, with replacement."""
        if env is not None:
            raise ValueError("Offline buffers normalise observations themselves; VecNormalize is not supported.")
        indices = th.randint(
            self.buffer_size,
            (batch_size,),
            device=self.device,
            generator=self.generator,
        )
        return self._get_samples(indices)

    # a torch index (SB3's: numpy) and OfflineSamples, which has ReplayBufferSamples' fields and one more
    def _get_samples(self, batch_inds: th.Tensor, env: VecNormalize | None = None) -> OfflineSamples:  # type: ignore[override]
        rows = self.obs_index[batch_inds]
        return OfflineSamples(
            observations=self.observations[rows],
            actions=self.actions[batch_inds],
            next_observations=self.observations[rows + 1],
            dones=self.dones[batch_inds],
            rewards=self.rewards[batch_inds],
            returns_to_go=None if self.returns_to_go is None else self.returns_to_go[batch_inds],
            next_actions=None if self.next_step is None else self.actions[self.next_step[batch_inds]],
            has_next_action=None if self.has_next_action is None else self.has_next_action[batch_inds],
        )

    def all_observations(self) -> th.Tensor:
        """Observation of every step (as the policy sees it), ``(n_steps, *obs_shape)``."""
        return self.observations[self.obs_index]


class NoClosedEpisodeError(ValueError):
    """No online episode has closed yet, so no row can be drawn among the closed ones."""


class OnlineReplayBuffer(ReplayBuffer):
    """The buffer of online fine-tuning: SB3's ``ReplayBuffer`` (raw observations, actions scaled to
    ``[-1, 1]``, ``dones`` the terminations only: SB3's timeout handling), plus the discounted return-to-go of
    every step of a closed episode (Cal-QL's lower bound; ``-inf``, no bound, while the episode is open).

    An episode closes when it ends (``done``), or when its env is reset without one (:meth:`close_episodes`: a
    new ``finetune()`` env, ``reset_num_timesteps``, a forced reset after a load): its returns-to-go then count
    its own recorded steps only, as a truncated episode's do, never the steps of the episode after it.

    Batches are drawn with a NumPy generator of the buffer's own (pickled with it by ``save_replay_buffer``),
    so a saved and reloaded buffer draws what the original would have. :meth:`sample` returns raw rows;
    the algorithm normalises them as it does the dataset's.

    :param gamma: discount of the returns-to-go
    :param reward_scale: returns-to-go are of ``reward * reward_scale + reward_bias`` (the rewards trained on)
    :param reward_bias: see ``reward_scale``
    :param seed: seed of the sampling generator
    :param grows: let :meth:`reserve` enlarge the buffer (a buffer whose size was not chosen by the user)
    Other parameters: SB3's ``ReplayBuffer``.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        gamma: float = 0.99,
        reward_scale: float = 1.0,
        reward_bias: float = 0.0,
        seed: int | None = None,
        grows: bool = False,
    ):
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.gamma, self.reward_scale, self.reward_bias = gamma, reward_scale, reward_bias
        self.returns_to_go = np.full((self.buffer_size, self.n_envs), -np.inf, dtype=np.float32)
        self.episode_rows: list[list[int]] = [[] for _ in range(self.n_envs)]
        self.rng = np.random.default_rng(seed)
        self.grows = grows

    def add(self, obs, next_obs, action, reward, done, infos: list[dict[str, Any]]) -> None:
        row = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        self.returns_to_go[row] = -np.inf
        for env in range(self.n_envs):
            rows = self.episode_rows[env]
            rows.append(row)
            del rows[: max(len(rows) - self.buffer_size, 0)]  # rows written over are not the episode's
            if done[env]:
                self._close(env)

    def _close(self, env: int) -> None:
        """Give the open episode of ``env`` the returns-to-go of its recorded steps, and start a new one."""
        rows = self.episode_rows[env]
        if rows:
            rewards = self.rewards[rows, env].astype(np.float64) * self.reward_scale + self.reward_bias
            ends = np.zeros(len(rows), dtype=bool)
            ends[-1] = True
            self.returns_to_go[rows, env] = discounted_returns_to_go(rewards, ends, self.gamma)
            rows.clear()

    def close_episodes(self) -> None:
        """Close every open episode where it stands, as truncated: its env is about to be reset without a
        ``done``. Its last row keeps ``done = 0`` (a truncation: the target bootstraps from the recorded next
        observation) and its returns-to-go count its own steps."""
        for env in range(self.n_envs):
            self._close(env)

    @property
    def n_open(self) -> int:
        """Rows of episodes not yet closed (no return-to-go yet)."""
        return sum(len(rows) for rows in self.episode_rows)

    def reserve(self, n_more: int) -> None:
        """Make room for ``n_more`` more steps of each env without writing over old ones, where the buffer
        :attr:`grows` (its size was not chosen by the user): rows keep their order, open episodes their rows."""
        stored = self.buffer_size if self.full else self.pos
        if not self.grows or stored + n_more <= self.buffer_size:
            return
        order = np.arange(stored)
        if self.full:  # the oldest row first
            order = (order + self.pos) % self.buffer_size
        new_size = stored + n_more
        for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "returns_to_go"):
            old = getattr(self, name)
            fill = -np.inf if name == "returns_to_go" else 0
            grown = np.full((new_size, *old.shape[1:]), fill, dtype=old.dtype)
            grown[:stored] = old[order]
            setattr(self, name, grown)
        where = np.empty(self.buffer_size, dtype=np.int64)
        where[order] = np.arange(stored)
        self.episode_rows = [[int(where[row]) for row in rows] for rows in self.episode_rows]
        self.buffer_size, self.pos, self.full = new_size, stored, False

    def sample(  # type: ignore[override]  # OfflineSamples: ReplayBufferSamples' fields and one more
        self, batch_size: int, env: VecNormalize | None = None, closed_only: bool = False
    ) -> OfflineSamples:
        """Draw ``batch_size`` transitions uniformly, with replacement, with the buffer's own generator.

        :param closed_only: draw only rows whose episode has closed (whose return-to-go is known)
        :raises NoClosedEpisodeError: ``closed_only`` and no episode has closed yet
        """
        if env is not None:
            raise ValueError("The online buffer is normalised by the algorithm; VecNormalize is not supported.")
        upper = self.buffer_size if self.full else self.pos
        if upper == 0:
            raise ValueError("The online buffer is empty: collect env steps before sampling it.")
        if closed_only:
            flat = np.flatnonzero(np.isfinite(self.returns_to_go[:upper]).ravel())
            if len(flat) == 0:
                raise NoClosedEpisodeError("No online episode has closed yet: no row has a return-to-go to draw.")
            picked = flat[self.rng.integers(0, len(flat), size=batch_size)]
            return self._rows(picked // self.n_envs, picked % self.n_envs)
        return self._get_samples(self.rng.integers(0, upper, size=batch_size))

    # OfflineSamples: ReplayBufferSamples' fields and one more
    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> OfflineSamples:  # type: ignore[override]
        return self._rows(batch_inds, self.rng.integers(0, self.n_envs, size=len(batch_inds)))

    def _rows(self, batch_inds: np.ndarray, envs: np.ndarray) -> OfflineSamples:
        dones = self.dones[batch_inds, envs] * (1 - self.timeouts[batch_inds, envs])  # terminations only
        return OfflineSamples(
            observations=self.to_torch(self.observations[batch_inds, envs, :]),
            actions=self.to_torch(self.actions[batch_inds, envs, :]),
            next_observations=self.to_torch(self.next_observations[batch_inds, envs, :]),
            dones=self.to_torch(dones.reshape(-1, 1)),
            rewards=self.to_torch(self.rewards[batch_inds, envs].reshape(-1, 1)),
            returns_to_go=self.to_torch(self.returns_to_go[batch_inds, envs]),
        )
